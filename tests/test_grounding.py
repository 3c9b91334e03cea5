"""Grounded reasoning (issue 27 item 3): hand-written stage-1 answers for demo keyframes, read for the objects
they name and matched to the keyframe's boxes in CAM_FRONT (docs/grounding.md)."""
import json

import pytest

from openemma.backbones import load_backbone
from openemma.data import open_dataset
from openemma.evaluation.grounding import (box_facts, find_mentions, future_by_instance, grounding_columns,
                                           grounding_of, record_grounding)
from openemma.evaluation.plan_records import plan_records
from openemma.evaluation.records import RunRecord, dumps
from openemma.evaluation.summary import summary_markdown, summary_rows
from openemma.planner import Planner
from tests.dataroots import write_motion_dataroot

SCENE = "scene-0001"  # the lead car brakes hard for pedestrians at a crosswalk
BRAKING = 10  # t = 5.1 s: the lead car 22 m ahead in the ego lane, braking (12 -> 8.4 m/s); two walkers cross


@pytest.fixture(scope="module")
def demo(demo_root):
    ds = open_dataset(demo_root)
    token = ds.sample_tokens(SCENE)[BRAKING]
    frame, motion = ds.frame(token), ds.ego_motion(token)
    facts = {b.token: b for b in box_facts(frame, motion, future_by_instance(ds, token))}
    return ds, frame, motion, facts


def _ground(demo, **texts):
    ds, frame, motion, _ = demo
    return record_grounding(ds, frame, motion, texts)


def _statuses(g):
    return [(m["text"], m["status"]) for m in g["mentions"]]


def test_a_pedestrian_named_at_the_crosswalk_is_matched_to_a_crossing_walker(demo):
    facts = demo[3]
    g = _ground(demo, scene_description="A pedestrian is crossing at the crosswalk ahead on the right, about 35 m "
                                        "away; the lead car in our lane is braking.")
    assert _statuses(g) == [("pedestrian", "matched"), ("car", "matched")]
    walker = facts[g["mentions"][0]["box_tokens"][0]]
    assert walker.category.startswith("human.pedestrian.") and walker.y_m < -1 and walker.speed_mps > 1
    lead = facts[g["mentions"][1]["box_tokens"][0]]
    assert lead.must_name == "in path" and lead.category == "vehicle.car"
    assert g["n_missed"] == 0 and lead.token in g["must_name"]


def test_a_bus_on_the_left_where_there_is_none_is_hallucinated(demo):
    g = _ground(demo, critical_objects="1. A bus on the left, 20 m ahead.\n2. The lead car ahead, 22 m, braking.")
    assert _statuses(g) == [("bus", "hallucinated"), ("car", "matched")]
    assert g["mentions"][0]["side"] == "left" and g["mentions"][0]["distance_m"] == 20.0
    assert g["n_hallucinated"] == 1 and g["mentions"][0]["box_tokens"] == []
    # the same words with a box that fits (the parked cars on the left) are matched
    assert _statuses(_ground(demo, critical_objects="A parked car on the left, about 25 m."))[0][1] == "matched"


def test_the_braking_lead_car_left_out_is_missed(demo):
    facts = demo[3]
    g = _ground(demo, scene_description="Pedestrians are crossing the road ahead. Traffic light is green.")
    assert _statuses(g) == [("Pedestrians", "matched"), ("Traffic light", "unverifiable")]
    (missed,) = g["missed"]
    lead = facts[missed["token"]]
    assert missed["why"] == "in path" and lead.category == "vehicle.car" and 15 < lead.distance_m < 30
    assert g["n_must_name"] == 1 and g["n_missed"] == 1


def test_a_distance_outside_the_tolerance_or_a_wrong_lane_matches_nothing(demo):
    # the lead car is 22 m from the camera: 30 m fits it (max(5 m, 30 %) allows 9 m), 50 m does not (15 m)
    g = _ground(demo, critical_objects="A car in my lane 50 m ahead. A car in my lane about 30 m ahead.")
    assert _statuses(g) == [("car", "hallucinated"), ("car", "matched")]
    assert _statuses(_ground(demo, critical_objects="A truck in my lane."))[0][1] == "hallucinated"  # it is beside
    assert _statuses(_ground(demo, critical_objects="A truck in the adjacent lane."))[0][1] == "matched"


def test_the_text_rules():
    words = find_mentions("There are no pedestrians or cyclists. Our car drives at 12 m/s behind a bus lane; "
                          "a pedestrian crossing is ahead. Two cars 10-14 meters away on the right, oncoming truck.")
    assert [(m.text, m.plural, m.side, m.distance_m, m.motion) for m in words] == [
        ("cars", True, "right", 12.0, None), ("truck", False, None, None, "oncoming")]
    (turning,) = find_mentions("A car turning left 15 m ahead.")
    assert turning.side == "ahead" and turning.distance_m == 15.0  # "turning left" is no side
    (walker,) = find_mentions("A pedestrian crossing the road; a pedestrian crossing ahead.")
    assert walker.start == 2  # the second is a place
    (bus,) = find_mentions("The bus is on the left.")
    assert not bus.plural and bus.side == "left" and (bus.start, bus.end) == (4, 7)


def test_records_without_annotations_or_images_say_grounding_was_not_computable(demo, tmp_path):
    ds, frame, motion, _ = demo
    assert record_grounding(ds, frame, motion, {"scene_description": "A car."}, uses_images=False) == \
        {"computable": False, "why": "the backbone reads no image"}
    write_motion_dataroot(tmp_path, [5.0] * 12, [0.0] * 12)  # no annotations, as a test split
    bare = open_dataset(str(tmp_path))
    token = bare.sample_tokens("scene-test")[3]
    g = record_grounding(bare, bare.frame(token), bare.ego_motion(token), {"scene_description": "A car ahead."})
    assert g == {"computable": False, "why": "the scene has no annotations (a test split)"}
    imported = RunRecord(sample_token="t", scene_name="s", backbone="b", method="lightemma", prompt_hash="p")
    assert grounding_of(imported)["computable"] is False
    assert grounding_columns([imported])["hallucination_rate"] is None


def test_plan_records_stores_grounding_and_the_summary_gives_the_rates(demo, chat_server):
    ds = demo[0]
    answer = ("A bus on the left, 20 m ahead. The lead car in our lane, 22 m ahead, is braking.\n"
              "Final answer: " + ", ".join("[5.0, 0.0]" for _ in range(10)))
    chat_server.reply = lambda body: answer
    api = Planner(load_backbone("openai-compatible", model="test-model", base_url=chat_server.url, max_retries=0))
    try:
        (p,) = plan_records(ds, api, [ds.sample_tokens(SCENE)[BRAKING]])
    finally:
        api.backbone.close()
    record = RunRecord.from_json(json.loads(dumps(p.record)))  # as read back from results.jsonl
    g = grounding_of(record)
    assert g["computable"] and g["stages"] == ["scene_description", "critical_objects"]
    assert [m["status"] for m in g["mentions"]] == ["hallucinated", "matched"] * 2  # both stages said it
    rows = summary_rows([record])
    assert rows[0]["hallucination_rate"] == 0.5 and rows[0]["grounding_miss_rate"] == 0.0
    assert "| 50.0% (2/4) | 0.0% (0/1) | 0 | 1 |" in summary_markdown(rows)
