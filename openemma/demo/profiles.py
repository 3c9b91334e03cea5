"""Designed motion: a path from a curvature profile, travelled with a speed profile.

A scene's ego car and road users are `Motion`s: a `Path` (a dense polyline with heading, from a
curvature-over-distance profile or from waypoints) and the distance along it over time, from a
speed-over-time profile. Geometry and timing are separate so that a turn stays where the road is
when the speed profile changes. Everything is in the scene's local frame (x, y in metres, z up).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PATH_STEP_M = 0.1  # spacing of a path's samples
TIME_STEP_S = 0.01  # integration step of the speed profile


@dataclass(frozen=True)
class Piecewise:
    """A piecewise-linear function through knots (x_i, y_i), constant beyond the first and last."""
    x: tuple[float, ...]
    y: tuple[float, ...]

    def __post_init__(self):
        if len(self.x) != len(self.y) or not len(self.x) or np.any(np.diff(self.x) < 0):
            raise ValueError(f"knots must be non-empty, equally long and sorted: {self.x}, {self.y}")

    def __call__(self, x):
        return np.interp(x, self.x, self.y)

    @staticmethod
    def constant(value: float) -> "Piecewise":
        return Piecewise((0.0,), (float(value),))


@dataclass(frozen=True)
class Path:
    """A polyline sampled every ~PATH_STEP_M with its heading (rad) and arc length (m)."""
    xy: np.ndarray  # (N, 2)
    yaw_rad: np.ndarray  # (N,), continuous (unwrapped)
    s_m: np.ndarray  # (N,) arc length from the start

    @staticmethod
    def from_curvature(start_xy, start_yaw_rad: float, curvature_per_m: Piecewise, length_m: float) -> "Path":
        """Integrate heading' = curvature(s), position' = (cos, sin)(heading) over the arc length."""
        s = np.linspace(0.0, length_m, max(2, int(np.ceil(length_m / PATH_STEP_M)) + 1))
        k = curvature_per_m(s)
        ds = np.diff(s)
        yaw = start_yaw_rad + np.concatenate([[0.0], np.cumsum((k[1:] + k[:-1]) / 2 * ds)])
        mid = (yaw[1:] + yaw[:-1]) / 2  # midpoint rule: exact for arcs up to O(ds^3)
        xy = np.asarray(start_xy, float) + np.vstack(
            [[0.0, 0.0], np.cumsum(np.stack([np.cos(mid) * ds, np.sin(mid) * ds], 1), axis=0)])
        return Path(xy, yaw, s)

    @staticmethod
    def from_waypoints(waypoints) -> "Path":
        """Straight segments through waypoints (pedestrians); heading is each segment's direction."""
        pts = np.asarray(waypoints, float)
        seg = np.diff(pts, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        s_knots = np.concatenate([[0.0], np.cumsum(seg_len)])
        s = np.linspace(0.0, s_knots[-1], max(2, int(np.ceil(s_knots[-1] / PATH_STEP_M)) + 1))
        xy = np.stack([np.interp(s, s_knots, pts[:, 0]), np.interp(s, s_knots, pts[:, 1])], 1)
        seg_yaw = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        idx = np.clip(np.searchsorted(s_knots, s, side="right") - 1, 0, len(seg) - 1)
        return Path(xy, seg_yaw[idx], s)

    @staticmethod
    def straight(start_xy, yaw_rad: float, length_m: float) -> "Path":
        return Path.from_curvature(start_xy, yaw_rad, Piecewise.constant(0.0), length_m)

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def at(self, s_m):
        """(x, y, yaw) at arc lengths s_m (clamped to the path)."""
        return (np.interp(s_m, self.s_m, self.xy[:, 0]), np.interp(s_m, self.s_m, self.xy[:, 1]),
                np.interp(s_m, self.s_m, self.yaw_rad))

    def offset(self, left_m: float) -> "Path":
        """The parallel path `left_m` to the left (negative: right), re-measured."""
        normal = np.stack([-np.sin(self.yaw_rad), np.cos(self.yaw_rad)], 1)
        xy = self.xy + left_m * normal
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
        return Path(xy, self.yaw_rad.copy(), s)

    def reversed(self) -> "Path":
        return Path(self.xy[::-1].copy(), self.yaw_rad[::-1] + np.pi, self.s_m[-1] - self.s_m[::-1])


@dataclass(frozen=True)
class Motion:
    """A path travelled from `s0_m` with `speed_mps(t)`; `duration_s` bounds the integration."""
    path: Path
    speed_mps: Piecewise
    s0_m: float = 0.0
    duration_s: float = 25.0

    def __post_init__(self):
        t = np.arange(0.0, self.duration_s + TIME_STEP_S / 2, TIME_STEP_S)
        v = self.speed_mps(t)
        s = self.s0_m + np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * TIME_STEP_S)])
        if s[-1] > self.path.length_m + 1e-6:
            raise ValueError(f"motion runs off its path: {s[-1]:.1f} m of {self.path.length_m:.1f} m")
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_s", s)
        object.__setattr__(self, "_static", bool(np.all(np.asarray(self.speed_mps.y) == 0.0)))
        object.__setattr__(self, "_rest", self.path.at(self.s0_m))

    @staticmethod
    def parked(xy, yaw_rad: float) -> "Motion":
        return Motion(Path.straight(xy, yaw_rad, 0.1), Piecewise.constant(0.0))

    def distance_m(self, t_s):
        """Arc length along the path at scene time t_s (s)."""
        return np.interp(t_s, self._t, self._s)

    def pose(self, t_s):
        """(x, y, yaw) in the scene frame at scene time t_s."""
        if self._static and np.ndim(t_s) == 0:
            return self._rest
        return self.path.at(self.distance_m(t_s))

    def is_static(self) -> bool:
        return self._static


def lane_change(s_start_m: float, length_m: float, shift_left_m: float) -> Piecewise:
    """Curvature of an S-shaped lane change over `length_m` that ends `shift_left_m` to the side.

    Two triangular curvature pulses of opposite sign; the lateral shift is linear in their peak
    for small angles, so one trial integration gives the peak and a second corrects it.
    """
    def profile(peak: float) -> Piecewise:
        q = length_m / 4
        return Piecewise((s_start_m, s_start_m + q, s_start_m + 2 * q, s_start_m + 3 * q, s_start_m + length_m),
                         (0.0, peak, 0.0, -peak, 0.0))

    def shift(peak: float) -> float:
        end = s_start_m + length_m + 1.0
        return float(Path.from_curvature((0.0, 0.0), 0.0, profile(peak), end).xy[-1, 1])

    peak = 1e-3 * shift_left_m / shift(1e-3)
    peak *= shift_left_m / shift(peak)
    return profile(peak)


def turn(s_start_m: float, angle_rad: float, radius_m: float, ramp_m: float = 4.0) -> Piecewise:
    """Curvature of a turn through `angle_rad` (left positive) at `radius_m` with linear transitions."""
    k = np.sign(angle_rad) / radius_m
    arc_m = abs(angle_rad) / abs(k) - ramp_m  # each ramp turns half as much as an arc of its length
    if arc_m < 0:
        raise ValueError(f"a {radius_m} m radius cannot turn {angle_rad:.2f} rad with {ramp_m} m ramps")
    s = (s_start_m, s_start_m + ramp_m, s_start_m + ramp_m + arc_m, s_start_m + 2 * ramp_m + arc_m)
    return Piecewise(s, (0.0, k, k, 0.0))
