"""The default backbone: no model, constant speed and curvature from the ego motion history.

It reads the history from each request's `context` (the planner puts `past_speed_mps`,
`past_curvature_per_m`, `n_future`, `dt_s` and the `stage` name there), so the same prompts and
parser run with no weights at all. Stage-1 requests get a sentence saying what it does instead of
a scene description; trajectory requests get the reasoning and a "Final answer:" line.
"""
from __future__ import annotations

import threading
import time
from typing import Sequence

from openemma.backbones.base import Backbone, Generation, GenerationRequest, check_cancel

TRAJECTORY_STAGE = "trajectory"


def _turn_words(curvature_per_m: float) -> str:
    if abs(curvature_per_m) < 0.002:
        return "driving straight"
    side = "left" if curvature_per_m > 0 else "right"
    return f"turning {side} (radius about {1.0 / abs(curvature_per_m):.0f} m)"


class KinematicBackbone(Backbone):
    """Continues the last measured step: the paper's 'no reasoning' baseline, and a CPU-only default."""
    uses_images = False

    def __init__(self, name: str = "kinematic"):
        self.name = name

    def _answer(self, request: GenerationRequest) -> str:
        ctx = request.context
        speeds = list(ctx.get("past_speed_mps", ()))
        curvs = list(ctx.get("past_curvature_per_m", ()))
        known = bool(speeds and curvs)
        v, k = (float(speeds[-1]), float(curvs[-1])) if known else (0.0, 0.0)
        stage = ctx.get("stage")
        if stage == "driving_intent":
            return (f"Kinematic baseline: keep going at {v:.2f} m/s, {_turn_words(k)}." if known else
                    "Kinematic baseline: no motion history yet, so stand still.")
        if stage != TRAJECTORY_STAGE:
            return "Kinematic baseline: no model looks at the image; the plan continues the latest speed and curvature."
        n, dt = int(ctx.get("n_future", 10)), float(ctx.get("dt_s", 0.5))
        if known:
            why = (f"The last measured step was {v:.2f} m/s at curvature {k:.4f} 1/m ({_turn_words(k)}). "
                   f"The kinematic baseline keeps both constant for the next {n} steps of {dt:g} s.")
        else:
            why = "There is no motion history (first keyframe of a scene), so the kinematic baseline predicts standing still."
        pairs = ", ".join(f"[{v:.3f}, {k:.5f}]" for _ in range(n))
        return f"{why}\nFinal answer: [{pairs}]"

    def generate(self, requests: Sequence[GenerationRequest],
                 cancel: threading.Event | None = None) -> list[Generation]:
        out = []
        for request in requests:
            check_cancel(cancel)
            t0 = time.perf_counter()
            text = self._answer(request)
            out.append(Generation(text, time.perf_counter() - t0, finish_reason="stop"))
        return out
