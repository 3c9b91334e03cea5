"""One planned sample as a typed record: a line of `results.jsonl`, an inspector run, a video's source.

The evaluation writes these, the inspector keeps its runs as these, the recorder and the panels
draw from them, so a stored run looks the same wherever it is opened. On disk a record is one
strict-JSON line (NaN becomes null); `RunRecord.from_json` reads lines of older versions too (a
missing field takes its default, an unknown one is kept and written back).

`Experiment` is what makes runs one row of Table 1 (backbone, method, prompt set, planner
inputs); `RunKey` adds the sample. They are the one definition of run identity: the evaluation
resumes by them, `compare` pairs by them, the inspector caches by them.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping

import numpy as np

from openemma.data import EgoMotion
from openemma.metrics import ALL_CONVENTIONS, CONVENTIONS, Convention, l2_errors, score
from openemma.parsing import Status
from openemma.planner.types import StageOutput


class RecordError(ValueError):
    """A line that is not a run record (a field this version cannot do without is missing or mistyped)."""


_JSON_LEAVES = frozenset({str, bool, int, type(None)})  # kept as they are (checked first: most values are)


def json_safe(value: Any) -> Any:
    """JSON-safe copy: arrays to lists, NaN/inf to None, tuples to lists."""
    if type(value) in _JSON_LEAVES:
        return value
    if isinstance(value, dict):
        return {str(k): v if type(v) in _JSON_LEAVES else json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [v if type(v) in _JSON_LEAVES else json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def dumps(value: Any) -> str:
    """One strict-JSON line (no trailing newline) of a record or any JSON-like value."""
    if isinstance(value, RunRecord):
        value = value.to_json()
    return json.dumps(json_safe(value), allow_nan=False, ensure_ascii=False)


def read_jsonl(path) -> tuple[list[dict], int]:
    """The JSON objects of a JSON-lines file and the number of unreadable lines (a line cut by a kill)."""
    with open(path, encoding="utf-8") as fh:
        return parse_jsonl(fh)


def parse_jsonl(lines) -> tuple[list[dict], int]:
    """The JSON objects among lines of JSON-lines text and the number of non-empty lines that are not one."""
    records, bad = [], 0
    for line in lines:
        line = line.strip()
        if not line:
            continue
        try:
            value = json.loads(line)
        except json.JSONDecodeError:
            bad += 1
            continue
        if isinstance(value, dict):
            records.append(value)
        else:
            bad += 1
    return records, bad


# --- identity -----------------------------------------------------------------------------------
@dataclass(frozen=True, order=True)
class Experiment:
    """Backbone, method, prompt set and planner inputs: what one row of Table 1 holds fixed."""
    backbone: str
    method: str
    prompt_hash: str
    settings_json: str = "{}"  # canonical JSON of RunSettings.identity() ({} for a default run)

    @classmethod
    def of(cls, backbone: str, method: str, prompt_hash: str, settings: Mapping | None = None) -> Experiment:
        return cls(backbone, method, prompt_hash, json.dumps(dict(settings or {}), sort_keys=True))

    @classmethod
    def of_json(cls, line: Mapping) -> Experiment:
        """The experiment of a results or errors line; RecordError when it names none."""
        names = ("backbone", "method", "prompt_hash")
        if not all(isinstance(line.get(k), str) for k in names) or not isinstance(line.get("settings") or {}, dict):
            raise RecordError(f"not a run record: it needs {', '.join(names)} (text) and settings (an object)")
        return cls.of(line["backbone"], line["method"], line["prompt_hash"], line.get("settings"))

    @property
    def settings(self) -> dict:
        return json.loads(self.settings_json)

    @property
    def label(self) -> str:
        return " · ".join((self.backbone, self.method, self.prompt_hash, self.settings_json))

    def fields(self) -> dict:
        """The experiment as the fields of a results line."""
        return {"backbone": self.backbone, "method": self.method, "prompt_hash": self.prompt_hash,
                "settings": self.settings}


@dataclass(frozen=True, order=True)
class RunKey:
    """One sample planned in one experiment: same key, same inputs, so the same cached run."""
    sample_token: str
    experiment: Experiment


# --- the record ---------------------------------------------------------------------------------
def _stage(value) -> StageOutput:
    if isinstance(value, StageOutput):
        return value
    known = {f.name for f in fields(StageOutput)}
    d = {k: v for k, v in (value or {}).items() if k in known}
    return StageOutput(**{"prompt": "", "output": "", "seconds": 0.0, **d})


@dataclass
class RunRecord:
    """A planned sample: identity, inputs (history, ground truth), every stage's text, the plan and its scores."""
    sample_token: str
    scene_name: str
    backbone: str
    method: str
    prompt_hash: str
    settings: dict = field(default_factory=dict)
    status: Status = "none"
    message: str = ""
    pairs: list = field(default_factory=list)  # [[speed_mps, curvature_per_m], ...]
    trajectory_xy: list = field(default_factory=list)  # ego frame, t = 0.5 .. s; empty when nothing parsed
    gt_future_xy: list = field(default_factory=list)
    past_xy: list = field(default_factory=list)
    past_speed_mps: list = field(default_factory=list)
    past_curvature_per_m: list = field(default_factory=list)
    gt_future_speed_mps: list = field(default_factory=list)
    gt_future_curvature_per_m: list = field(default_factory=list)
    l2: dict = field(default_factory=dict)  # ST-P3 convention, as metrics.l2_errors returns it
    l2_uniad: dict = field(default_factory=dict)
    l2_by_convention: dict = field(default_factory=dict)  # name -> metrics.score(pairs, gt, name), every convention
    implausible: list[str] = field(default_factory=list)  # parsed values no car drives (kept as written)
    n_future: int = 10  # pairs the method asked for
    convention: str = "stp3"  # the method's own scoring convention (a name of metrics.ALL_CONVENTIONS)
    intent: str | None = None
    previous_intent: str | None = None
    retries: int = 0
    seconds: float = 0.0
    stages: dict[str, StageOutput] = field(default_factory=dict)
    attempts: list[StageOutput] = field(default_factory=list)
    n_images: int = 1
    notes: list[str] = field(default_factory=list)
    samples: list = field(default_factory=list)
    samples_xy: list = field(default_factory=list)
    spread: dict = field(default_factory=dict)
    stage1_chains: list[dict[str, StageOutput]] = field(default_factory=list)
    detection_quality: dict | None = None
    collision: dict = field(default_factory=dict)  # evaluation.safety_scores.collision_fields ({}: not checked)
    off_road: dict = field(default_factory=dict)  # evaluation.safety_scores.off_road_fields ({}: no map)
    created_unix: float = 0.0
    extra: dict = field(default_factory=dict)  # fields this version does not know, written back as they came

    @property
    def experiment(self) -> Experiment:
        return Experiment.of(self.backbone, self.method, self.prompt_hash, self.settings)

    @property
    def key(self) -> RunKey:
        return RunKey(self.sample_token, self.experiment)

    def l2_in(self, convention: Convention) -> dict:
        """The L2 scores in a convention of metrics.CONVENTIONS ({} for a record without them)."""
        return (self.l2 if convention == "stp3" else self.l2_uniad) or {}

    @classmethod
    def from_json(cls, line: Mapping) -> RunRecord:
        """A record from a results line; RecordError for a line that is not one."""
        Experiment.of_json(line)
        if not all(isinstance(line.get(k), str) for k in ("sample_token", "scene_name")):
            raise RecordError("not a run record: it needs sample_token and scene_name (text)")
        known = {f.name for f in fields(cls)} - {"extra"}
        values = {k: v for k, v in line.items() if k in known and v is not None}
        try:
            values["stages"] = {str(k): _stage(v) for k, v in (values.get("stages") or {}).items()}
            values["attempts"] = [_stage(v) for v in values.get("attempts") or []]
            values["stage1_chains"] = [{str(k): _stage(v) for k, v in chain.items()}
                                       for chain in values.get("stage1_chains") or []]
        except (AttributeError, TypeError) as exc:
            raise RecordError(f"not a run record: its stages are malformed ({exc})") from None
        for name in ("intent", "previous_intent"):
            if name in values and not isinstance(values[name], str):
                values[name] = str(values[name])
        return cls(**values, extra={k: v for k, v in line.items() if k not in known})

    def to_json(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "extra"}
        out["stages"] = {k: asdict(v) for k, v in self.stages.items()}
        out["attempts"] = [asdict(a) for a in self.attempts]
        out["stage1_chains"] = [{k: asdict(v) for k, v in chain.items()} for chain in self.stage1_chains]
        if out["detection_quality"] is None:
            del out["detection_quality"]
        return json_safe({**out, **self.extra})


def scores_by_convention(pairs, gt_future_xy) -> dict:
    """The sample scored in every convention of metrics.ALL_CONVENTIONS (from the pairs, each its own way)."""
    return {name: score(pairs, gt_future_xy, name) for name in ALL_CONVENTIONS}


def plan_record(sample_token: str, scene_name: str, motion: EgoMotion, result, settings: Mapping | None = None,
                previous_intent: str | None = None, detection_quality: dict | None = None,
                safety: Mapping | None = None) -> RunRecord:
    """The record of a PlanResult on one keyframe, with L2s in both conventions (and `safety`'s
    `collision` and `off_road` fields, as `evaluation.safety_scores.sample_safety` gives them)."""
    l2 = {c: l2_errors(result.trajectory_xy, motion.future_xy, c) for c in CONVENTIONS}
    return RunRecord.from_json(json_safe({
        "sample_token": sample_token, "scene_name": scene_name, "backbone": result.backbone,
        "method": result.method, "prompt_hash": result.prompt_hash, "settings": dict(settings or {}),
        "status": result.status, "message": result.message, "pairs": result.pairs,
        "trajectory_xy": result.trajectory_xy, "gt_future_xy": motion.future_xy, "past_xy": motion.past_xy,
        "past_speed_mps": motion.past_speed_mps, "past_curvature_per_m": motion.past_curvature_per_m,
        "gt_future_speed_mps": motion.future_speed_mps, "gt_future_curvature_per_m": motion.future_curvature_per_m,
        "l2": l2["stp3"], "l2_uniad": l2["uniad"],
        "l2_by_convention": scores_by_convention(result.pairs, motion.future_xy),
        "intent": result.intent, "previous_intent": previous_intent, "implausible": list(result.implausible),
        "n_future": result.n_future, "convention": result.convention,
        "retries": result.retries, "seconds": result.seconds,
        "stages": {k: asdict(v) for k, v in result.stages.items()},
        "attempts": [asdict(a) for a in result.attempts], "n_images": result.n_images, "notes": result.notes,
        "samples": result.samples, "samples_xy": result.samples_xy, "spread": result.spread,
        "stage1_chains": [{k: asdict(v) for k, v in chain.items()} for chain in result.stage1_chains],
        "detection_quality": detection_quality, **(safety or {}), "created_unix": time.time(),
    }))
