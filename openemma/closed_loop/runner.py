"""A closed-loop rollout on a demo scene: render where the ego is, plan, execute 0.5 s of the plan, repeat.

    spec = RolloutSpec("scene-0001", start_keyframe=2, traffic="reactive")
    outcome = run_rollout(spec, Planner(load_backbone("kinematic")), out_dir)
    outcome.end["reason"], outcome.end["scores"]["driving_score"]

Every 0.5 s (the keyframes' times) the scene's sensors render the frame at the ego's executed pose
(`sensors.SceneSensors`: a real Frame with its files), the EgoMotion is the executed keyframe poses behind
(the logged ones before the start keyframe) and the logged future ahead (what L2 and the oracle use), and the
planner plans it with the run's settings (images of the rollout's past steps, {detections} from the
rendered frame's annotations or the detector, the intent carried). The first pair of the plan is executed
(`ego_model.execute`) in five 10 Hz states; the other road users move with them (`traffic.Traffic`), and
each state is checked for collisions and the drivable area. The rollout ends at the scene's last keyframe,
after `max_steps`, at an at-fault collision, or off the drivable area (unless `stop_on_off_road` is off).
A plan with no pair (nothing parsed) is executed as FALLBACK_BRAKE_MPS2 braking, straight on; its step says so.

Each step is a line of the output folder's `rollouts.jsonl` (`rollout_file`) as soon as it is executed, and the
end a line with the scores (`scores.rollout_scores`); running the same rollout again resumes after its last
whole step, or returns the finished one. The same spec, planner and settings give the same lines to the
bit, timings (`timing`) aside.
"""
from __future__ import annotations

import hashlib
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from openemma.closed_loop.ego_model import SUB_S, SUBSTEPS, WHEELBASE_M, EgoModel, EgoState, execute
from openemma.closed_loop.rollout_file import ROLLOUTS, RolloutFile
from openemma.closed_loop.scores import penalty_class, rollout_scores
from openemma.closed_loop.sensors import CENTER_AHEAD_M, SceneSensors, drivable_area_local, ego_motion
from openemma.closed_loop.traffic import Traffic, TrafficMode, held_world, pose_world
from openemma.data.ego_motion import EgoMotion
from openemma.data.files import read_image_rgb
from openemma.data.frame import Box3D
from openemma.demo.build import DEMO_SEED
from openemma.demo.scenarios import FIRST_KEYFRAME_S, N_KEYFRAMES, SCENES, Scenario, build_scenarios
from openemma.demo.world import pose_matrix
from openemma.evaluation.runner import plan_within
from openemma.pdm import Agents, EgoStates, no_at_fault_collisions, overlapping
from openemma.planner.settings import RunSettings
from openemma.planner.types import PlanItem
from openemma.safety import EGO_LENGTH_M, EGO_WIDTH_M, Footprints, Rectangles, off_road_steps

log = logging.getLogger(__name__)

STEP_S = 0.5
PAST_KEYFRAMES = 10
FALLBACK_BRAKE_MPS2 = 4.0
DEMO_SCENES = tuple(name for name, *_ in SCENES)
PROGRESS_WINDOW_M = (5.0, 40.0)  # the ego's projection onto the logged path is looked for this far back, ahead


@dataclass(frozen=True)
class RolloutSpec:
    """Which rollout: the scene, where it starts, how the world and the ego behave."""
    scene: str
    start_keyframe: int = 2  # 1 s of logged history: the kinematic baseline needs a speed to continue
    max_steps: int | None = None  # None: to the scene's last keyframe
    traffic: TrafficMode = "log"
    ego_model: EgoModel = "convention"
    stop_on_off_road: bool = True
    seed: int = DEMO_SEED
    sensors: bool = True  # False: no image or LiDAR rendered (planners that read neither: kinematic, oracle)

    def __post_init__(self):
        names = [name for name, *_ in SCENES]
        if self.scene not in names:
            raise ValueError(f"unknown demo scene {self.scene!r}; choose one of {', '.join(names)}")
        if not 0 <= self.start_keyframe <= N_KEYFRAMES - 2:
            raise ValueError(f"start_keyframe must be 0..{N_KEYFRAMES - 2}, not {self.start_keyframe}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be at least 1, not {self.max_steps}")

    @property
    def n_steps(self) -> int:
        """Steps planned when nothing ends the rollout early."""
        left = N_KEYFRAMES - 1 - self.start_keyframe
        return left if self.max_steps is None else min(left, self.max_steps)


@dataclass
class RolloutOutcome:
    rollout: str  # the rollout's id (a hash of its identity)
    identity: dict
    steps: list[dict]
    end: dict | None  # None: stopped before its end (cancelled)
    resumed_from: int = 0  # steps found in the file before this run
    n_planned: int = 0


def keyframe_time_s(k: int) -> float:
    return FIRST_KEYFRAME_S + STEP_S * k


@lru_cache(maxsize=8)
def scenario_of(scene: str, seed: int = DEMO_SEED) -> Scenario:
    """The demo scene's scripted world (built once per process; nothing here changes it)."""
    return build_scenarios(seed, [scene])[0]


def rollout_identity(spec: RolloutSpec, planner, settings: RunSettings) -> dict:
    return {**asdict(spec), "backbone": planner.backbone.name, "method": planner.method,
            "prompt_hash": planner.prompts.hash, "settings": settings.identity(), "integration": planner.integration}


def rollout_id(identity: dict) -> str:
    return hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:12]


def _logged_state(scenario: Scenario, t_s: float) -> EgoState:
    x, y, yaw = (float(v) for v in scenario.ego.pose(t_s))
    return EgoState(x, y, yaw, float(scenario.ego.speed_mps(t_s)), 0.0)


def _pose(state) -> np.ndarray:
    return pose_matrix((state[0], state[1]), state[2])


def box_json(box: Box3D) -> dict:
    """An annotation of a rendered frame as a step line stores it (the ego frame, as Box3D)."""
    return {"token": box.token, "category": box.category, "center": box.center.tolist(), "wlh": box.wlh.tolist(),
            "yaw": box.yaw, "velocity_xy_mps": np.asarray(box.velocity_xy_mps).tolist(),
            "num_lidar_pts": box.num_lidar_pts, "visibility": box.visibility}


def motion_json(motion: EgoMotion) -> dict:
    """The EgoMotion a step planned with (its executed past, its logged future), every field."""
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in vars(motion).items()}


def _footprints(states: list[EgoState]) -> Rectangles:
    yaw = np.array([s.yaw_rad for s in states])
    xy = np.array([[s.x_m, s.y_m] for s in states]).reshape(-1, 2)
    center = xy + CENTER_AHEAD_M * np.stack([np.cos(yaw), np.sin(yaw)], 1)
    return Rectangles(center, yaw, np.broadcast_to([EGO_LENGTH_M, EGO_WIDTH_M], (len(yaw), 2)))


@dataclass
class _Loop:
    """One rollout's running state (what a step line stores to resume it)."""
    ego: EgoState
    traffic: Traffic
    intent: str | None
    curvature_per_m: float
    met: list[str] = field(default_factory=list)  # agents touched already (reported once)
    progress_s_m: float = 0.0  # along the logged path


class ClosedLoop:
    """Runs rollouts of one scenario (its sensors, drivable area and world prepared once)."""

    def __init__(self, spec: RolloutSpec):
        self.spec = spec
        self.scenario = scenario_of(spec.scene, spec.seed)
        self.sensors = SceneSensors(self.scenario, spec.seed)
        self.drivable = drivable_area_local(self.scenario.world)
        self.scene_index = [name for name, *_ in SCENES].index(spec.scene)
        self.world = held_world(self.scenario.world)  # posed by the traffic at each step

    # --- route -------------------------------------------------------------------------------------
    def _project(self, xy, near_s_m: float) -> float:
        """Arc length of the point of the logged path nearest `xy` (on its segments), looked for around near_s_m."""
        path = self.scenario.ego.path
        lo = int(np.searchsorted(path.s_m, near_s_m - PROGRESS_WINDOW_M[0]))
        hi = int(np.searchsorted(path.s_m, near_s_m + PROGRESS_WINDOW_M[1]))
        lo, hi = max(0, lo - 1), min(len(path.s_m), hi + 2)
        a, b = path.xy[lo:hi - 1], path.xy[lo + 1:hi]
        ab = b - a
        f = np.clip(np.einsum("ij,ij->i", np.asarray(xy) - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12),
                    0.0, 1.0)
        d = np.hypot(*(a + f[:, None] * ab - np.asarray(xy)).T)
        j = int(np.argmin(d))
        return float(path.s_m[lo + j] + f[j] * (path.s_m[lo + j + 1] - path.s_m[lo + j]))

    # --- checks --------------------------------------------------------------------------------------
    def _collisions(self, start: EgoState, states: list[EgoState], poses: np.ndarray, speeds: np.ndarray, t_s: list[float],
                    met: list[str]) -> list[dict]:
        """Agents the footprint first touches in this step (`poses`: (6, A, 3) from the step's start), each
        with NAVSIM's at-fault verdict."""
        agents = self.world.agents
        if not agents:
            return []
        fp = _footprints(states)  # states 1..5
        lw = np.array([[a.wlh[1], a.wlh[0]] for a in agents])
        reach = np.hypot(lw[:, 0], lw[:, 1]) / 2 + math.hypot(EGO_LENGTH_M, EGO_WIDTH_M) / 2
        touched: dict[int, int] = {}
        for j in range(len(states)):
            d = np.hypot(*(poses[j + 1, :, :2] - fp.center_xy[j]).T)
            near = np.flatnonzero(d <= reach)
            if not len(near):
                continue
            hit = overlapping(fp.take(np.full(len(near), j)), Rectangles(poses[j + 1, near, :2], poses[j + 1, near, 2],
                                                                          lw[near]))
            for a in near[hit].tolist():
                if agents[a].name not in met and a not in touched:
                    touched[a] = j
        out = []
        for a, j in sorted(touched.items(), key=lambda kv: (kv[1], kv[0])):
            agent = agents[a]
            term = no_at_fault_collisions(self._ego_states(start, states, t_s), self._agent_track(a, poses, speeds, lw), None)
            out.append({"t_s": round(t_s[j + 1], 6), "agent": agent.name, "category": agent.category,
                        "class": penalty_class(agent.category), "at_fault": term.value is not None and term.value < 1,
                        "kind": term.detail or "not at fault", "ego_speed_mps": states[j].speed_mps,
                        "ego_xy": [states[j].x_m, states[j].y_m], "agent_xy": poses[j + 1, a, :2].tolist()})
        return out

    @staticmethod
    def _ego_states(start: EgoState, states: list[EgoState], t_s: list[float]) -> EgoStates:
        allst = [start] + states
        xy = np.array([[s.x_m, s.y_m] for s in allst])
        zeros = np.zeros(len(allst))
        return EgoStates(np.array(t_s), xy, np.array([s.yaw_rad for s in allst]), np.array([s.speed_mps for s in allst]),
                         zeros, zeros, CENTER_AHEAD_M)

    def _agent_track(self, a: int, poses: np.ndarray, speeds: np.ndarray, lw: np.ndarray) -> Agents:
        n = len(poses)
        agent = self.world.agents[a]
        moving = agent.category.startswith(("vehicle.", "human.", "animal"))
        return Agents(np.arange(n), Rectangles(poses[:, a, :2], poses[:, a, 2], np.repeat(lw[a:a + 1], n, 0)),
                      np.zeros(n, int), speeds[:, a], np.full(n, moving), [agent.name], n)

    # --- the loop ------------------------------------------------------------------------------------
    def run(self, planner, out_dir: Path, settings: RunSettings | None = None, *, detect: Callable | None = None,
            file: RolloutFile | None = None, cancel: threading.Event | None = None, deadline_s: float | None = None,
            on_step: Callable[[dict], None] | None = None) -> RolloutOutcome:
        """Run (or resume, or return the finished) rollout of this spec with `planner` into `out_dir`."""
        spec = self.spec
        settings = settings or RunSettings()
        if not spec.sensors and (planner.backbone.uses_images or settings.detections == "detector"):
            raise ValueError(f"{planner.backbone.name} reads the camera image: run it with sensors on")
        out_dir = Path(out_dir)
        own_file = file is None
        file = file or RolloutFile(out_dir / ROLLOUTS)
        identity = rollout_identity(spec, planner, settings)
        rid = rollout_id(identity)
        try:
            steps = file.steps(rid)
            end = file.end(rid)
            if end is not None:
                return RolloutOutcome(rid, identity, steps, end, len(steps), 0)
            outcome = self._run(planner, out_dir, settings, detect, file, cancel, deadline_s, on_step, identity, rid,
                                steps)
        finally:
            if own_file:
                file.close()
        return outcome

    def _run(self, planner, out_dir, settings, detect, file, cancel, deadline_s, on_step, identity, rid, steps):
        spec, sc = self.spec, self.scenario
        k0 = spec.start_keyframe
        t_start = keyframe_time_s(k0)
        s_start = float(sc.ego.distance_m(t_start))
        route_length_m = float(sc.ego.distance_m(keyframe_time_s(k0 + spec.n_steps))) - s_start
        past_poses = [_pose(_logged_state(sc, keyframe_time_s(k)).to_json())
                      for k in range(max(0, k0 - PAST_KEYFRAMES), k0)]
        if steps:
            last = steps[-1]
            loop = _Loop(EgoState.of_json(last["ego_after"]),
                         Traffic.of_json(sc.world, spec.traffic, last["traffic_after"]), last["intent_after"],
                         float(last["executed"]["pair"][1]), list(last["met_after"]), float(last["route"]["s_m"]))
            past_poses += [_pose(st["start_state"]) for st in steps]
        else:
            ego = _logged_state(sc, t_start)
            path = sc.ego.path
            i = int(np.searchsorted(path.s_m, s_start))
            curvature = float(np.gradient(path.yaw_rad, path.s_m)[min(i, len(path.s_m) - 1)])
            ego = EgoState(ego.x_m, ego.y_m, ego.yaw_rad, ego.speed_mps, math.atan(WHEELBASE_M * curvature))
            loop = _Loop(ego, Traffic.start(sc.world, spec.traffic, t_start), None, curvature, [], s_start)
        resumed = len(steps)
        end_reason = None
        for i in range(len(steps), spec.n_steps):
            line = self._step(planner, settings, detect, cancel, deadline_s, identity, rid, out_dir, i, loop,
                              past_poses, steps, s_start)
            file.append(line)
            steps.append(line)
            past_poses.append(_pose(line["start_state"]))
            if on_step:
                on_step(line)
            if any(c["at_fault"] for c in line["collisions"]):
                end_reason = "collision"
            elif spec.stop_on_off_road and any(line["off_road"]):
                end_reason = "off_road"
            if end_reason:
                break
        if end_reason is None:
            end_reason = "scene_end" if k0 + spec.n_steps >= N_KEYFRAMES - 1 else "step_limit"
        end = {"kind": "end", "rollout": rid, "identity": identity, "reason": end_reason,
               "t_s": steps[-1]["t_s"] + STEP_S if steps else t_start,
               "scores": rollout_scores(steps, route_length_m, t_start)}
        file.append(end)
        return RolloutOutcome(rid, identity, steps, end, resumed, len(steps) - resumed)

    def _step(self, planner, settings, detect, cancel, deadline_s, identity, rid, out_dir, i, loop: _Loop,
              past_poses, steps, s_start) -> dict:
        spec, sc = self.spec, self.scenario
        k = spec.start_keyframe + i
        t = keyframe_time_s(k)
        rng = np.random.default_rng([spec.seed, 7000 + self.scene_index, k])
        frame_seed = int(rng.integers(1 << 31))
        poses, speeds = loop.traffic.poses()
        pose_world(self.world, poses, speeds)
        start = loop.ego
        T_local_ego = _pose(start.to_json())
        name = f"step-{i:03d}"
        folder = out_dir / "frames" / rid
        rendered = self.sensors.render(self.world, t, T_local_ego, str(folder), name, f"closed-loop-{rid}-{i:03d}", k,
                                       frame_seed, rng, spec.sensors)
        t0 = time.perf_counter()
        frame = rendered.frame
        future_k = range(k + 1, min(N_KEYFRAMES, k + 1 + PAST_KEYFRAMES))
        poses_kf = past_poses[-PAST_KEYFRAMES:] + [T_local_ego] + [
            _pose(_logged_state(sc, keyframe_time_s(j)).to_json()) for j in future_k]
        n_past = len(past_poses[-PAST_KEYFRAMES:])
        times = [keyframe_time_s(k - n_past + j) for j in range(n_past + 1)] + [keyframe_time_s(j) for j in future_k]
        motion = ego_motion(poses_kf, times, n_past, sc.start_us)
        detections = None
        extra: dict = {}
        if settings.detections == "gt":
            detections = frame.gt_boxes
        elif settings.detections == "detector":
            if detect is None:
                raise ValueError("detections='detector' needs a detector (weights)")
            detections, extra["detection_quality"] = detect(frame)
        history = []
        if settings.n_images > 1 and planner.backbone.uses_images and spec.sensors:
            history = [read_image_rgb(str(out_dir / st["frame"]["image"])) for st in steps[-(settings.n_images - 1):]]
        item = PlanItem(frame, motion, loop.intent if settings.carry_intent else None, detections, None, history)
        motion_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        result = plan_within(planner, [item], deadline_s, cancel)[0]
        planner_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        fallback = not result.pairs
        if fallback:
            pair = (max(0.0, start.speed_mps - FALLBACK_BRAKE_MPS2 * STEP_S / 2), 0.0)
        else:
            pair = (float(result.pairs[0][0]), float(result.pairs[0][1]))
        states = execute(start, pair, spec.ego_model, planner.integration, loop.curvature_per_m)
        sub_t = [t + SUB_S * j for j in range(SUBSTEPS + 1)]
        sub_poses, sub_speeds = [poses], [speeds]
        for j, st in enumerate(states, 1):
            loop.traffic.advance(sub_t[j], (st.x_m, st.y_m), st.yaw_rad, st.speed_mps, CENTER_AHEAD_M)
            p, v = loop.traffic.poses()
            sub_poses.append(p)
            sub_speeds.append(v)
        traffic_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        collisions = self._collisions(start, states, np.array(sub_poses), np.array(sub_speeds), sub_t, loop.met)
        off_road = off_road_steps(Footprints(_footprints(states), [len(states)]), self.drivable)[0]
        s_now = self._project((states[-1].x_m, states[-1].y_m), loop.progress_s_m)
        scoring_s = time.perf_counter() - t0
        logged_next = _logged_state(sc, keyframe_time_s(k + 1))
        line = {
            "kind": "step", "rollout": rid, "identity": identity, "step": i, "keyframe": k, "t_s": t,
            "frame": {"sample_token": frame.sample_token, "timestamp_us": frame.timestamp_us,
                      "image": str(Path(frame.image_path).relative_to(out_dir)) if frame.image_path else None,
                      "lidar": str(Path(frame.sweeps[0].path).relative_to(out_dir)) if frame.sweeps else None,
                      "T_world_ego": frame.T_world_ego.tolist(), "n_boxes": len(frame.gt_boxes),
                      "boxes": [box_json(b) for b in frame.gt_boxes], **extra},
            "motion": motion_json(motion),
            "stages": {name: {"prompt": st.prompt, "system": st.system, "output": st.output}
                       for name, st in result.stages.items()},
            "plan": {"status": result.status, "message": result.message, "pairs": [list(p) for p in result.pairs],
                     "trajectory_xy": np.asarray(result.trajectory_xy).tolist(), "intent": result.intent,
                     "retries": result.retries, "notes": list(result.notes)},
            "start_state": start.to_json(),
            "executed": {"pair": list(pair), "fallback": fallback, "states": [s.to_json() for s in states]},
            "logged_pose_next": [logged_next.x_m, logged_next.y_m, logged_next.yaw_rad],
            "collisions": collisions, "off_road": [bool(f) for f in off_road],
            "route": {"s_m": max(loop.progress_s_m, s_now), "progress_m": max(loop.progress_s_m, s_now) - s_start,
                      "logged_m": float(sc.ego.distance_m(keyframe_time_s(k + 1))) - s_start},
            "timing": {"planner_s": planner_s, "camera_s": rendered.camera_s, "lidar_s": rendered.lidar_s,
                       "annotate_s": rendered.annotate_s, "motion_s": motion_s, "traffic_s": traffic_s,
                       "scoring_s": scoring_s},
        }
        loop.ego = states[-1]
        loop.intent = result.intent if result.intent is not None else loop.intent
        loop.curvature_per_m = pair[1]
        loop.met = loop.met + [c["agent"] for c in collisions]
        loop.progress_s_m = line["route"]["s_m"]
        line.update(ego_after=loop.ego.to_json(), traffic_after=loop.traffic.to_json(), intent_after=loop.intent,
                    met_after=list(loop.met))
        return line


def run_rollout(spec: RolloutSpec, planner, out_dir: Path, settings: RunSettings | None = None, **kwargs
                ) -> RolloutOutcome:
    """One rollout (see ClosedLoop.run)."""
    return ClosedLoop(spec).run(planner, out_dir, settings, **kwargs)
