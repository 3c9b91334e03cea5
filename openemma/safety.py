"""Collision and off-road checks of a planned trajectory: exact polygon geometry in the ego frame (a leaf).

The ego footprint is nuScenes' ego car, 4.084 m x 1.85 m (ST-P3's and UniAD's numbers), placed at
each trajectory point with the heading of the motion there and its centre `center_ahead_m` ahead
of the point along that heading (README, "Definitions": which offset, and how this differs from
ST-P3's and UniAD's occupancy grid). A step collides when the footprint overlaps (or touches) an
obstacle's box, and is off-road when the footprint is not wholly inside the drivable area. Steps
are numbered from 1 (t = 0.5 s); rates follow a window of `metrics` ("up-to": ST-P3's mean of the
per-step rates up to t, "at": UniAD's rate at t).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

EGO_LENGTH_M = 4.084
EGO_WIDTH_M = 1.85
CENTER_AHEAD_OF_LIDAR_M = 0.5  # ST-P3 / UniAD: the footprint's centre is 0.5 m ahead of the LiDAR (their origin)
STATIONARY_M = 0.05  # a displacement shorter than this gives no direction: the heading is held
HORIZON_STEPS = {"1s": 2, "2s": 4, "3s": 6}  # steps of 0.5 s up to each horizon


def headings_from_motion(xy) -> np.ndarray:
    """(n,) heading (rad) at each point of an (n, 2) trajectory that starts after the origin, heading +x.

    Central differences (the chord from the point before to the point after, parallel to the
    tangent on a circular arc), the last point a backward one; a chord shorter than STATIONARY_M
    holds the heading before it, so a car standing still keeps the way it faced.
    """
    pts = np.vstack([np.zeros((1, 2)), np.asarray(xy, dtype=float).reshape(-1, 2)])
    out, heading = np.zeros(len(pts) - 1), 0.0
    for i in range(1, len(pts)):
        d = pts[min(i + 1, len(pts) - 1)] - pts[i - 1]
        if math.hypot(*d) >= STATIONARY_M:
            heading = math.atan2(d[1], d[0])
        out[i - 1] = heading
    return out


def rectangle(center_xy, length_m: float, width_m: float, yaw_rad: float) -> Polygon:
    """A length x width rectangle (length along yaw) around a centre."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    half = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * [length_m / 2, width_m / 2]
    return Polygon(half @ np.array([[c, s], [-s, c]]) + np.asarray(center_xy, dtype=float)[:2])


def ego_footprints(xy, center_ahead_m: float) -> list[Polygon]:
    """The ego footprint at each trajectory point (heading from the motion)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return [rectangle(p + center_ahead_m * np.array([math.cos(h), math.sin(h)]), EGO_LENGTH_M, EGO_WIDTH_M, h)
            for p, h in zip(xy, headings_from_motion(xy))]


def box_footprint(box) -> Polygon:
    """The ground rectangle of a box with Box3D's fields (centre, wlh as nuScenes writes it, yaw about +z)."""
    return rectangle(box.center[:2], float(box.wlh[1]), float(box.wlh[0]), float(box.yaw))


@dataclass(frozen=True)
class Hit:
    """The first step at which a trajectory collides, and with what."""
    step: int  # 1-based, t = 0.5 * step s
    token: str  # the annotation's token
    instance_token: str
    category: str


def collision_steps(xy, boxes_by_step, center_ahead_m: float) -> tuple[list[bool], Hit | None]:
    """Per step (as far as both the trajectory and the boxes reach), whether the footprint overlaps a box
    of that step; and the first collision (the box it overlaps most)."""
    steps, first = [], None
    for i, (ego, boxes) in enumerate(zip(ego_footprints(xy, center_ahead_m), boxes_by_step)):
        near = [boxes[j] for j in within_reach(ego, boxes)]
        polygons = [box_footprint(b) for b in near]
        hit = np.flatnonzero(shapely.intersects(ego, polygons)) if polygons else np.zeros(0, int)
        steps.append(bool(hit.size))
        if hit.size and first is None:
            b = near[max(hit, key=lambda j: ego.intersection(polygons[j]).area)]
            first = Hit(i + 1, b.token, b.instance_token, b.category)
    return steps, first


def within_reach(ego: Polygon, boxes) -> np.ndarray:
    """Indices of the boxes whose circumcircle meets the footprint's: the only ones that can overlap
    it. A box is a polygon only if it passes, which keeps a step with 50 boxes around the car cheap."""
    if not boxes:
        return np.zeros(0, int)
    centers = np.array([b.center[:2] for b in boxes], dtype=float)
    radii = np.hypot(*np.array([b.wlh[:2] for b in boxes], dtype=float).T) / 2
    c = np.asarray(ego.centroid.coords[0])
    return np.flatnonzero(np.hypot(*(centers - c).T) <= radii + math.hypot(EGO_LENGTH_M, EGO_WIDTH_M) / 2 + 1e-6)


def off_road_steps(xy, drivable, center_ahead_m: float) -> list[bool]:
    """Per step, whether the footprint leaves `drivable` (a shapely (Multi)Polygon in the same frame)."""
    shapely.prepare(drivable)
    return [not drivable.covers(ego) for ego in ego_footprints(xy, center_ahead_m)]


def first_step(steps) -> int | None:
    """The 1-based number of the first True step, None when there is none."""
    return next((i + 1 for i, s in enumerate(steps) if s), None)


def rates(samples: list[tuple[list, list]], window: str) -> dict:
    """{"1s", "2s", "3s"}: the rate of steps where the plan is unsafe and the ground truth is not.

    `samples` are (plan steps, ground-truth steps) of the samples scored (both reaching 3 s). As
    UniAD and ST-P3 count, a step where the ground truth itself is unsafe is not counted against the
    plan, but the sample stays in the denominator. "at": the rate at the horizon's step; "up-to":
    the mean of the per-step rates up to it. NaN without samples.
    """
    if not samples:
        return {k: math.nan for k in HORIZON_STEPS}
    n = max(HORIZON_STEPS.values())
    per_step = np.mean([[bool(p[i]) and not bool(g[i]) for i in range(n)] for p, g in samples], axis=0)
    if window == "at":
        return {k: float(per_step[s - 1]) for k, s in HORIZON_STEPS.items()}
    if window == "up-to":
        return {k: float(per_step[:s].mean()) for k, s in HORIZON_STEPS.items()}
    raise ValueError(f"no safety rates in window {window!r}; they are 'at' (UniAD) or 'up-to' (ST-P3)")
