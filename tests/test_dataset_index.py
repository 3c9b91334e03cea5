"""The table index gives what the devkit gives, rebuilds when a table changes, and never writes into the dataroot."""
import json
import os
import shutil

import numpy as np
import pytest
from nuscenes.nuscenes import NuScenes
from nuscenes.utils.geometry_utils import transform_matrix
from pyquaternion import Quaternion

from openemma.data import DatasetError, open_dataset
from openemma.data import index as table_index
from openemma.data.ego_motion import ego_motion_at
from openemma.data.future_boxes import future_boxes
from openemma.geometry import invert, yaw_of

from .dataroots import write_motion_dataroot

N_SWEEPS = 4


def T_from_pose(translation, rotation) -> np.ndarray:
    """The devkit's own 4x4 of a pose record (openemma.geometry computes the same without importing the devkit)."""
    return transform_matrix(translation, Quaternion(rotation))


def devkit_frame(nusc: NuScenes, token: str, n_sweeps: int) -> dict:
    """What a Frame must hold, read through the devkit's own records and `box_velocity`."""
    sample = nusc.get("sample", token)
    cam = nusc.get("sample_data", sample["data"]["CAM_FRONT"])
    def pose(sd):
        p = nusc.get("ego_pose", sd["ego_pose_token"])
        return T_from_pose(p["translation"], p["rotation"])

    def sensor(sd):
        return nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])

    T_ego_world = invert(pose(cam))
    sweeps, lidar = [], nusc.get("sample_data", sample["data"]["LIDAR_TOP"])
    while lidar is not None and len(sweeps) < n_sweeps:
        cs = sensor(lidar)
        sweeps.append((os.path.join(nusc.dataroot, lidar["filename"]),
                       T_ego_world @ pose(lidar) @ T_from_pose(cs["translation"], cs["rotation"]),
                       (cam["timestamp"] - lidar["timestamp"]) * 1e-6))
        lidar = nusc.get("sample_data", lidar["prev"]) if lidar["prev"] else None
    anns = [nusc.get("sample_annotation", t) for t in sample["anns"]]
    R_ego_world = T_ego_world[:3, :3]
    boxes = []
    if anns:
        center = np.array([a["translation"] for a in anns]) @ R_ego_world.T + T_ego_world[:3, 3]
        yaw = yaw_of(R_ego_world[None] @ np.stack([Quaternion(a["rotation"]).rotation_matrix for a in anns]))
        boxes = [(a["token"], a["instance_token"], a["category_name"], a["visibility_token"], a["num_lidar_pts"],
                  c, np.array(a["size"]), y, (R_ego_world @ nusc.box_velocity(a["token"]))[:2])
                 for a, c, y in zip(anns, center, yaw)]
    cam_cs = sensor(cam)
    between, sd = [], nusc.get("sample_data", cam["next"]) if cam["next"] else None
    while sd is not None and not sd["is_key_frame"]:  # the camera frames up to the next key frame
        cs = sensor(sd)
        between.append((sd["timestamp"], os.path.join(nusc.dataroot, sd["filename"]), (sd["width"], sd["height"]),
                        np.array(cs["camera_intrinsic"]), T_from_pose(cs["translation"], cs["rotation"]), pose(sd)))
        sd = nusc.get("sample_data", sd["next"]) if sd["next"] else None
    return {"timestamp_us": cam["timestamp"], "image_path": os.path.join(nusc.dataroot, cam["filename"]),
            "image_size_wh": (cam["width"], cam["height"]), "K": np.array(cam_cs["camera_intrinsic"]),
            "T_ego_cam": T_from_pose(cam_cs["translation"], cam_cs["rotation"]), "T_world_ego": pose(cam),
            "sweeps": sweeps, "boxes": boxes, "cameras_between": between}


def assert_index_equals_devkit(root, version):
    ds = open_dataset(root, version)
    nusc = NuScenes(version=version, dataroot=str(root), verbose=False)
    assert sorted(s.name for s in ds.scenes()) == sorted(s["name"] for s in nusc.scene)
    n_boxes = n_velocities = n_cameras = 0
    for scene in nusc.scene:
        tokens, token = [], scene["first_sample_token"]
        while token:
            tokens.append(token)
            token = nusc.get("sample", token)["next"]
        assert ds.sample_tokens(scene["name"]) == tokens
        cams = [nusc.get("sample_data", nusc.get("sample", t)["data"]["CAM_FRONT"]) for t in tokens]
        ego = [nusc.get("ego_pose", c["ego_pose_token"]) for c in cams]
        poses = np.stack([T_from_pose(p["translation"], p["rotation"]) for p in ego])
        stamps = np.array([c["timestamp"] for c in cams])
        for i, token in enumerate(tokens):
            ref, f = devkit_frame(nusc, token, N_SWEEPS), ds.frame(token, n_sweeps=N_SWEEPS)
            assert (f.scene_name, f.index_in_scene) == (scene["name"], i)
            assert (f.timestamp_us, f.image_path, f.image_size_wh) == (ref["timestamp_us"], ref["image_path"],
                                                                       ref["image_size_wh"])
            for name in ("K", "T_ego_cam", "T_world_ego"):
                np.testing.assert_array_equal(getattr(f, name), ref[name], err_msg=name)
            assert [(s.path, s.time_lag_s) for s in f.sweeps] == [(p, lag) for p, _, lag in ref["sweeps"]]
            for s, (_, T, _) in zip(f.sweeps, ref["sweeps"]):
                np.testing.assert_array_equal(s.T_ego_lidar, T)
            assert len(f.gt_boxes) == len(ref["boxes"])
            for b, (tok, inst, cat, vis, pts, c, wlh, yaw, v) in zip(f.gt_boxes, ref["boxes"]):
                assert (b.token, b.instance_token, b.category, b.visibility, b.num_lidar_pts) == (tok, inst, cat, vis, pts)
                np.testing.assert_array_equal(b.center, c)
                np.testing.assert_array_equal(b.wlh, wlh)
                assert b.yaw == pytest.approx(yaw, abs=1e-12)  # the devkit's pyquaternion vs scipy: 1e-15 apart
                np.testing.assert_array_equal(b.velocity_xy_mps, v)
                n_velocities += int(np.isfinite(v).all())
            n_boxes += len(f.gt_boxes)
            cameras = ds.camera_frames_between(token)
            assert [(c.timestamp_us, c.image_path, c.image_size_wh) for c in cameras] == \
                [(t, path, wh) for t, path, wh, *_ in ref["cameras_between"]]
            for c, (*_, K, T_ego_cam, T_world_ego) in zip(cameras, ref["cameras_between"]):
                for name, value in (("K", K), ("T_ego_cam", T_ego_cam), ("T_world_ego", T_world_ego)):
                    np.testing.assert_array_equal(getattr(c, name), value, err_msg=name)
            n_cameras += len(cameras)
            m, ref_m = ds.ego_motion(token), ego_motion_at(poses, stamps, i)
            for name in ("past_xy", "past_t_s", "past_speed_mps", "past_curvature_per_m", "future_xy",
                         "future_speed_mps", "future_curvature_per_m", "future_heading_rad"):
                # the same poses through a 4x4 matmul whose SIMD path follows the arrays' alignment: 1 ulp apart
                np.testing.assert_allclose(getattr(m, name), getattr(ref_m, name), rtol=1e-12, atol=1e-15,
                                           err_msg=name)
    return n_boxes, n_velocities, n_cameras


def test_index_equals_the_devkit_on_the_demo(demo_root):
    n_boxes, n_velocities, n_cameras = assert_index_equals_devkit(demo_root, "v1.0-mini")
    assert n_boxes > 100 and n_velocities > 50  # the comparison really saw boxes with velocities
    assert n_cameras == 39 * 5  # and scene-0001's camera frames between keyframes (12 Hz)


def test_index_equals_the_devkit_on_the_real_sample(real_sample_root):
    n_boxes, _, n_cameras = assert_index_equals_devkit(real_sample_root, "v1.0-mini")
    assert n_boxes == 69 and n_cameras == 0


def test_frames_load_no_devkit_tables_and_the_devkit_loads_on_first_use(demo_root, monkeypatch):
    loads = []
    devkit_init = NuScenes.__init__

    def counted_init(self, *args, **kwargs):
        loads.append(kwargs.get("version"))
        devkit_init(self, *args, **kwargs)

    monkeypatch.setattr(NuScenes, "__init__", counted_init)
    ds = open_dataset(demo_root)
    token = ds.sample_tokens(ds.scenes()[0].name)[3]
    ds.frame(token, n_sweeps=3)
    ds.ego_motion(token)
    assert future_boxes(ds, token).boxes and loads == []
    assert ds.nusc.get("sample", token)["token"] == token and ds.nusc is ds.nusc and loads == ["v1.0-mini"]


def _small_root(path):
    write_motion_dataroot(path, np.full(6, 5.0), np.zeros(6))
    return path


def test_a_changed_table_rebuilds_the_index(tmp_path):
    root = _small_root(tmp_path / "root")
    ds = open_dataset(root)
    folder = table_index.index_dir(str(root), "v1.0-mini")
    built = (folder / "manifest.json").stat().st_mtime_ns
    assert ds.scenes()[0].description == "known motion"
    open_dataset(root)
    assert (folder / "manifest.json").stat().st_mtime_ns == built  # unchanged tables: reused
    scene_json = root / "v1.0-mini" / "scene.json"
    scenes = json.loads(scene_json.read_text())
    scenes[0]["description"] = "edited by hand"
    scene_json.write_text(json.dumps(scenes))
    assert open_dataset(root).scenes()[0].description == "edited by hand"
    rebuilt = (folder / "manifest.json").stat().st_mtime_ns
    os.utime(root / "v1.0-mini" / "sample_annotation.json")  # touched only: rebuilt too
    open_dataset(root)
    assert built < rebuilt < (folder / "manifest.json").stat().st_mtime_ns


def test_a_read_only_dataroot_opens_and_the_index_goes_to_the_cache(tmp_path):
    root = _small_root(tmp_path / "root")
    before = sorted((p, p.stat().st_mtime_ns) for p in root.rglob("*"))
    for p in [root, *root.rglob("*")]:
        p.chmod(0o555 if p.is_dir() else 0o444)
    try:
        ds = open_dataset(root)
        assert len(ds.sample_tokens("scene-test")) == 7
    finally:
        for p in [root, *root.rglob("*")]:
            p.chmod(0o755 if p.is_dir() else 0o644)
    assert sorted((p, p.stat().st_mtime_ns) for p in root.rglob("*")) == before
    folder = table_index.index_dir(str(root), "v1.0-mini")
    assert folder.is_relative_to(table_index.cache_root()) and (folder / "manifest.json").is_file()


def test_a_truncated_table_is_an_error_naming_the_file(tmp_path):
    root = _small_root(tmp_path / "root")
    path = root / "v1.0-mini" / "sample_annotation.json"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(DatasetError, match=r"sample_annotation\.json is damaged or truncated .*download or extract"):
        open_dataset(root)


def test_tables_read_in_small_pieces_give_the_same_index(tmp_path, monkeypatch):
    root = _small_root(tmp_path / "root")
    scene_json = root / "v1.0-mini" / "scene.json"
    scenes = json.loads(scene_json.read_text())
    scenes[0]["description"] = 'a row end inside a string: }, {"token": "x"}, {'
    scene_json.write_text(json.dumps(scenes, indent=1))
    whole = open_dataset(root)
    shutil.rmtree(table_index.index_dir(str(root), "v1.0-mini"))
    monkeypatch.setattr(table_index, "CHUNK_BYTES", 16)
    pieces = open_dataset(root)
    assert pieces.scenes() == whole.scenes() and pieces.scenes()[0].description.startswith("a row end")
    assert set(pieces.index.arrays) == set(whole.index.arrays)
    for name, arr in whole.index.arrays.items():
        np.testing.assert_array_equal(pieces.index.arrays[name], arr, err_msg=name)
