"""Ground-truth boxes of the future keyframes, in the current keyframe's ego frame, for safety metrics.

A collision metric must check a plan against where the other road users really were at each future
keyframe, so these are the dataset's annotations of those keyframes (never extrapolated from the
current ones), moved into the frame the plan is expressed in: the current CAM_FRONT keyframe's ego
pose, as `Dataset.ego_motion` expresses the true future. They are kept as arrays (`Obstacles`) for
the checks; a Box3D is made only for a box someone looks at (the one hit, the inspector's highlight).
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from openemma.data.dataset import LIDAR, Dataset
from openemma.data.ego_motion import FUTURE_KEYFRAMES
from openemma.data.frame import Box3D
from openemma.geometry import invert
from openemma.safety import Obstacles, Rectangles

COLLISION_CATEGORIES = ("vehicle.", "human.pedestrian.")  # what a planner must not hit (ST-P3's classes)


@dataclass(frozen=True)
class FutureBoxes:
    """The boxes of each future keyframe, aligned with `EgoMotion.future_xy` (t = 0.5, 1.0, ... s)."""
    obstacles: Obstacles  # their ground rectangles in the current keyframe's ego frame, by step
    t_s: np.ndarray  # (n_future,) seconds after the current keyframe
    lidar_ahead_m: float  # LIDAR_TOP's x in the ego frame (m ahead of the rear axle, the ego origin)
    box: Callable[[int], Box3D]  # the Box3D of obstacle k

    @classmethod
    def of_boxes(cls, boxes_by_step: list[list[Box3D]], t_s, lidar_ahead_m: float) -> FutureBoxes:
        """From boxes already made (constructed cases)."""
        flat = [b for boxes in boxes_by_step for b in boxes]
        return cls(Obstacles.of_boxes(boxes_by_step), np.asarray(t_s, dtype=float), lidar_ahead_m, flat.__getitem__)

    @cached_property
    def boxes(self) -> list[list[Box3D]]:
        """[step][box] as Box3D."""
        out: list[list[Box3D]] = [[] for _ in range(self.obstacles.n_steps)]
        for k, step in enumerate(self.obstacles.step.tolist()):
            out[step - 1].append(self.box(k))
        return out


def future_boxes(ds: Dataset, sample_token: str, n_future: int = FUTURE_KEYFRAMES,
                 categories: tuple[str, ...] = COLLISION_CATEGORIES) -> FutureBoxes:
    """Annotated boxes (category names starting with one of `categories`) of the up to `n_future`
    keyframes after this one, in this keyframe's ego frame."""
    scene_name = ds.scene_of(sample_token)
    tokens = ds.sample_tokens(scene_name)
    index = tokens.index(sample_token)
    T_world_ego, stamps = ds.scene_poses(scene_name)
    T_ego_world = invert(T_world_ego[index])
    future = range(index + 1, min(len(tokens), index + 1 + n_future))
    kept = ds.annotations(scene_name, future, T_ego_world, categories)
    obstacles = Obstacles(len(future), kept.keyframe - index, Rectangles(kept.center[:, :2], kept.yaw,
                                                                         kept.wlh[:, [1, 0]]))
    return FutureBoxes(obstacles, (stamps[list(future)] - stamps[index]) * 1e-6,
                       float(ds.T_ego_sensor(sample_token, LIDAR)[0, 3]),
                       lambda k: ds.boxes(kept.take([k]), T_ego_world)[0])
