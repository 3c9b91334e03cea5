"""The ego car's past and future around one keyframe, in that keyframe's ego frame.

Positions are the keyframes' reference (CAM_FRONT) ego poses. Speeds and curvatures are
backward differences over the real timestamps: the value at a point describes the step that
ends there, so the last past value is what the car did in the last 0.5 s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openemma.geometry import invert, yaw_of

PAST_KEYFRAMES = 10  # 5 s at 2 Hz
FUTURE_KEYFRAMES = 10
MIN_STEP_FOR_CURVATURE_M = 0.05  # below this the heading change over distance is noise


@dataclass
class EgoMotion:
    n_past: int  # past keyframes available (0 at a scene's first keyframe, at most 10)
    past_xy: np.ndarray  # (n_past + 1, 2) oldest first, ending at (0, 0) at t = 0
    past_t_s: np.ndarray  # (n_past + 1,) seconds relative to the keyframe (<= 0)
    past_heading_rad: np.ndarray  # (n_past + 1,) ending at 0
    past_speed_mps: np.ndarray  # (n_past + 1,) the step ending at each point; [0] repeats [1]
    past_curvature_per_m: np.ndarray  # (n_past + 1,) signed, left positive, likewise
    future_xy: np.ndarray  # (n_future, 2) at t = 0.5, 1.0, ... s
    future_t_s: np.ndarray
    future_heading_rad: np.ndarray
    future_speed_mps: np.ndarray  # (n_future,) the step ending at each future point
    future_curvature_per_m: np.ndarray

    @property
    def n_future(self) -> int:
        return len(self.future_xy)

    @property
    def speed_mps(self) -> float:
        """Speed over the last step before t = 0 (0 when there is no history)."""
        return float(self.past_speed_mps[-1])

    @property
    def curvature_per_m(self) -> float:
        return float(self.past_curvature_per_m[-1])


def _step_rates(xy: np.ndarray, heading: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Speed and curvature of each step i-1 -> i (arrays of len(xy) - 1)."""
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    dt = np.diff(t_s)
    speed = step / np.where(dt > 0, dt, np.nan)
    dyaw = np.angle(np.exp(1j * np.diff(heading)))
    with np.errstate(divide="ignore", invalid="ignore"):
        curvature = np.where(step > MIN_STEP_FOR_CURVATURE_M, dyaw / step, 0.0)
    return np.nan_to_num(speed), curvature


def ego_motion_at(T_world_ego: np.ndarray, timestamps_us: np.ndarray, index: int,
                  n_past: int = PAST_KEYFRAMES, n_future: int = FUTURE_KEYFRAMES) -> EgoMotion:
    """Ego motion at keyframe `index` of a scene whose keyframe poses are (N, 4, 4) `T_world_ego`."""
    lo, hi = max(0, index - n_past), min(len(T_world_ego), index + n_future + 1)
    T_ref_world = invert(T_world_ego[index])
    T_ref = T_ref_world[None] @ T_world_ego[lo:hi]  # poses in the reference ego frame
    xy = T_ref[:, :2, 3]
    heading = yaw_of(T_ref)
    t_s = (np.asarray(timestamps_us[lo:hi], dtype=np.int64) - int(timestamps_us[index])) * 1e-6
    speed, curvature = _step_rates(xy, heading, t_s)
    k = index - lo  # position of t = 0 in the window
    past_speed = np.concatenate([speed[:1] if k else [0.0], speed[:k]])
    past_curv = np.concatenate([curvature[:1] if k else [0.0], curvature[:k]])
    return EgoMotion(
        n_past=k, past_xy=xy[:k + 1], past_t_s=t_s[:k + 1], past_heading_rad=heading[:k + 1],
        past_speed_mps=past_speed, past_curvature_per_m=past_curv,
        future_xy=xy[k + 1:], future_t_s=t_s[k + 1:], future_heading_rad=heading[k + 1:],
        future_speed_mps=speed[k:], future_curvature_per_m=curvature[k:])
