"""Collision and off-road of a planned sample (the record's `collision` and `off_road` fields) and
their Table 1 columns, in ST-P3's and UniAD's conventions (docs/evaluation.md, "Definitions")."""
from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Literal

from openemma import safety
from openemma.data import Dataset
from openemma.data.future_boxes import FutureBoxes, future_boxes
from openemma.data.maps import MapLayer, ground_pose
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


def footprints(future: FutureBoxes, *trajectories_xy) -> safety.Footprints:
    """The ego footprints of trajectories, centred ahead of the ego origin as the safety checks place them."""
    return safety.Footprints.of(trajectories_xy, future.lidar_ahead_m + safety.CENTER_AHEAD_OF_LIDAR_M)


def _collision(future: FutureBoxes, plan: tuple, gt: tuple) -> dict:
    """The record's `collision` from `collision_steps`' (steps, hit) of the plan and of the ground truth."""
    out: dict = {"geometry": "polygon", "center_ahead_m": future.lidar_ahead_m + safety.CENTER_AHEAD_OF_LIDAR_M}
    for prefix, (steps, hit) in (("", plan), ("gt_", gt)):
        box = future.box(hit.obstacle) if hit else None
        out.update({f"{prefix}steps": steps, f"{prefix}first_step": hit and hit.step,
                    f"{prefix}first_t_s": _t_s(future, hit and hit.step),
                    f"{prefix}object_token": box and box.token,
                    f"{prefix}object_instance_token": box and box.instance_token,
                    f"{prefix}object_category": box and box.category})
    return out


def _off_road(future: FutureBoxes, plan: list, gt: list) -> dict:
    """The record's `off_road` from `off_road_steps`' steps of the plan and of the ground truth."""
    out: dict = {"center_ahead_m": future.lidar_ahead_m + safety.CENTER_AHEAD_OF_LIDAR_M}
    for prefix, steps in (("", plan), ("gt_", gt)):
        first = safety.first_step(steps)
        out.update({f"{prefix}steps": steps, f"{prefix}first_step": first, f"{prefix}first_t_s": _t_s(future, first)})
    return out


def collision_fields(plan_and_gt: safety.Footprints, future: FutureBoxes) -> dict:
    """The record's `collision`: per step, whether the plan's and the ground truth's footprints
    (`footprints(future, plan, gt)`) meet a future box, and each one's first collision (step from 1, its
    time, the object)."""
    return _collision(future, *safety.collision_steps(plan_and_gt, [future.obstacles] * 2))


def off_road_fields(plan_and_gt: safety.Footprints, drivable: safety.DrivableArea, future: FutureBoxes,
                    map_from_ego=None) -> dict:
    """The record's `off_road`: per step, whether the plan's and the ground truth's footprints leave the
    drivable area (in the keyframe's ego frame, or in the map's with `map_from_ego`, the keyframe's
    ground pose), and each one's first such step."""
    maps_from_plan = None if map_from_ego is None else [map_from_ego] * 2
    return _off_road(future, *safety.off_road_steps(plan_and_gt, drivable, maps_from_plan))


def sample_safety(ds: Dataset, frame, trajectory_xy, gt_future_xy, maps: MapLayer | None = None) -> dict:
    """The record fields of one planned keyframe: `collision` always, `off_road` where `maps` has the
    keyframe's map (the dataroot's map expansion)."""
    return group_safety(ds, [(frame, trajectory_xy, gt_future_xy)], maps)[0]


def group_safety(ds: Dataset, samples: list[tuple], maps: MapLayer | None = None) -> list[dict]:
    """`sample_safety` of many (frame, trajectory_xy, gt_future_xy) at once: one pass of each check over all
    of them (a planning group), which costs little more than one sample's."""
    futures = [future_boxes(ds, frame.sample_token) for frame, _, _ in samples]
    ego = safety.Footprints.of([xy for _, plan, gt in samples for xy in (plan, gt)],
                               [f.lidar_ahead_m + safety.CENTER_AHEAD_OF_LIDAR_M for f in futures for _ in (0, 1)])
    hits = safety.collision_steps(ego, [f.obstacles for f in futures for _ in (0, 1)])
    out = [{"collision": _collision(f, hits[2 * i], hits[2 * i + 1])} for i, f in enumerate(futures)]
    by_area: dict[int, list[int]] = {}  # samples of each location's drivable area
    areas = [maps.drivable_area_world(ds.location_of(frame.sample_token)) if maps is not None else None
             for frame, _, _ in samples]
    for i, area in enumerate(areas):
        if area is not None:
            by_area.setdefault(id(area), []).append(i)
    for members in by_area.values():
        steps = safety.off_road_steps(ego.select([j for i in members for j in (2 * i, 2 * i + 1)]), areas[members[0]],
                                      [ground_pose(samples[i][0].T_world_ego) for i in members for _ in (0, 1)])
        for n, i in enumerate(members):
            out[i]["off_road"] = _off_road(futures[i], steps[2 * n], steps[2 * n + 1])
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
