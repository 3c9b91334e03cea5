"""The inspector's grounding marks (issue 27 item 4), without a browser: a record's `grounding` as marked stage
text, the buttons that select a matched mention's box, and the missed boxes of the layer."""
import pytest

from inspector.grounding_layer import boxes_by_token, marked_markdown, run_marks
from openemma.evaluation.grounding import mention_marks
from openemma.data import open_dataset
from openemma.evaluation.grounding import record_grounding
from openemma.evaluation.records import RunRecord
from openemma.planner.types import StageOutput

SCENE, BRAKING = "scene-0001", 10  # the lead car 22 m ahead, braking; walkers crossing on the right


@pytest.fixture(scope="module")
def keyframe(demo_root):
    ds = open_dataset(demo_root)
    token = ds.sample_tokens(SCENE)[BRAKING]
    return ds, ds.frame(token), ds.ego_motion(token)


def _record(keyframe, texts):
    ds, frame, motion = keyframe
    rec = RunRecord(sample_token=frame.sample_token, scene_name=SCENE, backbone="b", method="openemma",
                    prompt_hash="p", stages={k: StageOutput(prompt="", output=v, seconds=0.0) for k, v in texts.items()})
    rec.extra["grounding"] = record_grounding(ds, frame, motion, texts)
    return rec


def test_matched_mentions_are_numbered_and_select_their_box_hallucinated_ones_are_struck(keyframe):
    frame = keyframe[1]
    rec = _record(keyframe, {"scene_description": "A pedestrian crosses on the right, 35 m. <b>A bus</b> on the left.",
                             "critical_objects": "Traffic light: green."})
    marks = run_marks(rec)
    (label,) = marks.choices
    assert label == "1 pedestrian"
    (box,) = boxes_by_token(frame.gt_boxes, [marks.choices[label]])
    assert box.category.startswith("human.pedestrian.")
    scene = marks.stage_markdown["scene_description"]
    assert "pedestrian<sup>1</sup></mark>" in scene and "line-through" in scene.split("bus")[0][-160:]
    assert "&lt;b&gt;A " in scene and "<b>" not in scene  # the model's own tags are shown, not interpreted
    assert "font-style:italic'>Traffic light</span>" in marks.stage_markdown["critical_objects"]
    (missed,) = boxes_by_token(frame.gt_boxes, marks.missed_tokens)  # the braking lead car was not named
    assert missed.category == "vehicle.car" and abs(missed.center[1]) < 1.0


def test_a_span_that_does_not_hold_its_words_is_left_unmarked():
    grounding = {"computable": True, "mentions": [
        {"stage": "scene_description", "start": 2, "end": 5, "text": "car", "status": "matched", "kind": "car",
         "box_tokens": ["tok"]},
        {"stage": "scene_description", "start": 0, "end": 99, "text": "x", "status": "matched", "kind": "car",
         "box_tokens": ["tok"]}]}
    marks = mention_marks(grounding, {"scene_description": "A car."})
    assert [(m.start, m.number) for m in marks["scene_description"]] == [(2, 1)]
    assert mention_marks(grounding, {"scene_description": "A bus."}) == {}  # the text was edited since
    assert marked_markdown("A car.", marks["scene_description"]).startswith("A <mark")


def test_a_run_without_grounding_says_so_and_offers_no_buttons(keyframe):
    rec = _record(keyframe, {"scene_description": "A car ahead."})
    rec.extra["grounding"] = {"computable": False, "why": "the backbone reads no image"}
    marks = run_marks(rec)
    assert marks.choices == {} and "not computable: the backbone reads no image" in marks.counts_html
    assert marks.stage_markdown == {"scene_description": "A car ahead."}
