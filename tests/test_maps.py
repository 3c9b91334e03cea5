"""The map layer: the demo's map expansion as the devkit's NuScenesMap reads it, and FrameMap in the ego frame."""
from __future__ import annotations

import logging

import numpy as np
import pytest
import shapely
from nuscenes.map_expansion.arcline_path_utils import discretize
from nuscenes.map_expansion.map_api import NuScenesMap
from nuscenes.map_expansion.utils import get_egoposes_on_drivable_ratio
from shapely.geometry import Point, Polygon

from openemma.data import open_dataset
from openemma.data.maps import MapLayer
from tests.dataroots import write_motion_dataroot

LOCATION = "boston-seaport"  # every demo scene's log


@pytest.fixture(scope="module")
def demo(demo_root):
    ds = open_dataset(str(demo_root))
    return ds, NuScenesMap(dataroot=str(demo_root), map_name=LOCATION), MapLayer(ds)


def _keyframes(ds):
    return [t for s in ds.scenes() for t in ds.sample_tokens(s.name)]


def _world_xy(frame, xy_ego: np.ndarray) -> np.ndarray:
    """Ego-frame ground points in world x, y through the frame's full ego pose."""
    pts = np.column_stack([xy_ego, np.zeros(len(xy_ego)), np.ones(len(xy_ego))])
    return (pts @ frame.T_world_ego.T)[:, :2]


def test_the_devkit_loads_the_demo_map_and_answers_its_queries(demo):
    ds, nusc_map, _ = demo
    assert nusc_map.version == "1.3"
    for layer in ("drivable_area", "lane", "lane_connector", "ped_crossing", "walkway", "stop_line",
                  "road_divider", "lane_divider"):
        assert nusc_map.json_obj[layer], f"the demo map has no {layer}"
    for scene in ds.scenes():
        frame = ds.frame(ds.sample_tokens(scene.name)[0])
        x, y = frame.T_world_ego[:2, 3]
        on = nusc_map.layers_on_point(x, y)
        assert on["drivable_area"] and on["lane"], (scene.name, on)
        near = nusc_map.get_records_in_radius(x, y, 40.0, ["lane", "walkway", "ped_crossing", "lane_divider"])
        assert on["lane"] in near["lane"] and near["walkway"], (scene.name, near)
        # a sidewalk is not drivable
        walk = nusc_map.extract_polygon(nusc_map.get("walkway", near["walkway"][0])["polygon_token"])
        p = walk.representative_point()
        assert nusc_map.record_on_point(p.x, p.y, "drivable_area") == "", scene.name
        # the lane's discretized centreline runs inside the lane, along the ego's heading for its own lane
        poses = np.array(nusc_map.discretize_lanes([on["lane"]], 1.0)[on["lane"]])
        lane = nusc_map.extract_polygon(nusc_map.get("lane", on["lane"])["polygon_token"])
        assert len(poses) > 10 and all(lane.buffer(0.05).contains(Point(px, py)) for px, py, _ in poses), scene.name
        ego_yaw = np.arctan2(frame.T_world_ego[1, 0], frame.T_world_ego[0, 0])
        nearest = poses[np.argmin(np.linalg.norm(poses[:, :2] - [x, y], axis=1))]
        assert abs(np.angle(np.exp(1j * (nearest[2] - ego_yaw)))) < 0.1, scene.name
        assert nusc_map.get_closest_lane(x, y) == on["lane"]
    for token, pieces in nusc_map.arcline_path_3.items():  # each arc ends where the next starts
        ends = np.array([discretize(piece, 0.5)[-1] for piece in pieces])
        assert np.allclose(ends[:, :2], [p["end_pose"][:2] for p in pieces], atol=0.01), token
        starts = np.array([p["start_pose"] for p in pieces[1:]]).reshape(-1, 3)
        assert np.allclose(ends[:-1, :2], starts[:, :2], atol=0.01), token
        assert np.all(np.abs(np.angle(np.exp(1j * (ends[:-1, 2] - starts[:, 2])))) < 0.01), token


def test_every_demo_ego_pose_and_vehicle_centre_is_on_the_drivable_area(demo):
    ds, nusc_map, _ = demo
    nusc = ds.nusc
    for scene in nusc.scene:  # the devkit's own check (keyframe LiDAR poses), as in its map tests
        assert get_egoposes_on_drivable_ratio(nusc, nusc_map, scene["token"]) == 1.0, scene["name"]
    off = [p["token"] for p in nusc.ego_pose
           if not nusc_map.record_on_point(p["translation"][0], p["translation"][1], "drivable_area")]
    assert not off, f"{len(off)} of {len(nusc.ego_pose)} ego poses off the drivable area"
    vehicles = [a for a in nusc.sample_annotation if a["category_name"].startswith("vehicle.")]
    assert len(vehicles) > 100
    off = [(a["category_name"], a["translation"][:2]) for a in vehicles
           if not nusc_map.record_on_point(a["translation"][0], a["translation"][1], "drivable_area")]
    assert not off, off[:5]


def test_the_ground_truth_path_of_every_demo_keyframe_is_on_road_in_its_frame_map(demo):
    ds, _, maps = demo
    for token in _keyframes(ds):
        fm = maps.frame_map(ds.frame(token))
        future = ds.ego_motion(token).future_xy
        assert fm.drivable_area_ego.geom_type in ("Polygon", "MultiPolygon") and fm.drivable_area_ego.area > 0
        points = [Point(0.0, 0.0)] + [Point(*p) for p in future]
        assert all(fm.drivable_area_ego.contains(p) for p in points), (token, future)


def test_frame_map_in_the_ego_frame_agrees_with_the_devkit_in_the_world(demo):
    ds, nusc_map, maps = demo
    tokens = _keyframes(ds)
    for token in tokens[20::40]:  # each scene's middle keyframe: four headings and places
        frame = ds.frame(token)
        fm = maps.frame_map(frame, radius_m=40.0)
        assert fm.location == LOCATION and fm.lanes and fm.walkways and fm.road_dividers
        for ring in fm.lanes + fm.walkways:
            assert ring.shape[1] == 2 and np.allclose(ring[0], ring[-1])  # closed rings
            assert np.linalg.norm(ring, axis=1).max() <= 40.0 + 1e-6  # clipped to the radius
        g = np.linspace(-28.0, 28.0, 13)  # every 4.7 m: a wrong yaw or offset moves lane edges across points
        xy_ego = np.array([(x, y) for x in g for y in g])
        lanes_ego = shapely.union_all([Polygon(r) for r in fm.lanes])
        for (xe, ye), (xw, yw) in zip(xy_ego, _world_xy(frame, xy_ego)):
            p = Point(xe, ye)
            if fm.drivable_area_ego.boundary.distance(p) > 0.01:
                assert fm.drivable_area_ego.contains(p) == bool(nusc_map.record_on_point(xw, yw, "drivable_area"))
            if lanes_ego.boundary.distance(p) > 0.01:
                assert lanes_ego.contains(p) == bool(nusc_map.record_on_point(xw, yw, "lane")), (token, xe, ye)
        x, y = frame.T_world_ego[:2, 3]
        square = nusc_map.get_records_in_radius(x, y, 40.0, ["lane", "walkway", "ped_crossing", "stop_line",
                                                             "lane_divider", "road_divider"])
        for layer, found in square.items():  # the disc inside the devkit's square: a subset, never more
            assert set(fm.tokens[layer]) <= set(found), layer
        assert nusc_map.record_on_point(x, y, "lane") in fm.tokens["lane"] + [""]


def test_a_dataroot_without_a_map_expansion_gives_none_and_says_so_once(tmp_path, caplog):
    write_motion_dataroot(tmp_path, [8.0, 8.0, 8.0], [0.0, 0.0, 0.0])
    ds = open_dataset(str(tmp_path))
    maps = MapLayer(ds)
    with caplog.at_level(logging.WARNING, logger="openemma.data.maps"):
        got = [maps.frame_map(ds.frame(t)) for t in ds.sample_tokens("scene-test")]
    assert got == [None] * 4
    said = [r.getMessage() for r in caplog.records if r.name == "openemma.data.maps"]
    assert len(said) == 1 and "map layer off" in said[0] and "nuScenes-map-expansion-v1.3" in said[0], said
    assert str(tmp_path / "maps") in said[0]


def test_the_real_sample_keeps_working_without_a_map(real_sample_root, caplog):
    ds = open_dataset(str(real_sample_root))
    token = ds.sample_tokens(ds.scenes()[0].name)[0]
    with caplog.at_level(logging.WARNING, logger="openemma.data.maps"):
        assert MapLayer(ds).frame_map(ds.frame(token)) is None
    assert sum("map layer off" in r.getMessage() for r in caplog.records) == 1
