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
import re
import time
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping

import numpy as np

from openemma.backbones import CONSTRAINS
from openemma.data import EgoMotion
from openemma.metrics import ALL_CONVENTIONS, CONVENTIONS, Convention, l2_errors, score
from openemma.parsing import STATUSES, Status
from openemma.planner.settings import DETECTION_SOURCES, IMAGE_ABLATIONS
from openemma.planner.values import HISTORY_ABLATIONS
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


# --- checking a line's fields -------------------------------------------------------------------
# A results file is anyone's text: every field is checked against the type this version writes, so what
# reads a record (panels, summaries, plots) can format its numbers and lists without a second look. A
# value of the wrong type takes the field's default and is named in `RunRecord.invalid_fields`.
class _Invalid(ValueError):
    """A value not of its field's type; the message says what the field holds."""


_NUMBER_TYPES = (float, int)  # by exact type: a bool is no number here


def _number(value) -> float:
    try:
        if type(value) in _NUMBER_TYPES and math.isfinite(value):
            return float(value)
    except OverflowError:  # an integer of hundreds of digits
        pass
    raise _Invalid("not a finite number")


def _optional_number(value) -> float | None:
    return None if value is None else _number(value)


MAX_COUNT = 10 ** 12  # beyond any count of retries, tokens or boxes


def _count(value) -> int:
    if type(value) is not int or not 0 <= value <= MAX_COUNT:
        raise _Invalid("not a whole number of 0 or more")
    return value


def _optional_count(value) -> int | None:
    return None if value is None else _count(value)


def _step(value) -> int | None:
    """A 1-based plan step, or None."""
    if value is not None and _count(value) < 1:
        raise _Invalid("not a step number of 1 or more")
    return value


def _text(value) -> str:
    if not isinstance(value, str):
        raise _Invalid("not text")
    return value


def _optional_text(value) -> str | None:
    return None if value is None else _text(value)


def _flag(value) -> bool:
    if not isinstance(value, bool):
        raise _Invalid("not true or false")
    return value


def _one_of(names):
    def check(value):
        if value not in names:
            raise _Invalid(f"not one of {', '.join(names)}")
        return value
    return check


def _optional(check):
    return lambda value: None if value is None else check(value)


def _list_of(check, what: str):
    def checked(value) -> list:
        if not isinstance(value, list):
            raise _Invalid(f"not a list of {what}")
        try:
            return [check(v) for v in value]
        except _Invalid:
            raise _Invalid(f"not a list of {what}") from None
    return checked


def _pair(value) -> list[float]:
    if type(value) is not list or len(value) != 2:
        raise _Invalid("not a pair of numbers")
    return [_number(value[0]), _number(value[1])]


def _all_finite(values: list) -> bool:
    """Whether every value is a finite int or float, by one sum (False where the sum overflows: check each)."""
    try:
        return all(type(v) in _NUMBER_TYPES for v in values) and math.isfinite(sum(values))
    except OverflowError:
        return False


def _numbers(value) -> list[float]:
    """A list of finite numbers: one pass for the usual list, value by value where that pass doubts."""
    if type(value) is list and _all_finite(value):
        return [float(v) for v in value]
    return _list_of(_number, "finite numbers")(value)


def _pairs(what: str):
    """A check of a list of number pairs, as `_numbers` checks numbers (most lines hold hundreds of them)."""
    each = _list_of(_pair, what)

    def checked(value) -> list[list[float]]:
        if type(value) is list and all(type(p) is list and len(p) == 2 for p in value) \
                and _all_finite([x for p in value for x in p]):
            return [[float(a), float(b)] for a, b in value]
        return each(value)
    return checked


def _object(checks: Mapping, what: str, required: tuple[str, ...] = (), others=None):
    """A check of a JSON object: known keys by their checks, `required` ones present; other keys by
    `others` (kept as they are where it is None)."""
    def checked(value) -> dict:
        if not isinstance(value, dict):
            raise _Invalid(f"not {what}")
        missing = [k for k in required if k not in value]
        if missing:
            raise _Invalid(f"not {what} (no {', '.join(missing)})")
        out = {}
        for k, v in value.items():
            check = checks.get(k, others)
            try:
                out[k] = v if check is None else check(v)
            except _Invalid as exc:
                raise _Invalid(f"not {what} ({k}: {exc})") from None
        return out
    return checked


def _score(value):
    """A score of metrics.score: a finite number, None (not covered) or a flag ("failed")."""
    return value if value is None or isinstance(value, bool) else _number(value)


_xy_list = _pairs("(x, y) pairs of numbers")
_scores = _object({"failed": _optional(_flag)}, "scores by horizon", others=_score)
_steps = _list_of(_flag, "true or false per step")
_safety_checks = {f"{p}{k}": check for p in ("", "gt_") for k, check in (
    ("steps", _steps), ("first_step", _step), ("first_t_s", _optional_number), ("object_token", _optional_text),
    ("object_instance_token", _optional_text), ("object_category", _optional_text))}
_SAFETY = {**_safety_checks, "geometry": _text, "center_ahead_m": _number}


def _fraction(value) -> float:
    """A sub-score or score: a number from 0 to 1."""
    value = _number(value)
    if not 0.0 <= value <= 1.0:
        raise _Invalid("not a number from 0 to 1")
    return value


def _step_10hz(value) -> int:
    """A 10 Hz step of a PDM term (negative: in the logged history before the keyframe)."""
    if type(value) is not int or not -MAX_COUNT <= value <= MAX_COUNT:
        raise _Invalid("not a whole number")
    return value


_optional_fraction = _optional(_fraction)
_PDM_TERM = _object({"value": _optional_fraction, "why_absent": _text, "step": _optional(_step_10hz),
                     "t_s": _optional_number, "agent_token": _optional_text, "detail": _text,
                     "human": _optional_fraction, "filtered": _flag}, "a PDM term")
_PDM = _object({"terms": _object({}, "PDM terms by name", others=_PDM_TERM), "pdms": _optional_fraction,
                "epdms": _optional_fraction, "left_out": _list_of(_text, "texts"),
                "human_filtered": _list_of(_text, "texts"), "horizon_s": _number}, "PDM scores")
_DETECTION_COUNTS = ("n_pred", "n_gt", "n_tp")
_DETECTION_RATES = ("precision", "recall", "mean_translation_error_m", "mean_scale_error", "mean_orientation_error_rad")
_SETTINGS = {"n_images": _count, "detections": _one_of(DETECTION_SOURCES), "n_samples": _count,
             "temperature": _number, "sample_stage1": _flag, "carry_intent": _flag, "decoding_temperature": _number,
             "ablate_image": _one_of(IMAGE_ABLATIONS), "ablate_history": _one_of(HISTORY_ABLATIONS),
             "constrain": _one_of(CONSTRAINS)}
LATEST_UNIX_S = 253402300799  # 9999-12-31: what time.localtime can format
INVALID_LISTED = 5  # mistyped fields a note names


def _unix_time(value) -> float:
    value = _number(value)
    if not 0 <= value <= LATEST_UNIX_S:
        raise _Invalid("not a time between 1970 and 9999")
    return value


def _setting(value):
    """An unknown setting: kept if it is a plain JSON value (settings are the run's identity)."""
    if value is not None and not isinstance(value, (str, bool, int)):
        _number(value)
    return value


FIELD_CHECKS = {
    "status": _one_of(STATUSES), "message": _text, "pairs": _pairs("(speed, curvature) pairs of numbers"),
    "trajectory_xy": _xy_list, "gt_future_xy": _xy_list, "past_xy": _xy_list,
    "past_speed_mps": _numbers, "past_curvature_per_m": _numbers,
    "gt_future_speed_mps": _numbers, "gt_future_curvature_per_m": _numbers,
    "l2": _scores, "l2_uniad": _scores,
    "l2_by_convention": _object({}, "scores by convention", others=_scores),
    "implausible": _list_of(_text, "texts"), "n_future": _count, "convention": _one_of(ALL_CONVENTIONS),
    "intent": _optional_text, "previous_intent": _optional_text, "retries": _count, "seconds": _number,
    "n_images": _count, "notes": _list_of(_text, "texts"),
    "samples": _list_of(_pairs("pairs of numbers"), "lists of (speed, curvature) pairs"),
    "samples_xy": _list_of(_xy_list, "lists of (x, y) pairs"),
    "spread": _object({}, "spreads by quantity", others=_numbers),
    "detection_quality": _optional(_object({**{k: _count for k in _DETECTION_COUNTS},
                                            **{k: _optional_number for k in _DETECTION_RATES}},
                                           "detection quality", required=_DETECTION_COUNTS + _DETECTION_RATES)),
    "collision": _object(_SAFETY, "collision fields"), "off_road": _object(_SAFETY, "off-road fields"),
    "pdm": _PDM, "created_unix": _unix_time,
}  # each field of RunRecord but the identity (checked by Experiment.of_json) and the stages (by _stage)

STAGE_CHECKS = {
    "prompt": _text, "output": _text, "seconds": _number, "system": _text, "prompt_tokens": _optional_count,
    "completion_tokens": _optional_count, "finish_reason": _optional_text, "edited": _flag,
    "status": _optional(_one_of(STATUSES)), "message": _text, "cut_from_chars": _optional_count,
    "removed_tokens": _object({}, "token counts", others=_count),
}


def _stage(value, where: str, invalid: list[str]) -> StageOutput | None:
    """A stage's output from its JSON object, each mistyped field at its default (named in `invalid`);
    None for a value that is no object."""
    if isinstance(value, StageOutput):
        return value
    if not isinstance(value, dict):
        invalid.append(f"{where} (not a stage object)")
        return None
    d = {}
    for k, check in STAGE_CHECKS.items():
        if k in value and value[k] is not None:
            try:
                d[k] = check(value[k])
            except _Invalid as exc:
                invalid.append(f"{where}.{k} ({exc})")
    return StageOutput(**{"prompt": "", "output": "", "seconds": 0.0, **d})


def _stages(value, where: str, invalid: list[str]) -> dict[str, StageOutput] | None:
    """Stages by name from a JSON object (None for a value that is no object)."""
    if not isinstance(value, dict):
        invalid.append(f"{where} (not an object of stages)")
        return None
    stages = {k: _stage(v, f"{where}.{k}", invalid) for k, v in value.items()}
    return {k: v for k, v in stages.items() if v is not None}


IDENTITY = ("sample_token", "scene_name")  # with the experiment's fields, what a line must hold to be a record


def _settings(value: dict, invalid: list[str]) -> dict:
    """The planner inputs as written (they name the run, so none is dropped); a mistyped one is named in
    `invalid`."""
    for k, v in value.items():
        try:
            _SETTINGS.get(k, _setting)(v)
        except _Invalid as exc:
            invalid.append(f"settings.{k} ({exc}; kept: it names the run)")
    return dict(value)


# --- the record ---------------------------------------------------------------------------------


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
    pdm: dict = field(default_factory=dict)  # pdm.PdmScores.to_json(): NAVSIM's terms, PDMS, EPDMS ({}: not scored)
    created_unix: float = 0.0
    extra: dict = field(default_factory=dict)  # fields this version does not know or could not read, as they came
    invalid_fields: list[str] = field(default_factory=list)  # "retries (not a whole number ...)"; never written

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
        """A record from a results line; RecordError for a line that is not one (no identity). Every other
        field is checked against its type: a mistyped one takes its default (a stage's field, the stage's
        default), is named in `invalid_fields`, and its value stays in `extra`, written back as it came."""
        Experiment.of_json(line)
        if not all(isinstance(line.get(k), str) for k in IDENTITY):
            raise RecordError("not a run record: it needs sample_token and scene_name (text)")
        invalid: list[str] = []
        values = {k: line[k] for k in IDENTITY + ("backbone", "method", "prompt_hash")}
        values["settings"] = _settings(line.get("settings") or {}, invalid)
        for name, check in FIELD_CHECKS.items():
            if line.get(name) is not None:
                try:
                    values[name] = check(line[name])
                except _Invalid as exc:
                    invalid.append(f"{name} ({exc})")
        if line.get("stages") is not None:
            values["stages"] = _stages(line["stages"], "stages", invalid) or {}
        for name, one in (("attempts", _stage), ("stage1_chains", _stages)):
            items = line.get(name)
            if items is None:
                continue
            if not isinstance(items, list):
                invalid.append(f"{name} (not a list)")
                continue
            values[name] = [v for v in (one(item, f"{name}[{i}]", invalid) for i, item in enumerate(items))
                            if v is not None]
        known = {f.name for f in fields(cls)} - {"extra", "invalid_fields"}
        unread = {re.split(r"[ .\[]", entry, maxsplit=1)[0] for entry in invalid} - {"settings"}
        return cls(**values, extra={k: v for k, v in line.items() if k not in known or k in unread},
                   invalid_fields=invalid)

    def to_json(self) -> dict:
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("extra", "invalid_fields")}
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
                safety: Mapping | None = None, pdm: Mapping | None = None) -> RunRecord:
    """The record of a PlanResult on one keyframe, with L2s in both conventions (and `safety`'s
    `collision` and `off_road` fields, as `evaluation.safety_scores.sample_safety` gives them; `pdm`, the
    plan's `pdm.PdmScores.to_json()`)."""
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
        "detection_quality": detection_quality, **(safety or {}), "pdm": dict(pdm or {}),
        "created_unix": time.time(),
    }))


def invalid_fields_note(records) -> str | None:
    """What a reader of these records should know of their mistyped fields, as one sentence (None: none):
    '3 fields of 2 runs had the wrong type and were left out: retries (not a whole number ...), ...'."""
    entries = [e for r in records for e in r.invalid_fields]
    if not entries:
        return None
    n_runs = sum(1 for r in records if r.invalid_fields)
    listed = list(dict.fromkeys(entries))
    shown = "; ".join(listed[:INVALID_LISTED]) + ("; …" if len(listed) > INVALID_LISTED else ".")
    return (f"{len(entries):,} field{'s' if len(entries) != 1 else ''} of {n_runs:,} run{'s' if n_runs != 1 else ''} "
            f"had the wrong type and were left out: {shown}")
