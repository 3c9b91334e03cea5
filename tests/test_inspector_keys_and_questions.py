"""The inspector as a new user meets it (issue 25, items 1 and 10): stepping keys that leave the 3D view
where it is, C asking before it clears a comparison of several runs, toasts off the prompt lab's tab bar,
and the results-file choice of Run scene offered and explained before any file is open."""
from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from inspector.panels.scene_panel import RESULTS_FILE
from openemma.evaluation.records import RunRecord

from .browser import open_page, serve_inspector, wait_until

pytest.importorskip("playwright")


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"))


def camera_pose(s) -> np.ndarray:
    cam = s.client.camera
    return np.concatenate([np.asarray(cam.position, float), np.asarray(cam.wxyz, float)])


def no_field_focused(page) -> None:
    page.evaluate("document.activeElement && document.activeElement.blur()")


def test_j_and_l_step_keyframes_and_leave_the_3d_view_where_it_is(app, browser):
    page, s = open_page(app, browser, 1700, 1000)
    try:
        page.get_by_role("tab", name="Scene").click()
        no_field_focused(page)
        start, before = s.view.frame.index_in_scene, camera_pose(s)
        page.keyboard.press("L")
        wait_until(lambda: s.view.frame.index_in_scene == start + 1, what="the next keyframe")
        page.keyboard.press("J")
        wait_until(lambda: s.view.frame.index_in_scene == start, what="the previous keyframe")
        time.sleep(1.0)  # the page would have sent a moved camera by now
        assert np.allclose(camera_pose(s), before, atol=1e-6)
        page.keyboard.press("ArrowRight")  # viser's key to turn the view, not a shortcut of ours
        time.sleep(1.0)
        assert s.view.frame.index_in_scene == start
    finally:
        page.close()


def _stored_runs(app, s, n: int) -> list:
    """`n` runs of the shown keyframe by as many backbones, stored as a results file's would be."""
    view = s.view
    base = RunRecord(view.frame.sample_token, view.frame.scene_name, "kinematic", "openemma", "abc")
    return [app.runs.add(dataclasses.replace(base, backbone=f"model-{i}"), persist=False) for i in range(n)]


def test_c_asks_before_it_clears_a_comparison_of_several_runs(app, browser):
    page, s = open_page(app, browser, 1700, 1000)
    try:
        for run in _stored_runs(app, s, 2):
            s.add_compare(run)
        wait_until(lambda: len(s.state.slots) == 2, what="two compared runs")
        no_field_focused(page)
        page.keyboard.press("C")
        page.get_by_text("Stop comparing 2 runs?").wait_for(timeout=30_000)
        page.get_by_role("button", name="Keep them").click()
        page.get_by_text("Stop comparing 2 runs?").wait_for(state="hidden", timeout=30_000)
        assert len(s.state.slots) == 2
        no_field_focused(page)
        page.keyboard.press("C")
        page.get_by_role("button", name="Stop comparing").click()
        wait_until(lambda: not s.state.slots, what="the comparison cleared")
    finally:
        page.close()


def test_toasts_stay_off_the_prompt_labs_tab_bar(app, browser):
    page, s = open_page(app, browser, 1700, 1000)
    try:
        page.get_by_role("tab", name="Prompts").click()
        page.get_by_role("button", name="Open the prompt lab").click()
        tabs = page.get_by_role("tab", name="Edit")
        tabs.wait_for(timeout=30_000)
        s.notify("A message while the lab is open", "It must not cover the lab's tabs.", False)
        toast = page.locator(".mantine-Notification-root", has_text="A message while the lab is open")
        toast.wait_for(timeout=30_000)
        wait_until(lambda: toast.bounding_box() is not None and tabs.bounding_box() is not None, what="both drawn")
        t, bar = toast.bounding_box(), tabs.bounding_box()
        assert t["y"] > bar["y"] + bar["height"] or t["y"] + t["height"] < bar["y"]  # above or below, never over
        page.get_by_role("button", name="Close the lab").first.click()
    finally:
        page.close()


def test_the_results_file_choice_is_offered_and_says_to_open_a_file_first(app, browser):
    page, s = open_page(app, browser, 1700, 1000)
    try:
        assert RESULTS_FILE in s.scene_panel.scope.options and s.scene_panel.results is None
        page.get_by_role("tab", name="Scene").click()
        page.get_by_text("Scene runs", exact=True).click()  # the folder, closed at first
        page.get_by_label("Keyframes", exact=True).click()
        page.get_by_role("option", name=RESULTS_FILE).click()
        wait_until(lambda: s.scene_run_button.label == "Run the results file's keyframes", what="the button's label")
        page.get_by_role("button", name="Run the results file's keyframes").click()
        page.get_by_text("No results file is open in this tab").first.wait_for(timeout=30_000)
        assert not s.scene_run.busy
    finally:
        page.close()
