"""plan_records: the one plan-score-record step of openemma-eval, openemma-record, the inspector and the
examples, on the demo dataset with the kinematic backbone (and a test server for the failures)."""
import threading

import pytest

from openemma.backbones import Cancelled, load_backbone
from openemma.data import open_dataset
from openemma.data.maps import MapLayer
from openemma.data.pdm_inputs import pdm_scores
from openemma.evaluation.grounding import record_grounding
from openemma.evaluation.plan_records import plan_records
from openemma.evaluation.records import plan_record
from openemma.evaluation.runner import DeadlineExceeded
from openemma.evaluation.safety_scores import sample_safety
from openemma.planner import METHOD_SPECS, Planner
from openemma.planner.settings import RunSettings

SCENE = "scene-0001"  # the lead vehicle braking: the plan's collision check has something to meet
KEYFRAMES = slice(10, 14)


def untimed(value):
    """A record's JSON without what differs between two runs of the same plan: when and how long."""
    if isinstance(value, dict):
        return {k: untimed(v) for k, v in value.items() if k not in ("seconds", "created_unix")}
    if isinstance(value, list):
        return [untimed(v) for v in value]
    return value


@pytest.fixture(scope="module")
def demo(demo_root):
    ds = open_dataset(demo_root)
    return ds, MapLayer(ds), ds.sample_tokens(SCENE)[KEYFRAMES]


@pytest.fixture(scope="module")
def planner():
    return Planner(load_backbone("kinematic"))


def test_a_batch_makes_the_records_that_planning_each_keyframe_and_scoring_it_made(demo, planner):
    ds, maps, tokens = demo
    settings = RunSettings(detections="gt")
    planned = plan_records(ds, planner, tokens, settings, maps=maps)
    assert [p.record.sample_token for p in planned] == tokens
    previous = None  # EC: the plan of the keyframe before, within the batch
    for token, p in zip(tokens, planned):
        frame, motion = ds.frame(token), ds.ego_motion(token)
        result = planner.plan(frame, motion, detections=frame.gt_boxes)
        pdm = pdm_scores(ds, token, result.pairs, None, maps, previous=previous)
        before = plan_record(token, SCENE, motion, result, settings.identity(),
                             safety=sample_safety(ds, frame, result.trajectory_xy, motion.future_xy, maps),
                             pdm=pdm.to_json())
        before.extra["grounding"] = record_grounding(ds, frame, motion, {k: v.output for k, v in result.stages.items()},
                                                     planner.backbone.uses_images)
        assert untimed(p.record.to_json()) == untimed(before.to_json())
        previous = pdm.states
        assert p.result.intent == p.record.intent and p.record.settings == {"detections": "gt"}
        assert len(p.record.collision["steps"]) == len(p.record.off_road["steps"]) == 10  # the demo has a map


def test_without_a_map_layer_neither_collision_nor_off_road_is_checked(demo, planner):
    ds, maps, tokens = demo
    (without,) = plan_records(ds, planner, tokens[:1])
    assert without.record.collision == {} and without.record.off_road == {}
    (with_map,) = plan_records(ds, planner, tokens[:1], maps=maps)
    assert untimed({**with_map.record.to_json(), "collision": {}, "off_road": {}, "pdm": {}}) == \
        untimed(without.record.to_json())
    assert with_map.record.pdm["pdms"] is not None and without.record.pdm == {}


def test_ec_takes_the_runs_stored_plan_of_the_keyframe_before_and_is_absent_without_one(demo, planner):
    ds, maps, tokens = demo
    first, second = plan_records(ds, planner, tokens[:2], maps=maps)
    assert second.record.pdm["terms"]["EC"]["value"] is not None  # the batch's plan before it
    stored = {first.record.sample_token: first.record}
    (alone,) = plan_records(ds, planner, tokens[1:2], maps=maps, previous_record=stored.get)
    assert untimed(alone.record.pdm) == untimed(second.record.pdm)
    (unknown,) = plan_records(ds, planner, tokens[1:2], maps=maps, previous_record={}.get)
    assert unknown.record.pdm["terms"]["EC"] == {**second.record.pdm["terms"]["EC"], "value": None,
                                                 "why_absent": "no plan of the same run at the keyframe before",
                                                 "detail": ""}
    assert "EC" in unknown.record.pdm["left_out"] and unknown.record.pdm["epdms"] is not None  # over 14


def test_a_carried_chain_gives_each_keyframe_its_predecessors_intent(demo, planner):
    ds, _, tokens = demo
    stages = []
    planned = plan_records(ds, planner, tokens, RunSettings(carry_intent=True), previous_intent="stop at the light",
                           on_stage=lambda name, out: stages.append(name))
    records = [p.record for p in planned]
    assert records[0].previous_intent == "stop at the light"
    assert "stop at the light" in records[0].stages["driving_intent"].prompt
    for before, after in zip(records, records[1:]):
        assert after.previous_intent == before.intent
        assert before.intent in after.stages["driving_intent"].prompt
    assert all(r.settings == {"carry_intent": True} for r in records)
    assert stages == [st.name for st in METHOD_SPECS["openemma"].stages] * len(tokens)  # one keyframe after another
    with pytest.raises(ValueError, match="carried chain"):
        plan_records(ds, planner, tokens, previous_intent="stop at the light")


def test_views_and_stage1_texts_are_used_as_given(demo, planner):
    ds, _, tokens = demo
    frame, motion = ds.frame(tokens[0]), ds.ego_motion(tokens[0])
    texts = {st.name: f"typed {st.name}" for st in METHOD_SPECS["openemma"].reasoning}
    (p,) = plan_records(ds, planner, tokens[:1], views=[(frame, motion)], stage1=texts)
    assert {name: p.record.stages[name].output for name in texts} == texts
    assert p.record.gt_future_xy == motion.future_xy.tolist()


def test_a_failing_sample_raises_and_returns_no_record(demo, planner, chat_server):
    ds, maps, tokens = demo
    with pytest.raises(ValueError, match="needs a detector"):
        plan_records(ds, planner, tokens, RunSettings(detections="detector"), maps=maps)
    chat_server.delay_s = 600  # never answers (until the test ends)
    api = Planner(load_backbone("openai-compatible", model="test-model", base_url=chat_server.url, max_retries=0))
    try:
        with pytest.raises(DeadlineExceeded, match="sample deadline of 0.5 s"):
            plan_records(ds, api, tokens[:2], maps=maps, deadline_s=0.5)
        cancel = threading.Event()
        threading.Timer(0.3, cancel.set).start()  # Cancel pressed while the deadline is still far
        with pytest.raises(Cancelled):
            plan_records(ds, api, tokens[:1], deadline_s=600, cancel=cancel)
    finally:
        api.backbone.close()
