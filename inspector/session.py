"""One browser tab's inspector, the view of its model: its own panels, 3D scene and drawing thread.

Each client gets a Session, so a run or a keyframe switch in one browser never changes what
another shows. What the tab shows and why (its keyframe, shown and compared runs, inputs, busy) is a
`TabModel` (`tab_model.py`, no viser); the Session builds the panels, writes what the user changes into
the model, and draws the model's state whenever it changes. The controllers (`inspector.controllers`)
do the work that takes time: planning, the play chain, recordings, detections. Keyframe requests are
coalesced: dragging the slider asks only for the latest target, and one drawing thread per session
renders it.
"""
from __future__ import annotations

import logging
import threading

import numpy as np
import viser

from openemma.data import SceneInfo
from openemma.evaluation.records import Experiment, RunKey
from openemma.evaluation.results_file import parse_records, read_records
from openemma.planner.settings import RunSettings
from openemma.render.drawing import COMPARE_LETTERS, COMPARE_PALETTE, BoxMarks
from openemma.render.violations import violations as pdm_violations

from .controllers.detection import LatestDetection
from .controllers.planning import Planning, RunJob
from .controllers.play import PlayChain
from .controllers.recording import Recording, RecordingOutlets
from .controllers.closed_loop import MAX_STEPS, ClosedLoopOptions, ClosedLoopRun, listed_rollouts
from .controllers.scene_run import SceneRun
from .controllers.services import TabServices
from .frames import FrameView, resolve_step, step_between
from .grounding_layer import MissedBoxesLayer, boxes_by_token, run_marks
from .layers import PRESET_VIEWS as VIEWS
from .layers import SceneLayers, carry_camera, pick_box, ray_in_ego
from .guarded_inputs import guard_inputs
from .camera_column import AdaptiveCameraColumn
from .saved_layouts import Layout, LayoutError, LayoutExists
from .panels.layouts_panel import LayoutPanel
from .messages import counted, describe_failure, toast_text
from .panels.backbone_panel import BackbonePanel
from .panels.box_info import HINT as BOX_HINT
from .panels.box_info import BoxInfoPanel, box_text, matched_gt
from .panels.cameras_panel import CamerasPanel
from .panels.closed_loop_panel import ClosedLoopPanel
from .panels.confirm import ask
from .panels.image_panel import ImagePanel
from .panels.imported_panel import ImportedPanel
from .panels.inputs_panel import InputsPanel
from .panels.layers_panel import LayersPanel
from .panels.messages_panel import MessagesPanel
from .panels.notes_panel import NotesPanel
from .panels.prompt_editor import LabServices, PromptLab
from .panels.prompt_panel import PromptPanel, Stage1Editor
from .panels.reasoning_panel import GroundingPanel
from .panels.record_json_panel import RecordJsonPanel
from .panels.record_panel import RecordPanel
from .panels.results_file_panel import ResultsFilePanel
from .panels.results_panel import ResultsPanel
from .panels.runs_panel import RunsPanel
from .panels.scene_panel import KeyframeStrip, ScenePanel
from .panels.sensor_steps import SensorStepsPanel, image_note
from .panels.timeline import TimelinePanel
from .rollout_layer import RolloutLayer
from .run_store import OpenedResults, Run
from .shortcuts import Shortcuts
from .tab_model import PlanInputs, TabModel, TabState
from .tab_types import Compared, LayerSettings, RecordingKind, RecordRequest
from .untrusted import as_html, as_markdown

log = logging.getLogger(__name__)



class Session:
    def __init__(self, app, client: viser.ClientHandle):
        self.app, self.client = app, client
        self.closed = False
        self.model = TabModel(app.runs, app.dataset.sample_tokens, app.add_results,
                              PlanInputs(backbone=app.backbones.current.label))
        self.imported: ImportedPanel | None = None  # the Imported runs tab, added once there are some
        self._imported_lock = threading.Lock()
        self._redraw_lock = threading.RLock()
        self._wake = threading.Event()
        self._drawn = threading.Condition()  # notified whenever a keyframe is on screen
        self._busy_drawn = None  # the busy state the buttons show
        self._reference_drawn = "ego"  # the 3D view's reference frame the camera was placed in
        services = TabServices(app, client.client_id, self.notify, self.report_run, self.redraw, lambda: self.closed)
        self.planning = Planning(self.model, services)
        self.play = PlayChain(self.model, self.planning, self.wait_for_target, lambda: self.closed)
        self.recording = Recording(self.model, services, self.planning, RecordingOutlets(
            client.send_file_download, lambda h, w: client.get_render(h, w), self._film_camera_path))
        self.detection = LatestDetection(self.model, services)
        self.scene_run = SceneRun(self.model, services, self.planning, lambda *table: self.scene_panel.show_table(*table))
        self.closed_loop = ClosedLoopRun(self.model, services, self._list_rollout,
                                         lambda scene, i: self.timeline.set_position(scene, i))
        self._rollouts_listed: dict = {}  # the Closed loop folder's list: label -> (folder, RolloutEntry)
        gui = client.gui
        guard_inputs(gui, lambda title, body, error: self.notify(title, body, error))  # before any input
        gui.configure_theme(control_width="large", show_share_button=False, brand_color=(30, 140, 255))
        gui.main_panel.dock_right()
        gui.set_panel_label("OpenEMMA Inspector")
        self.layers = SceneLayers(client.scene)
        self.missed_layer = MissedBoxesLayer(client.scene)  # the Grounding tab's missed boxes
        self.rollout_layer = RolloutLayer(client.scene)  # a closed-loop step's ghost, executed path and end

        camera = gui.add_panel()
        with camera.add_tab("Front camera", icon=viser.Icon.CAMERA):
            self.image_panel = ImagePanel(gui, self.redraw)
        with camera.add_tab("Six cameras", icon=viser.Icon.CAMERA_PLUS):
            self.cameras_panel = CamerasPanel(gui, app.dataset, lambda: (self.settings.box_min_visibility_pct,
                                                                         self.settings.box_range_m))
        camera.dock_left()
        reasoning = gui.add_panel()
        with reasoning.add_tab("Results", icon=viser.Icon.BULB):
            self.results = ResultsPanel(gui)
        with reasoning.add_tab("Grounding", icon=viser.Icon.LINK):
            self.grounding = GroundingPanel(gui, self.select_box_token, lambda _: self.redraw())
        reasoning.dock_below(camera)
        self.camera_column = AdaptiveCameraColumn(client, camera, reasoning)

        self.run_button = gui.add_button("Run", icon=viser.Icon.PLAYER_PLAY, hint="plan this keyframe")
        self.stage2_button = gui.add_button("Run stage 2 only", icon=viser.Icon.PLAYER_TRACK_NEXT, color="cyan",
                                            hint="reuse the stage-1 texts of the Prompts tab, edited or not")
        self.scene_run_button = gui.add_button("Run scene", icon=viser.Icon.PLAYER_SKIP_FORWARD, color="teal",
                                               hint="plan every keyframe of the scene (Scene › Scene runs says which "
                                                    "keyframes); runs made before with these inputs are reused")
        self.cancel_button = gui.add_button("Cancel", icon=viser.Icon.PLAYER_STOP, color="red", disabled=True)
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.run_blocked = gui.add_html("")
        self.run_status = gui.add_markdown("")
        self.messages = MessagesPanel(gui)
        self.run_button.on_click(lambda _: self.planning.start(stage2_only=False))
        self.stage2_button.on_click(lambda _: self.planning.start(stage2_only=True,
                                                                  stage1_texts=self.stage1_editor.values()))
        self.cancel_button.on_click(lambda _: self.planning.cancel())
        self.scene_run_button.on_click(lambda _: self.start_scene_run())
        self.cancel_button.on_click(lambda _: self.scene_run.cancel())
        self.cancel_button.on_click(lambda _: self.closed_loop.cancel())

        tabs = self._tabs = gui.add_tab_group()
        with tabs.add_tab("Scene", icon=viser.Icon.ROAD):
            self.timeline = TimelinePanel(gui, app.scenes, self.request_keyframe, self.play.step)
            self.sensor_steps = SensorStepsPanel(gui, self.step_sensor)
            self.shortcuts = Shortcuts(gui, {"J": lambda: self.timeline.step(-1),
                                             "L": lambda: self.timeline.step(1),
                                             "space": self.timeline.toggle_play,
                                             "R": lambda: self.planning.start(stage2_only=False),
                                             "C": self.compare_previous})
            self.strip = KeyframeStrip(gui, lambda scene, i: self.timeline.set_position(scene, i))
            with gui.add_folder("Scene runs", expand_by_default=False):
                self.scene_panel = ScenePanel(gui, app.scenes, self.scene_run_button)
            with gui.add_folder("Closed loop", expand_by_default=False):
                self.closed_loop_panel = ClosedLoopPanel(gui, MAX_STEPS, self.start_closed_loop, self.list_rollouts,
                                                         self.open_rollout)
                self.closed_loop_panel.list_rollouts()
            with gui.add_folder("Layers"):
                self.layers_panel = LayersPanel(gui, self.settings, self.model.set_layers, self.set_view)
            with gui.add_folder("Selected box"):
                self.box_info = BoxInfoPanel(gui)
            with gui.add_folder("Notes and bookmarks", expand_by_default=False):
                self.notes_panel = NotesPanel(gui, app.notes, lambda scene, i: self.timeline.set_position(scene, i))
            with gui.add_folder("Layouts", expand_by_default=False):
                self.layout_panel = LayoutPanel(gui, app.layouts, self.save_layout, self.open_layout_named)
        with tabs.add_tab("Model", icon=viser.Icon.CPU):
            self.backbone_panel = BackbonePanel(gui, app.backbones, app.offers, client.client_id, self.notify)
            self.backbone_panel.temperature.on_update(lambda _: self.settings_changed())
        with tabs.add_tab("Prompts", icon=viser.Icon.PENCIL):
            self.prompt_panel = PromptPanel(gui, self.settings_changed, self.notify, app.cache_dir / "prompts")
            self.prompt_lab = PromptLab(gui, self.prompt_panel, LabServices(
                self.camera_column, lambda: app.backbones.current, self.run_settings, self._show_variant_settings,
                self.notify, self.redraw), app.cache_dir / "variants")
            with gui.add_folder("Planner inputs", expand_by_default=False):
                self.inputs = InputsPanel(gui, self.settings_changed, app.detector_note)
            with gui.add_folder("Stage-1 text for 'Run stage 2 only'", expand_by_default=False):
                self.stage1_editor = Stage1Editor(gui)
        with tabs.add_tab("Runs", icon=viser.Icon.HISTORY):
            self.runs_panel = RunsPanel(gui, self.pick_run, self.add_compare, self.prompt_lab.run_label,
                                        self.prompt_lab.show_run, self.remove_compare)
            self.record_json = RecordJsonPanel(gui, lambda name, data: client.send_file_download(
                name, data, save_immediately=True))
            with gui.add_folder("Results file (openemma-eval)"):
                self.results_file = ResultsFilePanel(gui, app.offers, self.open_results_path,
                                                     self.open_results_upload, self.jump_to_run, self.notify)
                self.results_file.list_files()
        with tabs.add_tab("Record", icon=viser.Icon.MOVIE):
            self.record_panel = RecordPanel(gui, self.start_recording, app.cache_dir / "recordings")
            self.record_panel.cancel.on_click(lambda _: self.recording.cancel())
        client.scene.on_click()(lambda event: self.select_box(event.ray_origin, event.ray_direction))
        self.inputs.plan_while_playing.on_update(lambda e: self.model.set_inputs(plan_while_playing=bool(e.target.value)))
        self.inputs.carry_intent.on_update(lambda e: self.model.set_inputs(carry_intent=bool(e.target.value)))
        self.settings_changed()  # the panels' first values into the model
        self.model.on_change(lambda _: self.redraw())
        self._backbone_seen = app.backbones.current
        app.backbones.on_change(self._backbone_changed)

        for opened in app.opened_results:
            self._list_results(opened)
        self.set_view("Chase")
        threading.Thread(target=self._draw_loop, daemon=True, name=f"draw-{client.client_id}").start()
        if app.start_layout is not None:  # --layout: not keyframe 0 first, which would take the layout's run
            self.open_layout(app.start_layout)
        else:
            self.request_keyframe(self.timeline.scene_name, 0)

    # --- camera ------------------------------------------------------------------------------------
    def set_view(self, name: str) -> None:
        v = carry_camera(VIEWS[name], self.layers.T_ref_car)  # presets are in the ego frame: they follow the car
        cam = self.client.camera
        with self.client.atomic():
            cam.up_direction = v["up"]
            cam.position = v["position"]
            cam.look_at = v["look_at"]
        self.layers.frustum_allowed = name != "Front"
        self.redraw()

    def keyframe_changed(self, view: FrameView) -> None:
        """What follows the keyframe, not its runs: its note and bookmark; no box selected."""
        self.notes_panel.show_keyframe(view.frame.sample_token, view.frame.scene_name, view.frame.index_in_scene)
        self.box_info.show(BOX_HINT)
        self.layers.show_selected(None)
        self.cameras_panel.show(view)

    # --- state, as the model holds it -------------------------------------------------------------------
    @property
    def state(self) -> TabState:
        return self.model.state

    @property
    def view(self) -> FrameView | None:
        return self.model.state.view

    @property
    def shown(self) -> Run | None:
        return self.model.state.shown

    @property
    def compared(self) -> tuple[Run | None, ...]:
        return self.model.state.compared

    @property
    def compare(self) -> Run | None:
        """The first compared run on the shown keyframe (None: nothing compared, or no run of it here)."""
        compared = self.model.state.compared
        return compared[0] if compared else None

    @property
    def detected(self):
        return self.model.state.detected

    @property
    def settings(self) -> LayerSettings:
        return self.model.state.layers

    @property
    def job(self) -> RunJob | None:
        return self.planning.job

    @property
    def own_runs(self):
        return self.model.own_runs

    def experiment(self, carried: bool = False) -> Experiment:
        return self.model.experiment(carried)

    def run_key(self, sample_token: str, carried: bool = False) -> RunKey:
        return self.model.run_key(sample_token, carried)

    def lookup(self, key: RunKey) -> Run | None:
        return self.model.lookup(key)

    def history(self, sample_token: str) -> list[Run]:
        return self.model.history(sample_token)

    def run_settings(self, carried: bool = False) -> RunSettings:
        return self.model.state.inputs.run_settings(carried)

    def _show_variant_settings(self, settings: dict) -> None:
        """A loaded variant's planner inputs and decoding temperature into the tab's switches (each switch's
        change then writes its value into the model)."""
        self.inputs.show_settings(settings)
        self.backbone_panel.temperature.value = float(settings.get("decoding_temperature", 0.0))

    # --- layouts -------------------------------------------------------------------------------------
    def _camera(self) -> dict:
        cam = self.client.camera
        return {"position": [float(v) for v in cam.position], "look_at": [float(v) for v in cam.look_at],
                "up": [float(v) for v in cam.up_direction]}

    def current_layout(self) -> Layout:
        """What this tab shows, as a layout: keyframe, camera, layers, the shown and compared variants."""
        return self.model.layout(self._camera())

    def save_layout(self, name: str, replace: bool = False) -> None:
        try:
            path = self.app.layouts.save(name, self.current_layout(), replace)
        except LayoutExists:
            self.layout_panel.ask_replace(name)
            return
        except LayoutError as exc:
            self.notify("Could not save layout", str(exc), True)
            return
        except OSError as exc:
            self.notify("Could not save layout", describe_failure(exc), True)
            return
        self.layout_panel.list(select=path.stem)
        self.notify("Layout saved", f"Saved as {path.stem}: Open layout, or --layout {path.stem} at start, shows "
                    "this scene, keyframe, view, layers and variants again.", False)

    def open_layout_named(self, name: str) -> None:
        try:
            self.open_layout(self.app.layouts.load(name))
        except LayoutError as exc:
            self.notify("Could not open layout", str(exc), True)

    def open_layout(self, layout: Layout) -> None:
        """Restore a layout; a variant without a run on its keyframe here is said, not shown."""
        if layout.scene_name not in self.timeline.scenes:
            self.notify("Could not open layout", f"This dataset has no scene {layout.scene_name}.", True)
            return
        missing = self.model.restore(layout)
        self.layers_panel.show(self.model.state.layers)
        cam = layout.camera
        with self.client.atomic():
            self.client.camera.up_direction = cam["up"]
            self.client.camera.position = cam["position"]
            self.client.camera.look_at = cam["look_at"]
        self.timeline.set_position(*self.model.state.target)
        if missing:
            names = "; ".join(f"{f['backbone']} · {f['method']} · {f['prompt_hash'][:6]}" for f in missing)
            self.notify("Layout opened without some runs", f"This server has no run of {names} on that keyframe: "
                        "run them again to see them.", False)

    # --- box picking ---------------------------------------------------------------------------------
    def select_box(self, ray_origin, ray_direction) -> None:
        """Show what the box under a click is: the nearest shown box (ground truth or detection) the ray enters."""
        state = self.model.state
        view, det = state.view, state.detected
        if view is None:
            return
        gt = self.layers.shown_gt_boxes if state.layers.gt_boxes else []
        found = self.layers.shown_detections if det is not None else []
        boxes = gt + found
        i = pick_box(boxes, *ray_in_ego(self.layers.T_ref_ego, ray_origin, ray_direction))
        if i is None:
            return
        where = f"{as_markdown(view.frame.scene_name)} · keyframe {view.frame.index_in_scene}. "
        pdm = state.shown.record.pdm if state.shown else None  # the box may be why the shown run failed a term
        self.layers.show_selected(boxes[i])
        self.redraw()  # the image outlines it too
        if i < len(gt):
            self.box_info.show(where + box_text(boxes[i], detected=False, pdm=pdm))
            return
        all_found = det.boxes
        index = next(k for k, b in enumerate(all_found) if b is boxes[i])
        self.box_info.show(where + box_text(boxes[i], True, matched_gt(all_found, index, view.frame), pdm=pdm))

    def select_box_token(self, token: str) -> None:
        """Select the ground-truth box a matched mention names (the Grounding tab's buttons), as a click on it
        in the 3D view would, whatever the Layers panel's filters hide."""
        state = self.model.state
        view = state.view
        box = next((b for b in view.frame.gt_boxes if b.token == token), None) if view is not None else None
        if box is None:
            return
        where = f"{as_markdown(view.frame.scene_name)} · keyframe {view.frame.index_in_scene}. "
        self.layers.show_selected(box)
        self.redraw()  # the image outlines it too
        self.box_info.show(where + box_text(box, detected=False, pdm=state.shown.record.pdm if state.shown else None))

    # --- keyframes -----------------------------------------------------------------------------------
    def request_keyframe(self, scene_name: str, index: int) -> None:
        self.model.request_keyframe(scene_name, index)
        if self.model.state.sensor is not None:  # a keyframe asked for is shown as itself, not a sweep after it
            self.model.show_sensor("", 0)
        self._wake.set()

    def _draw_loop(self) -> None:
        while not self.closed:
            self._wake.wait()
            self._wake.clear()
            target = self.model.state.target
            if target is None or self.closed:
                continue
            try:
                self.show_keyframe(*target)
            except Exception as exc:  # noqa: BLE001 - one bad frame must not end the session
                log.exception("showing keyframe %s failed", target)
                self.notify("Could not show keyframe", describe_failure(exc), True)

    def show_keyframe(self, scene_name: str, index: int) -> None:
        tokens = self.model.sample_tokens(scene_name)  # a rollout's steps too
        index = int(np.clip(index, 0, len(tokens) - 1))
        step_view = self.closed_loop.view_of(tokens[index])  # None: a keyframe of the dataset
        view = step_view or self.app.frames.get(tokens[index])
        self.keyframe_changed(view)
        self.model.arrive(view)  # draws it
        with self._drawn:
            self._drawn.notify_all()
        if step_view is None:
            self.app.frames.prefetch(tokens[index + 1:index + 3])  # after the drawing, which it would slow down
        self.detection.request(view)

    def step_sensor(self, delta: int) -> float | None:
        """One LiDAR sweep on (or back) on the sensor timeline, into the next (previous) keyframe past its
        sweeps; the seconds between the sweep left and the one reached, None at the scene's ends."""
        state = self.model.state
        view = state.view
        if view is None:
            return None
        step = resolve_step(state.sensor, view.frame.sample_token, len(view.between))
        t_from_us = view.step_time_us(step)
        move, new = step_between(step, len(view.between), delta)
        if move == 0:
            self.model.show_sensor(view.frame.sample_token, new)
            return abs(view.step_time_us(new) - t_from_us) * 1e-6
        scene, index = view.frame.scene_name, view.frame.index_in_scene + move
        tokens = self.model.sample_tokens(scene)
        if not 0 <= index < len(tokens):
            return None
        self.timeline.set_position(scene, index)  # the keyframe itself (request_keyframe), then its step
        self.model.show_sensor(tokens[index], new)
        there = self.wait_for_target(30.0)  # a slow load (a busy machine) is not the scene's end
        if there is None:
            return None if self.closed else 0.0
        return abs(there.step_time_us(resolve_step(self.model.state.sensor, there.frame.sample_token,
                                                   len(there.between))) - t_from_us) * 1e-6

    def wait_for_target(self, timeout_s: float) -> FrameView | None:
        """The view once the drawing thread has reached the requested keyframe (None: not within timeout_s)."""
        with self._drawn:
            ok = self._drawn.wait_for(lambda: self.closed or self.model.reached_target(), timeout_s)
        return self.view if ok and not self.closed else None

    # --- inputs and runs --------------------------------------------------------------------------------
    def settings_changed(self) -> None:
        """Prompts, method or a planner input changed: into the model, which shows the cached run of the
        new identity, if any."""
        panel = self.prompt_panel
        self.model.set_inputs(method=panel.method_name, prompts=panel.prompts, prompt_problem=panel.problem,
                              settings=self.inputs.run_settings(False, self.backbone_panel.temperature_value),
                              backbone=self.app.backbones.current.label)

    def _backbone_changed(self) -> None:
        """Every tab hears of a load. One made in another tab is announced; the run shown here stays."""
        if self.closed:
            return
        current, seen = self.app.backbones.current, self._backbone_seen
        self.backbone_panel.refresh()
        if current is seen:
            return
        self._backbone_seen = current
        if self.app.backbones.loaded_by == self.client.client_id:
            self.settings_changed()
        else:
            shown = self.model.state.shown
            self.settings_changed()
            self.model.show_run(shown)  # the run shown here stays
            self.notify("Backbone changed", f"Another browser tab loaded {current.label}. The backbone is shared "
                        "by every tab of this inspector: your next run uses it.", False)

    def pick_run(self, run: Run | None) -> None:
        self.model.show_run(run)

    def pick_compare(self, run: Run | None) -> None:
        """Compare with `run` in the first slot, the other slots kept; None: stop comparing."""
        self.model.compare_only(run)

    def add_compare(self, run: Run | None) -> None:
        """Add `run` to the comparison (a variant already compared takes the new run in its slot)."""
        if run is None:
            return
        if not self.model.add_compare(run):
            self.notify("Comparison full", f"At most {len(COMPARE_PALETTE)} runs are compared with the shown one. "
                        "Remove one in the Runs tab first.", False)
            self.redraw()  # the dropdown back to (none)

    def remove_compare(self, slot: int) -> None:
        self.model.remove_compare(slot)

    def compare_previous(self) -> None:
        """C: compare with the newest run of this keyframe before the shown one; stop comparing if comparing
        (asked first when that clears several compared runs)."""
        n_compared = len(self.model.state.slots)
        if n_compared > 1:
            ask(self.client.gui, f"Stop comparing {n_compared} runs?", "C clears the whole comparison. To take one "
                "run out, press its Remove button in the Runs tab.", "Stop comparing", "Keep them",
                lambda: self.model.compare_only(None))
            return
        if self.model.compare_previous() is False:
            self.notify("Nothing to compare", "This keyframe has no other run yet: press Run with other prompts "
                        "or another backbone first.", False)

    def _compared_shown(self, state: TabState) -> list[Compared]:
        """The comparison slots as the panels draw them, with the names the Runs tab lists."""
        out = []
        for letter, rgb, (_, picked), run in zip(COMPARE_LETTERS, COMPARE_PALETTE, state.slots, state.compared):
            name = self.runs_panel.label_of(run) if run is not None else \
                f"no run on this keyframe (the variant of {self.runs_panel.label_of(picked).split(' · ')[0]})"
            out.append(Compared(letter, rgb, name, run.record if run is not None else None))
        return out

    def start_scene_run(self) -> None:
        """Run scene: the keyframes the Scene runs folder names, planned by the scene-run controller."""
        try:
            groups = self.scene_panel.keyframes(self.timeline.scene_name, self.app.dataset.sample_tokens)
        except ValueError as exc:
            self.notify("Nothing to run", str(exc), True)
            return
        self.scene_run.start(groups)

    # --- closed loop ------------------------------------------------------------------------------------
    def start_closed_loop(self) -> None:
        traffic, ego_model, max_steps = self.closed_loop_panel.options
        self.closed_loop.start(ClosedLoopOptions(traffic, ego_model, max_steps))

    def list_rollouts(self) -> list[str]:
        """The rollouts of this inspector's own folder and of the results folders, by label (kept for Open)."""
        self._rollouts_listed = listed_rollouts((self.closed_loop.folder, *self.app.offers.results_roots))
        return list(self._rollouts_listed)

    def open_rollout(self, label: str) -> None:
        found = self._rollouts_listed.get(label)
        if found is None:
            self.notify("Could not open rollout", "It is no longer listed: press Refresh list.", True)
            return
        folder, entry = found
        try:
            opened = self.closed_loop.open(folder, entry.rollout)
        except (OSError, ValueError) as exc:
            self.notify("Could not open rollout", describe_failure(exc), True)
            return
        self.timeline.set_position(opened.name, 0)

    def _list_rollout(self, opened) -> None:
        """An opened rollout as a scene of the timeline (one keyframe per step), its length kept up as it grows."""
        ending = opened.rollout.ending()
        info = SceneInfo(opened.name, opened.rollout_id, f"closed loop from keyframe "
                         f"{opened.rollout.identity['start_keyframe']} · {opened.rollout.identity['traffic']} traffic"
                         + (f" · ended: {ending.text}" if ending else " · not ended"), len(opened.tokens))
        self.timeline.put_scene(info)

    def start_recording(self, kind: RecordingKind) -> None:
        panel = self.record_panel
        self.recording.start(RecordRequest(kind, panel.size_wh, panel.fps_value, bool(panel.plan_missing.value),
                                           panel.path, panel.report, panel.show_files))

    def _film_camera_path(self, scene_name: str, out, size_wh, fps, report, stop) -> None:
        """The 3D view filmed along a scene's keyframes, then back where the user was."""
        from .scene_recorder import camera_path_video
        here = self.timeline.scene_name, self.timeline.index
        try:
            camera_path_video(self.client, lambda i: self.show_keyframe(scene_name, i),
                              len(self.model.sample_tokens(scene_name)), out, size_wh, fps, report, stop,
                              T_ref_car=lambda: self.layers.T_ref_car)
        finally:
            self.request_keyframe(*here)

    # --- results files ------------------------------------------------------------------------------
    def open_results_path(self, label: str) -> None:
        """Open a results file the server offers (by its label in the list)."""
        try:
            path = self.app.offers.results_file(label)
            records, skipped = read_records(path)
            self._list_results(self.model.open_results(label, records, skipped))
        except OSError as exc:
            self.notify("Could not open results", f"{label}: {describe_failure(exc)}", True)
        except ValueError as exc:
            self.notify("Could not open results", str(exc), True)

    def open_results_upload(self, name: str, content: bytes) -> None:
        try:
            records, skipped = parse_records(content, name)  # line by line; lines not UTF-8 JSON are counted
            self._list_results(self.model.open_results(name, records, skipped))
        except ValueError as exc:
            self.notify("Could not open results", str(exc), True)

    def _list_results(self, opened: OpenedResults) -> None:
        self.scene_panel.set_results(opened)
        self.results_file.show(opened, lambda r: self.app.dataset.sample_tokens(
            r.record.scene_name).index(r.record.sample_token))
        if opened.imported:
            self._list_imported()
            self.notify("Imported runs", f"{opened.name}: {counted(len(opened.imported), 'run')} on samples that are not in "
                        "this dataset, shown from the file alone in the Imported runs tab.", False)

    def _list_imported(self) -> None:
        """List this tab's imported runs, adding the Imported runs tab the first time there are some."""
        with self._imported_lock:
            if self.imported is None:
                with self._tabs.add_tab("Imported runs", icon=viser.Icon.FILE_IMPORT) as tab:
                    self.imported = ImportedPanel(self.client.gui, tab, self.imported_of, self.camera_column.cover,
                                                  self.camera_column.uncover)
            self.imported.list(self.imported_runs())

    def imported_runs(self) -> list[Run]:
        return self.model.imported_runs(self.app.imported)

    def imported_of(self, sample_token: str) -> list[Run]:
        return self.model.imported_of(self.app.imported, sample_token)

    def jump_to_run(self, run: Run) -> None:
        """Show a stored run at its keyframe (no model runs)."""
        self.timeline.set_position(*self.model.jump_to(run))

    # --- drawing -----------------------------------------------------------------------------------------
    def redraw(self) -> None:
        """Draw the model's state: the shown keyframe, its runs and the panels that depend on them.

        The drawing, run and detection threads all call this (the model calls it after each change); the
        lock makes each call read the state once and draw it whole, so the last call always leaves the
        latest state on screen.
        """
        if self.closed:
            return
        with self._redraw_lock:
            self._redraw(self.model.state)

    def wait_for_redraw(self) -> None:
        """Return once the redraw in progress, if any, has drawn every panel."""
        with self._redraw_lock:
            pass

    def show_strip(self) -> None:
        """The keyframe strip of the scene on screen, from its runs with the current inputs."""
        view = self.view
        if view is not None:
            scene = view.frame.scene_name
            self.strip.show(scene, self.scene_run.cells(scene), view.frame.index_in_scene)

    def _redraw(self, state: TabState) -> None:
        self._show_busy(state)
        view, layers = state.view, state.layers
        if view is None:
            return
        rec = state.shown.record if state.shown else None
        compared = self._compared_shown(state)
        pred_xy = np.asarray(rec.trajectory_xy, float).reshape(-1, 2) if rec else None
        cmp_xy = [np.asarray(c.record.trajectory_xy, float).reshape(-1, 2) if c.record else None for c in compared]
        running = state.busy_label if state.busy == "run" and state.busy_token == view.frame.sample_token else None
        det = state.detected
        boxes = det.boxes if det is not None and layers.detections else []
        samples = [np.asarray(xy, float) for xy in rec.samples_xy] if rec else []
        xyxy = np.array([lb.box_xyxy for lb in det.lifted]) * view.K_image[0, 0] / view.frame.K[0, 0] \
            if det is not None and det.lifted else None
        hit = view.collision_box(rec.collision) if rec else None  # what the shown run first collides with
        changes = list(zip(compared, self.model.scene_changes(state)))
        with self.client.atomic():
            T_ref_before = self.layers.T_ref_car
            n_between = len(view.between)
            step = resolve_step(state.sensor, view.frame.sample_token, n_between)
            dt_s = (view.step_time_us(step) - view.key_sweep_us) * 1e-6
            sweep = view.between[step - 1] if step else None
            camera = view.camera_at(sweep.t_us) if sweep else None  # None: the keyframe's own image
            camera_dt_s = (camera.t_us - view.key_sweep_us) * 1e-6 if camera else None
            held = f"+{dt_s:.2f} s after keyframe {view.frame.index_in_scene}: its boxes, map and runs held" \
                if step else ""
            sweep_points = sweep.points_ego() if sweep else None  # read once: the 3D view and the image's dots
            self.layers.show_frame(view, layers, boxes, sweep, held, camera, sweep_points)
            self.sensor_steps.show(view.frame.index_in_scene, step, n_between, dt_s, camera_dt_s,
                                   len(view.cameras_between))
            self._follow_reference_frame(layers.reference_frame, T_ref_before)
            self.layers.show_runs(pred_xy, cmp_xy, layers, samples)
            self.layers.show_collision(hit if layers.prediction else None)
            self.layers.violations.show(rec.pdm if rec else None, view.frame.gt_boxes, layers.prediction)
            self.layers_panel.show_map_available(view.map is not None)
            marks = run_marks(rec)
            missed = boxes_by_token(view.frame.gt_boxes, marks.missed_tokens)
            box_marks = BoxMarks(missed=tuple(missed) if self.grounding.missed_shown else (),
                                 selected=self.layers.selected_box)
            self.image_panel.render(view, pred_xy, [(xy, c.rgb, c.letter, c.name) for xy, c in zip(cmp_xy, compared)],
                                    samples, boxes, xyxy if boxes else None,
                                    [lb.box.category.split(".")[-1] for lb in det.lifted] if boxes else None,
                                    layers.box_min_visibility_pct, layers.box_range_m, hit,
                                    pdm_violations(rec.pdm) if rec else (), lidar_on_image=layers.lidar_on_image,
                                    held_note=image_note(view.frame.index_in_scene, dt_s, camera_dt_s) if step else "",
                                    box_marks=box_marks, camera=camera,
                                    lidar_key_xyz=sweep.points_key_xyz(sweep_points) if camera and layers.lidar_on_image
                                    else None)
            self.results.show(view, rec, compared, running, det.quality if det is not None else None,
                              self.app.detector.is_demo, changes)
            self.grounding.show(marks, [(c.letter, run_marks(c.record)) for c in compared if c.record is not None])
            self.missed_layer.show(missed, self.grounding.missed_shown)
            self.runs_panel.set_history(self.history(view.frame.sample_token), state.shown,
                                        [(c.rgb, c.letter, c.name) for c in compared])
            self.stage1_editor.fill(rec)
            self.record_json.show(state.shown, self.runs_panel.label_of(state.shown) if state.shown else "")
            self.show_strip()
            self._show_rollout(view)

    def _show_rollout(self, view: FrameView) -> None:
        """A rollout's step: its ghost, executed path and end in the 3D view, how it ended in its folder."""
        layers = self.model.state.layers
        paths = self.closed_loop.paths_of(view.frame.sample_token)
        self.rollout_layer.show(paths, layers.past, layers.prediction)
        found = self.model.rollout_step(view.frame.sample_token)
        if found is None:
            self.closed_loop_panel.show(None, None, 0, None, None)
            return
        opened, i = found
        ending = paths.ending if paths is not None else None
        self.closed_loop_panel.show(opened.name, i, len(opened.tokens), ending.text if ending else None,
                                    ending.scores if ending else None)

    def _follow_reference_frame(self, reference_frame: str, T_ref_before: np.ndarray) -> None:
        """When the Layers panel's reference frame changed, move the camera with the car so the view stays."""
        if reference_frame == self._reference_drawn:
            return
        self._reference_drawn = reference_frame
        cam = carry_camera(self._camera(), self.layers.T_ref_car @ np.linalg.inv(T_ref_before))
        self.client.camera.up_direction, self.client.camera.position = cam["up"], cam["position"]
        self.client.camera.look_at = cam["look_at"]

    def _show_busy(self, state: TabState) -> None:
        """Run, Run scene, the recordings, Cancel and the progress bar follow the one `busy` of the tab."""
        on_step = state.token is not None and self.model.rollout_step(state.token) is not None
        drawn = (state.busy, state.inputs.prompt_problem, on_step)
        if drawn == self._busy_drawn:
            return
        self._busy_drawn = drawn
        running = state.busy in ("run", "scene run", "closed loop")
        self.closed_loop_panel.set_busy(state.busy != "none" or state.inputs.prompt_problem is not None)
        self.cancel_button.disabled = not running
        self.progress.visible = running
        self.record_panel.set_busy(state.busy == "recording", any_busy=state.busy != "none")
        problem = state.inputs.prompt_problem
        self.run_button.disabled = self.stage2_button.disabled = self.scene_run_button.disabled = \
            state.busy != "none" or problem is not None or on_step
        self.run_blocked.content = "" if problem is None else (
            f"<div style='font-size:0.8em;color:#c62828'>Run is off until the prompt is fixed: {as_html(problem)}"
            "</div>")
        if on_step and problem is None:
            self.run_blocked.content = ("<div style='font-size:0.8em'>A closed-loop rollout's step: its plan is the "
                                        "one it executed. Run plans the dataset's keyframes.</div>")

    def report_run(self, text: str, progress: float | None = None, error: bool = False) -> None:
        if self.closed:  # a worker ending after its page closed: no page to tell
            return
        style = " style='color:#c62828'" if error else ""
        self.run_status.content = f"<small{style}>{as_html(text)}</small>"
        if progress is not None:
            self.progress.value = progress

    # --- misc ------------------------------------------------------------------------------------------
    def notify(self, title: str, body: str, error: bool = False) -> None:
        """A toast with the start of `body`; the whole text goes to the Messages folder."""
        if self.closed:
            log.info("%s: %s (its page is closed)", title, body)
            return
        self.messages.add(title, body, error)
        try:
            self.client.add_notification(title, toast_text(body), color="red" if error else "blue",
                                         with_close_button=True, auto_close_seconds=None if error else 6.0)
        except Exception:  # noqa: BLE001 - the client may have disconnected
            log.debug("toast %r not sent: the page is gone", title, exc_info=True)

    def close(self) -> str | None:
        """Stop this tab's work (its page is gone); what it was in the middle of, for the next page to say."""
        interrupted = self.model.interrupted()
        self.closed = True
        self.scene_run.cancel()  # mid-keyframe too: its planning stops at the next stage
        self.closed_loop.cancel()
        self.recording.cancel()
        self.planning.close()
        self.timeline.stop()
        self.sensor_steps.stop()
        self.app.backbones.remove_listener(self._backbone_changed)
        self._wake.set()
        with self._drawn:
            self._drawn.notify_all()
        return interrupted
