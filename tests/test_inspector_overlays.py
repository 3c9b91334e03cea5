"""What a new user sees in the overlays: boxes told apart, hidden when unseen, labels that never
crowd, and a Front view worth picking. Chromium (Playwright) against the app on the demo dataset."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import rgb_to_hsv
from PIL import Image

from openemma.render.drawing import DETECTION_RGB, GT_RGB, category_rgb

from .browser import client, close_folder, go_to_keyframe, open_folder, open_page, open_tab, serve_inspector, wait_until

pytest.importorskip("playwright")

LABELS_APART_M = 3.0  # two labels closer than this on the ground overlap at the preset views
CAR_NOSE_M = 3.3  # the ego car's mesh ends 3.23 m ahead of the ego origin: a label nearer sits on the car
STOPPED_KEYFRAME = 16  # scene-0001: the ego waits behind braking traffic (0.6 m in 5 s)
BUSY_KEYFRAME = 4  # scene-0001: parked cars, cones and barriers on both sides
MAP_TOGGLES = (("Map: drivable area", "map_drivable"), ("Map: pedestrian crossings", "map_crossings"),
               ("Map: lane and road dividers", "map_dividers"))


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"))


@pytest.fixture(scope="module")
def page(app, browser):  # noqa: F811  (the fixture imported above)
    return open_page(app, browser, 1700, 1000, settle_s=2.0)[0]


def pairwise_min_m(xy: list) -> float:
    xy = np.asarray(xy, float).reshape(-1, 2)
    d = np.hypot(*(xy[:, None] - xy[None]).transpose(2, 0, 1))
    return float(d[np.triu_indices(len(xy), 1)].min()) if len(xy) > 1 else np.inf


def near_rgb(img: np.ndarray, rgb, tol: float = 40.0) -> int:
    """Pixels of an (H, W, 3+) render within `tol` of `rgb`."""
    return int((np.linalg.norm(img[..., :3].astype(float) - np.array(rgb, float), axis=-1) < tol).sum())


def hue_pixels(img: np.ndarray, lo_deg: float, hi_deg: float) -> int:
    """Saturated pixels of a render with a hue in [lo_deg, hi_deg] (the 3D view's fog pales colours,
    so renders are compared by hue family, not by exact colour)."""
    hsv = rgb_to_hsv(img[..., :3] / 255.0)
    return int(((hsv[..., 1] > 0.3) & (hsv[..., 0] * 360 >= lo_deg) & (hsv[..., 0] * 360 <= hi_deg)).sum())


def closer_to(shown: np.ndarray, image: np.ndarray, other: np.ndarray) -> bool:
    """Whether an image with overlays drawn on it is `image` rather than `other`: more of its pixels, off the
    overlays, are `image`'s own (two demo frames 83 ms apart share about a quarter, the sky)."""
    def same(a, b):
        return float(np.all(a == b, axis=-1).mean())
    return same(shown, image) > same(shown, other) + 0.2


def toggle(page, s, label: str, name: str, on: bool) -> None:
    if getattr(s.settings, name) != on:
        page.get_by_text(label, exact=True).click()
        wait_until(lambda: getattr(s.settings, name) == on, what=f"{label} {'on' if on else 'off'}")


def test_detected_boxes_are_dashed_in_a_colour_no_category_uses_with_a_legend(page, app):
    s = go_to_keyframe(page, app, BUSY_KEYFRAME)
    wait_until(lambda: s.detected is not None and s.layers.detections.visible, timeout_s=90, what="detected boxes")
    gt_colors = {category_rgb(b.category) for b in s.view.frame.gt_boxes}
    assert min(np.linalg.norm(np.subtract(DETECTION_RGB, c)) for c in gt_colors) > 100  # another hue family
    dash = np.linalg.norm(np.diff(s.layers.detections.points, axis=1), axis=-1)
    edge = np.linalg.norm(np.diff(s.layers.gt_boxes.points, axis=1), axis=-1)
    assert dash.max() < edge.max() / 3  # detected edges are cut into dashes, ground-truth edges are whole
    # a legend for boxes, trajectories and the LiDAR colours, beside the 3D view and under the image
    # (the image legend names each compared run once there is one: none is compared here)
    for legend, entries in ((page.get_by_text("CAM_FRONT"), ()), (page.get_by_text("LiDAR height:"), ("comparison",))):
        for entry in ("ground-truth box", "detected box", "ground truth", "prediction", *entries):
            assert legend.filter(has_text=entry).count() == 1, entry
    page.get_by_label("LiDAR colour").click()
    page.get_by_role("option", name="distance").click()
    page.get_by_text("LiDAR distance:").first.wait_for(timeout=30_000)
    # seen from above without LiDAR: ground-truth boxes in the vehicles' orange family, detected ones cyan
    page.get_by_role("button", name="Bird's-eye").click()
    toggle(page, s, "LiDAR", "lidar", False)
    for label, name in MAP_TOGGLES:  # the map's yellow road dividers share the vehicles' hues
        toggle(page, s, label, name, False)
    toggle(page, s, "Detected boxes", "detections", False)
    time.sleep(1.5)
    gt_only = client(app).get_render(600, 900)
    toggle(page, s, "Detected boxes", "detections", True)
    toggle(page, s, "Ground-truth boxes", "gt_boxes", False)
    wait_until(lambda: s.layers.detections.visible, timeout_s=60, what="detected boxes again")
    time.sleep(1.5)
    detected_only = client(app).get_render(600, 900)
    Image.fromarray(np.concatenate([gt_only, detected_only], axis=1)).save(app.cache_dir / "boxes_from_above.png")
    assert hue_pixels(gt_only, 0, 60) > 200  # not white: viser drew per-segment colours as white before
    assert hue_pixels(detected_only, 170, 200) > 200 and hue_pixels(detected_only, 0, 60) < 20
    toggle(page, s, "Ground-truth boxes", "gt_boxes", True)
    toggle(page, s, "LiDAR", "lidar", True)
    for label, name in MAP_TOGGLES:
        toggle(page, s, label, name, True)
    page.get_by_role("button", name="Chase").click()


def test_boxes_hidden_when_barely_visible_or_far(page, app):
    s = go_to_keyframe(page, app, BUSY_KEYFRAME)
    boxes = s.view.frame.gt_boxes
    assert {b.visibility for b in boxes} - {"1", "2", "3", "4"} == set()  # the devkit's tokens reach the frame

    def shown():
        return {b.token for b in s.layers.shown_gt_boxes}

    def expected(min_pct, range_m):
        levels = {"1": 0, "2": 40, "3": 60, "4": 80}
        return {b.token for b in boxes if levels[b.visibility] >= min_pct and np.hypot(*b.center[:2]) <= range_m}

    wait_until(lambda: shown() == expected(40, 60.0), what="the default filter: at least 40 % visible, 60 m")
    assert len(expected(40, 60.0)) < len(boxes)  # some boxes of this keyframe are hidden by default
    assert len(s.layers.gt_boxes.points) == 12 * len(shown())
    page.get_by_text(f"{len(shown())} of {len(boxes)} ground-truth boxes at least 40 % visible").wait_for(
        timeout=30_000)
    page.get_by_label("Boxes visible at least").click()
    page.get_by_role("option", name="any").click()
    wait_until(lambda: shown() == expected(0, 60.0), what="every visibility shown")
    page.get_by_label("Boxes visible at least").click()
    page.get_by_role("option", name="80 %").click()
    wait_until(lambda: shown() == expected(80, 60.0), what="only well-seen boxes")
    page.get_by_text(f"{len(shown())} of {len(boxes)} ground-truth boxes at least 80 % visible").wait_for(
        timeout=30_000)
    slider = page.locator("xpath=//label[normalize-space()='Box range (m)']/ancestor::div[2]//input").last
    slider.fill("20")
    slider.press("Enter")
    wait_until(lambda: shown() == expected(80, 20.0), what="only near boxes")
    assert len(expected(80, 20.0)) < len(expected(80, 60.0))
    slider.fill("60")
    slider.press("Enter")
    page.get_by_label("Boxes visible at least").click()
    page.get_by_role("option", name="40 %").click()
    wait_until(lambda: shown() == expected(40, 60.0), what="the default again")


def visible_time_labels(s) -> list:
    layers = (s.layers.gt_future, s.layers.prediction, s.layers.comparison)
    return [label.position[:2] for layer in layers for label in layer.labels if label.visible]


def test_time_labels_leave_the_stopped_car_and_never_crowd(page, app):
    s = go_to_keyframe(page, app, STOPPED_KEYFRAME)
    assert np.hypot(*s.view.motion.future_xy[-1]) < 2.0  # the ego barely moves in these 5 s
    wait_until(lambda: s.layers.gt_future.line.visible, what="the ground-truth future")
    for xy in visible_time_labels(s):
        assert np.hypot(*xy) > CAR_NOSE_M
    page.get_by_role("button", name="Run", exact=True).click()
    wait_until(lambda: s.shown is not None and s.job is None, timeout_s=60, what="the kinematic run")
    s = go_to_keyframe(page, app, STOPPED_KEYFRAME - 10)  # moving: labels of two trajectories, side by side
    page.get_by_role("button", name="Run", exact=True).click()
    wait_until(lambda: s.shown is not None and s.job is None and s.layers.prediction.line.visible, timeout_s=60,
               what="the kinematic run")
    shown = visible_time_labels(s)
    assert len(shown) >= 3
    assert pairwise_min_m(shown) >= LABELS_APART_M
    assert all(np.hypot(*xy) > CAR_NOSE_M for xy in shown)


def crowded_keyframe(app) -> int:
    """A keyframe of the first scene with two boxes of one category side by side (as a row of barriers)."""
    tokens = app.dataset.sample_tokens(app.scenes[0].name)
    for index, token in enumerate(tokens):
        boxes = [b for b in app.dataset.frame(token).gt_boxes if b.visible_at_least(40) and np.hypot(*b.center[:2]) < 40]
        if any(a.category == b.category and np.hypot(*(a.center[:2] - b.center[:2])) < LABELS_APART_M
               for i, a in enumerate(boxes) for b in boxes[i + 1:]):
            return index
    pytest.fail("the demo's first scene has no two boxes of one category side by side")


def test_box_labels_of_neighbours_never_run_together(page, app):
    s = go_to_keyframe(page, app, crowded_keyframe(app))
    if app.detector.available and s.settings.detections:  # the detector's boxes are labelled too: read the labels once they are drawn
        wait_until(lambda: s.detected is not None and not s.detection.busy, timeout_s=120, what="the detected boxes")

    def shared_labels():
        shown = [label for label in s.layers.box_labels if label.visible]
        return shown if any("×" in label.text for label in shown) else None

    # neighbours of one category share one label ("barrier ×3") rather than none
    shown = wait_until(shared_labels, what="a label shared by neighbours of one category")
    assert pairwise_min_m([label.position[:2] for label in shown]) >= LABELS_APART_M
    crowded = [label.text for label in shown if "×" in label.text]
    counted = sum(int(t.split("×")[1]) for t in crowded) + len(shown) - len(crowded)
    assert counted <= len(s.layers.shown_gt_boxes)


def test_front_view_looks_down_the_road_with_the_frustum_hidden(page, app):
    s = go_to_keyframe(page, app, BUSY_KEYFRAME)
    page.get_by_role("button", name="Front").click()
    wait_until(lambda: not s.layers.frustum.visible, what="the frustum hidden in the Front view")
    cam = client(app).camera
    wait_until(lambda: cam.position[2] > 2.5, what="the camera above the car")
    assert cam.look_at[0] > cam.position[0] + 10  # looking ahead, down onto the road
    time.sleep(1.5)
    front = client(app).get_render(600, 900)
    Image.fromarray(front).save(app.cache_dir / "front_view.png")
    assert near_rgb(front, GT_RGB) > 400  # the ground-truth future reads on the road, not edge-on
    page.get_by_role("button", name="Chase").click()
    wait_until(lambda: s.layers.frustum.visible, what="the frustum back in the Chase view")


def test_lidar_on_the_image_is_a_layers_switch_with_its_depth_legend(page, app):
    s = go_to_keyframe(page, app, BUSY_KEYFRAME)
    toggle(page, s, "LiDAR on the image (by depth)", "lidar_on_image", True)
    page.get_by_text("LiDAR depth:", exact=False).first.wait_for(timeout=30_000)
    dots = s.view.lidar_on_image
    assert dots.n_points > 500 and f"{dots.n_points} points on the image" in s.image_panel.caption.content
    shown = s.image_panel.image.image
    same = (shown[dots.painted] == dots.rgb).all(axis=1).mean()
    assert same > 0.8  # the dots are on the image the panel shows (corridors and boxes drawn over a few)
    toggle(page, s, "LiDAR on the image (by depth)", "lidar_on_image", False)
    wait_until(lambda: (s.image_panel.image.image[dots.painted] == dots.rgb).all(axis=1).mean() < 0.2,
               what="the image without the dots")


def test_the_world_frame_keeps_the_scene_still_and_moves_the_car(page, app):
    s = go_to_keyframe(page, app, BUSY_KEYFRAME)
    cam = client(app).camera
    page.get_by_role("button", name="Chase").click()
    wait_until(lambda: np.allclose(cam.look_at, (18.0, 0.0, 0.0), atol=0.5), what="the chase view")
    behind_car = np.subtract(cam.position, cam.look_at)
    page.get_by_label("Reference frame").click()
    page.get_by_role("option", name="world").click()
    T = s.view.T_scene_ego  # the keyframe's layers (and the car, unless a sweep after it is on screen) go there
    wait_until(lambda: all(np.allclose(g.position, T[:3, 3], atol=1e-3) for g in s.layers.groups),
               what="the scene placed in the world")
    T_car = s.layers.T_ref_car
    for node in (s.layers.lidar, s.layers.ego):
        assert np.allclose(node.position, T_car[:3, 3], atol=1e-3)
    wait_until(lambda: np.allclose(np.subtract(cam.position, cam.look_at), T_car[:3, :3] @ behind_car, atol=0.5),
               what="the camera carried with the car")
    camera_before = np.array(cam.position)
    s = go_to_keyframe(page, app, BUSY_KEYFRAME + 2)
    T_next = s.view.T_scene_ego
    assert np.hypot(*(T_next[:2, 3] - T[:2, 3])) > 1.0  # the car moved in the world frame
    assert np.allclose(cam.position, camera_before, atol=1e-3)  # the camera stays with the world
    assert np.allclose(s.layers.lidar.position, T_next[:3, 3], atol=1e-3)  # the car's nodes follow it
    page.get_by_label("Reference frame").click()
    page.get_by_role("option", name="ego").click()
    wait_until(lambda: np.allclose(s.layers.lidar.position, 0.0, atol=1e-6), what="the ego frame again")
    page.get_by_role("button", name="Chase").click()


def test_the_shown_runs_record_is_json_to_read_copy_and_download(page, app):
    s = go_to_keyframe(page, app, BUSY_KEYFRAME + 4)
    page.get_by_role("button", name="Run", exact=True).click()
    wait_until(lambda: s.shown is not None and s.job is None, timeout_s=60, what="the kinematic run")
    record = s.shown.record
    open_tab(page, "Runs")
    open_folder(page, "Shown run's record (JSON)")
    page.get_by_text(f'"sample_token": "{record.sample_token}"', exact=False).first.wait_for(timeout=30_000)
    with page.expect_download() as download:
        page.get_by_role("button", name="Download JSON").click()
    assert json.loads(Path(download.value.path()).read_text(encoding="utf-8")) == record.to_json()
    page.evaluate("() => { window.__copied = null; Object.defineProperty(navigator.clipboard, 'writeText', "
                  "{value: t => { window.__copied = t; return Promise.resolve(); }}); }")
    page.get_by_role("button", name="Copy", exact=True).click()
    copied = page.wait_for_function("() => window.__copied").json_value()
    assert json.loads(copied) == record.to_json()
    close_folder(page, "Shown run's record (JSON)")
    open_tab(page, "Scene")


def test_the_sweeps_between_keyframes_step_and_play_with_the_keyframe_layers_held(page, app):
    s = go_to_keyframe(page, app, BUSY_KEYFRAME)
    token, between = s.view.frame.sample_token, s.view.between
    assert len(between) == 9
    page.get_by_role("button", name="Sweep ▶").click()
    wait_until(lambda: s.state.sensor == (token, 1) and s.layers.held.visible, what="the first sweep after the keyframe")
    assert np.allclose(s.layers.lidar.points, between[0].points_ego()[:, :3], rtol=2e-3, atol=0.01)  # float16
    assert np.allclose(s.layers.lidar.position, 0.0)  # the ego frame follows the car at the sweep's time
    assert np.allclose(s.layers.groups[0].position, np.linalg.inv(between[0].T_key_ego)[:3, 3])  # boxes held
    page.get_by_text("Sweep 1 of 9", exact=False).first.wait_for(timeout=30_000)
    assert "held" in s.layers.held.text
    # sweep 2 (+0.10 s): the image is scene-0001's camera frame at or just before it (12 Hz, the first after
    # the keyframe's image, about +0.05 s), not the keyframe's held
    page.get_by_role("button", name="Sweep ▶").click()
    camera = s.view.camera_at(between[1].t_us)
    assert camera is s.view.cameras_between[0]
    at = f"+{(camera.t_us - s.view.key_sweep_us) * 1e-6:.2f} s"
    wait_until(lambda: f"camera {at} after keyframe" in s.image_panel.caption.content, what="the sweep's camera frame")
    page.get_by_text(f"Camera frame at {at}", exact=False).first.wait_for(timeout=30_000)
    frame_image = camera.image(s.view.image_rgb.shape[1::-1])
    assert closer_to(s.image_panel.image.image, frame_image, s.view.image_rgb)
    assert closer_to(s.layers.frustum.image, frame_image[::4, ::4], s.view.image_rgb[::4, ::4])  # the 3D view's too
    page.get_by_role("button", name="◀ Sweep").click()
    wait_until(lambda: s.state.sensor == (token, 1), what="back to the first sweep")
    page.get_by_role("button", name="◀ Sweep").click()
    wait_until(lambda: s.state.sensor is None and not s.layers.held.visible, what="the keyframe's own sweep")
    wait_until(lambda: closer_to(s.image_panel.image.image, s.view.image_rgb, frame_image),
               what="the keyframe's own image again")
    assert closer_to(s.layers.frustum.image, s.view.image_rgb[::4, ::4], frame_image[::4, ::4])
    page.get_by_role("button", name="◀ Sweep").click()  # before the keyframe: the previous one's last sweep
    wait_until(lambda: s.view.frame.index_in_scene == BUSY_KEYFRAME - 1 and s.layers.held.visible,
               what="the last sweep of the keyframe before")
    page.get_by_text("Sweep 9 of 9", exact=False).first.wait_for(timeout=30_000)
    page.get_by_role("button", name="Sweeps in real time").click()  # on into the next keyframe and its sweeps
    wait_until(lambda: s.view.frame.index_in_scene == BUSY_KEYFRAME and s.state.sensor is not None,
               timeout_s=60, what="playing on through the keyframe into its sweeps")
    s.sensor_steps.toggle_play()  # what Pause does (a click waits behind 20 sweeps a second on a busy machine)
    wait_until(lambda: not s.sensor_steps.playing and s.sensor_steps.play.label == "Sweeps in real time",
               what="stopped")
