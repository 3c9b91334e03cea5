"""The PDM inputs read for many keyframes of a scene at once (boxes in one pass over its annotations, the
logged trajectories and histories as one batch of splines, the logged trajectories judged together) score
every plan exactly as each keyframe's inputs read on their own (issue 26, item 6)."""
from __future__ import annotations

import numpy as np
import pytest

from openemma.data import open_dataset
from openemma.data.maps import MapLayer
from openemma.data.pdm_inputs import clear_cache, pdm_scores, pdm_scores_many
from openemma.pdm import EgoStates, along_centrelines, along_polyline

SCENE = "scene-0002"


@pytest.fixture(scope="module")
def demo(demo_root):
    ds = open_dataset(demo_root)
    return ds, MapLayer(ds)


def _plans(ds, tokens):
    """Per keyframe: its last pair held, a plan that brakes and drifts left, one that speeds up and weaves."""
    out = {"held": [], "braking": [], "weaving": []}
    for i, token in enumerate(tokens):
        m = ds.ego_motion(token)
        v, k = (m.speed_mps, m.curvature_per_m) if m.n_past else (5.0, 0.0)
        out["held"].append([[v, k]] * 10)
        out["braking"].append([[max(0.0, v - 2.5 * j), 0.01 * (i % 3)] for j in range(10)])
        out["weaving"].append([[v + 0.5 * j, 0.04 * np.sin(j + i)] for j in range(10)])
    return out


def test_the_per_scene_path_scores_every_keyframe_of_a_scene_as_the_per_keyframe_path(demo):
    ds, maps = demo
    tokens = ds.sample_tokens(SCENE)
    seen: dict[str, set] = {}  # each term's values over the plans compared
    for name, plans in _plans(ds, tokens).items():
        requests = [(token, plan, None) for token, plan in zip(tokens, plans)]
        clear_cache(ds)
        whole = [s.to_json() for s in pdm_scores_many(ds, requests, maps)]  # the scene's inputs read together
        clear_cache(ds)
        grouped = []  # in planning groups of 8, each group's keyframes read together
        for g in range(0, len(requests), 8):
            prev = [grouped[-1].states if grouped else None] + [None] * 7
            grouped += pdm_scores_many(ds, requests[g:g + 8], maps, previous=prev[:len(requests[g:g + 8])])
        alone = []  # each keyframe's inputs read on its own, the logged trajectory judged with the plan
        for request in requests:
            prev = alone[-1].states if alone else None
            alone += pdm_scores_many(ds, [request], maps, previous=[prev], cached=False)
        alone_json = [s.to_json() for s in alone]
        assert len(alone_json) == len(tokens) == 40
        for token, a, b, c in zip(tokens, alone_json, whole, [s.to_json() for s in grouped]):
            assert a == b == c, (name, token)
        for s in alone_json:
            for k, term in s["terms"].items():
                seen.setdefault(k, set()).add(term["value"])
    # the plans fail and pass the terms somewhere in the scene: the comparison covers both sides
    assert all({0.0, 1.0} <= seen[k] for k in ("NC", "DAC", "DDC", "TTC", "LK", "HC", "EC")), seen
    assert len(seen["EP"] - {0.0, 1.0, None}) > 10


def test_a_logged_trajectory_other_than_the_datasets_is_judged_with_the_plan(demo):
    ds, maps = demo
    token = ds.sample_tokens(SCENE)[15]
    plan = _plans(ds, [token])["braking"][0]
    gt = ds.ego_motion(token).future_xy + [0.0, 2.0]
    clear_cache(ds)
    kept = pdm_scores(ds, token, plan, gt, maps).to_json()
    fresh = pdm_scores_many(ds, [(token, plan, gt)], maps, cached=False)[0].to_json()
    own = pdm_scores(ds, token, plan, None, maps).to_json()
    assert kept == fresh
    assert [t["human"] for t in kept["terms"].values()] != [t["human"] for t in own["terms"].values()]


def test_splines_solved_together_equal_each_solved_alone(demo):
    ds, _ = demo
    motions = [ds.ego_motion(t) for t in ds.sample_tokens(SCENE)]
    logged = [(m.future_xy, m.future_t_s[:len(m.future_xy)], m.speed_mps if m.n_past else None, 1.3, 7 * i)
              for i, m in enumerate(motions) if len(m.future_xy)]
    for one, many in zip([EgoStates.from_xy(xy, t, v, a, timestamp_us=us) for xy, t, v, a, us in logged],
                         EgoStates.from_xy_many(logged)):
        assert all(np.array_equal(getattr(one, k), getattr(many, k)) for k in
                   ("t_s", "xy", "heading", "speed_mps", "accel_lon_mps2", "accel_lat_mps2"))
        assert (one.center_ahead_m, one.timestamp_us) == (many.center_ahead_m, many.timestamp_us)
    past = [(m.past_xy, m.past_t_s, m.speed_mps, 1.3) for m in motions if m.n_past]
    assert len(logged) > 30 and len(past) > 30
    for one, many in zip([EgoStates.history(*p) for p in past], EgoStates.history_many(past)):
        assert (one is None) == (many is None)
        if one is not None:
            assert all(np.array_equal(getattr(one, k), getattr(many, k)) for k in
                       ("t_s", "xy", "heading", "speed_mps", "accel_lon_mps2", "accel_lat_mps2"))


def test_points_along_many_centrelines_equal_each_measured_alone(demo):
    from openemma.pdm import LaneMap
    rng = np.random.default_rng(3)
    parts = []
    for n_vertices in (2, 3, 40, 200):
        s = np.linspace(0.0, 0.5 * (n_vertices - 1), n_vertices)
        line = np.stack([s, 3.0 * np.sin(s / 7.0)], 1)
        lanes = LaneMap(np.eye(3), None, None, np.zeros(0, bool), None, None, line)
        parts.append((rng.uniform(-5.0, line[-1, 0] + 5.0, (41, 2)), lanes))
    for (points, lanes), (distance_m, arc_m) in zip(parts, along_centrelines(parts)):
        alone = along_polyline(points, lanes.centreline)
        assert np.array_equal(distance_m, alone[0]) and np.array_equal(arc_m, alone[1])


def test_a_lanes_centreline_is_the_devkits_discretisation_of_its_path(demo):
    """The centrelines the lanes keep (cached on disk, so an evaluation decodes no map) are the devkit's
    `discretize_lane` of each lane's arc-line path, and a neighbour's direction (DDC's lanes that run the
    route's way) is taken from their end points alone."""
    from nuscenes.map_expansion.arcline_path_utils import discretize_lane

    from openemma.data.pdm_inputs import CENTRELINE_STEP_M, _lane_index
    ds, _ = demo
    maps = MapLayer(ds)
    location = ds.location_of(ds.sample_tokens(SCENE)[0])
    index, nusc_map = _lane_index(maps, location), maps.devkit_map(location)
    assert len(index.tokens) > 20
    for row, token in enumerate(index.tokens):
        poses = discretize_lane(nusc_map.arcline_path_3[token], CENTRELINE_STEP_M)
        np.testing.assert_array_equal(index.centreline(row), np.array([p[:2] for p in poses]))
        first, last = index.ends(row)
        assert np.array_equal(first, poses[0][:2]) and np.array_equal(last, poses[-1][:2])
