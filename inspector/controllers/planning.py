"""Planning the shown keyframe: one run at a time per tab, in a worker, cancellable, on the backbone the user saw.

A run is a RunJob whose `future` resolves to the intent the run stated (None when it was
cancelled or failed), so that the play chain waits on it instead of polling.
"""
from __future__ import annotations

import logging
import threading
from concurrent.futures import Future
from dataclasses import dataclass, field

from openemma.backbones import Cancelled
from openemma.evaluation.plan_records import plan_records
from openemma.evaluation.records import Experiment, RunKey, RunRecord
from openemma.planner import METHOD_SPECS, Planner
from openemma.planner.settings import RunSettings

from ..backbone_manager import BackboneChanged, LoadedBackbone
from ..messages import describe_failure
from ..run_store import Run
from ..tab_model import TabModel
from .services import TabServices

log = logging.getLogger(__name__)


@dataclass
class RunJob:
    sample_token: str
    cancel: threading.Event
    label: str
    backbone: LoadedBackbone  # the one the user saw when pressing Run; the run uses no other
    future: Future = field(default_factory=Future)  # -> the stated intent, or None


class Planning:
    """Run and "Run stage 2 only": one job at a time per tab, the tab's `busy` is "run" meanwhile."""

    def __init__(self, model: TabModel, services: TabServices):
        self.model, self.services = model, services
        self.job: RunJob | None = None

    def start(self, *, stage2_only: bool, prev_intent: str | None = None,
              stage1_texts: dict[str, str] | None = None) -> RunJob | None:
        """Start planning the shown keyframe; None (with a message) when it cannot start: the tab is busy
        (a run, a scene run or a recording), the prompt is invalid, or stage 2 has nothing to reuse.
        `stage1_texts`: the texts "Run stage 2 only" reuses."""
        state, notify = self.model.state, self.services.notify
        view, inputs = state.view, state.inputs
        if view is None:
            return None
        if self.model.rollout_step(view.frame.sample_token) is not None:  # R, or Plan while playing, on a step
            notify("A step of a rollout", "Its plan was made as the rollout drove; the dataset has no future for it "
                   "to score a new one against. Show a keyframe of the scene (Scene › Scene) to run the planner.", True)
            return None
        method = inputs.method
        reasoning = {st.name for st in METHOD_SPECS[method].reasoning}
        if stage2_only and not reasoning:
            notify("Nothing to reuse", f"The {method} method has no stage 1 to reuse. Pick openemma or lightemma as "
                   "Method in the Prompts tab, or press Run.", True)
            return None
        stage1 = {k: v for k, v in (stage1_texts or {}).items() if k in reasoning} if stage2_only else None
        if stage2_only and not any(t.strip() for t in stage1.values()):
            notify("No stage-1 text", "Press Run once for this keyframe, or type the stage-1 texts under "
                   "Prompts › Stage-1 text for 'Run stage 2 only'.", True)
            return None
        seen = self.services.app.backbones.current
        job = RunJob(view.frame.sample_token, threading.Event(),
                     f"running {seen.label} on keyframe {view.frame.index_in_scene}", seen)
        refused = self.model.begin("run", job.label, job.sample_token)
        if refused is not None:  # busy, or a prompt problem (the button is off then; R gets the reason)
            notify(*refused, True)
            return None
        self.job = job
        self.services.report_run("starting…", 0.0)
        # a daemon thread: a run waiting on a server when the inspector stops must not hold its exit
        threading.Thread(target=self._run, args=(job, view, inputs.prompts, method, stage1,
                                                 inputs.run_settings(carried=prev_intent is not None), prev_intent),
                         daemon=True, name=f"run-{self.services.client_id}").start()
        return job

    def cancel(self) -> None:
        if self.job is not None:
            self.job.cancel.set()

    def _run(self, job: RunJob, view, prompts, method: str, stage1, settings: RunSettings,
             prev_intent: str | None) -> None:
        services = self.services
        report, notify = services.report_run, services.notify
        total = len(METHOD_SPECS[method].stages) if stage1 is None else 1
        done = []

        def on_stage(name, out) -> None:
            done.append(name)
            report(f"{name}: {out.seconds:.2f} s", 100.0 * min(len(done), total) / total)

        intent = None
        try:
            report("waiting for the backbone…")
            run, result = self.plan(view, prompts, method, settings, prev_intent=prev_intent, cancel=job.cancel,
                                    stage1=stage1, on_stage=on_stage, expected=job.backbone)
            intent = result.intent
            report(f"done: {result.status} in {result.seconds:.1f} s")
            if not self.model.run_stored(run):
                notify("Run finished", f"Keyframe {view.frame.index_in_scene} of {view.frame.scene_name}: "
                       f"{result.status}. It shows when you go back there.", False)
        except Cancelled:
            report("cancelled")
            notify("Run cancelled", "Nothing was stored.", False)
        except BackboneChanged as exc:
            report("not run: the backbone changed")
            notify("Run not started", str(exc), True)
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, the session goes on
            log.exception("a run failed")
            report(f"failed: {describe_failure(exc)}", error=True)
            notify("Run failed", describe_failure(exc), True)
        finally:
            self.job = None
            self.model.end("run")
            job.future.set_result(intent)

    def plan(self, view, prompts, method: str, settings: RunSettings, *, prev_intent: str | None = None,
             cancel: threading.Event | None = None, stage1=None, on_stage=None,
             expected: LoadedBackbone | None = None) -> tuple[Run, object]:
        """Plan one keyframe with the loaded backbone; store and return the run and the PlanResult.

        With `expected`, raise BackboneChanged instead of running on any other backbone."""
        app, cancel = self.services.app, cancel or threading.Event()
        manager = app.backbones
        while not manager.lock.acquire(timeout=0.2):
            if cancel.is_set():
                raise Cancelled("cancelled before the backbone was free")
        try:
            current = manager.current
            if expected is not None and current is not expected:
                raise BackboneChanged(f"While this run waited, another browser tab loaded {current.label} in place "
                                      f"of {expected.label}. Press Run again to plan with {current.label}.")
            backbone = current.backbone
            self.services.report_run(f"running {backbone.name}…")
            planner = Planner(backbone, prompts, method, **settings.planner_options())
            # scored as openemma-eval scores (collision, and off-road where the keyframe has a map)
            experiment = Experiment.of(backbone.name, method, prompts.hash, settings.identity())

            def stored(sample_token: str) -> RunRecord | None:  # EC: this experiment's run at the keyframe before
                run = self.model.lookup(RunKey(sample_token, experiment))
                return run.record if run is not None else None

            (planned,) = plan_records(app.dataset, planner, [view.frame.sample_token], settings, maps=app.maps,
                                      detect=app.detect, views=[(view.frame, view.motion)], stage1=stage1,
                                      previous_intent=prev_intent, cancel=cancel, on_stage=on_stage,
                                      previous_record=stored)
        finally:
            manager.lock.release()
        for note in planned.result.notes:
            self.services.notify("Note", note, False)
        return app.runs.add(planned.record), planned.result

    def close(self) -> None:
        self.cancel()
