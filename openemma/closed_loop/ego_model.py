"""How the ego car executes the first 0.5 s of a plan, in the scene's local frame (x, y on the ground, metres).

Two models, chosen per run:

- "convention" (the default): the first (speed, curvature) pair is integrated exactly as the planner's
  convention integrates it (`openemma.kinematics.integrate`, the planner's `integration`), so the car
  ends the step where the plan's first point is, heading as that convention turns. Between t and
  t + 0.5 s the 10 Hz states lie on the straight line to that point, heading linear in time: the
  conventions say nothing about the motion inside a step.
- "bicycle": a kinematic bicycle (rear-axle reference, wheelbase WHEELBASE_M) tracks the pair's speed and
  curvature at 10 Hz with the stated limits: acceleration in [ACCEL_MIN_MPS2, ACCEL_MAX_MPS2], steering
  angle within STEER_MAX_RAD and its rate within STEER_RATE_MAX_RADPS. The speed is tracked with a first-order
  lag of one step (0.5 s), the steering angle aims at atan(wheelbase * curvature).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np

from openemma.data.ego_motion import MIN_STEP_FOR_CURVATURE_M
from openemma.kinematics import integrate

EgoModel = Literal["convention", "bicycle"]
EGO_MODELS: tuple[EgoModel, ...] = get_args(EgoModel)
STEP_S = 0.5  # a keyframe step: the part of each plan that is executed
SUBSTEPS = 5  # 10 Hz states inside a step (collision and off-road checks, other road users)
SUB_S = STEP_S / SUBSTEPS
WHEELBASE_M = 2.588  # a Renault Zoe, nuScenes' ego car
ACCEL_MIN_MPS2, ACCEL_MAX_MPS2 = -6.0, 3.0
STEER_MAX_RAD = 0.6
STEER_RATE_MAX_RADPS = 0.7
MIN_TURN_STEP_M = MIN_STEP_FOR_CURVATURE_M


@dataclass(frozen=True)
class EgoState:
    """The ego at one instant: rear-axle position and heading in the local frame, speed, steering angle."""
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    steer_rad: float = 0.0

    def to_json(self) -> list[float]:
        return [self.x_m, self.y_m, self.yaw_rad, self.speed_mps, self.steer_rad]

    @staticmethod
    def of_json(values) -> EgoState:
        return EgoState(*(float(v) for v in values))


def _rotate(x: float, y: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y


def execute(state: EgoState, pair: tuple[float, float], model: EgoModel = "convention", integration: str = "paper",
            curvature0_per_m: float = 0.0) -> list[EgoState]:
    """The SUBSTEPS states after `state` (t + 0.1 .. t + 0.5 s) when the ego executes `pair` (speed m/s,
    curvature 1/m). `integration` is the planner's convention; `curvature0_per_m`, the curvature of the step
    before (the trapezoid rule starts from it, and from the state's speed)."""
    speed, curvature = float(pair[0]), float(pair[1])
    if model == "bicycle":
        return _bicycle(state, speed, curvature)
    if model != "convention":
        raise ValueError(f"unknown ego model {model!r}; choose one of {EGO_MODELS}")
    end = integrate([speed], [curvature], STEP_S, method=integration, speed0_mps=state.speed_mps,
                    curvature0_per_m=curvature0_per_m)[0]
    if integration == "trapezoid":
        turned = (curvature0_per_m * state.speed_mps + curvature * speed) * STEP_S / 2
    else:  # paper and lightemma turn by the step's own rate (before or after moving)
        turned = curvature * speed * STEP_S
    dx, dy = _rotate(float(end[0]), float(end[1]), state.yaw_rad)
    out = []
    for i in range(1, SUBSTEPS + 1):
        f = i / SUBSTEPS
        out.append(EgoState(state.x_m + f * dx, state.y_m + f * dy, state.yaw_rad + f * turned, speed))
    return out


def _bicycle(state: EgoState, speed_target: float, curvature_target: float) -> list[EgoState]:
    steer_target = min(STEER_MAX_RAD, max(-STEER_MAX_RAD, math.atan(WHEELBASE_M * curvature_target)))
    x, y, yaw, v, steer = state.x_m, state.y_m, state.yaw_rad, state.speed_mps, state.steer_rad
    out = []
    for _ in range(SUBSTEPS):
        accel = min(ACCEL_MAX_MPS2, max(ACCEL_MIN_MPS2, (max(0.0, speed_target) - v) / STEP_S))
        rate = min(STEER_RATE_MAX_RADPS, max(-STEER_RATE_MAX_RADPS, (steer_target - steer) / SUB_S))
        steer = min(STEER_MAX_RAD, max(-STEER_MAX_RAD, steer + rate * SUB_S))
        v_next = max(0.0, v + accel * SUB_S)
        v_mid = (v + v_next) / 2
        yaw_rate = v_mid * math.tan(steer) / WHEELBASE_M
        yaw_mid = yaw + yaw_rate * SUB_S / 2  # midpoint rule
        x += v_mid * math.cos(yaw_mid) * SUB_S
        y += v_mid * math.sin(yaw_mid) * SUB_S
        yaw += yaw_rate * SUB_S
        v = v_next
        out.append(EgoState(x, y, yaw, v, steer))
    return out


def pairs_to_points(future_xy: np.ndarray, dt_s: float = STEP_S) -> list[tuple[float, float]]:
    """(speed, curvature) pairs that the paper's integration turns back into `future_xy` (points at
    t = dt, 2 dt, ... in an ego frame whose origin is the car, heading +x): each step moves along its chord,
    the heading turned to the chord's direction first. A step shorter than MIN_TURN_STEP_M keeps the heading (the
    dataset's rule for curvature: a creeping car's chord direction is noise, and its curvature would be huge); a
    point behind the car (more than 90 degrees off its heading) is a stop where it is."""
    pairs, prev, heading = [], np.zeros(2), 0.0
    for p in np.asarray(future_xy, float).reshape(-1, 2):
        d = p - prev
        length = float(np.hypot(d[0], d[1]))
        speed = length / dt_s
        turn = math.remainder(math.atan2(d[1], d[0]) - heading, 2 * math.pi) if length >= MIN_TURN_STEP_M else 0.0
        if abs(turn) > math.pi / 2:  # behind the car: it stops there (plans do not reverse)
            pairs.append((0.0, 0.0))
            continue
        pairs.append((speed, turn / (speed * dt_s) if turn else 0.0))
        heading += turn
        prev = p
    return pairs
