"""Plan a group of keyframes and score them as results records: the one plan-score-record step that
`openemma-eval`, `openemma-record`, the inspector and the examples share, so that a record means the
same wherever it was made (every convention's L2, collision and off-road, NAVSIM's PDM terms, the intent carried).

    planned = plan_records(ds, planner, tokens, settings, maps=MapLayer(ds))
    records = [p.record for p in planned]          # p.result: the PlanResult (its notes, intent, timings)
"""
from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from openemma.data import Dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.grounding import record_grounding
from openemma.evaluation.pdm_columns import record_pdm
from openemma.evaluation.records import Experiment, RunKey, RunRecord, json_safe, plan_record
from openemma.evaluation.results_file import ResultsFile
from openemma.evaluation.runner import plan_within
from openemma.evaluation.safety_scores import group_safety
from openemma.planner import Planner
from openemma.planner.settings import RunSettings
from openemma.planner.types import PlanResult, StageOutput


@dataclass(frozen=True)
class PlannedSample:
    """One planned keyframe: its results record and the planner's result it was made from."""
    record: RunRecord
    result: PlanResult


def plan_records(ds: Dataset, planner: Planner, sample_tokens: Sequence[str], settings: RunSettings | None = None,
                 *, maps: MapLayer | None = None, detect: Callable | None = None, views: Sequence | None = None,
                 stage1: Mapping[str, str] | None = None, previous_intent: str | None = None,
                 deadline_s: float | None = None, cancel: threading.Event | None = None,
                 on_stage: Callable[[str, StageOutput], None] | None = None,
                 previous_record: Callable[[str], RunRecord | None] | None = None) -> list[PlannedSample]:
    """Plan keyframes with `planner` under `settings` and score them; one PlannedSample per token, in order.

    Without `settings.carry_intent` the keyframes are planned as one batch (one `generate` per stage for a
    local model), sharing `deadline_s`. With it they are one scene's keyframes in time order, planned one
    after the other, each getting the intent its predecessor stated (the first: `previous_intent`, the
    stored intent of the keyframe before it), each within its own `deadline_s`; every record keeps the intent
    it was given (`previous_intent`). `views`: each token's (Frame, EgoMotion) where the caller already
    has them. `stage1`: the reasoning stages' texts, used for every keyframe instead of asking ("run stage 2
    only"). `detect(frame) -> (boxes, quality)` fills {detections} for `detections="detector"`.

    Records carry every convention's L2 (`plan_record`) and, with `maps`, the collision and off-road
    fields of `safety_scores.group_safety` (off-road where the keyframe's location has a map) and NAVSIM's
    PDM terms (`pdm_columns.record_pdm`: the terms the map and annotations allow, the others absent with the
    reason); without `maps` none of these is checked. EC compares a plan with the same run's plan at the
    keyframe before: the group's where it planned that keyframe just before, else `previous_record(token)`
    (the run's stored record of that keyframe, or None: EC absent). Every record gets a `grounding` (in its
    `extra`: `evaluation.grounding.record_grounding`, whether the reasoning names what is in view, or why that
    was not computable). Whatever planning raises (Cancelled, DeadlineExceeded, a BackboneError)
    propagates and no record is returned: the caller records the whole group as failed.
    """
    settings = settings or RunSettings()
    if previous_intent is not None and not settings.carry_intent:
        raise ValueError("previous_intent is given only to a carried chain (settings.carry_intent)")
    built = [settings.plan_item(ds, token, planner.backbone.uses_images, detect, *(view or (None, None)))
             for token, view in zip(sample_tokens, views or [None] * len(sample_tokens), strict=True)]
    for item, _ in built:
        item.stage1 = stage1
    items = [item for item, _ in built]
    if not settings.carry_intent:
        results = plan_within(planner, items, deadline_s, cancel, on_stage)
        given: list[str | None] = [None] * len(items)
    else:
        results, given, prev = [], [], previous_intent
        for item in items:  # each keyframe waits for its predecessor's intent
            item.prev_intent = prev
            given.append(prev)
            results += plan_within(planner, [item], deadline_s, cancel, on_stage)
            prev = results[-1].intent
    checks = (group_safety(ds, [(it.frame, r.trajectory_xy, it.motion.future_xy) for it, r in zip(items, results)],
                           maps) if maps is not None else [None] * len(items))
    pdm = (record_pdm(ds, list(sample_tokens), [r.pairs for r in results], maps, previous_record)
           if maps is not None else [None] * len(items))
    identity = settings.identity()
    planned = [PlannedSample(plan_record(token, item.frame.scene_name, item.motion, result, identity,
                                         previous_intent=prev, safety=check, pdm=scores, **extra), result)
               for token, (item, extra), result, prev, check, scores
               in zip(sample_tokens, built, results, given, checks, pdm)]
    for p, item in zip(planned, items):
        p.record.extra["grounding"] = json_safe(record_grounding(
            ds, item.frame, item.motion, {k: v.output for k, v in p.result.stages.items()},
            planner.backbone.uses_images))
    return planned


def stored_intent_before(ds: Dataset, results: ResultsFile, experiment: Experiment, sample_token: str) -> str | None:
    """The intent stored for the keyframe before this one (same experiment): where a carried chain resumes."""
    scene = ds.sample_tokens(ds.scene_of(sample_token))
    i = scene.index(sample_token)
    if i == 0:
        return None
    key = RunKey(scene[i - 1], experiment)
    for r in reversed(results.records):
        if r.key == key:
            return r.intent
    return None


def load_detect(weights: Path | None) -> Callable:
    """frame -> (ego-frame boxes, detection quality) with YOLO + 3D lifting (loaded once): `detect` for
    `detections="detector"`."""
    from openemma.detection import detect_frame, load_detector
    detector = load_detector(weights)

    def detect(frame):
        lifted, quality = detect_frame(detector, frame)
        return [lb.box for lb in lifted], quality.summary()
    return detect
