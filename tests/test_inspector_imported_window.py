"""An imported frame gets the main area (issue 25 item 9): picked in the Imported runs tab it opens in a
window over the camera column and the 3D view (which have nothing of its sample), says the dataset lacks
its sensors, shows its bird's-eye plot at the window's width, and gives the area back when closed."""
from __future__ import annotations

import pytest

from openemma.evaluation.records import RunRecord, dumps

from .browser import open_page, serve_inspector, wait_until

pytest.importorskip("playwright")


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"))


def published_run(token: str, backbone: str, speed_mps: float) -> RunRecord:
    """A frame of another dataset as a published run stores it: history, ground truth and a plan."""
    return RunRecord(token, "scene-0916", backbone, "lightemma", "abc", status="complete",
                     pairs=[[speed_mps, 0.0]] * 6, trajectory_xy=[[speed_mps * 0.5 * (i + 1), 0.0] for i in range(6)],
                     gt_future_xy=[[2.5 * (i + 1), 0.1 * i] for i in range(6)],
                     past_xy=[[-2.5 * (5 - i), 0.0] for i in range(6)], n_future=6, convention="lightemma",
                     intent="Keep lane, keep speed.")


def test_a_picked_imported_frame_opens_over_the_main_area_and_closes_back(app, browser, tmp_path):
    shot_dir = tmp_path
    page, s = open_page(app, browser, 1600, 950)
    try:
        lines = [dumps(published_run("sample-not-in-the-demo", name, speed))
                 for name, speed in (("gpt-4o", 5.0), ("qwen2.5-vl-7b", 7.0))]
        s.open_results_upload("published.jsonl", ("\n".join(lines) + "\n").encode())
        wait_until(lambda: s.imported is not None and s.imported.listed, what="the Imported runs tab")
        column_px = s.camera_column.width_px
        page.get_by_role("tab", name="Imported runs").click()
        page.get_by_label("Frames, worst first").click()
        page.get_by_role("option", name=next(iter(s.imported.listed))).click()
        wait_until(lambda: s.imported.open, what="the frame window")
        page.get_by_text("The opened dataset does not hold this sample").first.wait_for(timeout=30_000)
        plot = page.get_by_text("Bird's-eye (ego frame at t = 0)").locator("xpath=..").locator("img").first
        plot.wait_for(timeout=30_000)
        assert plot.bounding_box()["width"] > 500  # the side panel's 375 px held it before
        s.notify("A message over the frame window", "It must not cover the window's header.", False)
        toast = page.locator(".mantine-Notification-root", has_text="A message over the frame window")
        toast.wait_for(timeout=30_000)
        note = page.get_by_text("The opened dataset does not hold this sample").first
        wait_until(lambda: toast.bounding_box() is not None, what="the toast drawn")
        assert toast.bounding_box()["y"] > note.bounding_box()["y"] + note.bounding_box()["height"]  # below it
        page.screenshot(path=str(shot_dir / "imported-frame.png"))  # kept in the test's tmp folder to look at
        page.get_by_role("button", name="Close the frame").click()
        wait_until(lambda: not s.imported.open, what="the window closed")
        page.get_by_role("button", name="Show the picked frame").wait_for(timeout=30_000)
        assert s.camera_column.width_px == column_px  # the column back as it was
    finally:
        page.close()
