"""The other road users of a closed-loop rollout: log replay (as scripted) or reactive (they yield to the ego).

- "log" (the default, like NAVSIM's and nuPlan's non-reactive mode): every agent is where the scene's
  script puts it, whatever the ego does.
- "reactive": every agent keeps its scripted speed profile, from where it is, except that
  - a vehicle with the ego ahead in its lane (the ego's rear axle within LANE_HALF_WIDTH_M of the
    vehicle's path, heading within SAME_WAY_RAD of it, at most FOLLOW_RANGE_M ahead) drives no faster than
    the Intelligent Driver Model allows behind the ego (desired speed: its scripted speed; IDM_* below), so
    it keeps a gap and stops for a stopped ego;
  - a pedestrian whose next PED_LOOKAHEAD_M of path come within PED_CLEARANCE_M of the ego's footprint
    waits where it is.
  With nothing to yield to, a reactive agent moves exactly as scripted (its scripted displacement per step),
  so an ego that drives as logged meets the same world in both modes until an agent has yielded once.

Agents are posed in the scene's local frame at 10 Hz; `pose_world` writes the poses into the scene's
world (a copy whose agents hold their current pose), which the camera and the LiDAR render.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal, get_args

import numpy as np

from openemma.demo.world import World
from openemma.safety import EGO_LENGTH_M, EGO_WIDTH_M

TrafficMode = Literal["log", "reactive"]
TRAFFIC_MODES: tuple[TrafficMode, ...] = get_args(TrafficMode)

IDM_TIME_HEADWAY_S = 1.5
IDM_MIN_GAP_M = 2.0
IDM_ACCEL_MPS2 = 1.5
IDM_COMFORT_DECEL_MPS2 = 3.0
IDM_MAX_DECEL_MPS2 = 8.0
IDM_EXPONENT = 4
FOLLOW_RANGE_M = 60.0
LANE_HALF_WIDTH_M = 2.0
SAME_WAY_RAD = math.radians(60.0)
PED_LOOKAHEAD_M = 3.0
PED_CLEARANCE_M = 1.0


class HeldPose:
    """An agent's motion replaced by one pose (x, y, yaw) and speed that the rollout sets at each step:
    what `World.agent_boxes_at` and `World.objects_at` read, whatever the time asked."""

    def __init__(self, pose, speed_mps: float, static: bool):
        self.xyyaw = tuple(float(v) for v in pose)
        self.speed = float(speed_mps)
        self._static = static

    def pose(self, t_s):
        return self.xyyaw

    def speed_mps(self, t_s):
        return self.speed

    def is_static(self) -> bool:
        return self._static


@dataclass
class Traffic:
    """The agents' state: arc length along each agent's path (s_m) and speed; static agents never move."""
    world: World
    mode: TrafficMode
    t_s: float
    s_m: np.ndarray  # (A,) along each agent's path
    speed_mps: np.ndarray  # (A,)
    yielded: np.ndarray = field(default=None)  # (A,) bool: the agent has yielded to the ego at least once

    @classmethod
    def start(cls, world: World, mode: TrafficMode, t_s: float) -> Traffic:
        if mode not in TRAFFIC_MODES:
            raise ValueError(f"unknown traffic mode {mode!r}; choose one of {TRAFFIC_MODES}")
        s = np.array([float(a.motion.distance_m(t_s)) for a in world.agents])
        v = np.array([float(a.motion.speed_mps(t_s)) for a in world.agents])
        return cls(world, mode, t_s, s, v, np.zeros(len(s), bool))

    def to_json(self) -> dict:
        return {"t_s": self.t_s, "s_m": self.s_m.tolist(), "speed_mps": self.speed_mps.tolist(),
                "yielded": self.yielded.astype(int).tolist()}

    @classmethod
    def of_json(cls, world: World, mode: TrafficMode, data: dict) -> Traffic:
        return cls(world, mode, float(data["t_s"]), np.array(data["s_m"], float), np.array(data["speed_mps"], float),
                   np.array(data["yielded"], bool))

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, 3) x, y, yaw of every agent now, and (A,) speeds."""
        if not self.world.agents:
            return np.zeros((0, 3)), np.zeros(0)
        if self.mode == "log":
            return (np.array([a.motion.pose(self.t_s) for a in self.world.agents], float).reshape(-1, 3),
                    np.array([float(a.motion.speed_mps(self.t_s)) for a in self.world.agents]))
        return (np.array([a.motion.path.at(s) for a, s in zip(self.world.agents, self.s_m)], float).reshape(-1, 3),
                self.speed_mps.copy())

    def advance(self, t_next: float, ego_xy, ego_yaw: float, ego_speed_mps: float, ego_center_ahead_m: float) -> None:
        """Move every agent on to scene time t_next; reactive agents yield to the ego posed then."""
        dt_s = t_next - self.t_s
        if self.mode == "log":
            self.t_s = t_next
            return
        for i, agent in enumerate(self.world.agents):
            motion = agent.motion
            if motion.is_static():
                continue
            scripted = float(motion.distance_m(t_next) - motion.distance_m(self.t_s))
            scripted_v = float(motion.speed_mps(t_next))
            step = scripted
            if agent.category.startswith("vehicle."):
                gap = _gap_ahead(motion.path, float(self.s_m[i]), float(agent.wlh[1]), ego_xy, ego_yaw,
                                 ego_center_ahead_m)
                if gap is not None:
                    step = min(step, _idm_step(float(self.speed_mps[i]), scripted_v, gap, ego_speed_mps, dt_s))
            elif agent.category.startswith("human.") and _ego_in_way(motion.path, float(self.s_m[i]), ego_xy,
                                                                     ego_yaw, ego_center_ahead_m):
                step = 0.0
            if step < scripted - 1e-9:
                self.yielded[i] = True
            self.s_m[i] = min(float(self.s_m[i]) + step, motion.path.length_m)
            self.speed_mps[i] = scripted_v if step == scripted else step / dt_s
        self.t_s = t_next


def pose_world(world: World, poses: np.ndarray, speeds: np.ndarray) -> World:
    """A copy of `world` whose agents hold these poses (what the sensors see now): made once per rollout
    with `held_world`, updated in place here so that the camera keeps its prepared ground."""
    for agent, pose, v in zip(world.agents, poses, speeds):
        agent.motion.xyyaw = (float(pose[0]), float(pose[1]), float(pose[2]))
        agent.motion.speed = float(v)
    return world


def held_world(world: World) -> World:
    """The copy of `world` that `pose_world` poses (its ground, props and light shared)."""
    agents = [replace(a, motion=HeldPose(a.motion.pose(0.0), 0.0, a.motion.is_static())) for a in world.agents]
    return replace(world, agents=agents)


def _window(path, s_m: float, length_m: float) -> slice:
    lo = int(np.searchsorted(path.s_m, s_m))
    hi = int(np.searchsorted(path.s_m, s_m + length_m))
    return slice(max(0, lo - 1), min(len(path.s_m), hi + 1))


def _gap_ahead(path, s_m: float, length_m: float, ego_xy, ego_yaw: float, center_ahead_m: float) -> float | None:
    """Bumper-to-bumper gap (m) from an agent at s_m on `path` to the ego, when the ego is ahead in its lane."""
    w = _window(path, s_m, FOLLOW_RANGE_M)
    xy = path.xy[w]
    if len(xy) < 2:
        return None
    d = np.hypot(xy[:, 0] - ego_xy[0], xy[:, 1] - ego_xy[1])
    j = int(np.argmin(d))
    if d[j] > LANE_HALF_WIDTH_M:
        return None
    if abs(math.remainder(ego_yaw - float(path.yaw_rad[w][j]), 2 * math.pi)) > SAME_WAY_RAD:
        return None
    ahead = float(path.s_m[w][j]) - s_m
    if ahead <= 0.0:
        return None
    ego_rear_m = EGO_LENGTH_M / 2 - center_ahead_m  # the ego's rear bumper behind its rear axle
    return ahead - length_m / 2 - ego_rear_m


def _idm_step(v: float, v_desired: float, gap_m: float, leader_mps: float, dt_s: float) -> float:
    """Distance the Intelligent Driver Model drives in dt_s at speed v, `gap_m` behind a leader at `leader_mps`
    (never past IDM_MIN_GAP_M / 4 short of it)."""
    v0 = max(v_desired, 0.1)
    closing = v - max(0.0, leader_mps)
    s_star = IDM_MIN_GAP_M + max(0.0, v * IDM_TIME_HEADWAY_S
                                 + v * closing / (2 * math.sqrt(IDM_ACCEL_MPS2 * IDM_COMFORT_DECEL_MPS2)))
    gap = max(gap_m, 0.01)
    accel = IDM_ACCEL_MPS2 * (1 - (v / v0) ** IDM_EXPONENT - (s_star / gap) ** 2)
    accel = max(-IDM_MAX_DECEL_MPS2, accel)
    v_next = max(0.0, v + accel * dt_s)
    return max(0.0, min((v + v_next) / 2 * dt_s, gap_m - IDM_MIN_GAP_M / 4)) if gap_m > 0 else 0.0


def _ego_in_way(path, s_m: float, ego_xy, ego_yaw: float, center_ahead_m: float) -> bool:
    """Whether a pedestrian's next PED_LOOKAHEAD_M of path pass within PED_CLEARANCE_M of the ego's footprint."""
    w = _window(path, s_m, PED_LOOKAHEAD_M)
    xy = path.xy[w]
    c, s = math.cos(ego_yaw), math.sin(ego_yaw)
    center = np.asarray(ego_xy, float) + center_ahead_m * np.array([c, s])
    d = xy - center
    along = d[:, 0] * c + d[:, 1] * s
    across = -d[:, 0] * s + d[:, 1] * c
    return bool(np.any((np.abs(along) <= EGO_LENGTH_M / 2 + PED_CLEARANCE_M)
                       & (np.abs(across) <= EGO_WIDTH_M / 2 + PED_CLEARANCE_M)))
