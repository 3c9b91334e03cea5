"""One browser tab's state as a frozen value, and the rules that change it, without viser.

The view (`session.py`) builds the panels and draws a `TabState`; the panels write what the user changed
into the model (`set_inputs`, `set_layers`), the controllers report what they did (a run stored, a keyframe
reached, boxes detected), and every change makes a new state under the model's one lock and tells the
listeners (the view redraws). So what a run is (its experiment), which runs are shown and compared, what
a layout restores, where an opened results file goes and whether the tab is busy are decided here, and
tested without a browser (tests/test_tab_model.py).
"""
from __future__ import annotations

import contextlib
import dataclasses
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from openemma.evaluation.records import Experiment, RunKey, RunRecord
from openemma.planner.settings import RunSettings
from openemma.prompts import PromptSet
from openemma.render.drawing import COMPARE_PALETTE

from .run_store import OpenedResults, Run, RunStore, run_scores
from .saved_layouts import Layout
from .tab_types import Busy, LayerSettings, OpenedRollout

Refusal = tuple[str, str]  # why something did not start, as a message's title and body for a person


@dataclass(frozen=True)
class PlanInputs:
    """What a run started now uses besides the keyframe, as the panels last wrote it."""
    backbone: str = "kinematic"  # the label of the loaded backbone
    method: str = "openemma"
    prompts: PromptSet = field(default_factory=PromptSet.default)
    prompt_problem: str | None = None  # why the prompts on screen cannot run (None: they can)
    settings: RunSettings = RunSettings()  # the Inputs panel and the Model tab's temperature; never carried
    stage1_texts: Mapping[str, str] = field(default_factory=dict)  # for "Run stage 2 only"
    plan_while_playing: bool = False
    carry_intent: bool = True  # while playing, keyframe t's intent fills {previous_intent} at t + 1

    def run_settings(self, carried: bool = False) -> RunSettings:
        """The settings of a run started now; `carried` when it gets the previous keyframe's intent."""
        return dataclasses.replace(self.settings, carry_intent=carried)

    def experiment(self, carried: bool = False) -> Experiment:
        return Experiment.of(self.backbone, self.method, self.prompts.hash, self.run_settings(carried).identity())


@dataclass(frozen=True)
class TabState:
    inputs: PlanInputs = PlanInputs()
    layers: LayerSettings = LayerSettings()
    target: tuple[str, int] | None = None  # the keyframe asked for (scene, index); the view follows it
    view: Any = None  # the FrameView on screen (None before the first)
    shown: Run | None = None  # the run drawn in blue
    # The compared variants in slot order (each slot has its colour of COMPARE_PALETTE): each one's
    # experiment, followed from keyframe to keyframe, and the run picked for it.
    slots: tuple[tuple[Experiment, Run], ...] = ()
    compared: tuple[Run | None, ...] = ()  # each slot's run on the shown keyframe (None: none there)
    detected: Any = None  # FrameDetections of the shown keyframe, once the detector is done
    pending: Run | None = None  # a stored run to show once its keyframe is reached
    busy: Busy = "none"
    busy_token: str | None = None  # the keyframe a "run" plans
    busy_label: str = ""  # what the tab is busy with, for a person
    busy_progress: str = ""  # how far it got, for a person ("keyframe 52 of 160")
    # A LiDAR sweep between keyframes on screen: (the keyframe's token, step: 1.. its sweeps after it, -1 its
    # last); the keyframe itself when None or of another keyframe (so any move to a keyframe leaves it).
    sensor: tuple[str, int] | None = None
    rollouts: tuple[OpenedRollout, ...] = ()  # closed-loop rollouts opened as scenes, in the order opened

    @property
    def token(self) -> str | None:
        """The sample token on screen."""
        return self.view.frame.sample_token if self.view is not None else None


class AddResults(Protocol):
    def __call__(self, name: str, records: list[RunRecord], store: RunStore, imported: RunStore,
                 n_not_records: int = 0) -> OpenedResults: ...


class TabModel:
    """The state of one tab and its rules. Thread-safe: every change is made under one lock and replaces
    the state whole, so a reader (the drawing thread) always gets one consistent state."""

    def __init__(self, runs: RunStore, sample_tokens: Callable[[str], list[str]], add_results: AddResults,
                 inputs: PlanInputs = PlanInputs(), layers: LayerSettings = LayerSettings()):
        """`runs`: the server's store, shared by every tab; `sample_tokens(scene)`: a scene's keyframes in order;
        `add_results`: how the server routes an opened file's records (InspectorApp.add_results)."""
        self.runs, self._dataset_tokens, self._add_results = runs, sample_tokens, add_results
        self._step_runs: dict[str, Run] = {}  # a rollout step's sample token -> its run (the plan it executed)
        self.own_runs = RunStore()  # results files this tab opened or uploaded: seen by this tab alone
        self.own_imported = RunStore()  # their runs on samples this dataset does not hold
        self._lock = threading.RLock()
        self._state = TabState(inputs=inputs, layers=layers)
        self._listeners: list[Callable[[TabState], None]] = []
        self._depth, self._draw_due = 0, False  # nesting of `_changing`, and whether its end draws

    @property
    def state(self) -> TabState:
        return self._state

    def on_change(self, listener: Callable[[TabState], None]) -> None:
        """Call `listener(state)` after every change that is drawn."""
        self._listeners.append(listener)

    @contextlib.contextmanager
    def _changing(self):
        """Hold the lock for one change (nested changes join the outer one); the listeners hear of the
        state it leaves once it is over and the lock is released, so a listener may read the model."""
        with self._lock:
            self._depth += 1
            try:
                yield
            finally:
                self._depth -= 1
                due, self._draw_due = self._draw_due and self._depth == 0, self._draw_due and self._depth > 0
                state = self._state
        if due:
            for listener in self._listeners:
                listener(state)

    def _set(self, draw: bool = True, **changes) -> TabState:
        with self._changing():
            self._state = state = dataclasses.replace(self._state, **changes)
            self._draw_due |= draw
        return state

    def sample_tokens(self, scene_name: str) -> list[str]:
        """A scene's keyframes in order: a rollout's steps for an opened rollout's name, else the dataset's."""
        opened = self.rollout_named(scene_name)
        return list(opened.tokens) if opened is not None else self._dataset_tokens(scene_name)

    # --- run identity ------------------------------------------------------------------------------
    def experiment(self, carried: bool = False) -> Experiment:
        """What a run started now would be: the loaded backbone and this tab's inputs."""
        return self._state.inputs.experiment(carried)

    def run_key(self, sample_token: str, carried: bool = False) -> RunKey:
        return RunKey(sample_token, self.experiment(carried))

    def lookup(self, key: RunKey) -> Run | None:
        """A run of the shared store (this server's runs) or, failing that, of the files this tab opened."""
        return self.runs.lookup(key) or self.own_runs.lookup(key)

    def history(self, sample_token: str) -> list[Run]:
        return sorted(self.runs.history(sample_token) + self.own_runs.history(sample_token), key=lambda r: r.run_id)

    def current_run(self, sample_token: str | None) -> Run | None:
        """The run of a keyframe with the current inputs (one planned while playing with a carried intent
        counts too)."""
        if sample_token is None:
            return None
        for carried in (False, True):
            run = self.lookup(self.run_key(sample_token, carried))
            if run is not None:
                return run
        return None

    def runs_with_inputs(self, scene_name: str) -> list[Run | None]:
        """Each keyframe's run of a scene with the current inputs (None where there is none): the strip."""
        experiment = self.experiment()
        return [self.lookup(RunKey(t, experiment)) for t in self.sample_tokens(scene_name)]

    # --- inputs and layers ----------------------------------------------------------------------------
    def set_inputs(self, **changes) -> TabState:
        """Inputs changed (prompts, method, settings, backbone): show the cached run of the new identity."""
        with self._changing():
            inputs = dataclasses.replace(self._state.inputs, **changes)
            self._state = dataclasses.replace(self._state, inputs=inputs)
            shown = self._default_run(self._state.token) if self._state.view is not None else self._state.shown
            return self._set(shown=shown)

    def set_layers(self, layers: LayerSettings) -> TabState:
        return self._set(layers=layers)

    # --- keyframes -----------------------------------------------------------------------------------
    def request_keyframe(self, scene_name: str, index: int) -> None:
        """Ask for a keyframe; the drawing thread reaches it (`arrive`). Only the latest request counts."""
        self._set(draw=False, target=(scene_name, int(index)))

    def clamped_target(self) -> tuple[str, int] | None:
        target = self._state.target
        if target is None:
            return None
        return target[0], max(0, min(target[1], len(self.sample_tokens(target[0])) - 1))

    def _default_run(self, sample_token: str | None) -> Run | None:
        """The run a keyframe shows unless one is picked: a rollout step's own plan, else the current inputs' run."""
        step_run = self._step_runs.get(sample_token) if sample_token is not None else None
        return step_run if step_run is not None else self.current_run(sample_token)

    def arrive(self, view) -> TabState:
        """`view` is on screen: its pending run (a run jumped to) or the run with the current inputs is shown,
        each compared variant's run on it, no boxes yet."""
        with self._changing():
            state, token = self._state, view.frame.sample_token
            pending = state.pending
            shown = pending if pending is not None and pending.record.sample_token == token else self._default_run(token)
            return self._set(view=view, detected=None, pending=None, shown=shown,
                             compared=self._compared_for(token, state.slots))

    def show_sensor(self, sample_token: str, step: int) -> TabState:
        """Show step `step` of the sensor timeline after keyframe `sample_token` (0: the keyframe itself)."""
        return self._set(sensor=(sample_token, int(step)) if step else None)

    def reached_target(self) -> bool:
        state, target = self._state, self.clamped_target()
        return state.view is not None and target is not None and \
            (state.view.frame.scene_name, state.view.frame.index_in_scene) == target

    def set_detected(self, view, found) -> bool:
        """The detector's boxes of `view`, kept only while it is still on screen."""
        with self._changing():
            if self._state.view is not view:
                return False
            self._set(detected=found)
            return True

    def jump_to(self, run: Run) -> tuple[str, int]:
        """Show a stored run at its keyframe: (scene, index) to ask for."""
        rec = run.record
        where = rec.scene_name, self.sample_tokens(rec.scene_name).index(rec.sample_token)
        self._set(draw=False, pending=run, target=where)
        return where

    # --- the shown run --------------------------------------------------------------------------------
    def show_run(self, run: Run | None) -> TabState:
        """Show `run`; None: the run with the current inputs."""
        with self._changing():
            return self._set(shown=run if run is not None else self._default_run(self._state.token))

    def run_stored(self, run: Run) -> bool:
        """A run finished: shown if its keyframe is on screen (True), else kept for when the user goes back."""
        with self._changing():
            if self._state.token != run.record.sample_token:
                return False
            self._set(shown=run)
            return True

    # --- comparison ------------------------------------------------------------------------------------
    def _compared_for(self, token: str | None, slots) -> tuple[Run | None, ...]:
        """Each compared variant's run on keyframe `token`: the run picked for it on the keyframe it was
        picked on, elsewhere the latest run of its experiment."""
        if token is None:
            return ()
        return tuple(picked if picked.record.sample_token == token else self.lookup(RunKey(token, exp))
                     for exp, picked in slots)

    def _set_slots(self, slots) -> TabState:
        slots = tuple(slots)
        return self._set(slots=slots, compared=self._compared_for(self._state.token, slots))

    def compare_only(self, run: Run | None) -> TabState:
        """Compare with `run` in the first slot, the other slots kept; None: stop comparing."""
        with self._changing():
            if run is None:
                return self._set_slots(())
            exp = run.record.experiment
            return self._set_slots([(exp, run)] + [s for s in self._state.slots[1:] if s[0] != exp])

    def add_compare(self, run: Run) -> bool:
        """Add `run` to the comparison (a variant already compared takes the new run in its slot);
        False when every slot is taken."""
        with self._changing():
            exp, slots = run.record.experiment, self._state.slots
            if any(e == exp for e, _ in slots):
                self._set_slots([(e, run if e == exp else picked) for e, picked in slots])
            elif len(slots) >= len(COMPARE_PALETTE):
                return False
            else:
                self._set_slots(slots + ((exp, run),))
            return True

    def remove_compare(self, slot: int) -> TabState:
        with self._changing():
            return self._set_slots([s for i, s in enumerate(self._state.slots) if i != slot])

    def compare_previous(self) -> bool | None:
        """C: compare with the newest run of this keyframe before the shown one, or stop comparing if comparing.
        None: it stopped comparing (or nothing is on screen); False: there is no other run to compare."""
        with self._changing():
            state = self._state
            if state.slots or state.view is None:
                self.compare_only(None)
                return None
            earlier = [r for r in self.history(state.token) if r is not state.shown]
            if state.shown is not None:
                earlier = [r for r in earlier if r.run_id < state.shown.run_id] or earlier
            if not earlier:
                return False
            self.compare_only(earlier[-1])
            return True

    def scene_changes(self, state: TabState) -> list[list[tuple[int, float | None, float | None]]]:
        """Per compared slot, the keyframes of the scene with runs of both the shown run's variant and the
        compared one: (keyframe index, shown L2 3 s, compared L2 3 s), both in the shown run's convention."""
        if state.shown is None or not state.slots or state.view is None:
            return []
        here, base_exp = state.token, state.shown.record.experiment
        convention = state.shown.record.convention  # both runs scored as the shown one is
        tokens = self.sample_tokens(state.view.frame.scene_name)
        base = [state.shown if t == here else self.lookup(RunKey(t, base_exp)) for t in tokens]
        out = []
        for (exp, _), run_here in zip(state.slots, state.compared):
            rows = []
            for i, (t, b) in enumerate(zip(tokens, base)):
                run = run_here if t == here else self.lookup(RunKey(t, exp))
                if b is not None and run is not None:
                    rows.append((i, run_scores(b.record, convention).get("3s"),
                                 run_scores(run.record, convention).get("3s")))
            out.append(rows)
        return out

    # --- layouts ---------------------------------------------------------------------------------------
    def layout(self, camera: dict) -> Layout:
        """What this tab shows, as a layout: keyframe, camera, layers, the shown and compared variants."""
        state = self._state
        if state.view is not None:
            scene, index = state.view.frame.scene_name, state.view.frame.index_in_scene
        else:
            scene, index = state.target or ("", 0)
        return Layout(scene, index, camera, dataclasses.asdict(state.layers),
                      state.shown.record.experiment.fields() if state.shown is not None else None,
                      [exp.fields() for exp, _ in state.slots])

    def restore(self, layout: Layout) -> list[dict]:
        """Take a layout's layers, compared and shown variants on its keyframe and ask for that keyframe;
        the experiments (as fields) without a run there, which are said, not shown. The scene must exist."""
        tokens = self.sample_tokens(layout.scene_name)
        index = min(max(layout.index_in_scene, 0), len(tokens) - 1)
        token, missing, slots = tokens[index], [], []
        for fields_ in layout.compared:
            run = self.lookup(RunKey(token, Experiment.of_json(fields_)))
            if run is None:
                missing.append(fields_)
            elif not any(e == run.record.experiment for e, _ in slots) and len(slots) < len(COMPARE_PALETTE):
                slots.append((run.record.experiment, run))
        shown = self.lookup(RunKey(token, Experiment.of_json(layout.shown))) if layout.shown else None
        if layout.shown and shown is None:
            missing.append(layout.shown)
        with self._changing():
            self._set_slots(slots)
            self._set(layers=layout.layer_settings(), pending=shown, target=(layout.scene_name, index))
        return missing

    # --- results files -----------------------------------------------------------------------------------
    def open_results(self, name: str, records: list[RunRecord], n_not_records: int = 0) -> OpenedResults:
        """A results file this tab opened: its runs on this dataset's samples go to this tab's store, the
        others to its imported runs. ValueError when the file holds no record at all."""
        return self._add_results(name, records, self.own_runs, self.own_imported, n_not_records)

    def imported_runs(self, server_imported: RunStore) -> list[Run]:
        """The command line's imported runs and this tab's own, one per RunKey (this tab's last)."""
        return list({r.record.key: r for r in server_imported.runs() + self.own_imported.runs()}.values())

    def imported_of(self, server_imported: RunStore, sample_token: str) -> list[Run]:
        """The imported runs of one sample, one per experiment (this tab's last)."""
        runs = server_imported.history(sample_token) + self.own_imported.history(sample_token)
        return list({r.record.experiment: r for r in runs}.values())

    # --- closed-loop rollouts ----------------------------------------------------------------------------
    def rollout_named(self, scene_name: str) -> OpenedRollout | None:
        return next((r for r in self._state.rollouts if r.name == scene_name), None)

    def rollout_step(self, sample_token: str) -> tuple[OpenedRollout, int] | None:
        """The opened rollout a sample token is a step of, and the step (None: a dataset keyframe)."""
        for opened in self._state.rollouts:
            if sample_token in opened.tokens:
                return opened, opened.tokens.index(sample_token)
        return None

    def put_rollout(self, rollout, source: str,
                    follow_from: tuple[str, int] | None = None) -> tuple[OpenedRollout, tuple[str, int] | None]:
        """Open a rollout (`closed_loop.replay.Rollout`) as a scene, or update it as it runs: the steps not seen
        yet become runs of this tab's own store (`rollout.record(i)`, source: the folder), each shown on its step.

        Returns the opened rollout and, with `follow_from` (the keyframe a Closed loop run started from), the
        keyframe to ask for to follow the newest step: its last step while the user is still on `follow_from` or
        on the rollout's step before, else None (the user went elsewhere and stays there)."""
        with self._changing():
            state = self._state
            name = rollout_scene_name(rollout)
            before = self.rollout_named(name)
            tokens = tuple(st["frame"]["sample_token"] for st in rollout.steps)
            for i, token in enumerate(tokens):
                if token not in self._step_runs:
                    self._step_runs[token] = self.own_runs.add(rollout.record(i), source=source, persist=False)
            opened = OpenedRollout(name, rollout, tokens, source)
            others = tuple(r for r in state.rollouts if r.name != name)
            self._set(draw=False, rollouts=others + (opened,) if before is None else
                      tuple(opened if r.name == name else r for r in state.rollouts))
            go = None
            if follow_from is not None and tokens:
                n_before = len(before.tokens) if before is not None else 0
                if state.target in (follow_from, (name, n_before - 1)):
                    go = (name, len(tokens) - 1)
            if state.view is not None and state.token in tokens:
                self._set()  # the rollout shown changed (its end, its scene's length): draw it
            return opened, go

    # --- busy -------------------------------------------------------------------------------------------
    def refusal(self, plans: bool = True) -> Refusal | None:
        """Why nothing can start now (None: it can): the tab is busy, or, for what runs the planner (`plans`),
        the prompts have a problem."""
        state = self._state
        if state.busy != "none":
            return ("A run is in progress",
                    f"This tab is busy ({state.busy_label or state.busy}). Wait for it or press Cancel.")
        if plans and state.inputs.prompt_problem is not None:
            return "Fix the prompt first", state.inputs.prompt_problem
        return None

    def begin(self, busy: Busy, label: str = "", sample_token: str | None = None, *,
              plans: bool = True) -> Refusal | None:
        """Mark the tab busy with `busy` unless `refusal(plans)` says why not (returned; nothing changes then),
        checked and set under the lock, so a run, a scene run, a closed loop and a recording never start
        beside each other and none starts on a prompt with a problem."""
        with self._changing():
            refused = self.refusal(plans)
            if refused is None:
                self._set(busy=busy, busy_label=label, busy_token=sample_token)
            return refused

    def progress(self, busy: Busy, text: str) -> None:
        """How far `busy` got (not drawn: the status line says it; kept for the page that comes after)."""
        with self._changing():
            if self._state.busy == busy:
                self._set(draw=False, busy_progress=text)

    def end(self, busy: Busy) -> None:
        """`busy` is over (a no-op if the tab is busy with something else)."""
        with self._changing():
            if self._state.busy == busy:
                self._set(busy="none", busy_label="", busy_token=None, busy_progress="")

    def interrupted(self) -> str | None:
        """What a page closed in the middle of, as a sentence for the page that opens next (None: nothing)."""
        state = self._state
        if state.busy == "run":
            return f"A page was closed while {state.busy_label}: the run was cancelled and nothing was stored."
        if state.busy == "scene run":
            how_far = f" at {state.busy_progress}" if state.busy_progress else ""
            return (f"A page was closed during Run scene: it was cancelled{how_far}. The runs it made are kept; "
                    "Run scene with the same inputs reuses them and plans the rest.")
        if state.busy == "recording":
            return "A page was closed during a recording: it was cancelled and nothing was written."
        if state.busy == "closed loop":
            how_far = f" at {state.busy_progress}" if state.busy_progress else ""
            return (f"A page was closed during a closed-loop rollout: it was cancelled{how_far}. Its steps are kept; "
                    "Closed loop from the same keyframe with the same inputs resumes it.")
        return None


def rollout_scene_name(rollout) -> str:
    """The scene a rollout shows as: 'scene-0001 · closed loop 3f2a1c' (its scene and the start of its id)."""
    return f"{rollout.identity['scene']} · closed loop {rollout.rollout[:6]}"
