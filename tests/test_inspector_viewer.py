"""What viewer users expect (issue 17, item 5): a clicked box's facts, notes and bookmarks on keyframes,
saved layouts, the six cameras. Each is driven through a real browser on the demo dataset."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from inspector.app import InspectorArgs, serve
from inspector.saved_layouts import LayoutError, layout_file_name
from inspector.notes import NoteStore
from inspector.panels.box_info import box_text, matched_gt
from openemma.detection.quality import gt_in_camera

from .browser import SHOTS, free_port, open_page, serve_inspector, text_input, wait_until

pytest.importorskip("playwright")



@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"))


def canvas_point(page, camera, point_world) -> tuple[float, float]:
    """Where a scene point appears on the 3D canvas (page pixels), through the tab's camera (OpenCV axes)."""
    R = np.array(_rotation(camera.wxyz))
    p_cam = R.T @ (np.asarray(point_world, float) - camera.position)
    left, top, w, h = wait_until(lambda: page.evaluate(
        "([w, h]) => { const c = [...document.querySelectorAll('canvas')].map(c => c.getBoundingClientRect())"
        ".find(r => Math.abs(r.width - w) < 2 && Math.abs(r.height - h) < 2); return c && [c.left, c.top, c.width, "
        "c.height]; }", [camera.image_width, camera.image_height]), what="the 3D canvas at the camera's size")
    f_px = (h / 2) / np.tan(camera.fov / 2)
    return left + w / 2 + f_px * p_cam[0] / p_cam[2], top + h / 2 + f_px * p_cam[1] / p_cam[2]


def _rotation(wxyz) -> np.ndarray:
    from pyquaternion import Quaternion
    return Quaternion(*wxyz).rotation_matrix


def isolated_box(boxes, min_gap_m: float = 4.0):
    """A box no other box comes near on the ground, so a click at its centre can only mean it."""
    for b in sorted(boxes, key=lambda b: np.hypot(*b.center[:2])):
        others = [o for o in boxes if o is not b]
        if np.hypot(*b.center[:2]) > 8 and all(np.hypot(*(o.center[:2] - b.center[:2])) > min_gap_m for o in others):
            return b
    raise AssertionError("no isolated box on this keyframe")


def test_clicking_a_box_shows_its_class_distance_speed_visibility_and_tokens(app, browser):  # noqa: F811
    page, s = open_page(app, browser, 1600, 1000)
    try:
        s.set_view("Bird's-eye")
        wait_until(lambda: abs(s.client.camera.position[2] - 75.0) < 0.5, what="the bird's-eye camera")
        wait_until(lambda: s.layers.shown_gt_boxes, what="boxes on screen")
        page.wait_for_timeout(1000)  # the camera settled and the toasts gone
        box = isolated_box(s.layers.shown_gt_boxes)
        top = box.center + np.array([0.0, 0.0, box.wlh[2] / 2])
        x, y = canvas_point(page, s.client.camera, top)
        page.mouse.click(x, y)
        panel = page.get_by_text(box.token, exact=False).first
        panel.wait_for(timeout=20_000)
        text = s.box_info.text
        assert box.category in text and box.instance_token in text
        assert f"{np.hypot(*box.center[:2]):.1f} m from the ego car" in text
        assert "speed: " in text and "nan" not in text.lower()
        page.get_by_text("Selected box").first.scroll_into_view_if_needed()
        page.screenshot(path=str(SHOTS / "viewer_box_info.png"))
        # a click on empty ground keeps what was selected
        x, y = canvas_point(page, s.client.camera, (box.center[0], box.center[1] + 30.0, 0.0))
        page.mouse.click(x, y)
        page.wait_for_timeout(1000)
        assert box.token in s.box_info.text
    finally:
        page.close()


def test_a_detection_names_its_score_and_the_ground_truth_it_matches(app):
    """The match is the detection quality's: within 2 m, same class, seen by the camera."""
    frame = app.dataset.frame(app.dataset.sample_tokens(app.scenes[0].name)[0])
    seen = gt_in_camera(frame.gt_boxes, frame.K, frame.T_ego_cam, frame.image_size_wh)
    gt = frame.gt_boxes[seen[0]]
    near = dataclasses.replace(gt, center=gt.center + [0.5, 0.0, 0.0], token="", instance_token="", score=0.83)
    stray = dataclasses.replace(gt, center=gt.center + [0.0, 15.0, 0.0], token="", instance_token="", score=0.4)
    found = [near, stray]
    text = box_text(near, True, matched_gt(found, 0, frame))
    assert "score 0.83" in text and gt.token in text and "0.50 m from it" in text
    text = box_text(stray, True, matched_gt(found, 1, frame))
    assert "Matches no ground-truth box" in text and gt.token not in text


def test_a_note_and_bookmark_are_saved_listed_escaped_and_jump_back(app, browser):  # noqa: F811
    page, s = open_page(app, browser, 1600, 1000)
    try:
        scene = app.scenes[0].name
        token = app.dataset.sample_tokens(scene)[0]
        page.get_by_text("Notes and bookmarks").click()
        note = text_input(page, "Note")
        if not note.count():
            note = page.locator("xpath=//label[normalize-space()='Note']/ancestor::div[2]//textarea")
        note.fill("Brakes late <img src=x onerror=alert(1)> behind the bus")
        page.get_by_role("button", name="Save note").click()
        wait_until(lambda: app.notes.get(token) is not None, what="the note saved")
        page.get_by_text("Bookmark", exact=True).click()
        wait_until(lambda: app.notes.get(token).bookmark, what="the bookmark saved")
        # saved beside the runs, read back by a new store as a restart would
        again = NoteStore(app.notes.path).get(token)
        assert again.bookmark and again.text.startswith("Brakes late <img")
        assert app.notes.path.parent == app.runs.path.parent
        label = f"★ {scene} · keyframe 0: Brakes late <img src=x onerror=alert(1)> behind the bus"
        page.locator(".mantine-List-itemLabel").get_by_text(label, exact=True).wait_for(timeout=10_000)  # shown as text
        assert page.locator("img[src='x']").count() == 0
        s.timeline.set_position(scene, 5)
        wait_until(lambda: s.view.frame.index_in_scene == 5 and s.notes_panel.text.value == "",
                   what="keyframe 5 with no note")
        page.get_by_text("Notes and bookmarks").scroll_into_view_if_needed()
        page.screenshot(path=str(SHOTS / "viewer_notes.png"))
        page.get_by_label("Jump to").click()
        page.get_by_role("option", name=label).click()
        wait_until(lambda: s.view.frame.index_in_scene == 0 and s.notes_panel.bookmark.value,
                   what="the jump back to the bookmarked keyframe")
        assert s.notes_panel.text.value.startswith("Brakes late")
    finally:
        page.close()


def test_layout_names_are_plain_file_names():
    assert layout_file_name("my layout") == "my layout.json"
    for bad in ("../up", "a/b", ".hidden", ""):
        with pytest.raises(LayoutError):
            layout_file_name(bad)


def test_a_saved_layout_reopens_keyframe_view_layers_and_variants(app, browser):  # noqa: F811
    page, s = open_page(app, browser, 1600, 1000)
    try:
        scene = app.scenes[0].name
        s.timeline.set_position(scene, 3)
        wait_until(lambda: s.view.frame.index_in_scene == 3, what="keyframe 3")
        page.get_by_role("button", name="Run", exact=True).click()
        wait_until(lambda: s.shown is not None and s.job is None, timeout_s=60, what="the first run")
        first = s.shown
        s.backbone_panel.temperature.value = 0.3  # another experiment: its runs are kept apart
        page.get_by_role("button", name="Run", exact=True).click()
        wait_until(lambda: s.shown is not None and s.shown is not first and s.job is None, timeout_s=60,
                   what="the second run")
        second = s.shown
        s.add_compare(first)
        s.set_view("Bird's-eye")
        page.get_by_text("LiDAR", exact=True).click()
        wait_until(lambda: not s.settings.lidar, what="LiDAR off")
        saved_camera = np.array(s.client.camera.position)
        page.get_by_text("Layouts", exact=True).click()
        text_input(page, "Layout name").fill("busy corner")
        page.get_by_role("button", name="Save layout").click()
        path = app.layouts.folder / "busy corner.json"
        wait_until(path.is_file, what="the layout file")
        page.screenshot(path=str(SHOTS / "viewer_layout_saved.png"))

        # everything changed back, then the layout opened from the page
        s.pick_compare(None)
        s.set_view("Chase")
        page.get_by_text("LiDAR", exact=True).click()
        s.timeline.set_position(scene, 0)
        wait_until(lambda: s.view.frame.index_in_scene == 0 and s.settings.lidar, what="keyframe 0 with LiDAR")
        page.get_by_label("Saved layouts").click()
        page.get_by_role("option", name="busy corner").click()
        page.get_by_role("button", name="Open layout").click()
        wait_until(lambda: s.view.frame.index_in_scene == 3 and s.shown is second, what="the layout's keyframe")
        assert [r.record.experiment for r in s.compared] == [first.record.experiment]
        assert not s.settings.lidar and not s.layers_panel.toggles["lidar"].value
        wait_until(lambda: np.allclose(s.client.camera.position, saved_camera, atol=0.05), what="the saved camera")
    finally:
        page.close()

    # a server started with --layout opens every new tab on it (the runs were kept in the cache)
    server, other = serve(InspectorArgs(dataroot=app.dataset.dataroot, port=free_port(), cache_dir=app.cache_dir,
                                        layout="busy corner"))
    try:
        page, t = open_page(other, browser, 1600, 1000)
        try:
            wait_until(lambda: t.view.frame.index_in_scene == 3 and t.shown is not None
                       and t.shown.record.experiment == second.record.experiment, what="the layout in a new tab")
            assert not t.settings.lidar and len(t.compared) == 1
        finally:
            page.close()
    finally:
        server.stop()


def test_the_six_cameras_strip_is_off_until_asked_and_says_when_a_dataset_has_only_the_front(app, browser):  # noqa: F811
    page, s = open_page(app, browser, 1600, 1000)
    try:
        assert not s.cameras_panel.strip.visible and not s.cameras_panel.images  # nothing read while off
        page.get_by_role("tab", name="Six cameras").click()
        page.get_by_text("Show the six cameras").click()
        page.get_by_text("This dataset holds CAM_FRONT for this keyframe, not the six cameras").wait_for(timeout=30_000)
        assert [c.channel for c in s.cameras_panel.images] == ["CAM_FRONT"]
    finally:
        page.close()


def test_the_six_cameras_of_a_real_keyframe_project_boxes_as_the_devkit_does(real_sample_root, browser,  # noqa: F811
                                                                             tmp_path):
    server, real = serve(InspectorArgs(dataroot=real_sample_root, port=free_port(), cache_dir=tmp_path))
    try:
        page, s = open_page(real, browser, 1600, 1000)
        try:
            page.get_by_role("tab", name="Six cameras").click()
            page.get_by_text("Show the six cameras").click()
            panel = s.cameras_panel
            wait_until(lambda: len(panel.images) == 6, timeout_s=60, what="the six cameras")
            page.get_by_role("button", name="BACK", exact=True).click()
            wait_until(lambda: panel.channel == "CAM_BACK", what="the back camera enlarged")
            page.wait_for_timeout(1500)
            page.screenshot(path=str(SHOTS / "viewer_six_cameras.png"))
            # each camera's transform puts a box where the devkit's get_sample_data puts it
            nusc, frame = real.dataset.nusc, s.view.frame
            data = nusc.get("sample", frame.sample_token)["data"]
            for cam in panel.images:
                _, devkit_boxes, _ = nusc.get_sample_data(data[cam.channel])
                by_token = {b.token: b for b in devkit_boxes}
                for box in frame.gt_boxes:
                    if box.token in by_token:
                        ours = cam.T_cam_ego[:3, :3] @ box.center + cam.T_cam_ego[:3, 3]
                        assert np.allclose(ours, by_token[box.token].center, atol=1e-3), cam.channel
        finally:
            page.close()
    finally:
        server.stop()
