"""The demo exercises NAVSIM's PDM terms: the kinematic baseline (last history pair held) fails each of NC,
DAC, TTC, LK, DDC and HC somewhere in its four scenes (docs/demo-dataset.md lists where), so that a change
to the demo generator or to the scorer that loses a term's failure is caught here, not in a user's table.

Only a few of the keyframes the table names are planned per term (a shift by a keyframe or two still
passes; losing the failure does not)."""
import pytest

from openemma.backbones import load_backbone
from openemma.data import open_dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.pdm_columns import term_value
from openemma.evaluation.plan_records import plan_records
from openemma.planner import Planner

# term -> (scene, keyframe index) pairs where docs/demo-dataset.md says the kinematic plan fails it
FAILS_AT = {
    "NC": [("scene-0001", 8), ("scene-0001", 12), ("scene-0002", 10)],   # runs into the braking lead car
    "TTC": [("scene-0001", 8), ("scene-0001", 12), ("scene-0002", 10)],
    "DAC": [("scene-0002", 22), ("scene-0004", 24), ("scene-0004", 26)],  # goes straight where the road turns
    "LK": [("scene-0002", 22), ("scene-0004", 26), ("scene-0004", 28)],
    "DDC": [("scene-0002", 22), ("scene-0004", 24), ("scene-0004", 26)],
    "HC": [("scene-0002", 14), ("scene-0003", 29), ("scene-0004", 30)],   # held speed after a logged brake
}
BINARY = {"NC", "DAC", "TTC", "LK", "HC"}  # 0 or 1 (NC 0.5: a static object); DDC also takes 0.5


def failed(value: float | None, term: str) -> bool:
    """A term's value counts as failed as the docs' table counts it: 0 for the binary terms, < 1 for DDC."""
    return value is not None and (value == 0.0 if term in BINARY else value < 1.0)


@pytest.fixture(scope="module")
def records(demo_root):
    """The kinematic plan's records on every keyframe FAILS_AT names, by (scene, keyframe index)."""
    ds = open_dataset(demo_root)
    keys = sorted({key for keys in FAILS_AT.values() for key in keys})
    tokens = [ds.sample_tokens(scene)[i] for scene, i in keys]
    planned = plan_records(ds, Planner(load_backbone("kinematic")), tokens, maps=MapLayer(ds))
    return dict(zip(keys, (p.record for p in planned), strict=True))


@pytest.mark.parametrize("term", sorted(FAILS_AT))
def test_the_kinematic_plan_fails_the_term_on_a_demo_keyframe_the_docs_name(records, term):
    values = {key: term_value(records[key], term) for key in FAILS_AT[term]}
    assert all(v is not None for v in values.values()), values  # the demo has the map and the annotations
    assert any(failed(v, term) for v in values.values()), f"{term} fails on none of {values}"
    for key, v in values.items():
        if failed(v, term):  # the plan's own: the logged trajectory passes it (else the filter sets 1)
            assert records[key].pdm["terms"][term]["human"] == 1.0, (key, records[key].pdm["terms"][term])
