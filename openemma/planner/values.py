"""The texts that fill a prompt's placeholders: the motion history and the detected objects."""
from __future__ import annotations

from typing import Sequence

import numpy as np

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


def history_text(pairs: Sequence[tuple[float, float]]) -> str:
    if not pairs:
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
