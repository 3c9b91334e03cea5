"""NAVSIM's PDM score (PDMS) and extended PDM score (EPDMS) of a plan on a nuScenes keyframe, on arrays (a leaf).

The rules and thresholds are NAVSIM's (autonomousvision/navsim v2: `pdm_scorer.py`,
`pdm_comfort_metrics.py`, `pdm_scorer_utils.py`, `scene_aggregator.py`, `docs/metrics.md`), learnt
from its code and restated here; nuPlan's map, agents and simulator are replaced by what a nuScenes
keyframe has. Every term is evaluated at 10 Hz over 4 s (states t = 0, 0.1, ..., 4.0 s, 41 of them):

- Ego states. A plan of (speed, curvature) pairs is integrated at 10 Hz with both rates linear in
  time between the logged speed and curvature at t = 0 and each pair at the end of its 0.5 s step
  (NAVSIM tracks the plan's poses with an LQR controller and a bicycle model; we have no simulator,
  so the plan's own rates are the motion). A trajectory of points (the logged future, a plan given as
  points) is a cubic spline in time through t = 0, its velocity there the logged speed along +x
  (free at a scene's first keyframe, natural at the far end); the logged 1.5 s before t = 0 likewise.
  The footprint is nuScenes' ego, 4.084 m x 1.85 m, centred `center_ahead_m` ahead of the ego origin
  (the rear axle) as in `safety` (NAVSIM: the Pacifica's box about its rear axle). Accelerations are
  the body frame's at the rear axle (NAVSIM takes the longitudinal and lateral ones at the box centre).
- NC (multiplier, {0, 0.5, 1}): a footprint meeting an annotated box (`Agents`: every category,
  interpolated at 10 Hz along its instance, never extrapolated) is at fault when the ego is not
  stopped (over 0.05 m/s) and the box is stopped (a static object, or an agent at 0.05 m/s or
  less), or the ego's front edge meets it, or it is a lateral hit while the ego is across lanes or
  off the drivable area; an agent behind (over 150 degrees from the ego's heading, seen from its rear
  axle) hitting the ego is not. At fault with a vehicle, pedestrian, cyclist or animal: 0; with a
  static object (nuScenes' movable_object.* and static_object.*): 0.5. A box met without fault is
  not counted again. nuScenes boxes carry no velocity: an agent's is its interpolated motion
  between keyframes (a box annotated in one keyframe only: the devkit's velocity, 0 where unknown).
  Across lanes: corners in more than one of the map's lane and lane connector polygons, none holding
  all four (NAVSIM's lanes and lane connectors).
- DAC (multiplier): 0 when a footprint corner leaves the map's drivable area at some step.
- DDC (multiplier, {0, 0.5, 1}): the distance the footprint's centre covers outside the route's
  lanes (oncoming) over any 1 s window (NAVSIM's 11 samples), intersections excluded: under 2 m 1,
  under 6 m 0.5, else 0. nuScenes has no route: the route is what the logged ego drove (lanes and
  lane connectors it passed through from 1 s before to 8 s after, the road blocks it crossed, and the
  lanes beside those that run the same way), see `openemma.data.pdm_inputs`.
- TLC (multiplier): not computable on nuScenes (no traffic light states): always absent, never 1.
- EP (weight 5): progress of the footprint's centre along the route's centreline (the lanes' arc-line
  paths), over the larger of the plan's and the logged trajectory's progress, each times its own
  multipliers; 1 when that is 5 m or less. NAVSIM normalises by the PDM-Closed planner's progress;
  we use the logged trajectory's.
- TTC (weight 5): the footprint at each step, moved at its constant velocity 0, 0.3, 0.6, 0.9 s
  ahead, meeting an agent there: 0 when the agent is ahead (within 30 degrees of the heading), or the
  ego is across lanes, off the drivable area or in an intersection and the agent is not behind (the
  angle seen from the ego's rear axle at step t to the agent at t + j, as NAVSIM measures it); steps
  where the ego is under 5e-3 m/s are ignored, and so is an agent once met without fault.
- LK (weight 2): 0 when the footprint's centre is more than 0.5 m from the centreline for 2 s running
  (20 steps), steps in intersections skipped (road segments marked as intersections, and lane
  connectors).
- HC (weight 2): NAVSIM's six comfort bounds on the logged 1.5 s before t = 0 followed by the plan
  (Savitzky-Golay filtered as NAVSIM filters them): longitudinal acceleration in (-4.05, 2.40) m/s^2,
  |lateral acceleration| < 4.89 m/s^2, |jerk| < 8.37 and |longitudinal jerk| < 4.13 m/s^3, |yaw
  acceleration| < 1.93 rad/s^2, |yaw rate| < 0.95 rad/s. Without history (a scene's first keyframe)
  the plan alone, as NAVSIM's v1 comfort.
- EC (weight 2, `extended_comfort`): between consecutive keyframes' plans of one run (its
  `PdmScores.states` passed as the next keyframe's `previous`), over the time
  both cover, the RMS of the differences of acceleration, jerk, yaw rate and yaw acceleration within
  0.7 m/s^2, 0.5 m/s^3, 0.1 rad/s and 0.1 rad/s^2. These are frame-free quantities, so the two plans
  need no common frame.

PDMS = NC x DAC x (5 TTC + 5 EP + 2 HC) / 12 (NAVSIM v1 weighed comfort on the plan alone; this is
HC). EPDMS = NC x DAC x DDC x (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16, TLC left out; without EC
(no previous plan) the weighted part is over 14, as NAVSIM's per-frame score before EC is added.
Human filter (NAVSIM v2): a term on which the logged trajectory itself scores 0 is 1 for the plan (not
EP: NAVSIM scores the human alone, so its progress is its own norm and never 0).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property, lru_cache

import numpy as np
import shapely
from scipy.spatial import cKDTree
from scipy.signal import savgol_filter

from openemma.kinematics import integrate
from openemma.safety import DISC_OFFSET_M, EGO_LENGTH_M, EGO_WIDTH_M, DrivableArea, Rectangles

DT_S = 0.1
HORIZON_S = 4.0
HISTORY_S = 1.5  # NAVSIM's four history frames at 2 Hz
PLAN_STEP_S = 0.5

# NAVSIM's thresholds
COLLISION_STOPPED_MPS = 5e-2  # an ego or agent this slow is stopped (at-fault rules)
TTC_STOPPED_MPS = 5e-3  # an ego this slow sets no TTC
TTC_LOOKAHEAD_STEPS = (0, 3, 6, 9)  # 0, 0.3, 0.6, 0.9 s at 10 Hz
AHEAD_DEG, BEHIND_DEG = 30.0, 150.0
PROGRESS_MIN_M = 5.0
LK_DEVIATION_M, LK_WINDOW_S = 0.5, 2.0
DDC_WINDOW_S, DDC_COMPLY_M, DDC_VIOLATE_M = 1.0, 2.0, 6.0
STATIC_OBJECT_NC = 0.5
COMFORT_BOUNDS = {  # name -> (lower, upper), both exclusive
    "lon_acceleration": (-4.05, 2.40), "lat_acceleration": (-4.89, 4.89), "jerk": (-8.37, 8.37),
    "lon_jerk": (-4.13, 4.13), "yaw_acceleration": (-1.93, 1.93), "yaw_rate": (-0.95, 0.95)}
EC_LIMITS = {"acceleration": 0.7, "jerk": 0.5, "yaw_rate": 0.1, "yaw_acceleration": 0.1}  # RMS, inclusive
WEIGHTS = {"EP": 5.0, "TTC": 5.0, "LK": 2.0, "HC": 2.0, "EC": 2.0}
PDMS_WEIGHTS = {"TTC": 5.0, "EP": 5.0, "HC": 2.0}
TERMS = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC")
TLC_ABSENT = "nuScenes has no traffic light states"
MANY_POLYGONS = 12  # more lanes than this near a trajectory: found point by point in the tree
HEADING_HELD_MPS = 0.05  # slower than this, a trajectory of points keeps its previous heading


# --------------------------------------------------------------------------- ego states
@dataclass(frozen=True)
class EgoStates:
    """The ego at 10 Hz: origin (rear axle) positions and headings in the keyframe's ego frame, speed and
    the body-frame accelerations; the footprint is centred `center_ahead_m` ahead of the origin."""
    t_s: np.ndarray  # (n,) seconds after the keyframe, DT_S apart
    xy: np.ndarray  # (n, 2) m
    heading: np.ndarray  # (n,) rad
    speed_mps: np.ndarray
    accel_lon_mps2: np.ndarray
    accel_lat_mps2: np.ndarray
    center_ahead_m: float = 0.0
    timestamp_us: int = 0  # the keyframe's time (t = 0), to align consecutive plans

    def __len__(self) -> int:
        return len(self.t_s)

    def head(self, n: int) -> EgoStates:
        """The first n states (itself where it has no more: its arrays are never written)."""
        if n >= len(self):
            return self
        return replace(self, **{k: getattr(self, k)[:n] for k in _STATE_ARRAYS})

    def tail(self, start: int) -> EgoStates:
        return replace(self, **{k: getattr(self, k)[start:] for k in _STATE_ARRAYS})

    @cached_property
    def _forward(self) -> np.ndarray:
        return np.stack([np.cos(self.heading), np.sin(self.heading)], 1)

    @cached_property
    def center_xy(self) -> np.ndarray:
        return self.xy + self.center_ahead_m * self._forward

    @cached_property
    def velocity_xy(self) -> np.ndarray:
        return self.speed_mps[:, None] * self._forward

    def footprints(self) -> Rectangles:
        return self._footprints

    @cached_property
    def _projection(self):
        return _projection(self)

    @cached_property
    def _footprints(self) -> Rectangles:
        return Rectangles(self.center_xy, self.heading, np.broadcast_to([EGO_LENGTH_M, EGO_WIDTH_M], (len(self), 2)))

    @classmethod
    def from_pairs(cls, pairs, speed0_mps: float | None, curvature0_per_m: float | None, center_ahead_m: float = 0.0,
                   horizon_s: float = HORIZON_S, step_s: float = PLAN_STEP_S, timestamp_us: int = 0) -> EgoStates:
        """A plan's (speed, curvature) pairs, one per `step_s`, integrated at 10 Hz (both rates linear in
        time from t = 0's values to each pair at the end of its step), up to `horizon_s` or the plan's end.
        t = 0's values unknown (None: a scene's first keyframe): the first pair's."""
        p = np.asarray(pairs, dtype=float).reshape(-1, 2)
        if speed0_mps is None or curvature0_per_m is None:
            speed0_mps, curvature0_per_m = (float(p[0, 0]), float(p[0, 1])) if len(p) else (0.0, 0.0)
        end_s = min(horizon_s, len(p) * step_s)
        t = time_grid(0.0, end_s)
        knots = np.arange(len(p) + 1) * step_s
        v = np.interp(t, knots, np.concatenate(([speed0_mps], p[:, 0])))
        k = np.interp(t, knots, np.concatenate(([curvature0_per_m], p[:, 1])))
        yaw_rate = k * v
        heading = np.concatenate(([0.0], np.cumsum((yaw_rate[1:] + yaw_rate[:-1]) * DT_S / 2)))
        # kinematics' trapezoid turns and moves with the same rule, from these t = 0 rates
        xy = np.vstack([[0.0, 0.0], integrate(v[1:], k[1:], DT_S, "trapezoid", speed0_mps=v[0], curvature0_per_m=k[0])])
        accel = _gradient(v, DT_S) if len(t) > 1 else np.zeros(1)
        return cls(t, xy, heading, v, accel, v * yaw_rate, center_ahead_m, timestamp_us)

    @classmethod
    def from_xy(cls, xy, t_s, speed0_mps: float | None, center_ahead_m: float = 0.0, horizon_s: float = HORIZON_S,
                timestamp_us: int = 0) -> EgoStates:
        """Points at times `t_s` (> 0) after the keyframe, as a cubic spline in time through the origin
        (velocity there: `speed0_mps` along +x; None, unknown: free), sampled at 10 Hz up to `horizon_s`
        or the step nearest the last point."""
        xy, t_s = np.asarray(xy, dtype=float).reshape(-1, 2), np.asarray(t_s, dtype=float).reshape(-1)
        keep = t_s > 0
        xy, t_s = xy[keep], t_s[keep]
        if not len(t_s):
            return cls.from_pairs(np.zeros((0, 2)), speed0_mps or 0.0, 0.0, center_ahead_m, 0.0,
                                  timestamp_us=timestamp_us)
        # a last point a few ms short of a step still reaches it (keyframes are 0.5 s apart, give or take ms)
        t = time_grid(0.0, min(horizon_s, float(t_s[-1]) + DT_S / 2))
        v0 = None if speed0_mps is None else [speed0_mps, 0.0]
        return cls._of_spline(np.concatenate(([0.0], t_s)), np.vstack([[0.0, 0.0], xy]), v0, None, t, center_ahead_m,
                              timestamp_us)

    @classmethod
    def history(cls, past_xy, past_t_s, speed0_mps: float, center_ahead_m: float = 0.0,
                history_s: float = HISTORY_S) -> EgoStates | None:
        """The logged ego before the keyframe (points oldest first, ending at the origin at t = 0) at 10 Hz
        from `history_s` before it to one step before t = 0; None without a past keyframe."""
        xy, t_s = np.asarray(past_xy, dtype=float).reshape(-1, 2), np.asarray(past_t_s, dtype=float).reshape(-1)
        if len(t_s) < 2:
            return None
        start = max(-history_s, float(t_s[0]))
        t = -time_grid(0.0, -start)[::-1][:-1]  # ..., -0.2, -0.1
        if not len(t):
            return None
        v0 = None if speed0_mps is None else [speed0_mps, 0.0]
        return cls._of_spline(t_s, xy, None, v0, t, center_ahead_m, 0)

    @classmethod
    def from_xy_many(cls, items: list[tuple], horizon_s: float = HORIZON_S) -> list[EgoStates]:
        """`from_xy(xy, t_s, speed0_mps, center_ahead_m, timestamp_us=...)` of each item: the splines with
        as many knots, steps and fixed ends solved together (the same values, for less)."""
        out: list[EgoStates | None] = [None] * len(items)
        jobs = []  # (item, knots_s, knots_xy, v_first, v_last, t, center_ahead_m, timestamp_us)
        for r, (xy, t_s, speed0_mps, center_ahead_m, timestamp_us) in enumerate(items):
            xy, t_s = np.asarray(xy, dtype=float).reshape(-1, 2), np.asarray(t_s, dtype=float).reshape(-1)
            keep = t_s > 0
            xy, t_s = xy[keep], t_s[keep]
            if not len(t_s):
                out[r] = cls.from_xy(xy, t_s, speed0_mps, center_ahead_m, horizon_s, timestamp_us)
                continue
            t = time_grid(0.0, min(horizon_s, float(t_s[-1]) + DT_S / 2))
            v0 = None if speed0_mps is None else [speed0_mps, 0.0]
            jobs.append((r, np.concatenate(([0.0], t_s)), np.vstack([[0.0, 0.0], xy]), v0, None, t, center_ahead_m,
                         timestamp_us))
        cls._of_splines(jobs, out)
        return out

    @classmethod
    def history_many(cls, items: list[tuple], history_s: float = HISTORY_S) -> list[EgoStates | None]:
        """`history(past_xy, past_t_s, speed0_mps, center_ahead_m)` of each item, solved together as
        `from_xy_many`."""
        out: list[EgoStates | None] = [None] * len(items)
        jobs = []
        for r, (past_xy, past_t_s, speed0_mps, center_ahead_m) in enumerate(items):
            xy, t_s = np.asarray(past_xy, dtype=float).reshape(-1, 2), np.asarray(past_t_s, dtype=float).reshape(-1)
            if len(t_s) < 2:
                continue
            start = max(-history_s, float(t_s[0]))
            t = -time_grid(0.0, -start)[::-1][:-1]  # ..., -0.2, -0.1
            if not len(t):
                continue
            v0 = None if speed0_mps is None else [speed0_mps, 0.0]
            jobs.append((r, t_s, xy, None, v0, t, center_ahead_m, 0))
        cls._of_splines(jobs, out)
        return out

    @classmethod
    def _of_splines(cls, jobs: list[tuple], out: list) -> None:
        """`_of_spline` of each job (item, knots_s, knots_xy, v_first, v_last, t, center_ahead_m,
        timestamp_us) into out[item]: those alike in knots, steps and fixed ends as one batch, every
        operation elementwise or along one spline (so each is what `_of_spline` gives it alone)."""
        groups: dict[tuple, list[tuple]] = {}
        for job in jobs:
            _, knots_s, _, v_first, v_last, t, _, _ = job
            groups.setdefault((len(knots_s), v_first is None, v_last is None, t.tobytes()), []).append(job)
        for batch in groups.values():
            t = batch[0][5]
            v_first = None if batch[0][3] is None else np.array([j[3] for j in batch], dtype=float)
            v_last = None if batch[0][4] is None else np.array([j[4] for j in batch], dtype=float)
            p, v, a = _cubic_splines(np.stack([j[1] for j in batch]), np.stack([j[2] for j in batch]), t,
                                     v_first, v_last)
            speed = np.hypot(v[..., 0], v[..., 1])
            moving = speed >= HEADING_HELD_MPS
            raw = np.where(moving, np.arctan2(v[..., 1], v[..., 0]), 0.0)
            held = np.maximum.accumulate(np.where(moving, np.arange(len(t)), -1), axis=1)
            heading = np.where(held >= 0, np.take_along_axis(raw, np.maximum(held, 0), 1), 0.0)
            c, s = np.cos(heading), np.sin(heading)
            lon, lat = a[..., 0] * c + a[..., 1] * s, a[..., 1] * c - a[..., 0] * s
            unwrapped = np.unwrap(heading, axis=1)
            for b, job in enumerate(batch):
                out[job[0]] = cls(t, p[b], unwrapped[b], speed[b], lon[b], lat[b], job[6], job[7])

    @classmethod
    def _of_spline(cls, knots_s, knots_xy, v_first, v_last, t: np.ndarray, center_ahead_m: float,
                   timestamp_us: int) -> EgoStates:
        p, v, a = cubic_spline(knots_s, knots_xy, t, v_first, v_last)
        speed = np.hypot(v[:, 0], v[:, 1])
        moving = speed >= HEADING_HELD_MPS
        raw = np.where(moving, np.arctan2(v[:, 1], v[:, 0]), 0.0)
        held = np.maximum.accumulate(np.where(moving, np.arange(len(t)), -1))
        heading = np.where(held >= 0, raw[np.maximum(held, 0)], 0.0)
        c, s = np.cos(heading), np.sin(heading)
        return cls(t, p, np.unwrap(heading), speed, a[:, 0] * c + a[:, 1] * s, a[:, 1] * c - a[:, 0] * s,
                   center_ahead_m, timestamp_us)


_STATE_ARRAYS = ("t_s", "xy", "heading", "speed_mps", "accel_lon_mps2", "accel_lat_mps2")


def _gradient(f: np.ndarray, dx: float) -> np.ndarray:
    """`np.gradient(f, dx)` of a series of two or more samples (the same operations: central differences
    inside, one-sided at the ends), without its generic setup, which costs more than the sums here."""
    out = np.empty_like(f)
    out[1:-1] = (f[2:] - f[:-2]) / (2. * dx)
    out[0] = (f[1] - f[0]) / dx
    out[-1] = (f[-1] - f[-2]) / dx
    return out


def run_starts(counts) -> np.ndarray:
    """Where each of consecutive runs of these lengths starts: 0, counts[0], counts[0] + counts[1], ..."""
    ends = np.cumsum(counts)
    return np.concatenate(([0], ends[:-1])).astype(ends.dtype, copy=False)


def time_grid(start_s: float, end_s: float) -> np.ndarray:
    """start, start + DT_S, ... up to end (inclusive, to within a millisecond)."""
    return start_s + DT_S * np.arange(int(math.floor((end_s - start_s) / DT_S + 1e-2)) + 1)


def _tridiagonal_solve(sub: np.ndarray, diag: np.ndarray, sup: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """The Thomas algorithm (a dozen knots: a loop beats a LAPACK call and its threads)."""
    n = len(diag)
    c, d = np.zeros(n), np.zeros_like(rhs)
    c[0], d[0] = sup[0] / diag[0], rhs[0] / diag[0]
    for i in range(1, n):
        m = diag[i] - sub[i] * c[i - 1]
        c[i] = sup[i] / m
        d[i] = (rhs[i] - sub[i] * d[i - 1]) / m
    for i in range(n - 2, -1, -1):
        d[i] -= c[i] * d[i + 1]
    return d


def cubic_spline(knots_s: np.ndarray, knots_xy: np.ndarray, t: np.ndarray, v_first=None, v_last=None):
    """Positions, velocities and accelerations at `t` of the cubic spline through (knots_s, knots_xy): the
    velocity fixed at an end where given (`v_first`, `v_last`), else natural there (no acceleration)."""
    h = np.diff(knots_s)
    n = len(knots_s)
    if n < 2:
        z = np.zeros((len(t), 2))
        return z + knots_xy[:1], z, z
    slope = np.diff(knots_xy, axis=0) / h[:, None]
    # the tridiagonal system for the second derivatives M at the knots: sub, diag, sup, rhs
    sub, diag, sup, rhs = np.zeros(n), np.ones(n), np.zeros(n), np.zeros((n, 2))
    sub[1:-1], diag[1:-1], sup[1:-1] = h[:-1], 2 * (h[:-1] + h[1:]), h[1:]
    rhs[1:-1] = 6 * (slope[1:] - slope[:-1])
    if v_first is not None:
        diag[0], sup[0], rhs[0] = 2 * h[0], h[0], 6 * (slope[0] - np.asarray(v_first, dtype=float))
    if v_last is not None:
        sub[-1], diag[-1], rhs[-1] = h[-1], 2 * h[-1], 6 * (np.asarray(v_last, dtype=float) - slope[-1])
    M = _tridiagonal_solve(sub, diag, sup, rhs)
    k = np.clip(np.searchsorted(knots_s, t, side="right") - 1, 0, n - 2)
    hk = h[k][:, None]
    u, w = (knots_s[k + 1][:, None] - t[:, None]), (t[:, None] - knots_s[k][:, None])  # to the right / left knot
    c0 = knots_xy[k] / hk - M[k] * hk / 6
    c1 = knots_xy[k + 1] / hk - M[k + 1] * hk / 6
    p = M[k] * u ** 3 / (6 * hk) + M[k + 1] * w ** 3 / (6 * hk) + c0 * u + c1 * w
    v = -M[k] * u ** 2 / (2 * hk) + M[k + 1] * w ** 2 / (2 * hk) - c0 + c1
    a = (M[k] * u + M[k + 1] * w) / hk
    return p, v, a


def _cubic_splines(knots_s: np.ndarray, knots_xy: np.ndarray, t: np.ndarray, v_first=None, v_last=None):
    """`cubic_spline` of B splines at once: knots_s (B, n), knots_xy (B, n, 2), the same times t (m,),
    v_first / v_last (B, 2) or None; (B, m, 2) positions, velocities and accelerations, each spline's
    the values `cubic_spline` gives it (the same operations, element by element)."""
    B, n = knots_s.shape
    h = np.diff(knots_s, axis=1)
    if n < 2:
        z = np.zeros((B, len(t), 2))
        return z + knots_xy[:, :1], z, z
    slope = np.diff(knots_xy, axis=1) / h[:, :, None]
    sub, diag, sup, rhs = np.zeros((B, n)), np.ones((B, n)), np.zeros((B, n)), np.zeros((B, n, 2))
    sub[:, 1:-1], diag[:, 1:-1], sup[:, 1:-1] = h[:, :-1], 2 * (h[:, :-1] + h[:, 1:]), h[:, 1:]
    rhs[:, 1:-1] = 6 * (slope[:, 1:] - slope[:, :-1])
    if v_first is not None:
        diag[:, 0], sup[:, 0], rhs[:, 0] = 2 * h[:, 0], h[:, 0], 6 * (slope[:, 0] - v_first)
    if v_last is not None:
        sub[:, -1], diag[:, -1], rhs[:, -1] = h[:, -1], 2 * h[:, -1], 6 * (v_last - slope[:, -1])
    # the Thomas algorithm of `_tridiagonal_solve`, on every spline at once
    c, M = np.zeros((B, n)), np.zeros_like(rhs)
    c[:, 0], M[:, 0] = sup[:, 0] / diag[:, 0], rhs[:, 0] / diag[:, 0, None]
    for i in range(1, n):
        m = diag[:, i] - sub[:, i] * c[:, i - 1]
        c[:, i] = sup[:, i] / m
        M[:, i] = (rhs[:, i] - sub[:, i, None] * M[:, i - 1]) / m[:, None]
    for i in range(n - 2, -1, -1):
        M[:, i] -= c[:, i, None] * M[:, i + 1]
    k = np.clip((knots_s[:, None, :] <= t[None, :, None]).sum(2) - 1, 0, n - 2)  # searchsorted, side="right"
    hk = np.take_along_axis(h, k, 1)[..., None]
    u = (np.take_along_axis(knots_s, k + 1, 1) - t)[..., None]  # to the right knot
    w = (t - np.take_along_axis(knots_s, k, 1))[..., None]  # to the left knot
    x_k, x_k1 = np.take_along_axis(knots_xy, k[..., None], 1), np.take_along_axis(knots_xy, k[..., None] + 1, 1)
    M_k, M_k1 = np.take_along_axis(M, k[..., None], 1), np.take_along_axis(M, k[..., None] + 1, 1)
    c0 = x_k / hk - M_k * hk / 6
    c1 = x_k1 / hk - M_k1 * hk / 6
    p = M_k * u ** 3 / (6 * hk) + M_k1 * w ** 3 / (6 * hk) + c0 * u + c1 * w
    v = -M_k * u ** 2 / (2 * hk) + M_k1 * w ** 2 / (2 * hk) - c0 + c1
    a = (M_k * u + M_k1 * w) / hk
    return p, v, a


# --------------------------------------------------------------------------- agents and map
@dataclass(frozen=True)
class Agents:
    """Annotated boxes at 10 Hz steps (step 0 = the keyframe) in the keyframe's ego frame, by track."""
    step: np.ndarray  # (n,) ascending
    rectangles: Rectangles
    track: np.ndarray  # (n,) index into `tokens`
    speed_mps: np.ndarray  # (n,)
    is_agent: np.ndarray  # (n,) vehicle, pedestrian, cyclist or animal; else a static object
    tokens: Sequence  # instance token of each track (str, or bytes as the index keeps them: decoded when reported)
    n_steps: int  # steps known: 0 .. n_steps - 1

    def token(self, track: int) -> str:
        t = self.tokens[track]
        return t.decode() if isinstance(t, bytes) else str(t)


@dataclass(frozen=True)
class LaneMap:
    """What the terms need of the map, in world coordinates; `world_from_ego` places the keyframe's ego frame."""
    world_from_ego: np.ndarray  # 3x3, 2-D homogeneous
    drivable: DrivableArea
    lane_tree: shapely.STRtree  # of the location's lanes and lane connectors (polygons)
    on_route: np.ndarray  # (m,) bool per polygon of the tree: the route's lanes (DDC)
    route_area: shapely.Geometry  # more on-route area (the road blocks crossed), possibly empty
    intersections: shapely.Geometry  # prepared
    centreline: np.ndarray | None  # (k, 2) the route's centreline, a polyline (EP, LK); None where it has none

    def to_world(self, xy: np.ndarray) -> np.ndarray:
        return xy @ self.world_from_ego[:2, :2].T + self.world_from_ego[:2, 2]

    @cached_property
    def centreline_tree(self) -> cKDTree:
        return cKDTree(self.centreline)

    @cached_property
    def centreline_arc_m(self) -> np.ndarray:
        """The arc length at each vertex of the centreline."""
        return _arc_lengths(self.centreline)


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Term:
    """One sub-score of a plan: its value (None: not computable, `why_absent` says why) and, for a
    failing value, what set it: the 10 Hz step and time, the agent (instance token), a detail, and where,
    for drawing it (`openemma.render.violations`): the footprint, the agent's box, the stretch."""
    value: float | None
    why_absent: str = ""
    step: int | None = None
    t_s: float | None = None
    agent_token: str | None = None
    detail: str = ""
    human: float | None = None  # the logged trajectory's own value
    filtered: bool = False  # the human filter set it to 1
    # where it happened, for drawing (the keyframe's ego frame, metres, radians; no score reads these):
    ego_box: tuple[float, ...] | None = None  # the failing footprint: centre x, y, yaw, length, width (TTC: projected)
    agent_box: tuple[float, ...] | None = None  # the agent then: centre x, y, yaw, length, width
    stretch: tuple[int, int] | None = None  # first and last 10 Hz step of the stretch that failed (LK, DDC)
    path_xy: tuple[tuple[float, float], ...] | None = None  # the footprint centre over that stretch

    def but(self, **changes) -> Term:
        """`dataclasses.replace(self, **changes)` for fields that need no checks (9 terms a plan: its
        generic path costs more than the rest of a plan's aggregation)."""
        new = object.__new__(Term)
        new.__dict__.update(self.__dict__, **changes)
        return new

    def to_json(self) -> dict:
        out = {k: getattr(self, k) for k in ("value", "why_absent", "step", "t_s", "agent_token", "detail",
                                             "human", "filtered")}
        for k in ("ego_box", "agent_box", "stretch", "path_xy"):
            v = getattr(self, k)
            out[k] = None if v is None else [list(p) for p in v] if k == "path_xy" else list(v)
        return out


def _mm(values) -> tuple[float, ...]:
    """Floats rounded to the millimetre (milliradian), as a record stores a place."""
    return tuple(round(float(v), 3) for v in values)


def _box(r: Rectangles, row: int) -> tuple[float, ...]:
    """One rectangle as a record stores it: centre x, y, yaw, length, width."""
    return _mm((*r.center_xy[row], r.yaw[row], *r.length_width[row]))


def _ego_box(fp: Rectangles, row: int) -> tuple[float, ...]:
    return _box(fp, row)


def _agent_box(agents: Agents, row: int) -> tuple[float, ...]:
    return _box(agents.rectangles, row)


def _path(states: EgoStates, first: int, last: int) -> tuple[tuple[float, float], ...]:
    return tuple(_mm(p) for p in states.center_xy[first:last + 1])


def _absent(why: str) -> Term:
    return Term(None, why)


@dataclass(frozen=True)
class PdmScores:
    """The sub-scores of one plan on one keyframe, its PDMS and EPDMS (None where a term they need is
    absent), the terms left out of EPDMS, and which terms the human filter set to 1."""
    terms: dict[str, Term]
    pdms: float | None
    epdms: float | None
    left_out: tuple[str, ...]  # terms EPDMS is taken without (TLC always; EC without a previous plan)
    human_filtered: tuple[str, ...]
    horizon_s: float
    states: EgoStates | None = field(default=None, repr=False, compare=False)  # for the next keyframe's EC

    def __getitem__(self, name: str) -> Term:
        return self.terms[name]

    def to_json(self) -> dict:
        return {"terms": {k: t.to_json() for k, t in self.terms.items()}, "pdms": self.pdms, "epdms": self.epdms,
                "left_out": list(self.left_out), "human_filtered": list(self.human_filtered),
                "horizon_s": self.horizon_s}


def absent_scores(why: str, states: EgoStates | None = None) -> PdmScores:
    """Every term absent for one reason (a plan that cannot be scored)."""
    terms = {k: _absent(TLC_ABSENT if k == "TLC" else why) for k in TERMS}
    return PdmScores(terms, None, None, ("TLC", "EC"), (), 0.0, states)


def aggregate(values: dict[str, float | None]) -> tuple[float | None, float | None, tuple[str, ...]]:
    """(PDMS, EPDMS, terms EPDMS leaves out) from sub-score values (None: absent). PDMS needs NC, DAC,
    TTC, EP, HC; EPDMS also DDC and LK, and takes EC when present (else weighs the rest over 14)."""
    v = values
    pdms = None
    if all(v.get(k) is not None for k in ("NC", "DAC", *PDMS_WEIGHTS)):
        pdms = v["NC"] * v["DAC"] * sum(w * v[k] for k, w in PDMS_WEIGHTS.items()) / sum(PDMS_WEIGHTS.values())
    left_out = tuple(k for k in ("TLC", "EC") if v.get(k) is None)
    epdms = None
    if all(v.get(k) is not None for k in ("NC", "DAC", "DDC", "EP", "TTC", "LK", "HC")):
        weights = {k: w for k, w in WEIGHTS.items() if v.get(k) is not None}
        multiplier = v["NC"] * v["DAC"] * v["DDC"] * (v["TLC"] if v.get("TLC") is not None else 1.0)
        epdms = multiplier * sum(w * v[k] for k, w in weights.items()) / sum(weights.values())
    return pdms, epdms, left_out


# --------------------------------------------------------------------------- comfort
@lru_cache(maxsize=256)
def _savgol_matrix(n: int, window: int, poly: int, deriv: int) -> np.ndarray:
    """scipy's Savitzky-Golay filter (its default edge handling) of a length-n series as an (n, n)
    matrix: the filter is linear, so filtering many series is one product."""
    window = min(window, n)
    if poly >= window:
        raise ValueError(f"a comfort series of {n} samples is too short to filter")
    return savgol_filter(np.eye(n), window, poly, deriv=deriv, delta=DT_S, axis=0)


def _filt(series: np.ndarray, window: int, poly: int, deriv: int = 0) -> np.ndarray:
    """(b, n) series filtered along time, rounded to 8 decimals as NAVSIM rounds them."""
    return np.round(series @ _savgol_matrix(series.shape[1], window, poly, deriv).T, 8)


def comfort_series(lon: np.ndarray, lat: np.ndarray, heading: np.ndarray) -> dict[str, np.ndarray]:
    """NAVSIM's comfort quantities of (b, n) series of body accelerations and headings at 10 Hz."""
    lon_f, lat_f = _filt(lon, 8, 2), _filt(lat, 8, 2)
    magnitude = _filt(np.hypot(lon, lat), 8, 2)
    return {"lon_acceleration": lon_f, "lat_acceleration": lat_f, "acceleration": magnitude,
            "jerk": _filt(magnitude, 15, 2, 1), "lon_jerk": _filt(lon_f, 15, 2, 1),
            "yaw_rate": _filt(heading, 5, 2, 1), "yaw_acceleration": _filt(heading, 5, 3, 2),
            "ec_yaw_acceleration": _filt(heading, 5, 2, 2)}


def history_comfort(states: list[EgoStates], history: EgoStates | None) -> list[Term]:
    """HC of each trajectory, with the logged history before it: 0 with every comfort bound broken (its
    name, value and first time; the earliest sets the step), or 1."""
    return _history_comfort_many([(s, history) for s in states])


def _history_comfort_many(pairs: list[tuple[EgoStates, EgoStates | None]]) -> list[Term]:
    """`history_comfort` of (trajectory, its history) pairs: those of one length filtered in one product."""
    out: list[Term | None] = [None] * len(pairs)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, (s, h) in enumerate(pairs):
        groups.setdefault((0 if h is None else len(h), len(s)), []).append(i)
    for rows in groups.values():
        parts = [pairs[rows[0]][1]] if pairs[rows[0]][1] is not None else []
        t = np.concatenate([p.t_s for p in parts] + [pairs[rows[0]][0].t_s])
        if len(t) < 4:
            for i in rows:
                out[i] = _absent("the trajectory is too short to judge its comfort")
            continue
        # each row: its history (all or none of the group have one, of one length), then the trajectory
        series = comfort_series(*(np.concatenate(([np.stack([getattr(pairs[i][1], k) for i in rows])] if parts else [])
                                                 + [np.stack([getattr(pairs[i][0], k) for i in rows])], axis=1)
                                  for k in ("accel_lon_mps2", "accel_lat_mps2", "heading")))
        ok = {name: (series[name] > lo) & (series[name] < hi) for name, (lo, hi) in COMFORT_BOUNDS.items()}
        fine = np.logical_and.reduce(list(ok.values())).all(1)
        for row, i in enumerate(rows):
            if fine[row]:
                out[i] = Term(1.0)
                continue
            broken = []  # (time of the first violation, term, its value there)
            for name, good in ok.items():
                bad = np.flatnonzero(~good[row])
                if len(bad):
                    broken.append((float(t[bad[0]]), name, float(series[name][row][bad[0]])))
            broken.sort()
            out[i] = Term(0.0, step=int(round(broken[0][0] / DT_S)), t_s=round(broken[0][0], 3),
                          detail="; ".join(f"{name} {value:.2f} at {t_first:.1f} s" for t_first, name, value in broken))
    return out


def extended_comfort(previous: EgoStates, current: EgoStates) -> Term:
    """EC between the plans of two consecutive keyframes of one run (states from t = 0 of each), over the
    time both cover: 1 when the RMS differences of acceleration, jerk, yaw rate and yaw acceleration are
    all within EC_LIMITS."""
    return _extended_comfort_many([(previous, current)])[0]


_EC_SERIES = {"acceleration": "acceleration", "jerk": "jerk", "yaw_rate": "yaw_rate",
              "yaw_acceleration": "ec_yaw_acceleration"}


def _extended_comfort_many(pairs: list[tuple[EgoStates, EgoStates]]) -> list[Term]:
    """`extended_comfort` of (previous, current) pairs: those overlapping for as long filtered in one product."""
    out: list[Term | None] = [None] * len(pairs)
    groups: dict[tuple[int, int], list[int]] = {}
    for i, (previous, current) in enumerate(pairs):
        interval_s = (current.timestamp_us - previous.timestamp_us) * 1e-6
        if not 0 < interval_s < 0.55:  # NAVSIM's bound on consecutive frames
            out[i] = _absent(f"the previous plan is {interval_s:.2f} s earlier, not the keyframe before")
            continue
        shift = int(round(interval_s / DT_S))
        n = min(len(current) - shift, len(previous) - shift)
        if n < 4:
            out[i] = _absent("the two plans overlap for too short a time")
            continue
        groups.setdefault((shift, n), []).append(i)
    for (shift, n), rows in groups.items():
        a = [pairs[i][1].head(n) for i in rows]
        b = [pairs[i][0].tail(shift).head(n) for i in rows]
        series = comfort_series(*(np.stack([getattr(s, k) for s in a + b])
                                  for k in ("accel_lon_mps2", "accel_lat_mps2", "heading")))
        m = len(rows)
        for row, i in enumerate(rows):
            out[i] = Term(1.0)
            for name, key in _EC_SERIES.items():
                rms = float(np.sqrt(np.mean((series[key][row] - series[key][m + row]) ** 2)))
                if rms > EC_LIMITS[name]:
                    out[i] = Term(0.0, detail=f"{name} RMS difference {rms:.2f}")
                    break
    return out


# --------------------------------------------------------------------------- map terms
@dataclass(frozen=True)
class _Areas:
    """Per step of one trajectory, where its footprint is (NAVSIM's ego areas), in world coordinates.
    `multiple_lanes` None: not found yet (`across_lanes` finds it from the corners, on first asking: only
    NC's and TTC's hits read it, and most trajectories have none)."""
    off_road: np.ndarray  # (n,) a corner outside the drivable area
    multiple_lanes: np.ndarray | None  # (n,) corners in more than one lane and no lane holding all four
    oncoming: np.ndarray  # (n,) the centre in no on-route lane
    centre_in_intersection: np.ndarray
    rear_axle_in_intersection: np.ndarray
    centre_world: np.ndarray  # (n, 2)
    corners_world: np.ndarray | None = field(default=None, repr=False, compare=False)  # (n, 4, 2)
    lane_tree: shapely.STRtree | None = field(default=None, repr=False, compare=False)

    @cached_property
    def across_lanes(self) -> np.ndarray:
        """`multiple_lanes`, found here where the pass left it to be found."""
        if self.multiple_lanes is not None:
            return self.multiple_lanes
        return _multiple_lanes(self.lane_tree, self.corners_world)


def _multiple_lanes(tree: shapely.STRtree, corners_world: np.ndarray) -> np.ndarray:
    """Per footprint ((n, 4, 2) corners): corners in more than one of the tree's lanes, none holding all four
    (each footprint on its own: a point's lanes are the same whatever else is tested with it)."""
    n = len(corners_world)
    if not n:
        return np.zeros(0, dtype=bool)
    _, inside = points_in_polygons(tree, corners_world.reshape(-1, 2))
    corners_in = inside.reshape(n, 4, -1)
    return (corners_in.any(1).sum(1) > 1) & ~corners_in.all(1).any(1)


def points_in_polygons(tree: shapely.STRtree, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The tree's polygons near the points, and (points, those) whether each point is inside each
    (`contains_xy`, NAVSIM's test: a point on the edge is outside). Only the points in a polygon's
    bounding box are tested against it (a point outside it is outside the polygon), all pairs in one
    vectorised call."""
    if not len(xy):
        return np.zeros(0, int), np.zeros((0, 0), bool)
    candidates = tree.query(shapely.box(*xy.min(0), *xy.max(0)))
    point, column = _in_bounds(tree.geometries, candidates, xy)
    keep = shapely.contains_xy(tree.geometries[candidates[column]], xy[point, 0], xy[point, 1])  # `within`, faster
    point, column = point[keep], column[keep]
    if len(candidates) > MANY_POLYGONS:  # a long or winding stretch of a city: only the polygons holding a point
        candidates, column = np.unique(candidates[column], return_inverse=True)
    inside = np.zeros((len(xy), len(candidates)), dtype=bool)
    inside[point, column.reshape(-1)] = True
    return candidates, inside


def _in_bounds(geometries: np.ndarray, candidates: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point, column) pairs whose point lies in the bounding box (edges included) of the polygon
    geometries[candidates[column]], on arrays: no point geometries are made (thousands of objects per
    batch, and the garbage collector's passes they set off, cost more than the test itself)."""
    bounds = shapely.bounds(geometries[candidates]).reshape(-1, 4)  # min x, min y, max x, max y
    order = np.argsort(xy[:, 0], kind="stable")
    xs = xy[order, 0]
    lo, hi = np.searchsorted(xs, bounds[:, 0], side="left"), np.searchsorted(xs, bounds[:, 2], side="right")
    counts = np.maximum(hi - lo, 0)
    column = np.repeat(np.arange(len(candidates)), counts)
    point = order[np.repeat(lo - run_starts(counts), counts) + np.arange(counts.sum())]
    y = xy[point, 1]
    keep = (y >= bounds[column, 1]) & (y <= bounds[column, 3])
    return point[keep], column[keep]


def _areas(states: EgoStates, lanes: LaneMap) -> _Areas:
    return _areas_many([(states, lanes)])[0]


def _areas_many(pairs: list[tuple[EgoStates, LaneMap]], lazy_lanes: bool = False) -> list[_Areas]:
    """`_areas` of (trajectory, its keyframe's map) pairs: those on one location's map in one pass (each
    step is judged on its own). `lazy_lanes`: `multiple_lanes` left to be found trajectory by trajectory
    where asked (`_Areas.across_lanes`, the same values)."""
    out: list[_Areas | None] = [None] * len(pairs)
    groups: dict[tuple[int, int, int], list[int]] = {}
    for i, (_, lanes) in enumerate(pairs):
        groups.setdefault((id(lanes.drivable), id(lanes.lane_tree), id(lanes.intersections)), []).append(i)
    for rows in groups.values():
        for i, areas in zip(rows, _areas_one_map([pairs[i] for i in rows], lazy_lanes)):
            out[i] = areas
    return out


def _areas_one_map(pairs: list[tuple[EgoStates, LaneMap]], lazy_lanes: bool = False) -> list[_Areas]:
    """`_areas_many` of trajectories whose maps share the drivable area, lanes and intersections (their
    keyframes' frames and routes may differ)."""
    sizes = [len(s) for s, _ in pairs]
    n = sum(sizes)
    ends = np.cumsum(sizes)
    starts = ends - sizes
    fp = Rectangles.concatenate([s.footprints() for s, _ in pairs])
    along = DISC_OFFSET_M * np.stack([np.cos(fp.yaw), np.sin(fp.yaw)], 1)
    # each step's four corners, centre, rear axle and two disc centres (8 points), placed in the world by
    # its keyframe's frame: one product per frame (a keyframe's plan and logged trajectory share one)
    ego = np.concatenate([fp.corners(), fp.center_xy[:, None], np.concatenate([s.xy for s, _ in pairs])[:, None],
                          (fp.center_xy + along)[:, None], (fp.center_xy - along)[:, None]], axis=1)
    world = np.empty_like(ego)
    frames: dict[int, tuple[LaneMap, list[int]]] = {}
    for r, (_, lanes) in enumerate(pairs):
        frames.setdefault(id(lanes), (lanes, []))[1].append(r)
    for lanes, rows in frames.values():
        at = np.concatenate([np.arange(starts[r], ends[r]) for r in rows])
        world[at] = lanes.to_world(ego[at].reshape(-1, 2)).reshape(-1, 8, 2)
    corners, centre, axle, discs = world[:, :4], world[:, 4], world[:, 5], world[:, 6:]
    drivable, first = pairs[0][1].drivable, pairs[0][1]
    # the two discs covering a footprint in the drivable area's interior: all four corners are inside
    # (as in `safety.off_road_steps`); only the other footprints' corners are tested
    inside_discs = shapely.contains_xy(drivable.interior, discs[..., 0].ravel(), discs[..., 1].ravel())
    edge = np.flatnonzero(~inside_discs.reshape(n, 2).all(1))
    off = np.zeros(n, dtype=bool)
    if len(edge):
        c = corners[edge].reshape(-1, 2)
        off[edge] = ~shapely.intersects_xy(drivable.area, c[:, 0], c[:, 1]).reshape(-1, 4).all(1)
    in_x = shapely.contains_xy(first.intersections, np.concatenate([centre[:, 0], axle[:, 0]]),
                               np.concatenate([centre[:, 1], axle[:, 1]]))
    multiple = None if lazy_lanes else _multiple_lanes(first.lane_tree, corners)
    candidates, inside = points_in_polygons(first.lane_tree, centre)
    on_route = np.repeat(np.stack([lanes.on_route[candidates] for _, lanes in pairs]), sizes, axis=0)
    on = (inside & on_route).any(1)
    return [_Areas(off[lo:hi], None if multiple is None else multiple[lo:hi], ~on[lo:hi], in_x[lo:hi],
                   in_x[n + lo:n + hi], centre[lo:hi], corners[lo:hi], first.lane_tree)
            for lo, hi in zip(starts, ends)]


def drivable_area_compliance(areas: _Areas, states: EgoStates) -> Term:
    bad = np.flatnonzero(areas.off_road)
    if not len(bad):
        return Term(1.0)
    return Term(0.0, step=int(bad[0]), t_s=round(float(states.t_s[bad[0]]), 3),
                detail="a corner leaves the drivable area", ego_box=_ego_box(states.footprints(), int(bad[0])))


def driving_direction_compliance(areas: _Areas, states: EgoStates) -> Term:
    return _driving_direction_many([(areas, states)])[0]


def _driving_direction_many(pairs: list[tuple[_Areas, EgoStates]]) -> list[Term]:
    """DDC of each (areas, trajectory): trajectories of one length in one pass (each row on its own)."""
    out: list[Term | None] = [None] * len(pairs)
    groups: dict[int, list[int]] = {}
    for r, (areas, _) in enumerate(pairs):
        groups.setdefault(len(areas.centre_world), []).append(r)
    w = int(DDC_WINDOW_S / DT_S)
    for n, rows in groups.items():
        if n == 0:
            for r in rows:
                out[r] = Term(1.0)
            continue
        centre = np.stack([pairs[r][0].centre_world for r in rows])
        step_m = np.concatenate([np.zeros((len(rows), 1)), np.linalg.norm(np.diff(centre, axis=1), axis=2)], axis=1)
        step_m[np.stack([~pairs[r][0].oncoming | pairs[r][0].centre_in_intersection for r in rows])] = 0.0
        c = np.concatenate([np.zeros((len(rows), 1)), np.cumsum(step_m, axis=1)], axis=1)
        idx = np.arange(n)
        window_m = c[:, idx + 1] - c[:, np.maximum(0, idx - w)]  # NAVSIM sums steps t - w .. t
        worst_of = np.argmax(window_m, axis=1)
        worst_m = window_m[np.arange(len(rows)), worst_of]
        for r, worst, m in zip(rows, worst_of.tolist(), worst_m.tolist()):
            value = 1.0 if m < DDC_COMPLY_M else 0.5 if m < DDC_VIOLATE_M else 0.0
            if value == 1.0:
                out[r] = Term(1.0)
                continue
            states = pairs[r][1]
            first = max(0, worst - w)
            out[r] = Term(value, step=worst, t_s=round(float(states.t_s[worst]), 3),
                          detail=f"{m:.1f} m against the route's direction in 1 s", stretch=(first, worst),
                          path_xy=_path(states, first, worst))
    return out


def along_polyline(points: np.ndarray, line: np.ndarray, tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(distance to the polyline, arc length of the nearest point on it) of each point, as shapely's
    `distance` and `line_locate_point` give them, measured to the segments beside the point's 4 nearest
    vertices (`tree`: a KD-tree of the line's vertices): a centreline has a vertex every 0.5 m."""
    tree = tree if tree is not None else cKDTree(line)
    _, nearest = tree.query(points, k=min(4, len(line)))
    nearest = nearest.reshape(len(points), -1)
    seg = np.clip(np.concatenate([nearest - 1, nearest], axis=1), 0, len(line) - 2)  # (n, 8) segment indices
    return _nearest_on_segments(points, line, seg, _arc_lengths(line))


def _arc_lengths(line: np.ndarray) -> np.ndarray:
    return np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))))


def _nearest_on_segments(points: np.ndarray, line: np.ndarray, seg: np.ndarray, arc: np.ndarray):
    """`along_polyline` of each point against its candidate segments `seg` (n, 8) of `line` (whose vertices'
    arc lengths are `arc`): every point on its own, so that many polylines laid end to end are measured
    in one pass."""
    a, b = line[seg], line[seg + 1]
    ab = b - a
    length2 = np.maximum(np.einsum("nkj,nkj->nk", ab, ab), 1e-12)
    u = np.clip(np.einsum("nkj,nkj->nk", points[:, None] - a, ab) / length2, 0.0, 1.0)
    gap = np.linalg.norm(points[:, None] - (a + u[..., None] * ab), axis=-1)
    best = np.argmin(gap, 1)
    rows = np.arange(len(points))
    s_best = seg[rows, best]
    return gap[rows, best], arc[s_best] + u[rows, best] * np.sqrt(length2[rows, best])


def along_centrelines(parts: list[tuple[np.ndarray, LaneMap]]) -> list[tuple[np.ndarray, np.ndarray]]:
    """`along_polyline` of each (points, map) against the map's route centreline, in one pass: each map's
    nearest vertices from its own tree (one query for all the points on that map: a keyframe's plan and
    logged trajectory share one), then every point's segments on the centrelines laid end to end."""
    out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(parts)
    maps: dict[int, tuple[LaneMap, list[int]]] = {}
    for r, (points, lanes) in enumerate(parts):
        line = lanes.centreline
        if len(line) < 4 or not len(points):  # fewer than 4 vertices to look at: on its own
            out[r] = along_polyline(points, line, lanes.centreline_tree)
            continue
        maps.setdefault(id(lanes), (lanes, []))[1].append(r)
    if not maps:
        return out
    lines, segs, arcs, rows, offset = [], [], [], [], 0
    for lanes, mine in maps.values():
        line = lanes.centreline
        _, nearest = lanes.centreline_tree.query(np.concatenate([parts[r][0] for r in mine]), k=4)
        segs.append(np.clip(np.concatenate([nearest - 1, nearest], axis=1), 0, len(line) - 2) + offset)
        lines.append(line)
        arcs.append(lanes.centreline_arc_m)
        rows += mine
        offset += len(line)
    points = np.concatenate([parts[r][0] for r in rows])
    distance_m, arc_m = _nearest_on_segments(points, np.concatenate(lines), np.concatenate(segs), np.concatenate(arcs))
    ends = np.cumsum([len(parts[r][0]) for r in rows])
    for r, lo, hi in zip(rows, ends - [len(parts[r][0]) for r in rows], ends):
        out[r] = (distance_m[lo:hi], arc_m[lo:hi])
    return out


def lane_keeping(areas: _Areas, states: EgoStates, lanes: LaneMap, distance_m: np.ndarray | None = None) -> Term:
    """LK; `distance_m`, each step's distance to the centreline, where already measured."""
    if distance_m is None:
        distance_m = along_polyline(areas.centre_world, lanes.centreline, lanes.centreline_tree)[0]
    off = distance_m > LK_DEVIATION_M
    need = int(math.ceil(LK_WINDOW_S / DT_S - 1e-9))
    steps = np.flatnonzero(~areas.centre_in_intersection)  # NAVSIM skips these steps without ending the run
    o = off[steps]
    i = np.arange(len(o))
    run = i - np.maximum.accumulate(np.where(o, -1, i))  # off steps in a row, up to each kept step
    failed = np.flatnonzero(run >= need)
    if len(failed):
        step = int(steps[failed[0]])
        end = failed[0]  # the stretch: the off steps in a row that reach the window, to where they end
        while end + 1 < len(o) and o[end + 1]:
            end += 1
        first, last = int(steps[failed[0] - need + 1]), int(steps[end])
        return Term(0.0, step=step, t_s=round(float(states.t_s[step]), 3),
                    detail=f"over {LK_DEVIATION_M} m from the centreline for {LK_WINDOW_S:g} s",
                    stretch=(first, last), path_xy=_path(states, first, last))
    return Term(1.0)


# --------------------------------------------------------------------------- collisions
def _relative_angle(origin_xy: np.ndarray, heading: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """Angle (rad, 0..pi) between a heading and the direction from origin to target (0 where they coincide)."""
    d = target_xy - origin_xy
    norm = np.hypot(d[:, 0], d[:, 1])
    cos = (d[:, 0] * np.cos(heading) + d[:, 1] * np.sin(heading)) / np.where(norm > 0, norm, 1.0)
    return np.where(norm > 0, np.arccos(np.clip(cos, -1.0, 1.0)), 0.0)


def overlapping(a: Rectangles, b: Rectangles) -> np.ndarray:
    """Whether rectangles a[i] and b[i] overlap or touch, for every i: no separating axis among their
    four edge normals (the separating-axis test of `safety.overlap`, on arrays)."""
    d = b.center_xy - a.center_xy
    ua = np.stack([np.cos(a.yaw), np.sin(a.yaw)], 1)
    ub = np.stack([np.cos(b.yaw), np.sin(b.yaw)], 1)
    separated = np.zeros(len(d), dtype=bool)
    for axis in (ua, ua[:, ::-1] * [-1, 1], ub, ub[:, ::-1] * [-1, 1]):
        ra = (a.length_width[:, 0] * np.abs(np.einsum("ij,ij->i", ua, axis))
              + a.length_width[:, 1] * np.abs(ua[:, 0] * axis[:, 1] - ua[:, 1] * axis[:, 0])) / 2
        rb = (b.length_width[:, 0] * np.abs(np.einsum("ij,ij->i", ub, axis))
              + b.length_width[:, 1] * np.abs(ub[:, 0] * axis[:, 1] - ub[:, 1] * axis[:, 0])) / 2
        separated |= np.abs(np.einsum("ij,ij->i", d, axis)) > ra + rb + 1e-9
    return ~separated


def _touching(ego: Rectangles, agents: Agents, agent_step: np.ndarray):
    """Pairs (ego row, agent row) whose rectangles overlap, ego row e meeting the agents of step
    agent_step[e]: a distance test on arrays, then the separating-axis test on the pairs near enough."""
    if not len(agents.step) or not len(ego.yaw):
        return np.zeros(0, int), np.zeros(0, int)
    # boxes that no footprint meeting their step comes near are dropped before pairing by step: each
    # box against the bounds of the footprint centres of its step (of its own keyframe, in a batch)
    meets = np.flatnonzero(agent_step < agents.n_steps)
    lo_xy, hi_xy = np.full((agents.n_steps, 2), np.inf), np.full((agents.n_steps, 2), -np.inf)
    np.minimum.at(lo_xy, agent_step[meets], ego.center_xy[meets])
    np.maximum.at(hi_xy, agent_step[meets], ego.center_xy[meets])
    reach_any = np.hypot(*agents.rectangles.length_width.T) / 2 + math.hypot(EGO_LENGTH_M, EGO_WIDTH_M) / 2
    gap = np.maximum(0.0, np.maximum(lo_xy[agents.step] - agents.rectangles.center_xy,
                                     agents.rectangles.center_xy - hi_xy[agents.step]))
    rows = np.flatnonzero(np.einsum("ij,ij->i", gap, gap) <= reach_any ** 2)
    if not len(rows):
        return np.zeros(0, int), np.zeros(0, int)
    agents = replace(agents, step=agents.step[rows], rectangles=agents.rectangles.take(rows))
    e, k = _touching_near(ego, agents, agent_step)
    return e, rows[k]


def _touching_near(ego: Rectangles, agents: Agents, agent_step: np.ndarray):
    """`_touching` on boxes already near the footprints (their rows renumbered)."""
    starts = np.searchsorted(agents.step, np.arange(agents.n_steps + 1))
    e_rows = np.flatnonzero(agent_step < agents.n_steps)
    lo, hi = starts[agent_step[e_rows]], starts[agent_step[e_rows] + 1]
    counts = hi - lo
    e = np.repeat(e_rows, counts)
    k = np.repeat(lo - run_starts(counts), counts) + np.arange(counts.sum())
    reach = (np.hypot(*agents.rectangles.length_width[k].T) + math.hypot(EGO_LENGTH_M, EGO_WIDTH_M)) / 2
    d = agents.rectangles.center_xy[k] - ego.center_xy[e]
    near = np.einsum("ij,ij->i", d, d) <= reach ** 2
    e, k = e[near], k[near]
    hit = overlapping(ego.take(e), agents.rectangles.take(k))
    return e[hit], k[hit]


def no_at_fault_collisions(states: EgoStates, agents: Agents, areas: _Areas | None, hits=None) -> Term:
    """NC: the lowest at-fault score over the steps, in time order (an agent met without fault is ignored
    afterwards); `hits`, the (step, agent row) pairs that touch, where already found."""
    n = min(len(states), agents.n_steps)
    fp = states.footprints()
    e, k = hits if hits is not None else _touching(fp.take(np.arange(n)), agents, np.arange(n))
    if not len(e):
        return Term(1.0)
    order = np.lexsort((k, e))
    e, k = e[order], k[order]
    corners = fp.take(e).corners()
    front = shapely.linestrings(corners[:, [0, 3]])  # front left, front right: the front bumper
    front_hit = shapely.intersects(front, agents.rectangles.take(k).polygons())
    behind = _relative_angle(states.xy[e], states.heading[e], agents.rectangles.center_xy[k]) > math.radians(BEHIND_DEG)
    ignored: set[int] = set()
    score, worst = 1.0, None
    for i, (ee, kk) in enumerate(zip(e.tolist(), k.tolist())):
        track = int(agents.track[kk])
        if track in ignored:
            continue
        if abs(states.speed_mps[ee]) <= COLLISION_STOPPED_MPS:
            kind = "stopped_ego"
        elif not agents.is_agent[kk] or abs(agents.speed_mps[kk]) <= COLLISION_STOPPED_MPS:
            kind = "stopped_track"
        elif behind[i]:
            kind = "rear"
        elif front_hit[i]:
            kind = "front"
        else:
            kind = "lateral"
        across = areas is not None and bool(areas.across_lanes[ee] or areas.off_road[ee])
        if kind in ("stopped_track", "front") or (kind == "lateral" and across):
            value = 0.0 if agents.is_agent[kk] else STATIC_OBJECT_NC
            if value < score:
                score, worst = value, (ee, kk, kind)
                if score == 0.0:  # nothing scores lower
                    break
        else:
            ignored.add(track)
    if worst is None:
        return Term(1.0)
    ee, kk, kind = worst
    return Term(score, step=ee, t_s=round(float(states.t_s[ee]), 3), agent_token=agents.token(int(agents.track[kk])),
                detail=f"{kind.replace('_', ' ')} collision", ego_box=_ego_box(fp, ee), agent_box=_agent_box(agents, kk))


def _projected(states: EgoStates) -> tuple[Rectangles, np.ndarray, np.ndarray] | None:
    """TTC's footprints: at each step t (as far as 0.9 s ahead is known) moved at its velocity j steps on
    (found once per trajectory: the collision pass and TTC both use them)."""
    return states._projection


def _projection(states: EgoStates) -> tuple[Rectangles, np.ndarray, np.ndarray] | None:
    last = len(states) - 1 - max(TTC_LOOKAHEAD_STEPS)
    if last < 0:
        return None
    fp, vel = states.footprints(), states.velocity_xy
    t = np.repeat(np.arange(last + 1), len(TTC_LOOKAHEAD_STEPS))
    j = np.tile(TTC_LOOKAHEAD_STEPS, last + 1)
    return Rectangles(fp.center_xy[t] + vel[t] * (j * DT_S)[:, None], fp.yaw[t], fp.length_width[t]), t, j


def time_to_collision(states: EgoStates, agents: Agents, areas: _Areas | None, hits=None, projected=None) -> Term:
    """TTC: the footprint at step t moved at its velocity j steps ahead against the agents of step t + j;
    `hits`, the (projected row, agent row) pairs that touch, and `projected`, the projections
    (`_projected`), where already found."""
    projected = projected if projected is not None else _projected(states)
    if projected is None:
        return _absent("the trajectory is shorter than TTC's 0.9 s look-ahead")
    moved, t, j = projected
    r, k = hits if hits is not None else _touching(moved, agents, t + j)
    if not len(r):
        return Term(1.0)
    order = np.lexsort((k, r))
    r, k = r[order], k[order]
    tt = t[r]
    angle = _relative_angle(states.xy[tt], states.heading[tt], agents.rectangles.center_xy[k])
    ignored: set[int] = set()
    for i, (ti, kk) in enumerate(zip(tt.tolist(), k.tolist())):
        track = int(agents.track[kk])
        if track in ignored or abs(states.speed_mps[ti]) < TTC_STOPPED_MPS:
            continue
        loose = areas is not None and bool(areas.across_lanes[ti] or areas.off_road[ti]
                                           or areas.rear_axle_in_intersection[ti])
        if angle[i] < math.radians(AHEAD_DEG) or (loose and angle[i] <= math.radians(BEHIND_DEG)):
            return Term(0.0, step=ti, t_s=round(float(states.t_s[ti]), 3), agent_token=agents.token(track),
                        detail=f"within {j[r[i]] * DT_S:.1f} s at constant velocity", ego_box=_ego_box(moved, r[i]),
                        agent_box=_agent_box(agents, kk))
        ignored.add(track)
    return Term(1.0)


def _collision_hits(pairs: list[tuple[EgoStates, Agents]]) -> tuple[Agents, list[tuple]]:
    """For (trajectory, its keyframe's agents) pairs, the (step, agent row) pairs whose footprints touch
    (NC) and the (projected row, agent row) pairs of TTC's projections (`_contacts` without the
    projections)."""
    agents, hits, _ = _contacts(pairs)
    return agents, hits


def _contacts(pairs: list[tuple[EgoStates, Agents]]) -> tuple[Agents, list[tuple], list]:
    """For (trajectory, its keyframe's agents) pairs, the (step, agent row) pairs whose footprints touch
    (NC), the (projected row, agent row) pairs of TTC's projections, and those projections (`_projected`'s
    values, None where the trajectory is too short), all in one `_touching` pass: the keyframes' agents
    laid end to end (their steps, rows and tracks offset, so that a footprint meets only its own
    keyframe's boxes), returned with the hits, whose agent rows are that combination's. Every
    trajectory's footprints, then every one's projections, are laid end to end too, and the projections
    found for all at once (the same values, elementwise)."""
    sets = list({id(a): a for _, a in pairs}.values())
    step_off = dict(zip(map(id, sets), np.cumsum([0, *(a.n_steps for a in sets)]).tolist()))
    track_off = np.cumsum([0, *(len(a.tokens) for a in sets)]).tolist()
    total = sum(a.n_steps for a in sets)
    agents = Agents(np.concatenate([a.step + step_off[id(a)] for a in sets]) if sets else np.zeros(0, int),
                    Rectangles.concatenate([a.rectangles for a in sets]) if sets else Rectangles.empty(),
                    np.concatenate([a.track + off for a, off in zip(sets, track_off)]) if sets else np.zeros(0, int),
                    np.concatenate([a.speed_mps for a in sets]) if sets else np.zeros(0),
                    np.concatenate([a.is_agent for a in sets]) if sets else np.zeros(0, bool),
                    [t for a in sets for t in a.tokens], total)
    if not pairs:
        return agents, [], []
    fp = Rectangles.concatenate([s.footprints() for s, _ in pairs])
    velocity = np.concatenate([s.velocity_xy for s, _ in pairs])
    lengths = np.array([len(s) for s, _ in pairs])
    first_row = run_starts(lengths)
    known = np.minimum(lengths, [own.n_steps for _, own in pairs])  # steps met: those both know
    offsets = np.array([step_off[id(own)] for _, own in pairs])
    n_agent_steps = np.array([own.n_steps for _, own in pairs])
    # the footprints of the steps both know, each pair's in turn
    pair_fp = np.repeat(np.arange(len(pairs)), known)
    local_fp = np.arange(len(pair_fp)) - np.repeat(run_starts(known), known)
    rows_fp = first_row[pair_fp] + local_fp
    # the projections: at each step t (as far as 0.9 s ahead is known), moved j steps on
    n_t = np.maximum(lengths - max(TTC_LOOKAHEAD_STEPS), 0)
    n_moved = n_t * len(TTC_LOOKAHEAD_STEPS)
    pair_mv = np.repeat(np.arange(len(pairs)), n_moved)
    local_mv = np.arange(len(pair_mv)) - np.repeat(run_starts(n_moved), n_moved)
    t = local_mv // len(TTC_LOOKAHEAD_STEPS)
    j = np.asarray(TTC_LOOKAHEAD_STEPS)[local_mv % len(TTC_LOOKAHEAD_STEPS)]
    rows_mv = first_row[pair_mv] + t
    moved = Rectangles(fp.center_xy[rows_mv] + velocity[rows_mv] * (j * DT_S)[:, None], fp.yaw[rows_mv],
                       fp.length_width[rows_mv])
    # a step past this keyframe's annotations meets nothing (rather than the next keyframe's boxes)
    steps = np.concatenate([local_fp + offsets[pair_fp],
                            np.where(t + j < n_agent_steps[pair_mv], t + j + offsets[pair_mv], total)])
    e, k = _touching(Rectangles.concatenate([fp.take(rows_fp), moved]), agents, steps)
    order = np.argsort(e, kind="stable")
    e, k = e[order], k[order]
    sizes = np.concatenate([known, n_moved])
    starts = np.cumsum([0, *sizes])
    cut = np.searchsorted(e, starts)
    pieces = [(e[lo:hi] - first, k[lo:hi]) for lo, hi, first in zip(cut[:-1], cut[1:], starts[:-1])]
    mv_cut = [0, *np.cumsum(n_moved).tolist()]
    projections = [None if n_t[i] == 0 else (moved.take(slice(lo, hi)), t[lo:hi], j[lo:hi])
                   for i, lo, hi in zip(range(len(pairs)), mv_cut[:-1], mv_cut[1:])]
    return agents, [(pieces[i], pieces[len(pairs) + i]) for i in range(len(pairs))], projections


# --------------------------------------------------------------------------- the score
@dataclass(frozen=True)
class Judged:
    """One trajectory's terms on its keyframe but EP, in the order they were found (`EP_PENDING` where
    EP is still to be set: it needs the other trajectory's progress), and its raw progress along the
    route's centreline (None without one)."""
    terms: dict[str, Term]
    progress_m: float | None = None


EP_PENDING = Term(None, "EP is set against the other trajectory's progress")
N_STATES = 1 + int(round(HORIZON_S / DT_S))  # the states of the 4 s horizon


@dataclass(frozen=True)
class Keyframe:
    """What `score` needs of a keyframe besides the plan; None where absent, and why. `logged_judged`: the
    logged trajectory's own terms on this keyframe (as `score_many_judged` returns them), where already
    found: they are the same for every plan, so a keyframe's inputs may carry them."""
    logged: EgoStates | None
    agents: Agents | None
    lanes: LaneMap | None
    history: EgoStates | None = None
    why_no_agents: str = ""
    why_no_map: str = ""
    why_no_logged: str = ""
    logged_judged: Judged | None = field(default=None, repr=False, compare=False)


def score(plan: EgoStates, logged: EgoStates | None, agents: Agents | None, lanes: LaneMap | None,
          history: EgoStates | None = None, previous: EgoStates | None = None,
          why_no_agents: str = "", why_no_map: str = "", why_no_logged: str = "") -> PdmScores:
    """Every term of `plan` (and of the logged trajectory, for EP's normalisation and the human filter),
    PDMS and EPDMS. `agents` None: NC and TTC absent (`why_no_agents`); `lanes` None: DAC, DDC, EP and LK
    absent (`why_no_map`); `logged` None: EP absent and no human filter; `previous`: the last keyframe's
    plan of the same run, for EC. A plan short of the 4 s horizon leaves every term absent (NAVSIM
    scores 4 s); a logged trajectory or annotations short of it count as none."""
    keyframe = Keyframe(logged, agents, lanes, history, why_no_agents, why_no_map, why_no_logged)
    return score_many([plan], [keyframe], [previous])[0]


def _checked(kf: Keyframe) -> Keyframe:
    """The keyframe with a logged trajectory or annotations short of the horizon dropped, and why."""
    n = N_STATES
    if kf.logged is not None and len(kf.logged) < n:
        reach_s = (len(kf.logged) - 1) * DT_S
        kf = replace(kf, logged=None, logged_judged=None,
                     why_no_logged=f"the logged trajectory reaches {reach_s:.1f} s, short of {HORIZON_S:g} s")
    if kf.agents is not None and kf.agents.n_steps < n:
        kf = replace(kf, agents=None, why_no_agents=f"the annotations reach {(kf.agents.n_steps - 1) * DT_S:.1f} s,"
                                                    f" short of {HORIZON_S:g} s")
    return kf


def _judge_many(pairs: list[tuple[EgoStates, Keyframe]]) -> list[Judged]:
    """Every term but EP of each (trajectory of N_STATES states, its checked keyframe): the map areas,
    collisions and comfort of all of them in one pass (each trajectory is judged on its own)."""
    n = N_STATES
    out: list[dict[str, Term]] = [{"TLC": _absent(TLC_ABSENT)} for _ in pairs]
    progress: list[float | None] = [None] * len(pairs)
    areas: list[_Areas | None] = [None] * len(pairs)
    mapped = [r for r, (_, kf) in enumerate(pairs) if kf.lanes is not None]
    for r, a in zip(mapped, _areas_many([(pairs[r][0], pairs[r][1].lanes) for r in mapped], lazy_lanes=True)):
        areas[r] = a
    annotated = [r for r, (_, kf) in enumerate(pairs) if kf.agents is not None]
    agents, hits, projections = _contacts([(pairs[r][0], pairs[r][1].agents) for r in annotated])
    for r, (nc_hits, ttc_hits), projected in zip(annotated, hits, projections):
        out[r]["NC"] = no_at_fault_collisions(pairs[r][0], agents, areas[r], nc_hits)
        out[r]["TTC"] = time_to_collision(pairs[r][0], agents, areas[r], ttc_hits, projected)
    on_line: list[int] = []  # trajectories measured along their route's centreline
    for r, (s, kf) in enumerate(pairs):
        if kf.agents is None:
            why = kf.why_no_agents or "no annotated boxes over the plan's horizon"
            out[r]["NC"], out[r]["TTC"] = _absent(why), _absent(why)
        if kf.lanes is None:
            for name in ("DAC", "DDC", "EP", "LK"):
                out[r][name] = _absent(kf.why_no_map or "no map")
            continue
        out[r]["DAC"] = drivable_area_compliance(areas[r], s)
        out[r]["DDC"] = None  # below, for all at once
        if kf.lanes.centreline is None:
            out[r]["EP"] = out[r]["LK"] = _absent("the logged ego drove on no lane of the map (no route)")
        else:
            on_line.append(r)
    for r, ddc in zip(mapped, _driving_direction_many([(areas[r], pairs[r][0]) for r in mapped])):
        out[r]["DDC"] = ddc
    measured = along_centrelines([(areas[r].centre_world, pairs[r][1].lanes) for r in on_line])
    for r, (distance_m, arc_m) in zip(on_line, measured):
        progress[r] = max(0.0, float(arc_m[n - 1] - arc_m[0]))
        out[r]["LK"] = lane_keeping(areas[r], pairs[r][0], pairs[r][1].lanes, distance_m)
        out[r]["EP"] = EP_PENDING
    for terms, hc in zip(out, _history_comfort_many([(s, kf.history) for s, kf in pairs])):
        terms["HC"] = hc
    return [Judged(terms, p) for terms, p in zip(out, progress)]


def _progress_terms(mine: Judged, human: Judged) -> tuple[Term, Term]:
    """EP of the plan and of the logged trajectory: each one's progress over the larger of the two, each
    times its own multipliers."""
    masked = [j.progress_m * math.prod(j.terms[m].value for m in ("NC", "DAC", "DDC") if j.terms[m].value is not None)
              for j in (mine, human)]
    norm = max(masked)
    out = []
    for p in (mine.progress_m, human.progress_m):
        value = 1.0 if norm <= PROGRESS_MIN_M else min(1.0, max(0.0, p / norm))
        out.append(Term(value, detail=f"{p:.1f} m of {norm:.1f} m" if value < 1 else ""))
    return out[0], out[1]


def score_many(plans: list[EgoStates], keyframes: list[Keyframe],
               previous: list[EgoStates | None] | None = None) -> list[PdmScores]:
    """`score` of many plans, each on its keyframe (`previous[i]`: plan i's previous plan, for EC): every
    trajectory's map areas, collisions and comfort in one pass, so that a planning group costs little
    more than one plan; a keyframe's logged trajectory is judged here unless it carries its judgement
    (`Keyframe.logged_judged`). The values are `score`'s, plan by plan."""
    return score_many_judged(plans, keyframes, previous)[0]


def score_many_judged(plans: list[EgoStates], keyframes: list[Keyframe],
                      previous: list[EgoStates | None] | None = None
                      ) -> tuple[list[PdmScores], list[Judged | None]]:
    """`score_many`, and the logged trajectory's judgement each plan was held against (None: none, or the
    plan not scored): the plans and the logged trajectories not judged yet share one pass, and the caller
    may keep the judgements for the next plans on those keyframes (a logged trajectory shared by several
    plans of the group is judged once)."""
    n = N_STATES
    previous = list(previous) if previous is not None else [None] * len(plans)
    results: list[PdmScores | None] = [None] * len(plans)
    humans: list[Judged | None] = [None] * len(plans)
    jobs = []  # (plan index, keyframe with short parts dropped)
    for i, (plan, kf) in enumerate(zip(plans, keyframes)):
        if len(plan) < n:
            results[i] = absent_scores(f"the plan reaches {max(0, len(plan) - 1) * DT_S:.1f} s, short of the "
                                       f"{HORIZON_S:g} s horizon", plan)
            continue
        jobs.append((i, _checked(kf)))
    unjudged: dict[tuple, Keyframe] = {}  # one judgement per logged trajectory on its keyframe's inputs
    for _, kf in jobs:
        if kf.logged is not None and kf.logged_judged is None:
            unjudged.setdefault(_logged_key(kf), kf)
    judged = _judge_many([(plans[i].head(n), kf) for i, kf in jobs] + [(kf.logged.head(n), kf)
                                                                       for kf in unjudged.values()])
    found = dict(zip(unjudged, judged[len(jobs):]))
    with_previous = [i for i, _ in jobs if previous[i] is not None]
    ec = dict(zip(with_previous, _extended_comfort_many([(previous[i], plans[i]) for i in with_previous])))
    for (i, kf), plan_judged in zip(jobs, judged):
        human = None if kf.logged is None else kf.logged_judged if kf.logged_judged is not None \
            else found[_logged_key(kf)]
        humans[i] = human
        mine = dict(plan_judged.terms)
        human_terms = dict(human.terms) if human is not None else None
        if mine.get("EP") is EP_PENDING:
            if human is None:
                mine["EP"] = _absent(kf.why_no_logged or "no logged trajectory to measure progress against")
            else:
                mine["EP"], human_terms["EP"] = _progress_terms(plan_judged, human)
        filtered = []
        if human_terms is not None:
            for name, term in list(mine.items()):
                value = human_terms[name].value
                if term.value is None:
                    continue
                # the logged ego breaks this rule too: not held against the plan. Not EP: NAVSIM scores the
                # human alone, whose progress is its own norm (never 0); here it shares the plan's norm
                if value == 0.0 and name != "EP":
                    mine[name] = term.but(value=1.0, human=value, filtered=True)
                    filtered.append(name)
                else:
                    mine[name] = term.but(human=value)
        mine["EC"] = ec[i] if i in ec else _absent("no plan of the same run at the keyframe before")
        pdms, epdms, left_out = aggregate({k: t.value for k, t in mine.items()})
        results[i] = PdmScores({k: mine[k] for k in TERMS}, pdms, epdms, left_out, tuple(filtered),
                               round(float(plans[i].t_s[n - 1]), 3), plans[i])
    return results, humans


def _logged_key(kf: Keyframe) -> tuple:
    """What a logged trajectory's judgement depends on: the trajectory and its keyframe's inputs."""
    return (id(kf.logged), id(kf.agents), id(kf.lanes), id(kf.history))
