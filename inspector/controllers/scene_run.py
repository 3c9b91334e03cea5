"""Run scene: plan every keyframe of a scene (of several, or of an opened results file) with the current
inputs, in a worker thread, cancellable, reusing the runs already made; then the scene table.

`plan_keyframes` is the one loop that plans a list of keyframes; the Record tab's videos use it too.
The strip under the timeline shows, for each keyframe of the scene on screen, its run with the current
inputs (`cells`); the table scores the runs with the project's Table 1 code (`summary_rows`).
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from openemma.backbones import Cancelled
from openemma.evaluation.records import RunKey, RunRecord
from openemma.evaluation.summary import summary_rows
from openemma.metrics import finite
from openemma.planner import METHOD_SPECS

from ..backbone_manager import BackboneChanged
from ..messages import counted, describe_failure
from ..run_store import Run, conventions_first, run_scores
from ..tab_model import TabModel
from ..tab_types import Cell, SceneRow
from .planning import Planning
from .services import TabServices

log = logging.getLogger(__name__)

PREFETCH_KEYFRAMES = 2  # frames loaded ahead while one is planned


@dataclass
class PlannedKeyframes:
    """What `plan_keyframes` gave: the run of each keyframe that has one, the error of each that failed."""
    runs: dict[str, Run] = field(default_factory=dict)  # sample token -> run
    errors: dict[str, str] = field(default_factory=dict)  # sample token -> what went wrong, for a person
    n_planned: int = 0  # runs made now (the others came from the cache)


def plan_keyframes(model: TabModel, services: TabServices, planning: Planning, tokens: list[str],
                   cancel: threading.Event, on_progress: Callable[[int, int, PlannedKeyframes], None],
                   plan_missing: bool = True) -> PlannedKeyframes:
    """The run of each keyframe with the tab's inputs when called: the cached one or, with `plan_missing`,
    one planned now (`Planning.plan`) on the backbone loaded when called.

    Raises Cancelled once `cancel` is set or the tab closes, and BackboneChanged when another tab swaps the
    backbone; a keyframe whose planning fails otherwise is noted in `errors` and the loop goes on."""
    inputs, app = model.state.inputs, services.app
    settings = inputs.run_settings()
    seen = app.backbones.current
    keys = [RunKey(t, inputs.experiment()) for t in tokens]  # fixed now: edits made meanwhile change nothing here
    out = PlannedKeyframes()
    for i, (token, key) in enumerate(zip(tokens, keys)):
        if cancel.is_set() or services.is_closed():
            raise Cancelled("cancelled between keyframes")
        run = model.lookup(key)
        if run is None and plan_missing:
            app.frames.prefetch(tokens[i + 1:i + 1 + PREFETCH_KEYFRAMES])
            try:
                run, _ = planning.plan(app.frames.get(token), inputs.prompts, inputs.method, settings, cancel=cancel,
                                       expected=seen)
                out.n_planned += 1
            except (Cancelled, BackboneChanged):
                raise
            except Exception as exc:  # noqa: BLE001 - one keyframe's failure is reported; the others go on
                log.exception("planning keyframe %s failed", token)
                out.errors[token] = describe_failure(exc)
        if run is not None:
            out.runs[token] = run
        on_progress(i + 1, len(tokens), out)
    return out


def cell_of(record: RunRecord | None) -> Cell:
    """A strip cell: the run's L2 at 3 s in its method's convention, failed, unparsed, or short of 3 s (a
    parsed plan whose ground truth ends first, as at a scene's end; Table 1 counts it unparsed too)."""
    if record is None:
        return Cell("none")
    if not record.trajectory_xy:  # nothing parsed
        return Cell("unparsed")
    scores = run_scores(record)  # its own convention, as the record names it
    l2_3s_m = finite(scores.get("3s"))
    if l2_3s_m is None or finite(scores.get("1s")) is None or finite(scores.get("2s")) is None:
        return Cell("short")
    return Cell("failed" if scores.get("failed") else "scored", l2_3s_m)


def table_conventions(method: str) -> tuple[str, ...]:
    """The method's own convention first, then stp3 and uniad (both scored from the stored trajectory), as a
    run's own table has them (run_store.run_conventions)."""
    return conventions_first(METHOD_SPECS[method].convention)


def scene_row(name: str, n_keyframes: int, planned: PlannedKeyframes, conventions: tuple[str, ...]) -> SceneRow:
    """One line of the scene table: Table 1's columns (`summary_rows`) of the runs, per convention, each row with
    the runs' PDMS, EPDMS and PDM term means and the records each is over (`pdm_columns`, part of every row)."""
    records = [r.record for r in planned.runs.values()]
    by_convention = {r["convention"]: r for r in summary_rows(records) if r["convention"] in conventions}
    seconds = [rec.seconds for rec in records]
    return SceneRow(name, n_keyframes, len(records), planned.n_planned, len(planned.errors), by_convention,
                    float(np.mean(seconds)) if seconds else None)


class SceneRun:
    """The Run scene button: one scene run at a time per tab, in its own thread; `busy` is "scene run"."""

    def __init__(self, model: TabModel, services: TabServices, planning: Planning,
                 show_table: Callable[[list[SceneRow], SceneRow | None, tuple[str, ...], str], None]):
        """`show_table(rows, total, conventions, variant)`: the scene table so far (ScenePanel.show_table)."""
        self.model, self.services, self.planning, self.show_table = model, services, planning, show_table
        self._cancel = threading.Event()

    @property
    def busy(self) -> bool:
        return self.model.state.busy == "scene run"

    def cancel(self) -> None:
        self._cancel.set()

    def cells(self, scene_name: str) -> list[Cell]:
        """The strip of a scene: each keyframe's run with the current inputs (none where there is none)."""
        return [cell_of(r.record if r is not None else None) for r in self.model.runs_with_inputs(scene_name)]

    def start(self, groups: list[tuple[str, list[str]]]) -> bool:
        """Plan `groups` (scene name, its keyframes to plan); False (with a message) when it cannot start."""
        notify, state = self.services.notify, self.model.state
        inputs = state.inputs
        refused = self.model.begin("scene run", "Run scene")
        if refused is not None:
            notify(*refused, True)
            return False
        self._cancel.clear()
        self.services.report_run("Run scene: starting…", 0.0)
        settings = inputs.run_settings().identity()
        variant = " · ".join([inputs.backbone, inputs.method, f"prompts {inputs.prompts.hash[:8]}"]
                             + [f"{k}={v}" for k, v in settings.items()])
        threading.Thread(target=self._run, args=(groups, inputs.method, variant), daemon=True,
                         name=f"scene-run-{self.services.client_id}").start()
        return True

    def _run(self, groups: list[tuple[str, list[str]]], method: str, variant: str) -> None:
        services, t0 = self.services, time.perf_counter()
        report, notify = services.report_run, services.notify
        conventions = table_conventions(method)
        total, done = sum(len(tokens) for _, tokens in groups), 0
        rows: list[SceneRow] = []
        merged = PlannedKeyframes()
        try:
            for name, tokens in groups:
                def progress(i: int, n: int, so_far: PlannedKeyframes, name=name, done=done) -> None:
                    report(f"Run scene: {name}, keyframe {i} of {n} ({so_far.n_planned} planned, "
                           f"{len(so_far.runs) - so_far.n_planned} reused).", 100.0 * (done + i) / total)
                    self.model.progress("scene run", f"keyframe {done + i} of {total}")
                    view = self.model.state.view
                    if view is not None and view.frame.scene_name == name:
                        services.redraw()  # the strip shows the runs made so far
                planned = plan_keyframes(self.model, services, self.planning, tokens, self._cancel, progress)
                done += len(tokens)
                merged.runs.update(planned.runs)
                merged.errors.update(planned.errors)
                merged.n_planned += planned.n_planned
                rows.append(scene_row(name, len(tokens), planned, conventions))
                self.show_table(rows, self._total(rows, merged, conventions), conventions, variant)
            reused = len(merged.runs) - merged.n_planned
            report(f"Run scene: {counted(total, 'keyframe')} in {time.perf_counter() - t0:.1f} s ({merged.n_planned} "
                   f"planned, {reused} reused, {len(merged.errors)} failed).")
            if merged.errors:
                token, error = next(iter(merged.errors.items()))
                notify("Some keyframes were not planned", f"{len(merged.errors)} of {counted(total, 'keyframe')} "
                       f"failed; the first ({token}): {error}", True)
        except Cancelled:
            report("Run scene: cancelled; the runs made so far are kept.")
            notify("Scene run cancelled", "The runs planned so far are kept; the other keyframes were not planned.",
                   False)
        except BackboneChanged as exc:
            report("Run scene: stopped, the backbone changed.", error=True)
            notify("Scene run stopped", str(exc), True)
        except Exception as exc:  # noqa: BLE001 - a failed scene run is reported, the session goes on
            log.exception("a scene run failed")
            report(f"Run scene failed: {describe_failure(exc)}", error=True)
            notify("Scene run failed", describe_failure(exc), True)
        finally:
            self.model.end("scene run")
            self.model.show_run(None)  # the keyframe on screen shows the run made for it; the strip follows

    @staticmethod
    def _total(rows: list[SceneRow], merged: PlannedKeyframes, conventions) -> SceneRow | None:
        """The table's last line, over every scene of the run (only when there are several)."""
        if len(rows) < 2:
            return None
        return scene_row(f"All {len(rows)} scenes", sum(r.n_keyframes for r in rows), merged, conventions)
