"""Ground-truth boxes of the future keyframes, in the current keyframe's ego frame, for safety metrics.

A collision metric must check a plan against where the other road users really were at each future
keyframe, so these are the dataset's annotations of those keyframes (never extrapolated from the
current ones), moved into the frame the plan is expressed in: the current CAM_FRONT keyframe's ego
pose, as `Dataset.ego_motion` expresses the true future.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openemma.data.dataset import LIDAR, Dataset
from openemma.data.ego_motion import FUTURE_KEYFRAMES
from openemma.data.frame import Box3D
from openemma.geometry import invert

COLLISION_CATEGORIES = ("vehicle.", "human.pedestrian.")  # what a planner must not hit (ST-P3's classes)


@dataclass
class FutureBoxes:
    """The boxes of each future keyframe, aligned with `EgoMotion.future_xy` (t = 0.5, 1.0, ... s)."""
    boxes: list[list[Box3D]]  # [step][box], centres and yaws in the current keyframe's ego frame
    t_s: np.ndarray  # (n_future,) seconds after the current keyframe
    lidar_ahead_m: float  # LIDAR_TOP's x in the ego frame (m ahead of the rear axle, the ego origin)


def future_boxes(ds: Dataset, sample_token: str, n_future: int = FUTURE_KEYFRAMES,
                 categories: tuple[str, ...] = COLLISION_CATEGORIES) -> FutureBoxes:
    """Annotated boxes (category names starting with one of `categories`) of the up to `n_future`
    keyframes after this one, in this keyframe's ego frame."""
    scene_name = ds.scene_of(sample_token)
    tokens = ds.sample_tokens(scene_name)
    index = tokens.index(sample_token)
    T_world_ego, stamps = ds._poses(scene_name)
    T_ego_world = invert(T_world_ego[index])
    future = range(index + 1, min(len(tokens), index + 1 + n_future))
    boxes = [[b for b in ds._boxes_ego(tokens[i], T_ego_world)
              if b.category.startswith(categories)] for i in future]
    T_ego_lidar = ds._T_ego_sensor(ds._sensor_data(sample_token, LIDAR))
    return FutureBoxes(boxes, (stamps[list(future)] - stamps[index]) * 1e-6, float(T_ego_lidar[0, 3]))
