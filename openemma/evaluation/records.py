"""One planned sample as a plain-JSON record: a line of `results.jsonl` and an inspector run.

The evaluation writes these, the inspector keeps its runs as these, the recorder draws from
them, so a stored run looks the same wherever it is opened. NaN becomes null so that every
line is strict JSON.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict
from typing import Any, Mapping

import numpy as np

from openemma.data import EgoMotion
from openemma.metrics import CONVENTIONS, l2_errors


def json_safe(value: Any) -> Any:
    """JSON-safe copy: arrays to lists, NaN/inf to None, tuples to lists."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def plan_record(sample_token: str, scene_name: str, motion: EgoMotion, result, settings: Mapping | None = None,
                **extra) -> dict:
    """A results line for a PlanResult on one keyframe, with L2s in both conventions."""
    l2 = {c: l2_errors(result.trajectory_xy, motion.future_xy, c) for c in CONVENTIONS}
    record = {
        "sample_token": sample_token, "scene_name": scene_name, "backbone": result.backbone,
        "method": result.method, "prompt_hash": result.prompt_hash, "settings": dict(settings or {}),
        "status": result.status, "message": result.message, "pairs": result.pairs,
        "trajectory_xy": result.trajectory_xy, "gt_future_xy": motion.future_xy, "past_xy": motion.past_xy,
        "past_speed_mps": motion.past_speed_mps, "past_curvature_per_m": motion.past_curvature_per_m,
        "gt_future_speed_mps": motion.future_speed_mps, "gt_future_curvature_per_m": motion.future_curvature_per_m,
        "l2": l2["stp3"], "l2_uniad": l2["uniad"], "intent": result.intent, "retries": result.retries,
        "seconds": result.seconds, "stages": {k: asdict(v) for k, v in result.stages.items()},
        "attempts": [asdict(a) for a in result.attempts], "n_images": result.n_images, "notes": result.notes,
        "samples": result.samples, "samples_xy": result.samples_xy, "spread": result.spread,
        "stage1_chains": [{k: asdict(v) for k, v in chain.items()} for chain in result.stage1_chains],
        "created_unix": time.time(), **extra,
    }
    return json_safe(record)


def dumps(record: Mapping) -> str:
    """One strict-JSON line (no trailing newline)."""
    return json.dumps(json_safe(dict(record)), allow_nan=False, ensure_ascii=False)


def read_jsonl(path) -> tuple[list[dict], int]:
    """Records of a results file and the number of unreadable lines (a line cut by a kill is skipped)."""
    records, bad = [], 0
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                records.append(json.loads(line))
            except json.JSONDecodeError:
                bad += 1
    return records, bad
