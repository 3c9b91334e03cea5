"""A rollout read back from its folder: one keyframe view per step, and a video of it.

    rollout = load_rollout("runs/cl", "scene-0001")          # the scene's (or a rollout id's) last rollout
    view = rollout.view(3)                                   # view.frame, view.motion, view.record
    view.logged_path_ego, view.executed_path_ego             # the logged ego path (the ghost) and the executed one
    write_video(rollout, "rollout.mp4")                      # camera, bird's-eye and text per step

Each view's Frame loads the step's rendered files and carries its annotations; its EgoMotion is the one the
planner was given (the executed past, the logged future); its RunRecord holds the step's plan and every stage's
text, so whatever draws a keyframe of a results file draws a step (`render.composition.compose` here). Paths
are in the step's ego frame (x forward, y left, metres), from the rollout's start to its end.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from functools import cached_property
from pathlib import Path

import numpy as np

from openemma.closed_loop.rollout_file import ROLLOUTS, RolloutFile
from openemma.closed_loop.runner import RolloutSpec, keyframe_time_s, scenario_of
from openemma.data.ego_motion import EgoMotion
from openemma.data.frame import Box3D, Frame, LidarSweep
from openemma.demo import rig
from openemma.evaluation.records import RunRecord
from openemma.geometry import invert
from openemma.demo.world import pose_matrix


def _box(d: dict) -> Box3D:
    return Box3D(np.array(d["center"], float), np.array(d["wlh"], float), float(d["yaw"]), d["category"],
                 token=d["token"], instance_token=d["token"], velocity_xy_mps=np.array(d["velocity_xy_mps"], float),
                 num_lidar_pts=int(d["num_lidar_pts"]), visibility=d["visibility"])


def _motion(d: dict) -> EgoMotion:
    return EgoMotion(**{k: (np.array(v, float) if isinstance(v, list) else v) for k, v in d.items()})


@dataclass(frozen=True)
class StepView:
    """One step as a keyframe: what the planner saw, what it answered, and the paths around it."""
    line: dict
    frame: Frame
    motion: EgoMotion
    record: RunRecord
    logged_path_ego: np.ndarray  # (n, 2) the scene's logged ego path over the rollout's span
    executed_path_ego: np.ndarray  # (m, 2) the executed rear-axle path, 10 Hz, the whole rollout


@dataclass
class Rollout:
    """A rollout's lines (`steps`, and `end` once finished) in its output folder."""
    folder: Path
    rollout: str
    identity: dict
    steps: list[dict]
    end: dict | None

    @cached_property
    def executed_local(self) -> np.ndarray:
        """(m, 2) the executed rear-axle positions at 10 Hz in the scene's local frame."""
        states = [self.steps[0]["start_state"]] + [s for st in self.steps for s in st["executed"]["states"]]
        return np.array([s[:2] for s in states], float).reshape(-1, 2)

    @cached_property
    def logged_local(self) -> np.ndarray:
        """(n, 2) the logged ego path over the rollout's planned span, in the scene's local frame."""
        spec = RolloutSpec(**{f.name: self.identity[f.name] for f in fields(RolloutSpec)})
        sc = scenario_of(spec.scene, spec.seed)
        s = np.linspace(float(sc.ego.distance_m(keyframe_time_s(spec.start_keyframe))),
                        float(sc.ego.distance_m(keyframe_time_s(spec.start_keyframe + spec.n_steps))), 200)
        x, y, _ = sc.ego.path.at(s)
        return np.stack([x, y], 1)

    def view(self, i: int) -> StepView:
        line = self.steps[i]
        f = line["frame"]
        sweeps = [LidarSweep(str(self.folder / f["lidar"]), rig.T_ego_lidar(), 0.0)] if f["lidar"] else []
        frame = Frame(f["sample_token"], self.identity["scene"], line["keyframe"], f["timestamp_us"],
                      str(self.folder / f["image"]) if f["image"] else "", tuple(rig.IMAGE_WH), rig.K(),
                      rig.T_ego_cam(), np.array(f["T_world_ego"], float), [_box(b) for b in f["boxes"]], sweeps)
        motion = _motion(line["motion"])
        plan = line["plan"]
        record = RunRecord.from_json({
            "sample_token": f["sample_token"], "scene_name": self.identity["scene"],
            "backbone": self.identity["backbone"], "method": self.identity["method"],
            "prompt_hash": self.identity["prompt_hash"], "settings": self.identity["settings"],
            "status": plan["status"], "message": plan["message"], "pairs": plan["pairs"],
            "trajectory_xy": plan["trajectory_xy"], "gt_future_xy": line["motion"]["future_xy"],
            "past_xy": line["motion"]["past_xy"], "past_speed_mps": line["motion"]["past_speed_mps"],
            "past_curvature_per_m": line["motion"]["past_curvature_per_m"], "intent": plan["intent"],
            "retries": plan["retries"], "notes": plan["notes"],
            "stages": {name: {**st, "seconds": 0.0} for name, st in line["stages"].items()}})
        x, y, yaw = line["start_state"][:3]
        T_ego_local = invert(pose_matrix((x, y), yaw))

        def to_ego(xy: np.ndarray) -> np.ndarray:
            return xy @ T_ego_local[:2, :2].T + T_ego_local[:2, 3]
        return StepView(line, frame, motion, record, to_ego(self.logged_local), to_ego(self.executed_local))

    def caption(self, i: int) -> str:
        """The step as a title: scene, step, time, traffic, and how the rollout ended on its last step (compose adds
        the backbone and method)."""
        line = self.steps[i]
        text = (f"{self.identity['scene']} · closed loop {i + 1}/{len(self.steps)} · {line['t_s']:.1f} s · "
                f"{self.identity['traffic']}")
        if self.end is not None and i == len(self.steps) - 1:
            hits = [c for c in line["collisions"] if c["at_fault"]]
            text += f" · ended: {hits[0]['agent'] + ' hit' if hits else self.end['reason'].replace('_', ' ')}"
        return text


def load_rollout(folder, which: str | None = None) -> Rollout:
    """The rollout of `folder` whose id is `which`, or the last one of the scene `which` names, or (None) the
    last one written; ValueError when there is none."""
    folder = Path(folder)
    file = RolloutFile(folder / ROLLOUTS)
    file.close()
    steps = [r for r in file.records if r["kind"] == "step"]
    ids = [r["rollout"] for r in steps if which is None or which in (r["rollout"], r["identity"]["scene"])]
    if not ids:
        raise ValueError(f"no rollout {which!r} in {folder / ROLLOUTS}" if which else f"no rollout in {folder}")
    rid = ids[-1]
    lines = file.steps(rid)
    return Rollout(folder, rid, lines[0]["identity"], lines, file.end(rid))


def write_video(rollout: Rollout, path, fps: float = 2.0, layout=None) -> int:
    """An mp4 of the rollout, one frame per step (`render.composition.compose`: the camera with the plan and the
    logged future, the bird's-eye view with the executed past); returns the frames written."""
    from openemma.render.composition import Layout, compose
    from openemma.render.video import VideoWriter
    layout = layout or Layout()
    writer = VideoWriter(path, fps, (layout.width_px, layout.height_px))
    try:
        for i in range(len(rollout.steps)):
            v = rollout.view(i)
            writer.write(compose(v.frame, v.motion, v.record, layout=layout, title=rollout.caption(i)))
    finally:
        writer.close()
    return len(rollout.steps)
