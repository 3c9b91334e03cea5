"""The viewer basics rerun and Foxglove users expect, as pure functions without a browser: LiDAR projected on
the camera image as the devkit does it, the shown run's record as JSON, the 3D view's world or ego frame, and
the LiDAR sweeps between keyframes."""
from __future__ import annotations

import html
import json
import re

import numpy as np
import pytest
import viser.transforms as vtf

from inspector.frames import build_view, resolve_step, step_between
from inspector.layers import carry_camera, grid_position, node_pose, ray_in_ego, scene_pose
from inspector.panels.record_json_panel import record_json_html, record_json_text
from openemma.data import open_dataset
from openemma.evaluation.records import RunRecord
from openemma.geometry import T_from_pose, invert, transform_points
from openemma.render.lidar_overlay import DEPTH_RANGE_M, depth_colors, draw_lidar_on_image, project_to_image

REAL_SAMPLE = "ca9a282c9e77460f8360f564131a8af5"


# --- LiDAR on the image -------------------------------------------------------------------------------------
def test_lidar_projects_onto_the_image_as_the_devkit_maps_it(real_sample_root):
    ds = open_dataset(real_sample_root, "v1.0-mini")
    f = ds.frame(REAL_SAMPLE)
    sample = ds.nusc.get("sample", REAL_SAMPLE)
    uv_dev, depth_dev, _ = ds.nusc.explorer.map_pointcloud_to_image(sample["data"]["LIDAR_TOP"],
                                                                     sample["data"]["CAM_FRONT"])
    proj = project_to_image(f.points_ego, f.T_cam_ego, f.K, f.image_size_wh)
    assert len(proj.depth_m) == uv_dev.shape[1]  # the same points kept: in front, more than a pixel inside
    assert np.abs(proj.uv_px - uv_dev[:2].T).max() < 1.0
    assert np.abs(proj.depth_m - depth_dev).max() < 0.05  # the devkit colours by this depth too
    image = np.zeros((f.image_size_wh[1], f.image_size_wh[0], 3), np.uint8)
    assert draw_lidar_on_image(image, f.points_ego, f.T_cam_ego, f.K) == len(proj.depth_m)
    painted = image.any(axis=2)
    assert 0.02 < painted.mean() < 0.2  # dots, not a blanket
    # the pixel each point falls in shows the colour of the nearest point painted there, never a farther one's
    u, v = np.floor(proj.uv_px).astype(int).T
    nearest = np.full(image.shape[:2], np.inf)
    np.minimum.at(nearest, (v, u), proj.depth_m)
    own = depth_colors(proj.depth_m)
    shown = image[v, u]
    is_nearest = proj.depth_m == nearest[v, u]
    assert (shown[is_nearest] == own[is_nearest]).all(axis=1).mean() > 0.97  # a nearer dot's rim may cover one


def test_the_nearer_point_wins_a_pixel_and_behind_or_outside_points_are_dropped():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    T_cam_ego = np.eye(4)  # the camera frame as ego frame: z forward
    points = np.array([[0.0, 0.0, 50.0], [0.0, 0.0, 5.0], [0.0, 0.0, -5.0], [100.0, 0.0, 5.0], [0.0, 0.0, 0.5]])
    proj = project_to_image(points, T_cam_ego, K, (100, 80))
    assert proj.index.tolist() == [0, 1]  # behind, far outside and nearer than 1 m are dropped
    assert np.allclose(proj.uv_px, [[50, 40], [50, 40]])
    for order in (points, points[::-1].copy()):
        image = np.zeros((80, 100, 3), np.uint8)
        draw_lidar_on_image(image, order, T_cam_ego, K, radius_px=1)
        assert (image[40, 50] == depth_colors(np.array([5.0]))[0]).all()  # the 5 m point, drawn first or last
    near, far = depth_colors(np.array(DEPTH_RANGE_M))
    assert near[2] > near[0] and far[0] > far[2]  # near blue, far red


# --- the shown run's record as JSON ------------------------------------------------------------------------
def test_the_record_json_is_the_whole_record_escaped_and_copies_as_written():
    record = RunRecord.from_json({
        "sample_token": "s1", "scene_name": "scene-1", "backbone": "kinematic", "method": "openemma",
        "prompt_hash": "abc", "status": "complete", "pairs": [[5.0, 0.0]], "trajectory_xy": [[2.5, 0.0]],
        "stages": {"trajectory": {"prompt": "plan ü", "output": "</pre><img src=x onerror=alert(1)> 5.0", "seconds": 0.1}},
        "note_of_another_version": {"kept": True}})
    text = record_json_text(record)
    assert json.loads(text) == record.to_json()  # every field, the unknown one kept
    assert "plan ü" in text  # not \u escapes
    page = record_json_html(text, "record-1", "#1 <kinematic>")
    assert "<img" not in page and "<kinematic>" not in page
    pre = re.search(r"<pre id='record-1'[^>]*>(.*)</pre>", page, re.S)
    assert html.unescape(pre.group(1)) == text  # what Copy takes (the element's text) is the JSON as written
    onclick = re.search(r'onclick="([^"]*)"', page).group(1)
    assert "getElementById('record-1')" in html.unescape(onclick)


# --- world or ego as the reference frame -------------------------------------------------------------------
def test_the_world_frame_keeps_still_things_still_and_moves_the_car(demo_root):
    ds = open_dataset(demo_root)
    scene = ds.scenes()[0].name
    tokens = ds.sample_tokens(scene)
    views = [build_view(ds, tokens[i]) for i in (0, 6)]
    assert np.allclose(views[0].T_scene_ego, np.eye(4))  # the first keyframe is the world frame's origin
    p_world = views[0].frame.T_world_ego @ np.array([30.0, -4.0, 0.5, 1.0])  # a point that does not move
    placed, car = [], []
    for v in views:
        p_ego = invert(v.frame.T_world_ego) @ p_world
        T_ref_ego = scene_pose(v.T_scene_ego, "world")
        wxyz, position = node_pose(T_ref_ego)  # as the nodes get it
        T_node = vtf.SE3.from_rotation_and_translation(vtf.SO3(wxyz), position).as_matrix()
        placed.append(transform_points(T_node, p_ego[None, :3])[0])
        car.append(position)
        assert np.allclose(scene_pose(v.T_scene_ego, "ego"), np.eye(4))  # ego: nothing moves
        gx, gy, _ = grid_position(T_ref_ego)
        assert gx % 10 == 0 and gy % 10 == 0 and np.hypot(gx - position[0], gy - position[1]) <= 7.1
    assert np.allclose(placed[0], placed[1], atol=1e-6)  # the world stays
    assert np.hypot(*(car[1] - car[0])[:2]) > 5.0  # the car moved (3 s of driving)
    # the camera keeps its view of the car when the frame changes, and a click's ray comes back to the ego frame
    T = views[1].T_scene_ego
    cam = {"position": (-18.0, 0.0, 14.0), "look_at": (18.0, 0.0, 0.0), "up": (0.0, 0.0, 1.0)}
    moved = carry_camera(cam, T)
    back = carry_camera(moved, invert(T))
    for key in cam:
        assert np.allclose(back[key], cam[key])
    assert np.isclose(np.linalg.norm(np.subtract(moved["position"], car[1])), np.linalg.norm(cam["position"]))
    o, d = ray_in_ego(T, moved["position"], np.subtract(moved["look_at"], moved["position"]))
    assert np.allclose(o, cam["position"]) and np.allclose(d, np.subtract(cam["look_at"], cam["position"]))


@pytest.mark.parametrize("frame_name", ["ego", "bogus"])
def test_anything_but_world_is_the_ego_frame(frame_name):
    assert np.allclose(scene_pose(np.diag([1.0, 1.0, 1.0, 1.0]) + np.eye(4, k=3), frame_name), np.eye(4))


# --- the LiDAR sweeps between keyframes -------------------------------------------------------------------
def test_the_sweeps_between_keyframes_come_at_their_own_rate_with_the_ego_pose_of_their_time(demo_root):
    ds = open_dataset(demo_root)
    tokens = ds.sample_tokens(ds.scenes()[0].name)
    view, after = build_view(ds, tokens[3]), build_view(ds, tokens[4])
    between = view.between
    assert len(between) == 9  # the demo's 20 Hz LiDAR: nine sweeps under sweeps/ between two keyframes
    times = np.array([view.key_sweep_us] + [s.t_us for s in between] + [after.key_sweep_us])
    assert np.allclose(np.diff(times), 50_000)  # 20 Hz, from this keyframe's sweep to the next one's
    nusc = ds.nusc
    for sample in between:  # the ego pose at each sweep's time is the one nuScenes recorded for it
        sd = next(r for r in nusc.sample_data if sample.path.endswith(r["filename"]))
        assert not sd["is_key_frame"] and sd["timestamp"] == sample.t_us
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        T_world_ego = T_from_pose(pose["translation"], pose["rotation"])
        assert np.allclose(view.frame.T_world_ego @ sample.T_key_ego, T_world_ego, atol=1e-6)
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        assert np.allclose(sample.T_ego_lidar, T_from_pose(cs["translation"], cs["rotation"]), atol=1e-6)
    assert build_view(ds, tokens[-1]).between == []  # the scene's last keyframe has no next


@pytest.mark.parametrize("step, n, delta, expected", [
    (0, 9, 1, (0, 1)), (8, 9, 1, (0, 9)), (9, 9, 1, (1, 0)), (0, 9, -1, (-1, -1)), (3, 9, -1, (0, 2)),
    (0, 0, 1, (1, 0)), (0, 0, -1, (-1, -1))])
def test_a_sensor_step_crosses_into_the_next_or_previous_keyframe(step, n, delta, expected):
    assert step_between(step, n, delta) == expected


def test_the_sensor_step_drawn_belongs_to_its_keyframe():
    assert resolve_step(None, "a", 9) == 0
    assert resolve_step(("b", 4), "a", 9) == 0  # set for another keyframe: this one is drawn as itself
    assert resolve_step(("a", 4), "a", 9) == 4
    assert resolve_step(("a", -1), "a", 9) == 9  # the last sweep of the keyframe stepped back into
    assert resolve_step(("a", 12), "a", 9) == 9


def test_a_saved_layout_names_its_reference_frame_or_gets_the_ego_frame():
    from inspector.saved_layouts import Layout

    def layout(layers):
        return Layout("scene-0001", 0, {"position": [0, 0, 0], "look_at": [1, 0, 0], "up": [0, 0, 1]}, layers)
    assert layout({"reference_frame": "world"}).layer_settings().reference_frame == "world"
    assert layout({"reference_frame": "<b>mars</b>"}).layer_settings().reference_frame == "ego"  # a forged file
    assert layout({}).layer_settings().reference_frame == "ego"
