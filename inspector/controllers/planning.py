"""Planning the shown keyframe: one run at a time per tab, in a worker, cancellable, on the backbone the user saw.

A run is a RunJob whose `future` resolves to the intent the run stated (None when it was
cancelled or failed), so that the play chain waits on it instead of polling.
"""
from __future__ import annotations

import threading
import traceback
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field

from openemma.backbones import Cancelled
from openemma.evaluation.records import plan_record
from openemma.evaluation.safety_scores import sample_safety
from openemma.planner import METHOD_SPECS, Planner
from openemma.planner.settings import RunSettings

from ..backbone_manager import BackboneChanged, LoadedBackbone
from ..messages import describe_failure
from ..run_store import Run


@dataclass
class RunJob:
    sample_token: str
    cancel: threading.Event
    label: str
    backbone: LoadedBackbone  # the one the user saw when pressing Run; the run uses no other
    future: Future = field(default_factory=Future)  # -> the stated intent, or None


class Planning:
    def __init__(self, session):
        self.s = session
        self.job: RunJob | None = None
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix=f"run-{session.client.client_id}")
        self._starting = threading.Lock()

    def start(self, *, stage2_only: bool, prev_intent: str | None = None) -> RunJob | None:
        """Start planning the shown keyframe; None (with a message) when it cannot start."""
        s = self.s
        with self._starting:  # two presses of Run (or R) at once start one job
            if self.job is not None or s.scene_run.busy:
                s.notify("A run is in progress", "Wait for it or press Cancel.", True)
                return None
            return self._start(stage2_only, prev_intent)

    def _start(self, stage2_only: bool, prev_intent: str | None) -> RunJob | None:
        s = self.s
        view = s.view
        if view is None:
            return None
        if s.prompt_panel.problem is not None:  # the button is off then; a hand-made message gets the reason
            s.notify("Fix the prompt first", s.prompt_panel.problem, True)
            return None
        method = s.prompt_panel.method_name
        reasoning = {st.name for st in METHOD_SPECS[method].reasoning}
        if stage2_only and not reasoning:
            s.notify("Nothing to reuse", f"The {method} method has no stage 1 to reuse. Pick openemma or lightemma as "
                     "Method in the Prompts tab, or press Run.", True)
            return None
        stage1 = {k: v for k, v in s.stage1_editor.values().items() if k in reasoning} if stage2_only else None
        if stage2_only and not any(t.strip() for t in stage1.values()):
            s.notify("No stage-1 text", "Press Run once for this keyframe, or type the stage-1 texts under "
                     "Prompts › Stage-1 text for 'Run stage 2 only'.", True)
            return None
        settings = s.run_settings(carried=prev_intent is not None)
        seen = s.app.backbones.current
        job = RunJob(view.frame.sample_token, threading.Event(),
                     f"running {seen.label} on keyframe {view.frame.index_in_scene}", seen)
        self.job = job
        s.set_running(True)
        prompts = s.prompt_panel.prompts
        self._pool.submit(self._run, job, view, prompts, method, stage1, settings, prev_intent)
        s.redraw()
        return job

    def cancel(self) -> None:
        if self.job is not None:
            self.job.cancel.set()

    def _run(self, job: RunJob, view, prompts, method: str, stage1, settings: RunSettings,
             prev_intent: str | None) -> None:
        s = self.s
        total = len(METHOD_SPECS[method].stages) if stage1 is None else 1
        done = []

        def on_stage(name, out) -> None:
            done.append(name)
            s.report_run(f"{name}: {out.seconds:.2f} s", 100.0 * min(len(done), total) / total)

        intent = None
        try:
            s.report_run("waiting for the backbone…")
            run, result = self.plan(view, prompts, method, settings, prev_intent=prev_intent, cancel=job.cancel,
                                    stage1=stage1, on_stage=on_stage, expected=job.backbone)
            intent = result.intent
            s.report_run(f"done: {result.status} in {result.seconds:.1f} s")
            if s.view is not None and s.view.frame.sample_token == job.sample_token:
                s.shown = run
            else:
                s.notify("Run finished", f"Keyframe {view.frame.index_in_scene} of {view.frame.scene_name}: "
                         f"{result.status}. It shows when you go back there.", False)
        except Cancelled:
            s.report_run("cancelled")
            s.notify("Run cancelled", "Nothing was stored.", False)
        except BackboneChanged as exc:
            s.report_run("not run: the backbone changed")
            s.notify("Run not started", str(exc), True)
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, the session goes on
            traceback.print_exc()
            s.report_run(f"failed: {describe_failure(exc)}", error=True)
            s.notify("Run failed", describe_failure(exc), True)
        finally:
            self.job = None
            job.future.set_result(intent)
            if not s.closed:
                s.set_running(False)
                s.redraw()

    def plan(self, view, prompts, method: str, settings: RunSettings, *, prev_intent: str | None = None,
             cancel: threading.Event | None = None, stage1=None, on_stage=None,
             expected: LoadedBackbone | None = None) -> tuple[Run, object]:
        """Plan one keyframe with the loaded backbone; store and return the run and the PlanResult.

        With `expected`, raise BackboneChanged instead of running on any other backbone."""
        s, cancel = self.s, cancel or threading.Event()
        manager = s.app.backbones
        while not manager.lock.acquire(timeout=0.2):
            if cancel.is_set():
                raise Cancelled("cancelled before the backbone was free")
        try:
            current = manager.current
            if expected is not None and current is not expected:
                raise BackboneChanged(f"While this run waited, another browser tab loaded {current.label} in place "
                                      f"of {expected.label}. Press Run again to plan with {current.label}.")
            backbone = current.backbone
            s.report_run(f"running {backbone.name}…")
            planner = Planner(backbone, prompts, method, **settings.planner_options())
            item, extra = settings.plan_item(s.app.dataset, view.frame.sample_token, backbone.uses_images,
                                             s.app.detect, view.frame, view.motion)
            item.prev_intent, item.stage1 = prev_intent, stage1
            (result,) = planner.plan_batch([item], cancel, on_stage)
        finally:
            manager.lock.release()
        for note in result.notes:
            s.notify("Note", note, False)
        # collision and off-road as openemma-eval computes them (off-road where the keyframe has a map)
        safety = sample_safety(s.app.dataset, view.frame, result.trajectory_xy, view.motion.future_xy, s.app.maps)
        record = plan_record(view.frame.sample_token, view.frame.scene_name, view.motion, result,
                             settings.identity(), previous_intent=prev_intent, safety=safety, **extra)
        return s.app.runs.add(record), result

    def close(self) -> None:
        self.cancel()
        self._pool.shutdown(wait=False)
