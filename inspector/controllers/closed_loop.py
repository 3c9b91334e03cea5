"""Closed loop in a tab: a rollout from the shown keyframe with the tab's backbone, prompts and planner inputs,
each step streamed into the view as it is planned; rollouts opened from their folders as scenes.

A rollout (`openemma.closed_loop`) is a scene of its own in the tab (`TabModel.put_rollout`): one keyframe per
step, its frame the rendered one, its run the plan the step executed. The loop runs in a worker thread with
`busy` "closed loop"; it takes the shared backbone's lock for each step's planning alone (`_StepPlanner`), so
other tabs plan between its steps, and it stops at a backbone another tab swapped in. Cancel stops it at the
next stage; its steps are kept (the rollouts file is resumable: Closed loop again with the same inputs goes on).
Rollouts run here go to the cache's `runs/closed-loop/<rollout id>/`, one folder per identity.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from cachetools import LRUCache

from openemma.backbones import Cancelled
from openemma.closed_loop.replay import Ending, Rollout, RolloutEntry, list_rollouts, load_rollout
from openemma.closed_loop.rollout_file import ROLLOUTS
from openemma.closed_loop.runner import DEMO_SCENES, ClosedLoop, RolloutSpec, rollout_id, rollout_identity
from openemma.demo.scenarios import N_KEYFRAMES
from openemma.planner import Planner
from openemma.render.drawing import scale_intrinsics

from ..backbone_manager import BackboneChanged, LoadedBackbone
from ..frames import IMAGE_WIDTH_PX, FrameView, map_meshes
from ..messages import describe_failure
from ..offers import files_named
from ..tab_model import TabModel
from ..tab_types import OpenedRollout
from .services import TabServices

log = logging.getLogger(__name__)

ROLLOUTS_FOLDER = ("runs", "closed-loop")  # under the inspector's cache: where the tab's rollouts go
TRAFFIC_MODES = ("log", "reactive")
EGO_MODELS = ("convention", "bicycle")
MAX_STEPS = N_KEYFRAMES - 1  # a rollout from a demo scene's first keyframe to its last
DEMO_MANIFEST = "manifest.json"  # what the demo build writes at its dataroot (openemma.demo.cache)

_running: set[str] = set()  # rollout ids being run by some tab of this server (one runner per rollouts file)
_running_lock = threading.Lock()


@dataclass(frozen=True)
class ClosedLoopOptions:
    """What the Closed loop folder sets besides the tab's inputs."""
    traffic: str = "log"
    ego_model: str = "convention"
    max_steps: int | None = None  # None: to the scene's last keyframe


@dataclass(frozen=True)
class StepPaths:
    """What the 3D view adds on a rollout's step, in its ego frame (x forward, y left, metres)."""
    logged_xy: np.ndarray  # (n, 2) the logged ego path: the ghost
    executed_xy: np.ndarray  # (m, 2) the executed rear-axle path at 10 Hz, the rollout's whole so far
    end_xy: np.ndarray | None  # (2,) where the rollout ended (None: not ended)
    ending: Ending | None


def demo_seed(dataroot) -> int | None:
    """The seed of the demo dataset at `dataroot` (from the manifest its build writes); None: not the demo."""
    try:
        return int(json.loads((Path(dataroot) / DEMO_MANIFEST).read_text())["seed"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def rollout_files(roots) -> dict[str, Path]:
    """label (ROOT-NAME/relative folder) -> the folder of a rollouts.jsonl under `roots`, newest first (as the
    results files are offered; rendered frames' folders not entered)."""
    return {label: path.parent for label, path in files_named(roots, ROLLOUTS, skip_dirs=("frames",)).items()}


def listed_rollouts(roots) -> dict[str, tuple[Path, RolloutEntry]]:
    """Every rollout of the rollouts files under `roots`, by its label in a list ('FOLDER · scene · ...')."""
    out = {}
    for label, folder in rollout_files(roots).items():
        try:
            entries = list_rollouts(folder)
        except (OSError, ValueError) as exc:
            log.warning("could not read the rollouts of %s: %s", folder, exc)
            continue
        for entry in entries:
            out[f"{label} · {entry.label}"] = (folder, entry)
    return out


def step_view(rollout: Rollout, i: int, name: str, maps=None, dataset=None) -> FrameView:
    """Step i of a rollout as a keyframe view of the scene `name` (its index: the step), the image downscaled as
    the dataset's are; with `maps` and the demo `dataset` holding the scene, the map around the executed pose."""
    v = rollout.view(i)
    frame = dataclasses.replace(v.frame, scene_name=name, index_in_scene=i)
    w, h = frame.image_size_wh
    scale = IMAGE_WIDTH_PX / w
    size = (IMAGE_WIDTH_PX, round(h * scale))
    error = None
    try:
        image = cv2.resize(frame.image_rgb, size, interpolation=cv2.INTER_AREA)
    except Exception as exc:  # noqa: BLE001 - a step without its image (a --no-sensors rollout) still shows
        error = "no camera image" if not frame.image_path else str(exc)
        image = np.full((size[1], size[0], 3), 40, np.uint8)
    frame_map = None
    if maps is not None and dataset is not None:
        try:  # the map is looked up by a keyframe of the same scene (its location), placed by the step's pose
            key = dataset.sample_tokens(v.frame.scene_name)[v.frame.index_in_scene]
            frame_map = maps.frame_map(dataclasses.replace(v.frame, sample_token=key))
        except Exception:  # noqa: BLE001 - no map: the step shows without it
            log.warning("no map for step %d of rollout %s", i, rollout.rollout, exc_info=True)
    view = FrameView(frame, v.motion, image, scale_intrinsics(frame.K, scale), error=error, map=frame_map,
                     map_meshes=map_meshes(frame_map) if frame_map is not None else None)
    if frame.sweeps:
        view.point_colors("height")
    return view


class _StepPlanner:
    """The tab's Planner for one rollout: each step's planning takes the shared backbone's lock alone (waiting
    in 0.2 s steps, so Cancel works) and refuses a backbone another tab loaded meanwhile."""

    def __init__(self, planner: Planner, manager, expected: LoadedBackbone):
        self.planner, self.manager, self.expected = planner, manager, expected
        self.backbone, self.method = planner.backbone, planner.method
        self.prompts, self.integration = planner.prompts, planner.integration

    def plan_batch(self, items, cancel: threading.Event | None = None, on_stage=None):
        while not self.manager.lock.acquire(timeout=0.2):
            if cancel is not None and cancel.is_set():
                raise Cancelled("cancelled before the backbone was free")
        try:
            current = self.manager.current
            if current is not self.expected:
                raise BackboneChanged(f"Another browser tab loaded {current.label} in place of "
                                      f"{self.expected.label}; the rollout's steps so far are kept. Press Closed "
                                      f"loop again to go on with {current.label} (a rollout of its own).")
            return self.planner.plan_batch(items, cancel, on_stage)
        finally:
            self.manager.lock.release()


class ClosedLoopRun:
    """The Closed loop button and the opened rollouts of one tab."""

    def __init__(self, model: TabModel, services: TabServices, listed: Callable[[OpenedRollout], None],
                 follow: Callable[[str, int], None]):
        """`listed(opened)`: a rollout opened or grown (the timeline lists it as a scene); `follow(scene, i)`: show
        keyframe i of a scene (the newest step, while the user follows the run)."""
        self.model, self.services, self.listed, self.follow = model, services, listed, follow
        self._cancel = threading.Event()
        self._views: LRUCache[str, FrameView] = LRUCache(maxsize=24)
        self._views_lock = threading.Lock()

    @property
    def folder(self) -> Path:
        return Path(self.services.app.cache_dir).joinpath(*ROLLOUTS_FOLDER)

    def cancel(self) -> None:
        self._cancel.set()

    # --- views of the steps -------------------------------------------------------------------------------
    def view_of(self, sample_token: str) -> FrameView | None:
        """The keyframe view of a rollout's step (made once, kept in a small cache); None for a dataset keyframe."""
        found = self.model.rollout_step(sample_token)
        if found is None:
            return None
        with self._views_lock:
            view = self._views.get(sample_token)
        if view is None:
            opened, i = found
            app = self.services.app
            same_world = demo_seed(app.dataset.dataroot) == opened.rollout.identity["seed"]
            view = step_view(opened.rollout, i, opened.name, app.maps if same_world else None,
                             app.dataset if same_world else None)
            with self._views_lock:
                self._views[sample_token] = view
        return view

    def paths_of(self, sample_token: str | None) -> StepPaths | None:
        """The ghost, the executed path and the end on a rollout's step, from the rollout as it is now."""
        found = self.model.rollout_step(sample_token) if sample_token is not None else None
        if found is None:
            return None
        opened, i = found
        return StepPaths(*opened.rollout.paths_ego(i), opened.rollout.ending())

    # --- opening ------------------------------------------------------------------------------------------
    def open(self, folder: Path, rollout: str) -> OpenedRollout:
        """Open the rollout `rollout` (its id) of a folder as a scene; ValueError when it has none."""
        opened, _ = self.model.put_rollout(load_rollout(folder, rollout), str(folder))
        self.listed(opened)
        return opened

    # --- running ------------------------------------------------------------------------------------------
    def start(self, options: ClosedLoopOptions) -> bool:
        """A rollout from the shown keyframe; False (with a message) when it cannot start."""
        notify, state = self.services.notify, self.model.state
        view, inputs = state.view, state.inputs
        refused = self.model.refusal()  # before a Planner is made of the prompts
        if refused is not None:
            notify(*refused, True)
            return False
        why = self._cannot_start(view)
        if why is not None:
            notify("Closed loop not started", why, True)
            return False
        app = self.services.app
        seen = app.backbones.current
        settings = inputs.run_settings(carried=inputs.carry_intent)
        spec = RolloutSpec(view.frame.scene_name, view.frame.index_in_scene, options.max_steps, options.traffic,
                           options.ego_model, seed=demo_seed(app.dataset.dataroot))
        planner = Planner(seen.backbone, inputs.prompts, inputs.method, **settings.planner_options())
        rid = rollout_id(rollout_identity(spec, planner, settings))
        with _running_lock:
            if rid in _running:
                notify("Closed loop not started", "Another browser tab is running this very rollout (same keyframe, "
                       "inputs and options): open it from the list once it has ended.", True)
                return False
            refused = self.model.begin("closed loop", f"Closed loop from {spec.scene} keyframe {spec.start_keyframe}")
            if refused is not None:  # another start won the race
                notify(*refused, True)
                return False
            _running.add(rid)
        self._cancel.clear()
        self.services.report_run("Closed loop: starting…", 0.0)
        threading.Thread(target=self._run, args=(spec, _StepPlanner(planner, app.backbones, seen), settings, rid,
                                                 (view.frame.scene_name, view.frame.index_in_scene)),
                         daemon=True, name=f"closed-loop-{self.services.client_id}").start()
        return True

    def _cannot_start(self, view) -> str | None:
        if view is None:
            return "No keyframe is shown yet."
        if self.model.rollout_step(view.frame.sample_token) is not None:
            return ("This is a step of a rollout. Show a keyframe of a demo scene (Scene › Scene) to start a "
                    "rollout from it.")
        if demo_seed(self.services.app.dataset.dataroot) is None or view.frame.scene_name not in DEMO_SCENES:
            return ("Closed loop drives the demo world (openemma.demo), which renders what the car sees from any "
                    "pose; this dataset is not the demo, so there is no world to render. Start the inspector "
                    "without --dataroot.")
        if view.frame.index_in_scene > N_KEYFRAMES - 2:
            return f"Keyframe {view.frame.index_in_scene} is the scene's last: start from an earlier one."
        return None

    def _run(self, spec: RolloutSpec, planner: _StepPlanner, settings, rid: str, start: tuple[str, int]) -> None:
        services, t0 = self.services, time.perf_counter()
        report, notify = services.report_run, services.notify
        out = self.folder / rid
        n_steps = spec.n_steps
        live: list[Rollout] = []

        def on_step(line: dict) -> None:
            if not live:
                rollout = Rollout(out, line["rollout"], line["identity"], [line], None)
            else:
                rollout = live[0].with_step(line)
            live[:] = [rollout]
            self._grow(rollout, str(out), start)
            done = len(rollout.steps)
            report(f"Closed loop: step {done} of at most {n_steps} ({spec.scene}, {line['t_s']:.1f} s, "
                   f"{line['plan']['status']}).", 100.0 * done / n_steps)
            self.model.progress("closed loop", f"step {done} of at most {n_steps}")
            if services.is_closed():
                self._cancel.set()

        try:
            outcome = ClosedLoop(spec).run(planner, out, settings, detect=services.app.detect, cancel=self._cancel,
                                           on_step=on_step)
            rollout = Rollout(out, outcome.rollout, outcome.identity, list(outcome.steps), outcome.end)
            self._grow(rollout, str(out), start)
            ending = rollout.ending()
            again = " (finished before: shown as it was)" if outcome.n_planned == 0 else \
                f" ({outcome.resumed_from} steps resumed)" if outcome.resumed_from else ""
            report(f"Closed loop: {len(rollout.steps)} steps in {time.perf_counter() - t0:.1f} s{again}; ended: "
                   f"{ending.text if ending else 'not ended'}.", 100.0)
        except Cancelled:
            report("Closed loop: cancelled; its steps are kept (Closed loop again from this keyframe goes on).")
            notify("Closed loop cancelled", "The steps planned so far are kept and shown.", False)
        except BackboneChanged as exc:
            report("Closed loop: stopped, the backbone changed.", error=True)
            notify("Closed loop stopped", str(exc), True)
        except Exception as exc:  # noqa: BLE001 - a failed rollout is reported, the session goes on
            log.exception("a closed-loop rollout failed")
            report(f"Closed loop failed: {describe_failure(exc)}", error=True)
            notify("Closed loop failed", describe_failure(exc), True)
        finally:
            with _running_lock:
                _running.discard(rid)
            self.model.end("closed loop")

    def _grow(self, rollout: Rollout, source: str, start: tuple[str, int]) -> None:
        """The rollout as it is now into the model and the timeline; the view follows its newest step while the
        user is on the start keyframe or on the step before."""
        opened, go = self.model.put_rollout(rollout, source, follow_from=start)
        self.listed(opened)
        if go is not None and not self.services.is_closed():
            self.follow(*go)
