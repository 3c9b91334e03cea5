"""A rollout read back from its folder: one keyframe view per step, and a video of it.

    rollout = load_rollout("runs/cl", "scene-0001")          # the scene's (or a rollout id's) last rollout
    view = rollout.view(3)                                   # view.frame, view.motion, view.record
    view.logged_path_ego, view.executed_path_ego             # the logged ego path (the ghost) and the executed one
    write_video(rollout, "rollout.mp4")                      # camera, bird's-eye and text per step
    rollout.ending()                                         # where and why it ended (None: not yet)
    list_rollouts("runs/cl")                                 # every rollout of a folder, one line each

Each view's Frame loads the step's rendered files and carries its annotations; its EgoMotion is the one the
planner was given (the executed past, the logged future); its RunRecord holds the step's plan and every stage's
text, so whatever draws a keyframe of a results file draws a step (`render.composition.compose` here). Paths
are in the step's ego frame (x forward, y left, metres), from the rollout's start to its end.
"""
from __future__ import annotations

from collections.abc import Callable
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
    end_xy_ego: np.ndarray | None = None  # (2,) where the rollout ended (its last executed state); None: not ended


@dataclass(frozen=True)
class Ending:
    """How a finished rollout ended, for a person: why, when, where (the scene's local frame) and its scores."""
    reason: str  # runner's end reason: scene_end, step_limit, collision, off_road
    t_s: float
    xy_local: tuple[float, float]  # the ego's rear axle at the end
    text: str  # "collision with lead (vehicle.car, at fault) at 7.4 s"
    scores: dict


@dataclass
class Rollout:
    """A rollout's lines (`steps`, and `end` once finished) in its output folder."""
    folder: Path
    rollout: str
    identity: dict
    steps: list[dict]
    end: dict | None

    def with_step(self, line: dict) -> "Rollout":
        """This rollout with one more step line (a rollout read while it runs, step by step)."""
        return Rollout(self.folder, self.rollout, self.identity, [*self.steps, line], self.end)

    def with_end(self, end: dict) -> "Rollout":
        return Rollout(self.folder, self.rollout, self.identity, list(self.steps), end)

    def ending(self) -> Ending | None:
        """Why and where the rollout ended (None: it has not, or has no step)."""
        if self.end is None or not self.steps:
            return None
        last = self.steps[-1]
        x, y = (float(v) for v in last["executed"]["states"][-1][:2])
        reason = self.end["reason"]
        hits = [c for st in self.steps for c in st["collisions"] if c["at_fault"]]
        if reason == "collision" and hits:
            c = hits[0]
            text = f"collision with {c['agent']} ({c['category']}, at fault, {c['kind']}) at {c['t_s']:.1f} s"
            x, y = (float(v) for v in c["ego_xy"])
        elif reason == "off_road":
            text = f"left the drivable area at {last['t_s']:.1f}-{self.end['t_s']:.1f} s"
        elif reason == "step_limit":
            text = f"the step limit ({len(self.steps)} steps) at {self.end['t_s']:.1f} s"
        else:
            text = f"the scene's end at {self.end['t_s']:.1f} s"
        return Ending(reason, float(self.end["t_s"]), (x, y), text, dict(self.end.get("scores", {})))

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
        return StepView(line, frame, _motion(line["motion"]), self.record(i), *self.paths_ego(i))

    def record(self, i: int) -> RunRecord:
        """Step i's plan as a RunRecord (the identity's backbone, method, prompts and settings; every stage's text)."""
        line = self.steps[i]
        f, plan = line["frame"], line["plan"]
        return RunRecord.from_json({
            "sample_token": f["sample_token"], "scene_name": self.identity["scene"],
            "backbone": self.identity["backbone"], "method": self.identity["method"],
            "prompt_hash": self.identity["prompt_hash"], "settings": self.identity["settings"],
            "status": plan["status"], "message": plan["message"], "pairs": plan["pairs"],
            "trajectory_xy": plan["trajectory_xy"], "gt_future_xy": line["motion"]["future_xy"],
            "past_xy": line["motion"]["past_xy"], "past_speed_mps": line["motion"]["past_speed_mps"],
            "past_curvature_per_m": line["motion"]["past_curvature_per_m"], "intent": plan["intent"],
            "retries": plan["retries"], "notes": plan["notes"],
            "stages": {name: {**st, "seconds": 0.0} for name, st in line["stages"].items()}})

    def paths_ego(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """In step i's ego frame: the logged path (the ghost), the executed path so far, and where the rollout
        ended (None: it has not)."""
        x, y, yaw = self.steps[i]["start_state"][:3]
        T_ego_local = invert(pose_matrix((x, y), yaw))

        def to_ego(xy: np.ndarray) -> np.ndarray:
            return xy @ T_ego_local[:2, :2].T + T_ego_local[:2, 3]
        ending = self.ending()
        end_xy = to_ego(np.array([ending.xy_local], float))[0] if ending is not None else None
        return to_ego(self.logged_local), to_ego(self.executed_local), end_xy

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


class _ReadRollouts(RolloutFile):
    """A rollouts file read only: no line cut, no file made, no handle kept, so that reading one a rollout is
    writing (the inspector's list, a video of a running rollout) never touches it. A line being written is
    not whole yet and is skipped."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self._read()

    def close(self) -> None:
        pass


def load_rollout(folder, which: str | None = None) -> Rollout:
    """The rollout of `folder` whose id is `which`, or the last one of the scene `which` names, or (None) the
    last one written; ValueError when there is none."""
    folder = Path(folder)
    file = _ReadRollouts(folder / ROLLOUTS)
    steps = [r for r in file.records if r["kind"] == "step"]
    ids = [r["rollout"] for r in steps if which is None or which in (r["rollout"], r["identity"]["scene"])]
    if not ids:
        raise ValueError(f"no rollout {which!r} in {folder / ROLLOUTS}" if which else f"no rollout in {folder}")
    rid = ids[-1]
    lines = file.steps(rid)
    return Rollout(folder, rid, lines[0]["identity"], lines, file.end(rid))


@dataclass(frozen=True)
class RolloutEntry:
    """One rollout of a folder's file, as a list shows it."""
    rollout: str  # its id
    scene: str
    identity: dict
    n_steps: int
    end_reason: str | None  # None: unfinished (resumable)

    @property
    def label(self) -> str:
        i = self.identity
        how = f"ended: {self.end_reason.replace('_', ' ')}" if self.end_reason else "unfinished"
        return (f"{self.scene} · {i['backbone']} · {i['method']} · {i['traffic']} · from keyframe "
                f"{i['start_keyframe']} · {self.n_steps} steps, {how} · {self.rollout[:6]}")


def list_rollouts(folder) -> list[RolloutEntry]:
    """Every rollout of `folder`'s rollouts file with at least one step, in the order they were first written."""
    file = _ReadRollouts(Path(folder) / ROLLOUTS)
    first: dict[str, dict] = {}
    for r in file.records:
        if r["kind"] == "step":
            first.setdefault(r["rollout"], r)
    out = []
    for rid, line in first.items():
        end = file.end(rid)
        out.append(RolloutEntry(rid, line["identity"]["scene"], line["identity"], len(file.steps(rid)),
                                end["reason"] if end is not None else None))
    return out


def write_video(rollout: Rollout, path, fps: float = 2.0, layout=None,
                on_frame: Callable[[int, int], None] | None = None) -> int:
    """An mp4 of the rollout, one frame per step (`render.composition.compose`: the camera with the plan and the
    logged future, the bird's-eye view with the executed past); returns the frames written. `on_frame(done,
    total)` after each frame (an exception it raises stops the video there)."""
    from openemma.render.composition import Layout, compose
    from openemma.render.video import VideoWriter
    layout = layout or Layout()
    writer = VideoWriter(path, fps, (layout.width_px, layout.height_px))
    try:
        for i in range(len(rollout.steps)):
            v = rollout.view(i)
            writer.write(compose(v.frame, v.motion, v.record, layout=layout, title=rollout.caption(i)))
            if on_frame is not None:
                on_frame(i + 1, len(rollout.steps))
    finally:
        writer.close()
    return len(rollout.steps)
