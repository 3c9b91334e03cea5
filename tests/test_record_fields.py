"""A results line's fields are checked against their types, and what the panels make of any record or
dataset text is escaped HTML (issue #23, items 4 and 5). No browser: the functions that write the
panels' markdown and HTML are called on forged records and forged dataset text."""
from __future__ import annotations

import json
import math
import re
from dataclasses import fields

import numpy as np
import pytest

from inspector.panels import imported_panel, results_panel
from inspector.panels.box_info import box_lines, box_text
from inspector.panels.prompt_editor import sent_html
from inspector.panels.results_file_panel import opened_summary
from inspector.panels.scene_panel import SceneRow, scene_table
from inspector.panels.timeline import TimelinePanel
from inspector.run_store import OpenedResults, Run
from openemma.cli.eval import EvalArgs, run
from openemma.data import Box3D, SceneInfo
from openemma.evaluation.records import FIELD_CHECKS, RecordError, RunRecord, invalid_fields_note, json_safe
from openemma.evaluation.results_file import RESULTS, parse_records, read_records

IMG = '<img src=x onerror="window.__pwned = 1">'
IFRAME = '<iframe srcdoc="<script>parent.window.__pwned = 2</script>"></iframe> ![t](http://127.0.0.1:9/p.png)'
IDENTITY = {"sample_token": "tok", "scene_name": "scene-1", "backbone": "kinematic", "method": "openemma",
            "prompt_hash": "abc", "settings": {}}

# one wrong value for every checked field: text where a number goes, a number where text goes, NaN and
# infinities, bools for counts, pairs of the wrong length, objects of the wrong shape
FORGED = {
    "status": IMG, "message": 5, "pairs": [[1.0, IMG]], "trajectory_xy": [[1.0]], "gt_future_xy": IMG,
    "past_xy": [[1, 2, 3]], "past_speed_mps": [IMG], "past_curvature_per_m": {"a": 1},
    "gt_future_speed_mps": [True], "gt_future_curvature_per_m": [math.inf], "l2": {"1s": IMG},
    "l2_uniad": [1.0], "l2_by_convention": {"stp3": {"avg": IMG}}, "implausible": [IMG, 3], "n_future": "10",
    "convention": IMG, "intent": 3, "previous_intent": [IMG], "retries": IMG, "seconds": IMG, "n_images": -1,
    "notes": IMG, "samples": [[[1.0, IMG]]], "samples_xy": [[1.0, 2.0]], "spread": {"xy_m": [IMG]},
    "detection_quality": {"n_tp": IMG}, "collision": {"first_step": IMG}, "off_road": {"steps": [IMG]},
    "pdm": {"terms": {"NC": {"value": 1.5, "detail": IMG}}, "pdms": IMG}, "created_unix": 1e300,
}
DEFAULTS = RunRecord(**{k: v for k, v in IDENTITY.items()})


def test_the_forged_values_cover_every_checked_field():
    assert set(FORGED) == set(FIELD_CHECKS)
    assert set(FIELD_CHECKS) | {"stages", "attempts", "stage1_chains", "extra", "invalid_fields"} | set(IDENTITY) \
        == {f.name for f in fields(RunRecord)}


@pytest.mark.parametrize("name", sorted(FORGED))
def test_a_mistyped_field_takes_its_default_is_named_and_is_written_back_as_it_came(name):
    rec = RunRecord.from_json({**IDENTITY, name: FORGED[name]})
    assert getattr(rec, name) == getattr(DEFAULTS, name)
    assert len(rec.invalid_fields) == 1 and rec.invalid_fields[0].startswith(f"{name} (")
    assert rec.to_json()[name] == json_safe(FORGED[name])  # the file's value is not lost
    assert RunRecord.from_json(rec.to_json()).invalid_fields == rec.invalid_fields


@pytest.mark.parametrize("text", ['{"retries": 1%s}' % ("0" * 400), '{"seconds": 1%s}' % ("0" * 400),
                                  '{"seconds": 1e400}', '{"past_speed_mps": [1e308, 1e308, -Infinity]}',
                                  '{"pairs": [[NaN, 0.0]]}', '{"n_future": 10.0}', '{"retries": true}'])
def test_huge_and_non_finite_numbers_of_a_line_are_named(text):
    (name, value), = json.loads(text).items()
    rec = RunRecord.from_json({**IDENTITY, name: value})
    assert getattr(rec, name) == getattr(DEFAULTS, name) and [e.split(" (")[0] for e in rec.invalid_fields] == [name]


def test_large_finite_numbers_are_kept():
    rec = RunRecord.from_json({**IDENTITY, "past_speed_mps": [1e308, 1e308], "pairs": [[1e308, 1e308]]})
    assert rec.invalid_fields == [] and rec.past_speed_mps == [1e308, 1e308]  # their sum overflows; each is finite


def test_all_forged_fields_at_once_are_each_named():
    rec = RunRecord.from_json({**IDENTITY, **FORGED})
    assert sorted(e.split(" (")[0] for e in rec.invalid_fields) == sorted(FORGED)
    assert "invalid_fields" not in rec.to_json()


def test_a_stage_keeps_its_good_fields_and_a_bad_stage_is_dropped():
    rec = RunRecord.from_json({**IDENTITY, "stages": {
        "trajectory": {"prompt": "p", "output": IMG, "seconds": IMG, "status": "mostly", "edited": "yes",
                       "prompt_tokens": 1.5, "removed_tokens": {"<|im_end|>": "2"}},
        "driving_intent": IMG},
        "attempts": [IMG, {"output": "a", "seconds": math.nan}],
        "stage1_chains": [IMG, {"scene_description": {"output": "s", "seconds": "1"}}]})
    st = rec.stages["trajectory"]
    assert (st.prompt, st.output, st.seconds, st.status, st.edited, st.prompt_tokens, st.removed_tokens) == \
        ("p", IMG, 0.0, None, False, None, {})  # model text is text: kept, and escaped where shown
    assert list(rec.stages) == ["trajectory"]
    assert [a.output for a in rec.attempts] == ["a"] and rec.attempts[0].seconds == 0.0
    assert [list(c) for c in rec.stage1_chains] == [["scene_description"]]
    assert sorted(rec.invalid_fields) == sorted([
        "stages.trajectory.seconds (not a finite number)", "stages.trajectory.status (not one of complete, "
        "partial, none, invalid)", "stages.trajectory.edited (not true or false)",
        "stages.trajectory.prompt_tokens (not a whole number of 0 or more)",
        "stages.trajectory.removed_tokens (not token counts (<|im_end|>: not a whole number of 0 or more))",
        "stages.driving_intent (not a stage object)", "attempts[0] (not a stage object)",
        "attempts[1].seconds (not a finite number)", "stage1_chains[0] (not an object of stages)",
        "stage1_chains[1].scene_description.seconds (not a finite number)"])
    assert rec.to_json()["stages"]["driving_intent"] == IMG  # written back as it came


def test_identity_must_be_text_and_mistyped_settings_are_named_but_kept():
    for name in IDENTITY:
        with pytest.raises(RecordError):
            RunRecord.from_json({**IDENTITY, name: 3 if name != "settings" else [IMG]})
    rec = RunRecord.from_json({**IDENTITY, "settings": {"n_images": IMG, "later_switch": {"a": 1}, "detections": "gt"}})
    assert rec.settings == {"n_images": IMG, "later_switch": {"a": 1}, "detections": "gt"}  # they name the run
    assert [e.split(" (")[0] for e in rec.invalid_fields] == ["settings.n_images", "settings.later_switch"]


def test_values_of_the_right_type_are_kept_as_they_are():
    good = {"status": "partial", "pairs": [[5, -0.01]], "l2": {"1s": 0.5, "2s": None, "failed": False},
            "l2_by_convention": {"lightemma": {"ade": 1.0, "miss_2m": 0.0, "failed": None}}, "retries": 2,
            "seconds": 3, "intent": None, "spread": {"xy_m": [0.1, 0.2]}, "created_unix": 1.7e9,
            "detection_quality": {"n_pred": 4, "n_gt": 31, "n_tp": 0, "precision": 0.0, "recall": 0.0,
                                  "mean_translation_error_m": None, "mean_scale_error": None,
                                  "mean_orientation_error_rad": 3.12},
            "collision": {"geometry": "polygon", "steps": [False, True], "first_step": 2, "first_t_s": 1.0,
                          "object_category": "vehicle.car", "gt_first_step": None, "later_key": [1]},
            "pdm": {"terms": {"HC": {"value": 0.0, "step": -3, "t_s": -0.3, "detail": "yaw_rate 1.2 at -0.3 s"},
                              "EC": {"value": None, "why_absent": "no plan of the same run at the keyframe before"}},
                    "pdms": 0.5, "epdms": None, "left_out": ["TLC", "EC"], "human_filtered": ["DAC"]}}
    rec = RunRecord.from_json({**IDENTITY, **good})
    assert rec.invalid_fields == [] and rec.extra == {}
    assert all(getattr(rec, k) == v for k, v in good.items() if k != "intent")


def test_records_openemma_eval_writes_read_back_with_no_field_flagged(demo_root, tmp_path):
    """Every field the planner, the safety checks and self-consistency write passes the checks."""
    out = tmp_path / "eval"
    assert run(EvalArgs(out=out, dataroot=demo_root, scenes=("scene-0001",), limit=2, n_samples=3,
                        detections="gt", progress=False)) == 0
    records, bad = read_records(out / RESULTS)
    assert len(records) == 2 and bad == 0
    assert all(r.collision and r.spread and r.samples and r.pdm["terms"] for r in records)
    assert [r.invalid_fields for r in records] == [[], []]
    assert [r.to_json() for r in records] == [json.loads(line) for line in (out / RESULTS).read_text().splitlines()]


def test_the_note_counts_fields_and_runs_and_names_them_once():
    recs = [RunRecord.from_json({**IDENTITY, "retries": IMG, "seconds": "1.5"}),
            RunRecord.from_json({**IDENTITY, "sample_token": "t2", "retries": "2"}),
            RunRecord.from_json({**IDENTITY, "sample_token": "t3"})]
    assert invalid_fields_note(recs) == ("3 fields of 2 runs had the wrong type and were left out: retries (not a "
                                         "whole number of 0 or more); seconds (not a finite number).")
    assert invalid_fields_note(recs[2:]) is None


# --- what reaches the page --------------------------------------------------------------------------
def hostile_record() -> RunRecord:
    """Every text field holding tags, every other field mistyped: what a forged results line gives."""
    line = {**FORGED, "sample_token": IMG, "scene_name": IFRAME, "backbone": IMG, "method": IFRAME,
            "prompt_hash": IMG, "settings": {"n_images": IMG}, "message": IMG, "intent": IFRAME,
            "previous_intent": IMG, "implausible": [IMG], "frame_index": IMG, "image_name": IFRAME,
            "collision": {"first_step": 1, "first_t_s": 0.5, "steps": [True], "object_category": IMG},
            "stages": {k: {"prompt": IMG, "output": IFRAME, "seconds": IMG, "status": IMG, "message": IMG,
                           "system": IFRAME} for k in results_panel.STAGE_TITLES} | {IMG: {"output": IMG}}}
    rec = RunRecord.from_json(line)
    assert len(rec.invalid_fields) > 20
    return rec


def assert_escaped(text: str) -> None:
    assert "<img" not in text and "<iframe" not in text and "<script" not in text, text


def test_every_panel_text_of_a_forged_record_is_escaped():
    rec = hostile_record()
    compared = [results_panel.Compared("A", (255, 0, 255), IMG, rec), results_panel.Compared("B", (0, 0, 255), IMG, None)]
    run_ = Run(7, rec, IMG)
    opened = OpenedResults(IMG, [run_], [Run(8, rec, IMG)], 2)
    named = [("prediction", "#000", rec), (IMG, "#111", rec)]
    html_texts = [results_panel.metrics_html(named), results_panel.spread_html(rec),
                  results_panel.ResultsPanel._header(rec), results_panel.differences_html(rec, compared),
                  results_panel.scene_changes_html([(compared[0], [(0, 1.0, 2.0)])]),
                  results_panel.detection_html(rec.detection_quality), imported_panel.status_html(rec, "#123"),
                  imported_panel.frame_header(rec), sent_html(rec, IMG),
                  imported_panel.scores_table([("name", imported_panel.scores_in(rec, "stp3"))])]
    markdown_texts = [results_panel.pairs_markdown(rec), results_panel.full_texts_markdown(compared),
                      results_panel.reasoning_markdown([("shown", rec), ("A", rec)]),
                      imported_panel.pairs_markdown(rec), imported_panel.ImportedPanel._summary([run_]),
                      opened_summary(opened)]
    for text in html_texts:
        assert_escaped(text)
    for text in markdown_texts:  # markdown also follows links and images: their brackets are escaped too
        assert_escaped(text)
        assert "](http" not in text
    assert "&lt;img" in results_panel.ResultsPanel._header(rec)
    summary = opened_summary(opened)
    assert f"{2 * len(rec.invalid_fields)} fields of 2 runs had the wrong type and were left out" in summary
    assert "1 sample;" in summary and "2 lines that are not a run record" in summary


def test_dataset_text_is_escaped_where_it_is_shown():
    scene = SceneInfo(name=IMG, token="t", description=IFRAME + "\n**bold stays**", n_keyframes=3)
    described = TimelinePanel._describe(scene)
    assert_escaped(described)
    assert "](http" not in described and "&lt;iframe" in described and "**bold stays**" in described
    box = Box3D(np.array([5.0, 1.0, 0.5]), np.array([2.0, 4.5, 1.5]), 0.0, IMG, token=IFRAME, instance_token=IMG,
                visibility="4", num_lidar_pts=12)
    for text in ("\n".join(box_lines(box)), box_text(box, detected=True, match=(box, 0.4))):
        assert_escaped(text)
    assert "<code>&lt;iframe" in "\n".join(box_lines(box))  # shown as text, not as the entity
    row = SceneRow(IMG + " | x\ny", 3, 1, 1, 0, {"stp3": {"l2_1s": 0.1, "l2_2s": 0.2, "l2_3s": 0.3,
                                                          "failure_rate": 0.0, "n_failed": 0, "n_scored": 1,
                                                          "n_unparsed": 0}}, 0.2)
    table = scene_table([row], None, ("stp3",), IFRAME)
    assert_escaped(table)
    rows = [line for line in table.splitlines() if line.startswith("| &lt;img")]
    assert [len(re.findall(r"(?<!\\)\|", line)) for line in rows] == [7, 7, 10]  # the name stays in its cell


def test_an_upload_of_forged_lines_keeps_its_runs_and_counts_the_rest():
    text = "\n".join([json.dumps({**IDENTITY, **FORGED}), json.dumps({**IDENTITY, "sample_token": "b"}), "junk"])
    records, bad = parse_records(text)
    assert [r.sample_token for r in records] == ["tok", "b"] and bad == 1
    assert invalid_fields_note(records).startswith(f"{len(FORGED)} fields of 1 run had the wrong type")
