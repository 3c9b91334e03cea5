"""Collision and off-road of a planned sample (the record's `collision` and `off_road` fields) and
their Table 1 columns, in ST-P3's and UniAD's conventions (README, "Definitions")."""
from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Literal

from openemma import safety
from openemma.data import Dataset
from openemma.data.future_boxes import FutureBoxes, future_boxes
from openemma.data.maps import MapLayer
from openemma.metrics import CONVENTIONS_BY_NAME, ConventionName

CollisionGeometry = Literal["polygon", "none"]  # what openemma-eval --collision computes
SAFETY_CONVENTIONS: tuple[ConventionName, ...] = ("stp3", "uniad")  # the conventions that define these rates
SAFETY_KEYS = ("collision_1s", "collision_2s", "collision_3s", "off_road_1s", "off_road_2s", "off_road_3s")


PLAN_STEP_S = 0.5  # a plan's step, for steps past the scene's last annotated keyframe


def _t_s(future: FutureBoxes, step: int | None) -> float | None:
    """Seconds after the keyframe of plan step `step` (from 1): the future keyframe's own time where
    the scene has one, else the plan's nominal step time (off-road is checked beyond the scene's end)."""
    if step is None:
        return None
    t = future.t_s[step - 1] if step <= len(future.t_s) else (future.t_s[-1] if len(future.t_s) else 0.0) \
        + PLAN_STEP_S * (step - len(future.t_s))
    return round(float(t), 6)


def collision_fields(trajectory_xy, gt_future_xy, future: FutureBoxes) -> dict:
    """The record's `collision`: per step, whether the plan and the ground truth collide with a future
    box, and each one's first collision (step from 1, its time, the object)."""
    center = future.lidar_ahead_m + safety.CENTER_AHEAD_OF_LIDAR_M
    out: dict = {"geometry": "polygon", "center_ahead_m": center}
    for prefix, xy in (("", trajectory_xy), ("gt_", gt_future_xy)):
        steps, hit = safety.collision_steps(xy, future.boxes, center)
        out.update({f"{prefix}steps": steps, f"{prefix}first_step": hit and hit.step,
                    f"{prefix}first_t_s": _t_s(future, hit and hit.step),
                    f"{prefix}object_token": hit and hit.token,
                    f"{prefix}object_instance_token": hit and hit.instance_token,
                    f"{prefix}object_category": hit and hit.category})
    return out


def off_road_fields(trajectory_xy, gt_future_xy, drivable_ego, future: FutureBoxes) -> dict:
    """The record's `off_road`: per step, whether the plan and the ground truth leave the drivable area
    (a shapely (Multi)Polygon in the keyframe's ego frame), and each one's first such step."""
    center = future.lidar_ahead_m + safety.CENTER_AHEAD_OF_LIDAR_M
    out: dict = {"center_ahead_m": center}
    for prefix, xy in (("", trajectory_xy), ("gt_", gt_future_xy)):
        steps = safety.off_road_steps(xy, drivable_ego, center)
        first = safety.first_step(steps)
        out.update({f"{prefix}steps": steps, f"{prefix}first_step": first, f"{prefix}first_t_s": _t_s(future, first)})
    return out


def sample_safety(ds: Dataset, frame, trajectory_xy, gt_future_xy, maps: MapLayer | None = None) -> dict:
    """The record fields of one planned keyframe: `collision` always, `off_road` where `maps` has the
    keyframe's map (the dataroot's map expansion)."""
    future = future_boxes(ds, frame.sample_token)
    out = {"collision": collision_fields(trajectory_xy, gt_future_xy, future)}
    frame_map = maps.frame_map(frame) if maps is not None else None
    if frame_map is not None:
        out["off_road"] = off_road_fields(trajectory_xy, gt_future_xy, frame_map.drivable_area_ego, future)
    return out


def _scored(fields: Iterable[dict]) -> list[tuple[list, list]]:
    """(plan steps, ground-truth steps) of the samples whose both sides reach 3 s."""
    n = max(safety.HORIZON_STEPS.values())
    return [(f["steps"], f["gt_steps"]) for f in fields
            if f and len(f.get("steps") or ()) >= n and len(f.get("gt_steps") or ()) >= n]


def safety_columns(records, convention: ConventionName) -> dict:
    """A Table 1 row's safety columns: collision and off-road rates at 1/2/3 s (fractions; NaN where the
    convention defines none or no sample has them), the samples scored, and how many ground truths are
    themselves unsafe within 3 s (their unsafe steps count against no plan)."""
    out: dict = {}
    n = max(safety.HORIZON_STEPS.values())
    for name, attr in (("collision", "collision"), ("off_road", "off_road")):
        scored = _scored(getattr(r, attr) for r in records)
        if convention in SAFETY_CONVENTIONS:
            rates = safety.rates(scored, CONVENTIONS_BY_NAME[convention].window)
        else:
            rates = {k: math.nan for k in safety.HORIZON_STEPS}
        out.update({f"{name}_{k}": v for k, v in rates.items()})
        out[f"n_{name}_scored"] = len(scored)
        out[f"n_gt_{'collides' if name == 'collision' else 'off_road'}"] = sum(any(g[:n]) for _, g in scored)
    return out
