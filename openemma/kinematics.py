"""Speed and curvature <-> trajectory: the paper's integration, and curvature from positions.

The paper integrates predicted speeds s_i (m/s) and curvatures k_i (1/m) at a fixed step dt:
    theta_t = theta_0 + sum_{i<=t} k_i s_i dt
    x_t     = x_0     + sum_{i<=t} s_i cos(theta_i) dt,    y_t likewise with sin.
Positions come out at t = dt, 2 dt, ..., T dt. Nothing is shifted by a step, so a perfect
constant-speed prediction reproduces the ground truth exactly. LightEMMA moves before it turns
(x_t uses theta_{t-1}); its scores are only reproduced with its own order, so it is a method here.
"""
from __future__ import annotations

import numpy as np

METHODS = ("paper", "trapezoid", "lightemma")


def integrate(speed_mps, curvature_per_m, dt_s: float = 0.5, method: str = "paper",
              x0_m: float = 0.0, y0_m: float = 0.0, heading0_rad: float = 0.0,
              speed0_mps: float | None = None, curvature0_per_m: float | None = None) -> np.ndarray:
    """Integrate T (speed, curvature) steps into (T, 2) positions at t = dt .. T*dt.

    method="paper": the paper's sums (above).
    method="lightemma": the same sums with the heading updated after the position (LightEMMA's
    `integrate_driving_commands`): x_t = x_{t-1} + s_t cos(theta_{t-1}) dt.
    method="trapezoid": the cumulative trapezoidal rule from t = 0, where the rates at t = 0 are
    `speed0_mps` / `curvature0_per_m` (default: the first predicted values).
    """
    speed = np.asarray(speed_mps, dtype=float).reshape(-1)
    curvature = np.asarray(curvature_per_m, dtype=float).reshape(-1)
    if speed.shape != curvature.shape:
        raise ValueError(f"speed ({speed.size}) and curvature ({curvature.size}) lengths differ")
    if speed.size == 0:
        return np.zeros((0, 2))
    if method in ("paper", "lightemma"):
        turned = np.cumsum(curvature * speed * dt_s)  # the paper turns, then moves; LightEMMA the reverse
        heading = heading0_rad + (turned if method == "paper" else np.concatenate([[0.0], turned[:-1]]))
        dx = speed * np.cos(heading) * dt_s
        dy = speed * np.sin(heading) * dt_s
    elif method == "trapezoid":
        s = np.concatenate([[speed[0] if speed0_mps is None else speed0_mps], speed])
        k = np.concatenate([[curvature[0] if curvature0_per_m is None else curvature0_per_m], curvature])
        yaw_rate = k * s
        heading_all = heading0_rad + np.concatenate([[0.0], np.cumsum((yaw_rate[1:] + yaw_rate[:-1]) * dt_s / 2)])
        vx, vy = s * np.cos(heading_all), s * np.sin(heading_all)
        dx = (vx[1:] + vx[:-1]) * dt_s / 2
        dy = (vy[1:] + vy[:-1]) * dt_s / 2
    else:
        raise ValueError(f"unknown integration method {method!r}; choose one of {METHODS}")
    return np.stack([x0_m + np.cumsum(dx), y0_m + np.cumsum(dy)], axis=1)


def estimate_curvature(xy, min_step_m: float = 0.05) -> np.ndarray:
    """Signed curvature (1/m, left turn positive) at each point of an (N, 2) polyline.

    Interior points use the circle through the point and its two neighbours (Menger curvature:
    4 * triangle area / product of side lengths, signed by the turn direction); the end points
    take their neighbour's value. Where the car barely moves (a side under `min_step_m`)
    the curvature is undefined and reported as 0.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    n = len(xy)
    out = np.zeros(n)
    if n < 3:
        return out
    a, b, c = xy[:-2], xy[1:-1], xy[2:]
    ab, bc, ac = b - a, c - b, c - a
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    la, lb, lc = (np.linalg.norm(v, axis=1) for v in (ab, bc, ac))
    ok = (la > min_step_m) & (lb > min_step_m) & (lc > min_step_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(ok, 2.0 * cross / (la * lb * lc), 0.0)
    out[1:-1] = k
    out[0], out[-1] = k[0], k[-1]
    return out
