"""NAVSIM's PDM sub-scores on hand-worked cases (a straight two-lane road built here), then on the demo
and the real nuScenes keyframe."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import shapely

from openemma import pdm
from openemma.pdm import Agents, EgoStates, LaneMap
from openemma.safety import EGO_LENGTH_M, DrivableArea, Rectangles

AHEAD_M = 1.44  # the footprint's centre ahead of the ego origin (the demo's LiDAR x + 0.5 m)
T = np.arange(41) * pdm.DT_S
LANE_Y = -1.75  # the ego lane's centre in the world; the ego frame's origin sits on it
FRONT_M = AHEAD_M + EGO_LENGTH_M / 2  # the front bumper ahead of the ego origin


def road(intersection=None, drivable_until_x=200.0) -> LaneMap:
    """A straight road along +x: the ego's lane (y -3.5..0) runs +x and is the route; the lane left of
    it (y 0..3.5) is oncoming. The ego frame is the world moved to (0, LANE_Y)."""
    lanes = np.array([shapely.box(-100, -3.5, 200, 0), shapely.box(-100, 0, 200, 3.5)])
    inter = intersection if intersection is not None else shapely.GeometryCollection()
    shapely.prepare(inter)
    return LaneMap(np.array([[1.0, 0, 0], [0, 1, LANE_Y], [0, 0, 1]]),
                   DrivableArea.of(shapely.box(-100, -3.5, drivable_until_x, 3.5)), shapely.STRtree(lanes),
                   np.array([True, False]), shapely.GeometryCollection(), inter,
                   np.array([[-100.0, LANE_Y], [200.0, LANE_Y]]))


def path(x, y=0.0, t=T) -> EgoStates:
    """EgoStates along positions given per 10 Hz step (in the ego frame), rates by finite differences."""
    x, y = np.broadcast_to(np.asarray(x, float), t.shape), np.broadcast_to(np.asarray(y, float), t.shape)
    vx, vy = np.gradient(x, pdm.DT_S), np.gradient(y, pdm.DT_S)
    speed, heading = np.hypot(vx, vy), np.unwrap(np.arctan2(vy, vx))
    return EgoStates(t, np.stack([x, y], 1), heading, speed, np.gradient(speed, pdm.DT_S),
                     speed * np.gradient(heading, pdm.DT_S), AHEAD_M)


def cruise(v_mps: float) -> EgoStates:
    return path(v_mps * T)


def history(v_mps: float) -> EgoStates:
    past_t = np.array([-1.5, -1.0, -0.5, 0.0])
    return EgoStates.history(np.stack([v_mps * past_t, 0 * past_t], 1), past_t, v_mps, AHEAD_M)


def agents(*tracks: dict, n_steps: int = 41) -> Agents:
    """Boxes at every step; a track: `xy` (2,) or (n_steps, 2) in the ego frame, optional `yaw`, `lw`
    (length, width), `speed`, `static` (a static object)."""
    rows = []
    for i, tr in enumerate(tracks):
        xy = np.broadcast_to(np.asarray(tr["xy"], float), (n_steps, 2))
        rows += [(s, xy[s], tr.get("yaw", 0.0), tr.get("lw", (4.5, 1.9)), tr.get("speed", 0.0),
                  not tr.get("static", False), i) for s in range(n_steps)]
    rows.sort(key=lambda r: r[0])
    return Agents(np.array([r[0] for r in rows]), Rectangles(np.array([r[1] for r in rows]),
                                                             np.array([r[2] for r in rows], float),
                                                             np.array([r[3] for r in rows], float)),
                  np.array([r[6] for r in rows]), np.array([r[4] for r in rows], float),
                  np.array([r[5] for r in rows]), tuple(f"track-{i}" for i in range(len(tracks))), n_steps)


def braking(v0_mps: float, a_mps2: float) -> EgoStates:
    speeds = np.maximum(v0_mps + a_mps2 * 0.5 * np.arange(1, 9), 0.0)
    return EgoStates.from_pairs(np.stack([speeds, np.zeros(8)], 1), v0_mps, 0.0, AHEAD_M)


def values(scores) -> dict:
    return {k: t.value for k, t in scores.terms.items()}


# --------------------------------------------------------------------------- every term at once
def test_a_plan_cruising_its_lane_on_an_empty_road_scores_one_and_tlc_is_absent():
    s = pdm.score(cruise(10.0), cruise(10.0), agents(), road(), history(10.0))
    assert values(s) == {"NC": 1.0, "DAC": 1.0, "DDC": 1.0, "TLC": None, "EP": 1.0, "TTC": 1.0, "LK": 1.0,
                         "HC": 1.0, "EC": None}
    assert s["TLC"].why_absent == pdm.TLC_ABSENT and s["EC"].why_absent
    assert s.pdms == 1.0 and s.epdms == 1.0 and s.left_out == ("TLC", "EC") and s.human_filtered == ()
    assert s.horizon_s == 4.0
    assert json.loads(json.dumps(s.to_json()))["terms"]["TLC"]["why_absent"] == pdm.TLC_ABSENT


def test_a_plan_that_stops_1_m_behind_a_parked_car_passes_nc_and_fails_nothing_else():
    plan = braking(8.0, -2.0)  # 16 m to a stop at 4 s: its front bumper at 16 m + FRONT_M
    assert plan.xy[-1, 0] == pytest.approx(16.0) and plan.speed_mps[-1] == pytest.approx(0.0)
    parked_x = 16.0 + FRONT_M + 1.0 + 4.5 / 2
    s = pdm.score(plan, plan, agents({"xy": (parked_x, 0.0)}), road(), history(8.0))
    assert all(v == 1.0 for k, v in values(s).items() if k not in ("TLC", "EC")), values(s)
    assert s.pdms == 1.0
    # driving on at 8 m/s it hits the car: NC 0 (the car is stopped: the ego is at fault), TTC 0 before
    hit = pdm.score(cruise(8.0), cruise(8.0), agents({"xy": (parked_x, 0.0)}), road(), history(8.0))
    assert hit["NC"].value == 1.0 and hit["NC"].human == 0.0 and hit["NC"].filtered  # the logged one hit it too
    alone = pdm.score(cruise(8.0), plan, agents({"xy": (parked_x, 0.0)}), road(), history(8.0))
    assert alone["NC"].value == 0.0 and alone["NC"].agent_token == "track-0"
    assert alone["NC"].detail == "stopped track collision"
    gap_m = parked_x - 4.5 / 2 - FRONT_M  # 17 m: met when 8 t >= 17
    assert alone["NC"].t_s == pytest.approx(math.ceil(17 / 8 / 0.1) * 0.1)
    assert alone["TTC"].value == 0.0 and alone["TTC"].t_s < alone["NC"].t_s
    assert alone["TTC"].t_s == pytest.approx(math.ceil((gap_m - 8 * 0.9) / 8 / 0.1 - 1e-9) * 0.1)
    assert alone.pdms == 0.0 and alone.epdms == 0.0


# --------------------------------------------------------------------------- NC
def test_nc_at_fault_rules():
    lane_map = road()
    ego = cruise(10.0)
    # the ego's front meets a slower car ahead: at fault, 0 for a vehicle
    front = agents({"xy": np.stack([20 + 2 * T, 0 * T], 1), "speed": 2.0})
    assert pdm.no_at_fault_collisions(ego, front, pdm._areas(ego, lane_map)).value == 0.0
    # the same with a static object (a barrier): 0.5
    barrier = agents({"xy": (20.0, 0.0), "static": True, "lw": (0.5, 2.0)})
    term = pdm.no_at_fault_collisions(ego, barrier, pdm._areas(ego, lane_map))
    assert term.value == pdm.STATIC_OBJECT_NC and term.detail == "stopped track collision"
    # a faster car from behind runs into the ego: not at fault
    rear = agents({"xy": np.stack([-12 + 16 * T, 0 * T], 1), "speed": 16.0})
    assert pdm.no_at_fault_collisions(ego, rear, pdm._areas(ego, lane_map)).value == 1.0
    # a car from the left side moving across meets the ego's flank while the ego keeps its lane: not at fault
    side = agents({"xy": np.stack([10 * T + AHEAD_M, 6.0 - 2.5 * T], 1), "yaw": -math.pi / 2, "speed": 2.5})
    areas = pdm._areas(ego, lane_map)
    assert not areas.multiple_lanes.any()
    assert pdm.no_at_fault_collisions(ego, side, areas).value == 1.0
    # the same hit while the ego straddles the lane line: at fault
    straddling = path(10.0 * T, -LANE_Y)
    side_high = agents({"xy": np.stack([10 * T + AHEAD_M, 7.75 - 2.5 * T], 1), "yaw": -math.pi / 2, "speed": 2.5})
    areas = pdm._areas(straddling, lane_map)
    assert areas.multiple_lanes.all()
    term = pdm.no_at_fault_collisions(straddling, side_high, areas)
    assert term.value == 0.0 and term.detail == "lateral collision"
    # a stopped ego (<= 0.05 m/s) is never at fault
    still = path(np.zeros(41))
    oncoming = agents({"xy": np.stack([30 - 8 * T, 0 * T], 1), "yaw": math.pi, "speed": 8.0})
    assert pdm.no_at_fault_collisions(still, oncoming, pdm._areas(still, lane_map)).value == 1.0


# --------------------------------------------------------------------------- TTC
def test_ttc_projects_0_to_0_9_s_ahead_and_ignores_an_ego_under_5e_3_mps():
    lane_map = road()
    # a car stopped 8 m ahead of the bumper: at 10 m/s the 0.9 s projection (9 m) meets it at t = 0
    ego = cruise(10.0)
    ahead = agents({"xy": (FRONT_M + 8.0 + 2.25, 0.0)})
    term = pdm.time_to_collision(ego, ahead, pdm._areas(ego, lane_map))
    assert term.value == 0.0 and term.step == 0 and term.agent_token == "track-0"
    # 9.5 m ahead: not at t = 0 (0.9 s covers 9 m) but at t = 0.1 s
    ahead = agents({"xy": (FRONT_M + 9.5 + 2.25, 0.0)})
    assert pdm.time_to_collision(ego, ahead, pdm._areas(ego, lane_map)).step == 1
    # an ego creeping at 6e-3 m/s towards a car that comes at it: TTC 0; at 4e-3 m/s ignored
    for speed, expected in ((6e-3, 0.0), (4e-3, 1.0)):
        creeping = path(speed * T)
        coming = agents({"xy": np.stack([FRONT_M + 4.0 + 2.25 - 3.0 * T, 0 * T], 1), "yaw": math.pi, "speed": 3.0})
        assert pdm.time_to_collision(creeping, coming, pdm._areas(creeping, lane_map)).value == expected, speed
    # a pedestrian stepping in beside a car at walking pace (seen about 80 degrees off its heading): counted
    # only where the ego is across lanes, off the road or in an intersection
    slow = cruise(0.5)
    beside = agents({"xy": np.stack([np.full(41, AHEAD_M), 4.0 - 1.0 * T], 1), "lw": (0.6, 0.6), "speed": 1.0})
    assert pdm.time_to_collision(slow, beside, pdm._areas(slow, lane_map)).value == 1.0
    junction = road(shapely.box(-50, -5, 100, 5))
    assert pdm.time_to_collision(slow, beside, pdm._areas(slow, junction)).value == 0.0


# --------------------------------------------------------------------------- DAC, DDC, LK, EP
def test_dac_fails_when_a_corner_leaves_the_drivable_area():
    ego = cruise(10.0)
    assert pdm.drivable_area_compliance(pdm._areas(ego, road()), ego).value == 1.0
    # the road ends 30 m ahead: the front corners leave it when the bumper passes x = 30
    term = pdm.drivable_area_compliance(pdm._areas(ego, road(drivable_until_x=30.0)), ego)
    assert term.value == 0.0 and term.t_s == pytest.approx(math.ceil((30 - FRONT_M) / 10 / 0.1 - 1e-9) * 0.1)


@pytest.mark.parametrize("speed_mps, expected", [(1.7, 1.0), (1.9, 0.5), (5.0, 0.5), (5.6, 0.0), (8.0, 0.0)])
def test_ddc_thresholds_2_m_and_6_m_over_1_s_in_the_oncoming_lane(speed_mps, expected):
    # in the oncoming lane all along; NAVSIM's 1 s window sums 11 steps: 1.1 s of travel
    ego = path(speed_mps * T, 3.5)
    assert pdm.driving_direction_compliance(pdm._areas(ego, road()), ego).value == expected


def test_ddc_ignores_intersections_and_the_own_lane():
    ego = path(8.0 * T, 3.5)
    crossing = shapely.box(-50, -5, 100, 5)
    assert pdm.driving_direction_compliance(pdm._areas(ego, road(crossing)), ego).value == 1.0
    assert pdm.driving_direction_compliance(pdm._areas(cruise(8.0), road()), cruise(8.0)).value == 1.0


def test_lk_fails_0_6_m_off_the_centreline_for_2_5_s_not_for_1_5_s_nor_at_0_4_m_nor_in_an_intersection():
    def lk(offset_m, from_s, to_s, intersection=None):
        y = np.where((T >= from_s - 1e-9) & (T <= to_s + 1e-9), offset_m, 0.0)
        ego = path(10.0 * T, y)
        ego = EgoStates(ego.t_s, ego.xy, np.zeros(41), np.full(41, 10.0), np.zeros(41), np.zeros(41), AHEAD_M)
        return pdm.lane_keeping(pdm._areas(ego, road(intersection)), ego, road(intersection))
    term = lk(0.6, 0.5, 3.0)
    assert term.value == 0.0 and term.t_s == pytest.approx(0.5 + 1.9)  # the 20th step off the line
    assert lk(0.6, 0.5, 2.0).value == 1.0
    assert lk(0.4, 0.0, 4.0).value == 1.0
    assert lk(0.6, 0.5, 3.0, shapely.box(10, -5, 20, 5)).value == 1.0  # 1 s of it skipped


def test_ep_is_progress_over_the_larger_of_plan_and_logged_and_1_under_5_m():
    lane_map = road()
    def ep(plan_m, logged_m, logged_agents=None):
        plan, logged = path(plan_m / 4.0 * T), path(logged_m / 4.0 * T)
        return pdm.score(plan, logged, logged_agents or agents(), lane_map)["EP"].value
    assert ep(10.0, 20.0) == pytest.approx(0.5)
    assert ep(20.0, 10.0) == 1.0
    assert ep(3.0, 4.5) == 1.0  # both under 5 m
    assert ep(0.0, 20.0) == 0.0
    # a logged ego that stood still scores 0 on the plan's norm, yet the filter leaves EP alone (NAVSIM
    # scores the human alone: its EP is never 0)
    assert ep(20.0, 0.0) == 1.0
    s = pdm.score(path(0.0 * T), path(20.0 / 4.0 * T), agents(), lane_map)
    assert s["EP"].value == 0.0 and s["EP"].human == 1.0
    s = pdm.score(path(20.0 / 4.0 * T), path(0.0 * T), agents(), lane_map)
    assert s["EP"].human == 0.0 and not s["EP"].filtered
    # a logged trajectory that hits a parked car has its progress masked (NC 0): the plan's own is the norm
    parked = agents({"xy": (15.0 + FRONT_M + 2.25, 0.0)})
    assert ep(10.0, 20.0, parked) == 1.0


# --------------------------------------------------------------------------- HC, EC
def test_hc_fails_braking_at_5_mps2_and_passes_at_3_mps2():
    hard, soft = pdm.history_comfort([braking(15.0, -5.0), braking(15.0, -3.0)], history(15.0))
    assert hard.value == 0.0 and "lon_acceleration -5" in hard.detail
    assert soft.value == 1.0
    # a yaw rate over 0.95 rad/s: a tight turn at 8 m/s, curvature 0.15 / m (1.2 rad/s)
    turning = EgoStates.from_pairs(np.tile([8.0, 0.15], (8, 1)), 8.0, 0.15, AHEAD_M)
    (term,) = pdm.history_comfort([turning], None)
    assert term.value == 0.0 and "yaw_rate 1.20" in term.detail and "lat_acceleration" in term.detail


def test_ec_between_consecutive_plans():
    prev = EgoStates.from_pairs(np.tile([10.0, 0.0], (10, 1)), 10.0, 0.0, AHEAD_M, horizon_s=4.0, timestamp_us=0)
    same = EgoStates.from_pairs(np.tile([10.0, 0.0], (10, 1)), 10.0, 0.0, AHEAD_M, timestamp_us=500_000)
    assert pdm.extended_comfort(prev, same).value == 1.0
    brakes = EgoStates.from_pairs(np.stack([10.0 - 1.5 * np.arange(1, 9) * 0.5, np.zeros(8)], 1), 10.0, 0.0,
                                  AHEAD_M, timestamp_us=500_000)
    term = pdm.extended_comfort(prev, brakes)
    assert term.value == 0.0 and term.detail.startswith("acceleration RMS difference 1.5")
    # 5 m/s on a 40 m radius against straight on: yaw rate 0.125 rad/s apart, acceleration 0.625 m/s^2
    straight = EgoStates.from_pairs(np.tile([5.0, 0.0], (10, 1)), 5.0, 0.0, AHEAD_M, timestamp_us=0)
    turns = EgoStates.from_pairs(np.tile([5.0, 0.025], (10, 1)), 5.0, 0.025, AHEAD_M, timestamp_us=500_000)
    assert pdm.extended_comfort(straight, turns).detail == "yaw_rate RMS difference 0.12"
    later = EgoStates.from_pairs(np.tile([10.0, 0.0], (10, 1)), 10.0, 0.0, AHEAD_M, timestamp_us=1_000_000)
    assert pdm.extended_comfort(prev, later).value is None
    s = pdm.score(same, same, agents(), road(), history(10.0), previous=prev)
    assert s["EC"].value == 1.0 and s.left_out == ("TLC",) and s.epdms == 1.0


# --------------------------------------------------------------------------- human filter and formulas
def test_human_filter_sets_to_1_what_the_logged_trajectory_fails_too():
    off = path(10.0 * T, np.linspace(0, 6.0, 41))  # drifts left off the road
    s = pdm.score(off, off, agents(), road())
    assert s["DAC"].value == 1.0 and s["DAC"].human == 0.0 and s["DAC"].filtered
    assert "DAC" in s.human_filtered
    alone = pdm.score(off, cruise(10.0), agents(), road())
    assert alone["DAC"].value == 0.0 and alone.human_filtered == () and alone.pdms == 0.0


def test_pdms_and_epdms_formulas():
    v = {"NC": 1.0, "DAC": 1.0, "DDC": 0.5, "TLC": None, "EP": 0.8, "TTC": 1.0, "LK": 0.0, "HC": 1.0, "EC": 1.0}
    pdms, epdms, left_out = pdm.aggregate(v)
    assert pdms == pytest.approx((5 * 1.0 + 5 * 0.8 + 2 * 1.0) / 12)
    assert epdms == pytest.approx(0.5 * (5 * 0.8 + 5 * 1.0 + 2 * 0.0 + 2 * 1.0 + 2 * 1.0) / 16)
    assert left_out == ("TLC",)
    pdms, epdms, left_out = pdm.aggregate({**v, "EC": None, "NC": 0.5})
    assert pdms == pytest.approx(0.5 * 11 / 12) and epdms == pytest.approx(0.5 * 0.5 * 11 / 14)
    assert left_out == ("TLC", "EC")
    assert pdm.aggregate({**v, "DAC": None})[:2] == (None, None)
    assert pdm.aggregate({**v, "DDC": None})[0] == pytest.approx((5 + 4 + 2) / 12)  # PDMS needs no DDC


def test_from_pairs_integrates_linear_rates_exactly():
    plan = braking(10.0, -2.0)
    assert np.allclose(plan.speed_mps, 10.0 - 2.0 * T) and np.allclose(plan.accel_lon_mps2, -2.0)
    assert np.allclose(plan.xy[:, 0], 10.0 * T - T ** 2) and np.allclose(plan.xy[:, 1], 0.0)
    # unknown t = 0 rates (a scene's first keyframe): the first pair's
    held = EgoStates.from_pairs([[5.0, 0.0]] * 8, None, None)
    assert np.allclose(held.speed_mps, 5.0)


# --------------------------------------------------------------------------- the demo and the real sample
@pytest.fixture(scope="module")
def demo(demo_root):
    from openemma.data import open_dataset
    from openemma.data.maps import MapLayer
    from openemma.demo import VERSION
    ds = open_dataset(str(demo_root), VERSION)
    return ds, MapLayer(ds)


def test_the_logged_trajectory_of_demo_keyframes_scores_1_on_dac_and_the_kinematic_plan_gets_every_term(demo):
    from openemma.data.pdm_inputs import pdm_scores
    ds, maps = demo
    previous = None
    for token in ds.sample_tokens("scene-0002")[2:10]:
        m = ds.ego_motion(token)
        logged = pdm_scores(ds, token, m.future_xy, None, maps, plan_kind="xy")
        assert logged["DAC"].value == 1.0 and logged["DAC"].human == 1.0
        assert logged["EP"].value == pytest.approx(1.0, abs=1e-3)
        plan = np.tile([m.speed_mps, m.curvature_per_m], (10, 1))
        s = pdm_scores(ds, token, plan, None, maps, previous=previous)
        assert all(s[k].value is not None for k in ("NC", "DAC", "DDC", "EP", "TTC", "LK", "HC")), s.terms
        assert s.pdms is not None and s.epdms is not None and s.horizon_s == 4.0
        assert (s["EC"].value is None) == (previous is None)
        previous = s.states


def test_demo_boxes_at_10_hz_meet_the_annotations_at_each_keyframe(demo):
    from openemma.data.future_boxes import future_boxes
    from openemma.data.pdm_inputs import interpolated_boxes
    ds, _ = demo
    token = ds.sample_tokens("scene-0001")[8]
    boxes, fb = interpolated_boxes(ds, token), future_boxes(ds, token, categories=("",))
    assert boxes.n_steps == 41
    for k in (1, 4, 8):  # the 10 Hz step nearest future keyframe k holds its boxes, moved by under 5 ms of motion
        step = int(round(fb.t_s[k - 1] / pdm.DT_S))
        mine = np.sort(boxes.rectangles.center_xy[boxes.step == step][:, 0])
        theirs = np.sort(fb.obstacles.rectangles.center_xy[fb.obstacles.step == k][:, 0])
        assert len(mine) == len(theirs) and np.abs(mine - theirs).max() < 0.1


def test_the_real_keyframe_says_which_terms_it_cannot_compute(real_sample_root):
    from openemma.data import open_dataset
    from openemma.data.maps import MapLayer
    from openemma.data.pdm_inputs import interpolated_boxes, pdm_scores
    ds = open_dataset(str(real_sample_root), "v1.0-mini")
    token = "ca9a282c9e77460f8360f564131a8af5"
    boxes = interpolated_boxes(ds, token)
    assert boxes.n_steps == 1 and len(boxes.step) == 69 and set(boxes.step.tolist()) == {0}
    s = pdm_scores(ds, token, [[5.0, 0.0]] * 10, None, MapLayer(ds))
    assert s["NC"].why_absent == "no annotated keyframe after this one" and s["NC"].value is None
    assert "no map expansion for singapore-onenorth" in s["DAC"].why_absent
    assert s["TLC"].why_absent == pdm.TLC_ABSENT
    assert s.pdms is None and s.epdms is None
    assert s["HC"].value == 1.0  # the plan alone: comfortable


def test_a_plan_short_of_4_s_or_not_finite_is_not_scored_and_says_why(demo):
    from openemma.data.pdm_inputs import pdm_scores
    ds, maps = demo
    tokens = ds.sample_tokens("scene-0001")
    short = pdm_scores(ds, tokens[5], [[5.0, 0.0]] * 3, None, maps)
    assert all(t.value is None for t in short.terms.values()) and short.pdms is None
    assert short["NC"].why_absent == "the plan reaches 1.5 s, short of the 4 s horizon"
    broken = pdm_scores(ds, tokens[5], [[float("nan"), 0.0]] * 10, None, maps)
    assert broken["DAC"].why_absent == "the plan holds values that are not finite numbers"
    # 1 s before the scene's end: no 4 s of annotations or logged motion, the map terms still scored
    late = pdm_scores(ds, tokens[-3], [[5.0, 0.0]] * 10, None, maps)
    assert late["NC"].value is None and late["NC"].why_absent == "the annotations reach 1.0 s, short of 4 s"
    assert late["EP"].why_absent == "the logged trajectory reaches 1.0 s, short of 4 s"
    assert late["DAC"].value is not None and late.pdms is None


def test_a_map_whose_lanes_cannot_be_read_leaves_the_map_terms_absent_with_the_reason(demo, monkeypatch):
    from openemma.data import pdm_inputs
    from openemma.data.maps import MapLayer
    ds, _ = demo
    maps = MapLayer(ds)  # a layer of its own: the lanes are decoded per layer

    def broken(nusc_map):
        raise KeyError("polygon token")
    monkeypatch.setattr(pdm_inputs, "_LaneIndex", broken)
    token = ds.sample_tokens("scene-0001")[5]
    s = pdm_inputs.pdm_scores(ds, token, [[5.0, 0.0]] * 10, None, maps)
    assert s["DAC"].value is None and s["DAC"].why_absent.endswith("has lanes that cannot be read")
    assert s["NC"].value is not None and s["HC"].value is not None


# --------------------------------------------------------------------------- batched scoring against plain references
def _demo_requests(ds):
    """Every demo keyframe with the kinematic baseline's plan (hold the last speed and curvature)."""
    out = []
    for scene in ds.scenes():
        for token in ds.sample_tokens(scene.name):
            m = ds.ego_motion(token)
            out.append((token, np.tile([m.speed_mps, m.curvature_per_m], (10, 1)), None))
    return out


def test_scores_of_groups_of_8_equal_those_of_one_plan_at_a_time_on_every_demo_keyframe(demo):
    from openemma.data.pdm_inputs import pdm_scores, pdm_scores_many
    ds, maps = demo
    requests = _demo_requests(ds)
    one, previous, scene = [], None, None
    for token, plan, _ in requests:
        if ds.scene_of(token) != scene:
            previous, scene = None, ds.scene_of(token)
        one.append(pdm_scores(ds, token, plan, None, maps, previous=previous))
        previous = one[-1].states
    grouped = []
    for g in range(0, len(requests), 8):
        group = requests[g:g + 8]
        first = grouped[-1].states if grouped and ds.scene_of(requests[g - 1][0]) == ds.scene_of(group[0][0]) else None
        grouped += pdm_scores_many(ds, group, maps, previous=[first] + [None] * 7)
    assert len(one) == len(grouped) == len(requests) >= 80
    for token, a, b in zip([r[0] for r in requests], one, grouped):
        assert a.to_json() == b.to_json(), token
    terms = {k: {s[k].value for s in one} for k in ("NC", "DAC", "DDC", "TTC", "LK", "HC", "EC")}
    assert all(0.0 in v and 1.0 in v for v in terms.values()), terms  # every term passes and fails somewhere


def test_batched_map_areas_and_box_contacts_match_plain_shapely_on_every_demo_keyframe(demo):
    """The batch's shortcuts (disc prefilter for DAC, lanes found in the tree's boxes, one combined box set
    for all keyframes) against the plain predicates, trajectory by trajectory."""
    from openemma.data.pdm_inputs import _plan_and_keyframe
    ds, maps = demo
    pairs = []  # (trajectory, its keyframe)
    for token, plan, gt in _demo_requests(ds):
        scene = ds.scene_of(token)
        states, kf = _plan_and_keyframe(ds, token, scene, ds.sample_tokens(scene).index(token), plan, gt, maps, "pairs")
        if kf.agents is not None and kf.logged is not None and len(kf.logged) == 41:
            pairs += [(states.head(41), kf), (kf.logged.head(41), kf)]
    assert len(pairs) > 100
    areas = pdm._areas_many([(s, kf.lanes) for s, kf in pairs])
    agents, hits = pdm._collision_hits([(s, kf.agents) for s, kf in pairs])
    offsets, total = {}, 0  # each keyframe's first row among the batch's boxes (laid end to end)
    for _, kf in pairs:
        if id(kf.agents) not in offsets:
            offsets[id(kf.agents)], total = total, total + len(kf.agents.step)
    off_road_seen = multiple_seen = 0
    for (s, kf), a, (nc_hits, ttc_hits) in zip(pairs, areas, hits):
        lanes, boxes = kf.lanes, kf.agents
        corners = lanes.to_world(s.footprints().corners().reshape(-1, 2))
        assert np.array_equal(a.off_road, ~shapely.intersects(lanes.drivable.area, shapely.points(corners))
                              .reshape(-1, 4).all(1))
        polygons = lanes.lane_tree.geometries
        inside = shapely.contains(polygons[None, :], shapely.points(corners)[:, None]).reshape(41, 4, -1)
        assert np.array_equal(a.multiple_lanes, (inside.any(1).sum(1) > 1) & ~inside.all(1).any(1))
        centre = shapely.points(lanes.to_world(s.center_xy))
        on = (shapely.contains(polygons[None, :], centre[:, None]) & lanes.on_route[None]).any(1)
        assert np.array_equal(a.oncoming, ~on)
        assert np.array_equal(a.centre_in_intersection, shapely.contains(lanes.intersections, centre))
        off_road_seen += a.off_road.any()
        multiple_seen += a.multiple_lanes.any()
        # contacts: each footprint against every box of its own step, as polygons
        ego, box_polygons = s.footprints().polygons(), boxes.rectangles.polygons()
        mine = {(int(e), int(k) - offsets[id(boxes)]) for e, k in zip(*nc_hits)}
        theirs = {(e, int(k)) for e in range(41)
                  for k in np.flatnonzero(shapely.intersects(ego[e], box_polygons) & (boxes.step == e))}
        assert mine == theirs
        moved, t, j = pdm._projected(s)
        mine = {(int(r), int(k) - offsets[id(boxes)]) for r, k in zip(*ttc_hits)}
        moved_polygons = moved.polygons()
        theirs = {(r, int(k)) for r in range(len(t)) for k in
                  np.flatnonzero(shapely.intersects(moved_polygons[r], box_polygons)
                                 & (boxes.step == t[r] + j[r]))}
        assert mine == theirs
    assert off_road_seen and multiple_seen  # the comparison covers both outcomes


def test_lane_keeping_finds_the_first_2_s_run_off_the_centreline_skipping_intersections_as_a_loop_does():
    rng = np.random.default_rng(0)
    for _ in range(300):
        off = rng.random(41) < rng.uniform(0.5, 1.0)
        junction = rng.random(41) < rng.uniform(0.0, 0.3)
        run, expected = 0, None  # the rule, step by step
        for i in range(41):
            if junction[i]:
                continue
            run = run + 1 if off[i] else 0
            if run >= 20:
                expected = i
                break
        z = np.zeros(41, bool)
        areas = pdm._Areas(z, z, z, junction, z, np.zeros((41, 2)))
        term = pdm.lane_keeping(areas, cruise(5.0), road(), np.where(off, 0.6, 0.4))
        assert (term.value, term.step) == ((1.0, None) if expected is None else (0.0, expected))
