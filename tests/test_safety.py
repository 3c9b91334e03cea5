"""Collision and off-road: constructed cases with known answers, the demo's ground truth, Table 1's columns."""
import json
import math

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon, box

from openemma.cli.eval import EvalArgs, run
from openemma.data import Box3D, open_dataset
from openemma.data.future_boxes import COLLISION_CATEGORIES, FutureBoxes, future_boxes
from openemma.evaluation.records import RunRecord
from openemma.evaluation.results_file import RESULTS
from openemma.evaluation.safety_scores import collision_fields, off_road_fields
from openemma.safety import (
    CENTER_AHEAD_OF_LIDAR_M,
    EGO_LENGTH_M,
    DrivableArea,
    Footprints,
    Obstacles,
    Rectangles,
    collision_steps,
    headings_from_motion,
    off_road_steps,
    overlap,
)

CENTER_M = 0.943713 + CENTER_AHEAD_OF_LIDAR_M  # nuScenes' LIDAR_TOP x (scene-0061's calibration) + 0.5 m


def _car(token: str, x: float, y: float, yaw: float = 0.0) -> Box3D:
    return Box3D(center=np.array([x, y, 0.8]), wlh=np.array([1.9, 4.5, 1.6]), yaw=yaw, category="vehicle.car",
                 token=token, instance_token="inst-" + token)


def _ego(*xy):
    """The footprints of trajectories, 1.44 m ahead of each point as on nuScenes."""
    return Footprints.of(xy, CENTER_M)


def _off_road(xy, road) -> list[bool]:
    return off_road_steps(_ego(xy), DrivableArea.of(road))[0]


def _straight(xs) -> np.ndarray:
    return np.stack([np.asarray(xs, float), np.zeros(len(xs))], axis=1)


def test_a_plan_through_a_parked_car_collides_at_the_step_its_front_reaches_the_car():
    plan = _straight([5.0 * i for i in range(1, 11)])  # 10 m/s straight on
    parked = _car("parked", 20.0, 0.0)  # its rear at 17.75 m
    boxes = [[_car("beside", 5.0 * i, 6.0), parked] for i in range(1, 11)]  # a car passing in the next lane
    (steps, hit), = collision_steps(_ego(plan), [Obstacles.of_boxes(boxes)])
    # the footprint spans 5 i + CENTER_M -/+ 2.042 m: it reaches 17.75 at step 3 and leaves 22.25 after step 4
    assert steps == [False, False, True, True] + [False] * 6
    assert (hit.step, hit.obstacle) == (3, 5)  # step 3's second box
    fields = collision_fields(_ego(plan, plan), FutureBoxes.of_boxes(boxes, 0.5 * np.arange(1, 11), 0.943713))
    assert (fields["first_step"], fields["object_token"], fields["object_category"],
            fields["object_instance_token"]) == (3, "parked", "vehicle.car", "inst-parked")


def test_a_plan_that_stops_short_of_the_car_does_not_collide_and_keeps_its_heading():
    plan = _straight([4.0, 7.5, 10.0, 11.5, 12.0] + [12.0] * 5)  # front bumper stops at 15.5 m
    (steps, hit), = collision_steps(_ego(plan), [Obstacles.of_boxes([[_car("parked", 20.0, 0.0)]] * 10)])
    assert not any(steps) and hit is None
    assert headings_from_motion(plan) == pytest.approx(np.zeros(10))  # standing still: still facing +x
    # without the offset ahead of the LiDAR (a footprint centred on the rear axle) it would stop further off
    assert 12.0 + CENTER_M + EGO_LENGTH_M / 2 < 17.75


def test_ground_truth_colliding_is_reported_apart_in_the_record():
    gt = _straight([5.0 * i for i in range(1, 11)])
    plan = _straight([2.0 * i for i in range(1, 11)])
    ahead = [_car("slow", 4.0 * i + 8.0, 0.0) for i in range(1, 11)]  # the true ego reaches it at step 3
    future = FutureBoxes.of_boxes([[b] for b in ahead], 0.5 * np.arange(1, 11), 0.943713)
    fields = collision_fields(_ego(plan, gt), future)
    assert fields["first_step"] is None and not any(fields["steps"])
    assert (fields["gt_first_step"], fields["gt_first_t_s"], fields["gt_object_token"]) == (3, 1.5, "slow")
    assert fields["center_ahead_m"] == pytest.approx(CENTER_M)


# An L-shaped road: along +x (8 m wide) then a left turn up a road 8 m wide at x in [22, 30].
ROAD = box(-10.0, -4.0, 30.0, 4.0).union(box(22.0, -4.0, 30.0, 40.0))


def test_a_path_that_cuts_the_corner_across_the_curb_is_off_road_where_it_leaves_the_road():
    cutting = np.array([(5, 0), (10, 0), (15, 6), (20, 12), (24, 18), (26, 24)], float)
    steps = _off_road(cutting, ROAD)
    assert steps[:2] == [False, False] and steps[2] and steps[3]  # (15, 6): the inner corner is at (22, 4)
    following = np.array([(5, 0), (10, 0), (15, 0), (19, 0.5), (23, 2.5), (25.5, 6.5), (26, 11), (26, 16)], float)
    assert _off_road(following, ROAD) == [False] * 8
    no_boxes = FutureBoxes.of_boxes([[]] * 6, 0.5 * np.arange(1, 7), 0.943713)
    fields = off_road_fields(_ego(cutting, following[:6]), DrivableArea.of(ROAD), no_boxes)
    assert (fields["first_step"], fields["first_t_s"], fields["gt_first_step"]) == (3, 1.5, None)


def test_a_footprint_that_only_pokes_over_the_edge_is_off_road():
    lane = Polygon([(-10, -0.9), (60, -0.9), (60, 4.0), (-10, 4.0)])  # the edge 0.9 m right of the path
    assert _off_road(_straight([5.0, 10.0]), lane) == [True, True]  # half width 0.925 m: 2.5 cm out
    assert _off_road(_straight([5.0, 10.0]) + [0, 0.1], lane) == [False, False]  # 10 cm left: in


@pytest.fixture(scope="module")
def demo(demo_root):
    return open_dataset(str(demo_root), "v1.0-mini")


def test_the_ground_truth_of_every_demo_keyframe_hits_none_of_its_future_boxes(demo):
    n_checked, n_boxes = 0, 0
    for scene in demo.scenes():
        for token in demo.sample_tokens(scene.name):
            motion, future = demo.ego_motion(token), future_boxes(demo, token)
            assert len(future.boxes) == motion.n_future and np.allclose(future.t_s, motion.future_t_s)
            assert all(b.category.startswith(COLLISION_CATEGORIES) for step in future.boxes for b in step)
            (steps, hit), = collision_steps(Footprints.of([motion.future_xy], future.lidar_ahead_m + 0.5),
                                            [future.obstacles])
            assert hit is None, (scene.name, token, hit)
            n_checked += len(steps)
            n_boxes += sum(len(b) for b in future.boxes)
    assert n_checked > 400 and n_boxes > 10 * n_checked  # crowded streets, every future keyframe checked


def test_the_future_boxes_are_the_next_keyframes_annotations_in_this_keyframes_ego_frame(demo):
    scene = demo.scenes()[0].name
    token, following = demo.sample_tokens(scene)[12:14]
    step1 = {b.instance_token: b for b in future_boxes(demo, token).boxes[0]}
    then = demo.frame(following)  # the same boxes in the next keyframe's own ego frame
    T_now_then = np.linalg.inv(demo.frame(token).T_world_ego) @ then.T_world_ego
    for b in then.gt_boxes:
        if b.category.startswith(COLLISION_CATEGORIES):
            moved = T_now_then[:3, :3] @ b.center + T_now_then[:3, 3]
            assert step1[b.instance_token].center == pytest.approx(moved, abs=1e-6)


def test_the_kinematic_baseline_runs_into_the_braking_lead_car_and_the_rows_say_so(demo_root, tmp_path, demo):
    out = tmp_path / "kin"
    assert run(EvalArgs(out=out, dataroot=demo_root, scenes=("scene-0001",), progress=False)) == 0
    records = [RunRecord.from_json(json.loads(line)) for line in (out / RESULTS).read_text().splitlines()]
    assert all(RunRecord.from_json(r.to_json()).collision == r.collision for r in records)  # kept on disk
    hits = [r for r in records if r.collision["first_step"] is not None]
    assert hits and not any(r.collision["gt_steps"][i] for r in records for i in range(10))
    for r in hits:  # what it hits is the car ahead in its own lane at the keyframe it planned from
        ahead = [b for b in demo.frame(r.sample_token).gt_boxes
                 if b.category == "vehicle.car" and b.center[0] > 0 and abs(b.center[1]) < 1.0]
        assert r.collision["object_instance_token"] == min(ahead, key=lambda b: b.center[0]).instance_token
        assert r.collision["object_category"] == "vehicle.car"
    rows = {row["convention"]: row for row in json.loads((out / "summary.json").read_text())}
    per_step = np.mean([[p and not g for p, g in zip(r.collision["steps"][:6], r.collision["gt_steps"][:6])]
                        for r in records], axis=0)
    assert [rows["uniad"][f"collision_{h}s"] for h in (1, 2, 3)] == pytest.approx(per_step[[1, 3, 5]])
    assert [rows["stp3"][f"collision_{h}s"] for h in (1, 2, 3)] == pytest.approx(
        [per_step[:2].mean(), per_step[:4].mean(), per_step[:6].mean()])
    assert rows["uniad"]["collision_3s"] > 0 and rows["stp3"]["n_gt_collides"] == 0
    assert rows["stp3"]["n_collision_scored"] == len(records)
    for row in rows.values():
        assert {"collision_1s", "collision_2s", "collision_3s", "off_road_1s", "off_road_2s", "off_road_3s",
                "n_gt_collides"} <= set(row)
    assert rows["lightemma"]["collision_1s"] is None  # a convention that defines no collision rate
    md = (out / "summary.md").read_text()
    assert "Collision and off-road (rate at t):" in md and "nan" not in md.lower()
    assert f"| {100 * rows['uniad']['collision_2s']:.1f}% |" in md
    if not any(r.off_road for r in records):  # a dataroot without the map expansion: off-road not checked
        assert all(rows[c]["off_road_1s"] is None for c in rows)
    else:
        assert all(math.isfinite(rows[c]["off_road_1s"]) for c in ("stp3", "uniad"))
        assert rows["stp3"]["n_gt_off_road"] == 0  # the true path stays on the demo's drivable area


def test_an_off_road_step_past_the_scenes_last_keyframe_gets_its_nominal_time():
    """A plan of 10 steps at a scene's second-to-last keyframe leaves the road after the one
    annotated future keyframe: its time is the nominal 0.5 s per step past it, not an IndexError."""
    from openemma.evaluation.safety_scores import off_road_fields

    future = FutureBoxes.of_boxes([[]], t_s=np.array([0.5]), lidar_ahead_m=0.94)
    plan = np.column_stack([np.arange(1, 11) * 5.0, np.zeros(10)])  # 5 m per step, straight on
    road = box(-10.0, -5.0, 20.0, 5.0)  # ends 20 m ahead
    fields = off_road_fields(_ego(plan, plan[:1]), DrivableArea.of(road), future)
    assert fields["first_step"] == 4 and fields["first_t_s"] == 2.0


def test_the_separating_axis_overlap_agrees_with_shapely_on_random_rectangles():
    rng = np.random.default_rng(7)
    n = 4000
    a = Rectangles(rng.uniform(-3, 3, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(0.3, 5, (n, 2)))
    b = Rectangles(rng.uniform(-3, 3, (n, 2)), rng.uniform(-np.pi, np.pi, n), rng.uniform(0.3, 5, (n, 2)))
    pa, pb = a.polygons(), b.polygons()
    clear = shapely.distance(pa, pb) > 1e-6  # pairs that overlap or are clearly apart (not grazing)
    clear |= shapely.area(shapely.intersection(pa, pb)) > 1e-6
    assert clear.mean() > 0.99 and 0.2 < shapely.intersects(pa, pb).mean() < 0.8

    def rect(r, k):
        return (*r.center_xy[k], r.yaw[k], *r.length_width[k])
    ours = np.array([overlap(rect(a, k), rect(b, k)) for k in range(n)])
    np.testing.assert_array_equal(ours[clear], shapely.intersects(pa, pb)[clear])
    assert overlap((0.0, 0.0, 0.0, 4.0, 2.0), (4.0, 0.0, 0.0, 4.0, 2.0))  # edge to edge: touching collides


def test_headings_hold_through_a_stop_and_follow_a_turn():
    xy = np.array([(1, 0), (2, 0), (2, 0), (2, 0), (2, 1), (2, 2)], float)
    np.testing.assert_allclose(headings_from_motion(xy), [0, np.arctan2(0, 1), 0, np.arctan2(1, 0), np.pi / 2,
                                                          np.pi / 2], atol=1e-12)


def test_the_interior_shortcut_gives_what_testing_every_footprint_whole_gives(demo):
    """Footprints whose centre lies in the drivable area's interior skip the polygon test: over the
    demo map, random footprints (many near the edge) get the answer of `covers` on every one."""
    from openemma.data.maps import MapLayer
    token = demo.sample_tokens(demo.scenes()[0].name)[0]
    drivable = MapLayer(demo).drivable_area_world(demo.location_of(token))
    assert drivable is not None and 0 < drivable.interior.area < drivable.area.area
    poses, _ = demo.scene_poses(demo.scenes()[0].name)
    rng = np.random.default_rng(3)
    xy = poses[rng.integers(0, len(poses), 3000), :2, 3] + rng.uniform(-8, 8, (3000, 2))  # around the road
    ego = Footprints(Rectangles(xy, rng.uniform(-np.pi, np.pi, 3000), np.tile([EGO_LENGTH_M, 1.85], (3000, 1))),
                     [3000])
    whole = ~shapely.covers(drivable.area, ego.rectangles.polygons())
    grazing = ~whole & (shapely.distance(drivable.area.boundary, ego.rectangles.polygons()) < 0.3)
    assert 0.05 < (~whole).mean() < 0.95 and grazing.sum() > 20  # inside, a corner within 30 cm of the edge
    np.testing.assert_array_equal(off_road_steps(ego, drivable)[0], whole)


def test_footprints_of_several_trajectories_are_each_ones_own():
    rng = np.random.default_rng(5)
    trajectories = [np.cumsum(rng.normal(size=(n, 2)) * s, axis=0) for n, s in ((10, 1.0), (0, 1.0), (6, 0.01), (3, 2))]
    together = Footprints.of(trajectories, [1.0, 2.0, 3.0, 4.0])
    assert together.lengths == [10, 0, 6, 3]
    for t, ahead, part in zip(trajectories, [1.0, 2.0, 3.0, 4.0], together.split(list(range(19)))):
        alone = Footprints.of([t], ahead).rectangles
        np.testing.assert_allclose(together.rectangles.center_xy[part].reshape(-1, 2), alone.center_xy, atol=1e-12)
        np.testing.assert_allclose(together.rectangles.yaw[part], alone.yaw, atol=1e-12)
        np.testing.assert_allclose(alone.yaw, headings_from_motion(t), atol=1e-12)
