"""The texts that fill a prompt's placeholders: the motion history and the detected objects, and the
motion a history ablation gives the planner instead of the measured one."""
from __future__ import annotations

import dataclasses
from typing import Literal, Sequence, get_args

import numpy as np

from openemma.data.ego_motion import EgoMotion

HistoryAblation = Literal["none", "no-history", "constant"]
HISTORY_ABLATIONS: tuple[HistoryAblation, ...] = get_args(HistoryAblation)
NO_HISTORY_TEXT = "not available"

MAX_DETECTIONS_LISTED = 20


def past_steps(motion) -> tuple[list[float], list[float]]:
    """Speeds and curvatures of the measured past steps, oldest first (EgoMotion's [0] only repeats [1])."""
    n = int(motion.n_past)
    if n == 0:
        return [], []
    return [float(v) for v in motion.past_speed_mps[-n:]], [float(k) for k in motion.past_curvature_per_m[-n:]]


def history_pairs(motion) -> list[tuple[float, float]]:
    """The past steps rounded as the prompt shows them (and as the parser compares them)."""
    return [(round(v, 2), round(k, 4)) for v, k in zip(*past_steps(motion))]


def history_text(pairs: Sequence[tuple[float, float]], motion=None) -> str:
    """The {history} text; with no pairs, why: a scene's first keyframe, or (`motion` an AblatedMotion of
    `no-history`) a run that withholds the history, which says only that it is not available."""
    if not pairs:
        if getattr(motion, "history_ablation", "none") == "no-history":
            return NO_HISTORY_TEXT
        return "not available (this is the first keyframe of the scene)"
    return "[" + ", ".join(f"[{v:.2f}, {k:.4f}]" for v, k in pairs) + "]"


def _short_category(category: str) -> str:
    name = category.split(".")[-1]
    return "pedestrian" if category.startswith("human.pedestrian") and name == "adult" else name


def detections_text(detections, ego_speed_mps: float | None = None) -> str:
    """The {detections} text: ego-frame boxes (nearest first) with distance, bearing, offsets and,
    when a box has a velocity, its speed relative to the ego car. None (no source) gives "" so that
    a prompt reads the same as one without the placeholder; text passes through."""
    if detections is None:
        return ""
    if isinstance(detections, str):
        return detections
    boxes = sorted(detections, key=lambda b: float(np.hypot(b.center[0], b.center[1])))
    if not boxes:
        return "Objects detected around the car: none."
    lines = ["Objects detected around the car (nearest first):"]
    ego_v = np.array([ego_speed_mps or 0.0, 0.0])
    for b in boxes[:MAX_DETECTIONS_LISTED]:
        x, y = float(b.center[0]), float(b.center[1])
        dist = float(np.hypot(x, y))
        bearing = float(np.degrees(np.arctan2(y, x)))
        side = "left" if bearing >= 0 else "right"
        line = (f"- {_short_category(b.category)}: {dist:.1f} m away, {abs(bearing):.0f} deg to the {side} "
                f"({x:.1f} m {'ahead' if x >= 0 else 'behind'}, {abs(y):.1f} m to the {'left' if y >= 0 else 'right'})")
        v = np.asarray(getattr(b, "velocity_xy_mps", (np.nan, np.nan)), float)
        if ego_speed_mps is not None and np.all(np.isfinite(v)) and dist > 0.1:
            closing = -float((v - ego_v) @ np.array([x, y]) / dist)
            if abs(closing) >= 0.3:
                line += f", {'closing in' if closing > 0 else 'moving away'} at {abs(closing):.1f} m/s"
            else:
                line += ", keeping its distance"
        lines.append(line)
    return "\n".join(lines)


@dataclasses.dataclass
class AblatedMotion(EgoMotion):
    """An EgoMotion whose past the planner is told differently (the future, its ground truth, is the true
    one): `history_ablation` says how, so the prompt's text can say the history is withheld."""
    history_ablation: HistoryAblation = "none"


def ablated_motion(motion: EgoMotion, ablation: HistoryAblation) -> EgoMotion:
    """The motion the planner gets under a history ablation; the same object for `none`.

    no-history: no past step at all (n_past 0, the past reduced to the point t = 0), so the prompt's
    {history} says "not available" and a backbone reading the history from the request (the kinematic
    baseline) has none; the current speed stays for the relative speeds of {detections}. constant: every
    past step is the current one (the last measured speed and curvature, repeated as many times as there
    are past steps), the past positions unchanged. The future is the true one, so the plan is scored as
    the plain run's."""
    if ablation not in HISTORY_ABLATIONS:
        raise ValueError(f"history ablation must be one of {', '.join(HISTORY_ABLATIONS)}, not {str(ablation)[:40]!r}")
    if ablation == "none":
        return motion
    fields = {f.name: getattr(motion, f.name) for f in dataclasses.fields(EgoMotion)}
    if ablation == "no-history":
        fields.update(n_past=0, **{name: np.asarray(fields[name])[-1:].copy() for name in
                                   ("past_xy", "past_t_s", "past_heading_rad", "past_speed_mps", "past_curvature_per_m")})
    else:
        for name in ("past_speed_mps", "past_curvature_per_m"):
            values = np.asarray(fields[name], float)
            fields[name] = np.full_like(values, values[-1])
    return AblatedMotion(**fields, history_ablation=ablation)
