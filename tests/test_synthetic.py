"""The synthetic demo dataset: the devkit loads it, its sensors agree with its annotations and its
designed motion, it is deterministic, and its cache is reused and repaired.

The test run's one build (through `demo_dataroot`, into the cache conftest sets up) serves the
module; the damaged-cache test rebuilds a copy and compares every file's hash with that build.
"""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from nuscenes.utils.data_classes import LidarPointCloud
from nuscenes.utils.geometry_utils import points_in_box

from openemma.data import demo_dataroot, open_dataset
from openemma.demo import DEMO_SEED, generate, rig
from openemma.demo.build import T_local_ego, make_camera
from openemma.demo.cache import MANIFEST, problems
from openemma.demo.scenarios import build_scenarios
from openemma.demo.world import World
from openemma.geometry import T_from_pose, project_points, transform_points
from openemma.kinematics import integrate
from openemma.metrics import l2_errors
from openemma.paths import cache_root

SCENES = ("scene-0001", "scene-0002", "scene-0003", "scene-0004")


@pytest.fixture(scope="module")
def cache():
    """The shared build (built here, or reused)."""
    return {"root": cache_root(), "path": demo_dataroot()}


@pytest.fixture(scope="module")
def ds(cache):
    return open_dataset(cache["path"])


@pytest.fixture(scope="module")
def scenarios():
    return {s.name: s for s in build_scenarios(DEMO_SEED)}


@pytest.fixture(scope="module")
def camera():
    return make_camera(DEMO_SEED)


# --- the dataroot ------------------------------------------------------------------------------
def test_devkit_loads_four_scenes_of_40_keyframes(ds, cache):
    scenes = ds.scenes()
    assert [s.name for s in scenes] == list(SCENES)
    assert all(s.n_keyframes >= 40 for s in scenes)
    assert len({s.description for s in scenes}) == 4 and "Night" in scenes[3].description
    n = ds.nusc
    assert len(n.sample) == 160 and len(n.instance) > 50
    cats = {n.get("category", i["category_token"])["name"] for i in n.instance}
    assert {"vehicle.car", "vehicle.truck", "human.pedestrian.adult", "movable_object.trafficcone"} <= cats
    size_mb = sum(os.path.getsize(os.path.join(d, f)) for d, _, fs in os.walk(cache["path"]) for f in fs) / 1e6
    assert 20 < size_mb < 130, f"{size_mb:.0f} MB"  # about 97 MB: the four scenes and scene-0001's camera sweeps


def test_lidar_at_20_hz_with_keyframes_every_10th_and_camera_35_ms_earlier(ds):
    n = ds.nusc
    for name in SCENES:
        tokens = ds.sample_tokens(name)
        sd = n.get("sample_data", n.get("sample", tokens[-1])["data"]["LIDAR_TOP"])
        chain = []
        while sd is not None:
            chain.append(sd)
            sd = n.get("sample_data", sd["prev"]) if sd["prev"] else None
        chain.reverse()
        stamps = np.array([c["timestamp"] for c in chain])
        assert len(chain) == 391 and np.all(np.diff(stamps) == 50_000)
        key = np.array([c["is_key_frame"] for c in chain])
        assert np.array_equal(np.flatnonzero(key), np.arange(0, 391, 10))
        assert all(c["filename"].startswith("sweeps/") for c in chain if not c["is_key_frame"])
        poses = {c["ego_pose_token"] for c in chain}
        assert len(poses) == 391 and all(n.get("ego_pose", p)["timestamp"] in set(stamps) for p in poses)
        for token in tokens:
            s = n.get("sample", token)
            lidar, cam = (n.get("sample_data", s["data"][c]) for c in ("LIDAR_TOP", "CAM_FRONT"))
            assert s["timestamp"] == lidar["timestamp"]
            assert 31_000 <= lidar["timestamp"] - cam["timestamp"] <= 39_000


def test_frames_project_like_the_devkit(ds):
    """Our frames (calibration, poses, motion compensation) put LiDAR points where the devkit does."""
    for name in SCENES:
        token = ds.sample_tokens(name)[20]
        sample = ds.nusc.get("sample", token)
        uv_dev, _, _ = ds.nusc.explorer.map_pointcloud_to_image(sample["data"]["LIDAR_TOP"],
                                                                sample["data"]["CAM_FRONT"])
        f = ds.frame(token)
        uv, depth = project_points(transform_points(f.T_cam_ego, f.points_ego[:, :3].astype(float)), f.K)
        w, h = f.image_size_wh
        keep = (depth > 1.0) & (uv[:, 0] > 1) & (uv[:, 0] < w - 1) & (uv[:, 1] > 1) & (uv[:, 1] < h - 1)
        assert keep.sum() == uv_dev.shape[1] > 1000
        assert np.abs(uv[keep] - uv_dev[:2].T).max() < 1.0


def test_multisweep_aggregation_works(ds):
    n = ds.nusc
    token = ds.sample_tokens("scene-0003")[10]
    f = ds.frame(token, n_sweeps=10)
    np.testing.assert_allclose(np.diff([s.time_lag_s for s in f.sweeps]), 0.05, atol=1e-6)
    pc, times = LidarPointCloud.from_file_multisweep(n, n.get("sample", token), "LIDAR_TOP", "LIDAR_TOP", nsweeps=10)
    assert pc.points.shape[1] == len(f.points_ego)
    np.testing.assert_allclose(np.unique(times.round(3)), np.arange(10) * 0.05, atol=1e-3)


def test_annotations_linked_per_instance_and_road_users_move(ds):
    n = ds.nusc
    moved = 0
    for inst in n.instance:
        chain, tok = [], inst["first_annotation_token"]
        while tok:
            ann = n.get("sample_annotation", tok)
            chain.append(ann)
            tok = ann["next"]
        assert len(chain) == inst["nbr_annotations"] and chain[-1]["token"] == inst["last_annotation_token"]
        stamps = [n.get("sample", a["sample_token"])["timestamp"] for a in chain]
        assert np.all(np.diff(stamps) == 500_000)  # consecutive keyframes, no gaps
        xy = np.array([a["translation"][:2] for a in chain])
        moved += np.linalg.norm(xy[-1] - xy[0]) > 20.0
        for a in chain:  # the attributes say what the devkit's velocity (from prev/next) says
            attributes = {n.get("attribute", t)["name"] for t in a["attribute_tokens"]}
            speed = np.linalg.norm(n.box_velocity(a["token"])[:2])  # nan for a single annotation
            if attributes & {"vehicle.moving", "pedestrian.moving"}:
                assert speed > 0.2 or np.isnan(speed)
            if attributes & {"vehicle.parked", "vehicle.stopped", "pedestrian.standing"}:
                assert not speed > 1.0
    assert moved >= 12


# --- sensors against annotations ----------------------------------------------------------------
def test_lidar_points_hit_the_annotated_boxes(ds):
    """num_lidar_pts is the devkit's own count in the keyframe sweep; near objects are well hit."""
    n = ds.nusc
    checked = 0
    for name in SCENES:
        for token in ds.sample_tokens(name)[::6]:
            lidar_token = n.get("sample", token)["data"]["LIDAR_TOP"]
            path, boxes, _ = n.get_sample_data(lidar_token)
            points = LidarPointCloud.from_file(path).points[:3]
            for box in boxes:
                ann = n.get("sample_annotation", box.token)
                inside = points_in_box(box, points)
                assert abs(int(inside.sum()) - ann["num_lidar_pts"]) <= max(1, 0.02 * ann["num_lidar_pts"])
                dist = np.linalg.norm(box.center[:2])
                if box.name in ("vehicle.car", "vehicle.truck") and dist < 20 and ann["visibility_token"] == "4":
                    above = points[2, inside] - (box.center[2] - box.wlh[2] / 2)
                    assert inside.sum() >= 15, (name, box.name, dist, inside.sum())
                    assert np.mean(above > 0.3) > 0.5  # the body itself, not the ground under it
                    checked += 1
    assert checked >= 20


def _hull_mask(corners_cam, K, size_wh):
    px, _ = project_points(corners_cam, K)
    mask = np.zeros(size_wh[::-1], np.uint8)
    cv2.fillConvexPoly(mask, cv2.convexHull(np.round(px).astype(np.int32)), 1)
    return mask.astype(bool)


def _agent_index(ds, sc, ann_token) -> int:
    """The scenario agent an annotation was written for: the one at its position at the sample time."""
    ann = ds.nusc.get("sample_annotation", ann_token)
    t_s = (ds.nusc.get("sample", ann["sample_token"])["timestamp"] - sc.start_us) * 1e-6
    centers, _ = sc.world.agent_boxes_at(t_s)
    ox, oy, oyaw = sc.origin
    c, s = np.cos(oyaw), np.sin(oyaw)
    world_xy = centers[:, :2] @ np.array([[c, s], [-s, c]]) + [ox, oy]
    gap = np.linalg.norm(world_xy - ann["translation"][:2], axis=1)
    assert gap.min() < 1e-3
    return int(gap.argmin())


def test_projected_boxes_land_on_the_rendered_objects(ds, scenarios, camera):
    """The JPEG is the render of the world; each visible object's pixels lie inside its projected box
    (allowing for its motion in the ~35 ms between the image and the annotation time) and differ
    from the same view without road users."""
    differs = []
    for name in SCENES:
        sc = scenarios[name]
        empty = World(sc.world.ground, [], sc.world.props, sc.world.lighting)
        for token in ds.sample_tokens(name)[5::11]:
            f = ds.frame(token)
            t_s = (f.timestamp_us - sc.start_us) * 1e-6
            T = T_local_ego(sc, t_s)
            render, owner = camera.render(sc.world, t_s, T)
            image = f.image_rgb.astype(np.int16)
            assert np.abs(image - render).mean() < 4.0  # JPEG and the noise pattern aside
            background, _ = camera.render(empty, t_s, T)
            for b in f.gt_boxes:
                corners = transform_points(f.T_cam_ego, b.corners())
                if corners[:, 2].min() < 2.0 or np.linalg.norm(b.center[:2]) > 40:
                    continue
                obj = owner == _agent_index(ds, sc, b.token)
                if obj.sum() < 800:
                    continue  # off the image, small or hidden
                hull = _hull_mask(corners, f.K, f.image_size_wh)
                static = np.linalg.norm(b.velocity_xy_mps) < 0.1
                assert (obj & hull).sum() / obj.sum() > (0.97 if static else 0.8), (name, b.category, static)
                diff = np.abs(image[obj] - background[obj].astype(np.int16)).max(axis=1)
                differs.append(np.mean(diff > 12))
    assert len(differs) >= 15
    # a grey car on grey asphalt differs only in parts; most objects stand out almost everywhere
    assert np.median(differs) > 0.8 and min(differs) > 0.3, differs


def _project(f, T_ego_lidar, path):
    """A sweep's points in the frame's ego frame via T_ego_lidar, their pixels, and which are in view."""
    points = transform_points(T_ego_lidar, LidarPointCloud.from_file(path).points[:3].T)
    uv, z = project_points(transform_points(f.T_cam_ego, points), f.K)
    w, h = f.image_size_wh
    return points, uv, (z > 2) & (uv[:, 0] >= 0) & (uv[:, 0] < w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < h - 1)


def test_motion_compensation_matters(ds, scenarios, camera):
    """At 12 m/s the ~35 ms between camera and LiDAR moves the car ~0.4 m, and the previous keyframe's
    sweep is ~6.4 m back: compensated points land on the static objects they hit, uncompensated ones
    do not."""
    name = "scene-0001"
    sc = scenarios[name]
    on_object = {"compensated": [], "uncompensated": []}
    for token in ds.sample_tokens(name)[2:9]:  # cruising at 12 m/s
        f, m = ds.frame(token, n_sweeps=11), ds.ego_motion(token)
        lidar = ds.nusc.get("sample_data", ds.nusc.get("sample", token)["data"]["LIDAR_TOP"])
        cs = ds.nusc.get("calibrated_sensor", lidar["calibrated_sensor_token"])
        T_ego_lidar = T_from_pose(cs["translation"], cs["rotation"])  # calibration only: no compensation
        key, previous = f.sweeps[0], f.sweeps[10]
        assert -0.039 <= key.time_lag_s <= -0.031 and m.speed_mps > 11.0
        assert "/samples/" in previous.path and 0.46 < previous.time_lag_s < 0.47

        compensated, uv_c, seen = _project(f, key.T_ego_lidar, key.path)
        uncompensated, uv_u, _ = _project(f, T_ego_lidar, key.path)
        np.testing.assert_allclose(np.linalg.norm(compensated - uncompensated, axis=1),
                                   m.speed_mps * -key.time_lag_s, rtol=0.05)
        assert np.median(np.linalg.norm(uv_c[seen] - uv_u[seen], axis=1)) > 3.0

        t_s = (f.timestamp_us - sc.start_us) * 1e-6
        _, owner = camera.render(sc.world, t_s, T_local_ego(sc, t_s))
        w, h = f.image_size_wh
        truth, uv_true, visible = _project(f, previous.T_ego_lidar, previous.path)
        _, uv_raw, _ = _project(f, T_ego_lidar, previous.path)
        for b in f.gt_boxes:  # points that hit a static object, seen with and without compensation
            if np.linalg.norm(b.velocity_xy_mps) > 0.1 or np.linalg.norm(b.center[:2]) > 45:
                continue
            agent = _agent_index(ds, sc, b.token)
            c, s = np.cos(b.yaw), np.sin(b.yaw)
            local = (truth - b.center) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            inside = visible & np.all(np.abs(local) <= np.array([b.wlh[1], b.wlh[0], b.wlh[2]]) / 2, axis=1)
            for label, uv in (("compensated", uv_true), ("uncompensated", uv_raw)):
                u, v = np.round(uv[inside]).astype(int).T
                on_object[label] += list(owner[v.clip(0, h - 1), u.clip(0, w - 1)] == agent)
    hit = {k: np.mean(v) for k, v in on_object.items()}
    assert len(on_object["compensated"]) >= 100 and hit["compensated"] > 0.9, (len(on_object["compensated"]), hit)
    assert hit["uncompensated"] < 0.5, hit


def test_night_scene_is_dark(ds):
    brightness = {name: np.mean([ds.frame(t).image_rgb.mean() for t in ds.sample_tokens(name)[::13]])
                  for name in SCENES}
    assert brightness["scene-0004"] < 40 and all(brightness[n] > 70 for n in SCENES[:3])


# --- designed motion ---------------------------------------------------------------------------
def test_ego_motion_matches_the_designed_profiles(ds, scenarios):
    """Speeds and curvatures from the written poses equal the designed path's (to 0.5 % / 0.003 1/m:
    chord versus arc in turns), and the speed profile's knots (to 0.3 m/s)."""
    for name in SCENES:
        sc = scenarios[name]
        tokens = ds.sample_tokens(name)
        t = np.array([(ds.frame(tok).timestamp_us - sc.start_us) * 1e-6 for tok in tokens])
        s = sc.ego.distance_m(t)
        yaw = sc.ego.pose(t)[2]
        step_speed = np.diff(s) / np.diff(t)
        with np.errstate(invalid="ignore", divide="ignore"):
            step_curv = np.where(np.diff(s) > 0.05, np.diff(yaw) / np.diff(s), 0.0)
        for k in range(10, len(tokens), 7):
            m = ds.ego_motion(tokens[k])
            np.testing.assert_allclose(m.past_speed_mps[1:], step_speed[k - 10:k], rtol=5e-3, atol=1e-3)
            np.testing.assert_allclose(m.future_speed_mps, step_speed[k:k + m.n_future], rtol=5e-3, atol=1e-3)
            np.testing.assert_allclose(m.past_curvature_per_m[1:], step_curv[k - 10:k], atol=3e-3)
            np.testing.assert_allclose(m.future_curvature_per_m, step_curv[k:k + m.n_future], atol=3e-3)
        np.testing.assert_allclose(step_speed, sc.ego.speed_mps((t[1:] + t[:-1]) / 2), atol=0.3)


def test_the_designed_manoeuvres_happen(ds):
    """Braking to a stop, a right turn, yielding, a left curve; and continuing the history is wrong."""
    def profile(name):
        ms = [ds.ego_motion(t) for t in ds.sample_tokens(name)[1:]]
        return np.array([m.speed_mps for m in ms]), np.array([m.curvature_per_m for m in ms]), ms
    v1, _, _ = profile("scene-0001")
    assert v1.max() > 11 and v1.min() < 0.1 and v1[-1] > 8  # cruise, stop, pull away
    _, k2, _ = profile("scene-0002")
    assert k2.min() < -0.1  # right turn, radius about 8 m
    v3, _, _ = profile("scene-0003")
    assert v3[:8].min() > 11.5 and 6.0 < v3[15:24].mean() < 8 and v3.min() < 3.5
    v4, k4, _ = profile("scene-0004")
    assert v4[:4].max() < 0.1 and v4.max() > 11 and 0.012 < k4.max() < 0.02  # from a stop into a left curve
    for name in SCENES:
        worst = 0.0
        for m in profile(name)[2]:
            if m.n_future == 10 and m.n_past >= 2:
                guess = integrate(np.full(10, m.speed_mps), np.full(10, m.curvature_per_m), 0.5)
                worst = max(worst, l2_errors(guess, m.future_xy)["3s"])
        assert worst > 3.0, name


def _footprint(x, y, yaw, length, width):
    c, s = np.cos(yaw), np.sin(yaw)
    pts = np.array([[length / 2, width / 2], [length / 2, -width / 2], [-length / 2, -width / 2],
                    [-length / 2, width / 2]])
    return pts @ np.array([[c, s], [-s, c]]) + [x, y]


def _overlap(a, b):
    for poly in (a, b):
        for i in range(4):
            edge = poly[(i + 1) % 4] - poly[i]
            normal = np.array([-edge[1], edge[0]])
            if (a @ normal).max() < (b @ normal).min() or (b @ normal).max() < (a @ normal).min():
                return False
    return True


@pytest.mark.parametrize("seed", [DEMO_SEED, 1])
def test_no_vehicle_collides_with_anything(seed):
    """Footprints of the ego and every vehicle never overlap another road user (every 0.25 s)."""
    for sc in build_scenarios(seed):
        agents = sc.world.agents
        names = ["ego"] + [a.name for a in agents]
        length = np.array([rig.EGO_FRONT_M + rig.EGO_REAR_M] + [a.wlh[1] for a in agents])
        width = np.array([2 * rig.EGO_HALF_WIDTH_M] + [a.wlh[0] for a in agents])
        ego_middle = (rig.EGO_FRONT_M - rig.EGO_REAR_M) / 2
        vehicle = np.array([True] + [a.category.startswith("vehicle") for a in agents])
        radius = np.hypot(length, width) / 2
        for t in np.arange(0.0, 20.0, 0.25):
            x, y, yaw = sc.ego.pose(t)
            centers, yaws = sc.world.agent_boxes_at(t)
            xy = np.vstack([[x + ego_middle * np.cos(yaw), y + ego_middle * np.sin(yaw)], centers[:, :2]])
            yaws = np.concatenate([[yaw], yaws])
            near = np.linalg.norm(xy[:, None] - xy[None], axis=2) < radius[:, None] + radius[None]
            near &= (vehicle[:, None] | vehicle[None]) & np.triu(np.ones_like(near), 1)
            for i, j in zip(*np.nonzero(near)):
                a = _footprint(*xy[i], yaws[i], length[i], width[i])
                b = _footprint(*xy[j], yaws[j], length[j], width[j])
                assert not _overlap(a, b), f"seed {seed} {sc.name} t={t}: {names[i]} overlaps {names[j]}"


# --- determinism and the cache -------------------------------------------------------------------
def test_second_call_reuses_the_cache(cache, capsys):
    manifest = os.path.join(cache["path"], MANIFEST)
    before = os.stat(manifest)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("OPENEMMA_CACHE", str(cache["root"]))
        assert demo_dataroot() == cache["path"]
    after = os.stat(manifest)
    assert (before.st_ino, before.st_mtime_ns) == (after.st_ino, after.st_mtime_ns)
    assert "building" not in capsys.readouterr().err  # reused, not built again (its time: benchmarks/)


def test_a_damaged_cache_is_rebuilt_once_with_the_same_bytes(cache, tmp_path):
    """Deleting an image and truncating a sweep are noticed; of two processes asking at once, one
    rebuilds and the other waits for it; the rebuild's images and sweeps are byte for byte the first
    build's. The two processes rebuild scene-0002 only (the generator writes a scene's sensor files from
    the seed and the scene alone: a subset's are the full set's), a quarter of a full build or less (scene-0001
    may carry the 12 Hz camera frames between keyframes, the costliest part of a build)."""
    copy_root = tmp_path / "cache"
    copy = copy_root / os.path.basename(cache["path"])
    shutil.copytree(cache["path"], copy)
    files = json.loads((copy / MANIFEST).read_text())["files"]
    image = next(f for f in sorted(files) if f.startswith("samples/CAM_FRONT/"))
    sweep = next(f for f in sorted(files) if f.startswith("sweeps/LIDAR_TOP/"))
    os.remove(copy / image)
    with open(copy / sweep, "r+b") as fh:
        fh.truncate(files[sweep]["size"] // 2)
    key = os.path.basename(cache["path"]).removeprefix("demo-")
    found = problems(copy, key)
    assert any(image in p for p in found) and any(sweep in p for p in found)

    env = dict(os.environ, OPENEMMA_CACHE=str(copy_root), OMP_NUM_THREADS="1")
    code = ("import functools; from openemma.demo import build, cache\n"
            "cache.generate = functools.partial(build.generate, scenes=['scene-0002'])\n"
            "print(cache.demo_dataroot())")
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outputs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outputs
    assert [out.strip() for out, _ in outputs] == [str(copy)] * 2
    assert sum("damaged" in err for _, err in outputs) == 1  # one built, the other reused its build
    assert problems(copy, key) == []
    rebuilt = json.loads((copy / MANIFEST).read_text())["files"]
    sensors = {f: v for f, v in rebuilt.items() if f.startswith(("samples/", "sweeps/"))}
    assert sum(f.startswith("samples/CAM_FRONT/") for f in sensors) == 40  # scene-0002's keyframes
    original = json.loads((Path(cache["path"]) / MANIFEST).read_text())["files"]
    assert sensors == {f: original[f] for f in sensors}
    assert not list(copy_root.glob(".demo-*"))  # no temporary folders left behind


def test_another_seed_gives_other_data(tmp_path, cache):
    generate(str(tmp_path), seed=1, scenes=["scene-0004"])
    assert open_dataset(str(tmp_path)).scenes()[0].n_keyframes == 40
    ours = {p.read_bytes() for p in (tmp_path / "samples" / "CAM_FRONT").iterdir()}
    theirs = {p.read_bytes() for p in (Path(cache["path"]) / "samples" / "CAM_FRONT").iterdir()}
    assert len(ours) == 40 and not ours & theirs
