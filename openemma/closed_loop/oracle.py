"""The oracle planner: the logged future, as (speed, curvature) pairs from wherever the ego is.

It answers like `openemma.planner.Planner.plan_batch` (a PlanResult per item) from each item's
`motion.future_xy`, the logged ego's future in the executed ego frame, turned into the pairs that the paper's
integration maps back onto those points (`ego_model.pairs_to_points`). Executed by the rollout's "convention"
ego model, the ego is on the logged path at every keyframe: a rollout's upper bound, and the check that the
loop itself adds no error.
"""
from __future__ import annotations

import numpy as np

from openemma.closed_loop.ego_model import pairs_to_points
from openemma.kinematics import integrate
from openemma.planner.types import PlanResult


class _OracleBackbone:
    name = "oracle"
    uses_images = False


class _NoPrompts:
    hash = "none"


class OraclePlanner:
    """Planner-shaped: `backbone`, `prompts`, `method`, `integration`, `dt_s` and `plan_batch`."""
    method = "oracle"
    integration = "paper"
    dt_s = 0.5

    def __init__(self):
        self.backbone = _OracleBackbone()
        self.prompts = _NoPrompts()

    def plan_batch(self, items, cancel=None, on_stage=None) -> list[PlanResult]:
        out = []
        for item in items:
            pairs = pairs_to_points(item.motion.future_xy, self.dt_s)
            xy = integrate([p[0] for p in pairs], [p[1] for p in pairs], self.dt_s) if pairs else np.zeros((0, 2))
            out.append(PlanResult(self.method, self.backbone.name, self.prompts.hash, {}, pairs,
                                  "complete" if pairs else "none", "the logged future", xy, None, 0))
        return out
