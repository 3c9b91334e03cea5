"""The per-keyframe inputs of the PDM terms (boxes at 10 Hz, the route's lanes, the logged trajectory and
history) are read once per dataset and kept: the scores from kept inputs are the scores from fresh ones,
exactly (issue 26, item 6)."""
from __future__ import annotations

import numpy as np
import pytest

from openemma.data import open_dataset
from openemma.data.maps import MapLayer
from openemma.data.pdm_inputs import clear_cache, pdm_scores, pdm_scores_many, plan_states

SCENES = ("scene-0001", "scene-0003")


@pytest.fixture(scope="module")
def demo(demo_root):
    ds = open_dataset(demo_root)
    return ds, MapLayer(ds)


def _requests(ds):
    """Every keyframe of two demo scenes with a held plan, and one plan that drifts left and brakes."""
    out = []
    for scene in SCENES:
        for i, token in enumerate(ds.sample_tokens(scene)):
            m = ds.ego_motion(token)
            v = m.speed_mps if m.n_past else 5.0
            plan = [[max(0.0, v - 0.8 * k), 0.01 * (i % 3)] for k in range(10)]
            out.append((token, plan, None))
    return out


def test_cached_and_fresh_inputs_give_identical_scores(demo):
    ds, maps = demo
    requests = _requests(ds)
    clear_cache(ds)
    fresh = [s.to_json() for s in pdm_scores_many(ds, requests, maps, cached=False)]
    first = [s.to_json() for s in pdm_scores_many(ds, requests, maps)]  # reads and keeps the inputs
    kept = [s.to_json() for s in pdm_scores_many(ds, requests, maps)]  # from the kept inputs
    assert fresh == first == kept
    # a given logged trajectory equal to the dataset's uses the kept one; a different one is integrated anew
    token, plan, _ = requests[20]
    gt = ds.ego_motion(token).future_xy
    alone = pdm_scores(ds, token, plan, None, maps).to_json()  # no plan before it: no EC
    assert pdm_scores(ds, token, plan, gt.tolist(), maps).to_json() == alone
    shifted = pdm_scores(ds, token, plan, gt + [0.0, 3.0], maps)
    assert shifted.to_json() == pdm_scores_many(ds, [(token, plan, gt + [0.0, 3.0])], maps, cached=False)[0].to_json()
    values = {k: (t.value, t.human) for k, t in shifted.terms.items()}
    assert values != {k: (t["value"], t["human"]) for k, t in alone["terms"].items()}  # the logged one counts


def test_a_stored_plans_states_are_the_ones_scoring_gave_it(demo):
    ds, maps = demo
    token, plan, _ = _requests(ds)[5]
    scored = pdm_scores(ds, token, plan, None, maps).states
    again = plan_states(ds, token, plan)
    assert all(np.array_equal(getattr(scored, k), getattr(again, k)) for k in ("t_s", "xy", "heading", "speed_mps"))
    assert (again.timestamp_us, again.center_ahead_m) == (scored.timestamp_us, scored.center_ahead_m)
    assert plan_states(ds, token, [[float("nan"), 0.0]] * 10) is None


def test_a_locations_lanes_are_kept_on_disk_and_a_damaged_file_is_made_again(demo, tmp_path, monkeypatch):
    """The lanes the PDM terms need are read from the map expansion once and kept in the cache (an evaluation
    then decodes no map): what is read back is what the map gives, a truncated file is made again, and the
    scores are the same with the file or without it."""
    import shapely

    from openemma.data import pdm_inputs
    ds, _ = demo
    monkeypatch.setenv("OPENEMMA_CACHE", str(tmp_path))
    location = ds.location_of(ds.sample_tokens(SCENES[0])[0])
    from_map = pdm_inputs._lane_index(MapLayer(ds), location)
    (kept,) = (tmp_path / "maps").rglob(f"lanes-{location}-*.json")

    no_map = MapLayer(ds)
    monkeypatch.setattr(no_map, "devkit_map", lambda loc: pytest.fail("the map was decoded again"))
    from_file = pdm_inputs._lane_index(no_map, location)
    assert from_file.tokens == from_map.tokens and from_file._outgoing == from_map._outgoing
    assert all(shapely.equals_exact(a, b, 0) for a, b in zip(from_file.polygons, from_map.polygons))
    assert shapely.equals_exact(from_file.intersections, from_map.intersections, 0)
    assert all(np.array_equal(from_file.centreline(r), from_map.centreline(r)) for r in range(len(from_map.tokens)))

    requests = _requests(ds)[:12]
    with_file = [s.to_json() for s in pdm_scores_many(ds, requests, no_map, cached=False)]
    kept.write_bytes(kept.read_bytes()[: kept.stat().st_size // 2])  # a write cut short
    again = MapLayer(ds)
    rebuilt = pdm_inputs._lane_index(again, location)
    assert rebuilt.tokens == from_map.tokens and pdm_inputs._read_lanes_cache(kept) is not None  # whole again
    assert [s.to_json() for s in pdm_scores_many(ds, requests, again, cached=False)] == with_file
