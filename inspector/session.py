"""One browser tab's inspector: its own panels, 3D scene, keyframe and runs.

Each client gets a Session, so a run or a keyframe switch in one browser never changes what
another shows. The Session is the wiring: it builds the panels, keeps what is on screen (the
keyframe, the shown and compared runs, the detected boxes) and draws it; the controllers
(`inspector.controllers`) do the work that takes time: planning, the play chain, recordings,
detections. Keyframe requests are coalesced: dragging the slider queues only the latest target,
and one drawing thread per session renders it.
"""
from __future__ import annotations

import dataclasses
import threading
import traceback

import numpy as np
import viser

from openemma.evaluation.records import Experiment, RunKey
from openemma.evaluation.results_file import parse_records, read_records
from openemma.planner.settings import RunSettings
from openemma.render.drawing import COMPARE_LETTERS, COMPARE_PALETTE

from .controllers.detection import LatestDetection
from .controllers.planning import Planning, RunJob
from .controllers.play import PlayChain
from .controllers.recording import Recording
from .controllers.scene_run import SceneRun
from .frames import FrameView
from .layers import LayerSettings, SceneLayers, pick_box
from .guarded_inputs import guard_inputs
from .layout import AdaptiveCameraColumn
from .layouts import Layout, LayoutError, LayoutExists, LayoutPanel
from .messages import counted, describe_failure, toast_text
from .panels.backbone_panel import BackbonePanel
from .panels.box_info import HINT as BOX_HINT
from .panels.box_info import BoxInfoPanel, box_text, matched_gt
from .panels.cameras_panel import CamerasPanel
from .panels.image_panel import ImagePanel
from .panels.imported_panel import ImportedPanel
from .panels.inputs_panel import InputsPanel
from .panels.layers_panel import VISIBILITY_CHOICES, LayersPanel
from .panels.messages_panel import MessagesPanel
from .panels.notes_panel import NotesPanel
from .panels.prompt_editor import PromptLab
from .panels.prompt_panel import PromptPanel, Stage1Editor
from .panels.record_panel import RecordPanel
from .panels.results_file_panel import ResultsFilePanel
from .panels.results_panel import Compared, ResultsPanel
from .panels.runs_panel import RunsPanel
from .panels.scene_panel import KeyframeStrip, ScenePanel
from .panels.timeline import TimelinePanel
from .run_store import OpenedResults, Run, RunStore
from .shortcuts import Shortcuts
from .untrusted import as_html, as_markdown

VIEWS = {
    "Chase": dict(position=(-18.0, -0.01, 14.0), look_at=(18.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)),
    "Bird's-eye": dict(position=(18.0, 0.0, 75.0), look_at=(18.0, 0.0, 0.0), up=(1.0, 0.0, 0.0)),
    # CAM_FRONT's viewpoint (x 1.7 m, z 1.5 m) raised 3.5 m and set back over the car's nose, so the road,
    # the corridors and their time labels ahead spread out as on the image; the frustum image would fill
    # it, so it is hidden there.
    "Front": dict(position=(0.0, 0.0, 5.0), look_at=(30.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)),
}


class Session:
    def __init__(self, app, client: viser.ClientHandle):
        self.app, self.client = app, client
        self.settings = LayerSettings()
        self.view: FrameView | None = None
        self.shown: Run | None = None  # the run drawn in blue
        # The compared variants, in slot order (each slot has its colour of COMPARE_PALETTE): each one's
        # experiment, followed from keyframe to keyframe, and the run picked for it. Replaced, never
        # changed in place, as the drawing thread reads it.
        self._compared: list[tuple[Experiment, Run]] = []
        self.compared: list[Run | None] = []  # each slot's run on the shown keyframe (None: none there)
        self.detected = None  # FrameDetections of the shown keyframe, once the detector is done
        self._pending_run: Run | None = None  # a stored run to show once its keyframe is drawn
        self.own_runs = RunStore()  # results files this tab opened or uploaded: seen by this tab alone
        self.own_imported = RunStore()  # their runs on samples this dataset does not hold
        self.imported: ImportedPanel | None = None  # the Imported runs tab, added once there are some
        self._imported_lock = threading.Lock()
        self._redraw_lock = threading.RLock()
        self._target: tuple[str, int] | None = None
        self._wake = threading.Event()
        self._drawn = threading.Condition()  # notified whenever a keyframe is on screen
        self.closed = False
        self.planning, self.play, self.recording = Planning(self), PlayChain(self), Recording(self)
        self.detection = LatestDetection(self)
        self.scene_run = SceneRun(self)
        gui = client.gui
        guard_inputs(gui, lambda title, body, error: self.notify(title, body, error))  # before any input
        gui.configure_theme(control_width="large", show_share_button=False, brand_color=(30, 140, 255))
        gui.main_panel.dock_right()
        gui.set_panel_label("OpenEMMA Inspector")
        self.layers = SceneLayers(client.scene)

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
        self.stage2_button.on_click(lambda _: self.planning.start(stage2_only=True))
        self.cancel_button.on_click(lambda _: self.planning.cancel())
        self.scene_run_button.on_click(lambda _: self.scene_run.start())
        self.cancel_button.on_click(lambda _: self.scene_run.cancel())

        tabs = self._tabs = gui.add_tab_group()
        with tabs.add_tab("Scene", icon=viser.Icon.ROAD):
            self.timeline = TimelinePanel(gui, app.scenes, self.request_keyframe, self.play.step)
            self.shortcuts = Shortcuts(gui, {"arrowleft": lambda: self.timeline.step(-1),
                                             "arrowright": lambda: self.timeline.step(1),
                                             "space": self.timeline.toggle_play,
                                             "R": lambda: self.planning.start(stage2_only=False),
                                             "C": self.compare_previous})
            self.strip = KeyframeStrip(gui, lambda scene, i: self.timeline.set_position(scene, i))
            with gui.add_folder("Scene runs", expand_by_default=False):
                self.scene_panel = ScenePanel(gui, app.scenes, self.scene_run_button)
            with gui.add_folder("Layers"):
                self.layers_panel = LayersPanel(gui, self.settings, self.redraw, self.set_view)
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
            self.prompt_lab = PromptLab(self, gui, app.cache_dir / "variants")
            with gui.add_folder("Planner inputs", expand_by_default=False):
                self.inputs = InputsPanel(gui, self.settings_changed, app.detector_note)
            with gui.add_folder("Stage-1 text for 'Run stage 2 only'", expand_by_default=False):
                self.stage1_editor = Stage1Editor(gui)
        with tabs.add_tab("Runs", icon=viser.Icon.HISTORY):
            self.runs_panel = RunsPanel(gui, self.pick_run, self.add_compare, self.prompt_lab.run_label,
                                        self.prompt_lab.show_run, self.remove_compare)
            with gui.add_folder("Results file (openemma-eval)"):
                self.results_file = ResultsFilePanel(gui, app.offers, self.open_results_path,
                                                     self.open_results_upload, self.jump_to_run, self.notify)
                self.results_file.list_files()
        with tabs.add_tab("Record", icon=viser.Icon.MOVIE):
            self.record_panel = RecordPanel(gui, self.recording.start, app.cache_dir / "recordings")
            self.record_panel.cancel.on_click(lambda _: self.recording.cancel())
        client.scene.on_click()(lambda event: self.select_box(event.ray_origin, event.ray_direction))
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
        v = VIEWS[name]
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

    # --- layouts -------------------------------------------------------------------------------------
    def current_layout(self) -> Layout:
        """What this tab shows, as a layout: keyframe, camera, layers, the shown and compared variants."""
        cam = self.client.camera
        view = self.view
        scene, index = (view.frame.scene_name, view.frame.index_in_scene) if view is not None \
            else (self.timeline.scene_name, self.timeline.index)
        return Layout(scene, index, {"position": [float(v) for v in cam.position],
                                     "look_at": [float(v) for v in cam.look_at],
                                     "up": [float(v) for v in cam.up_direction]},
                      dataclasses.asdict(self.settings),
                      self.shown.record.experiment.fields() if self.shown is not None else None,
                      [exp.fields() for exp, _ in self._compared])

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
        tokens = self.app.dataset.sample_tokens(layout.scene_name)
        token = tokens[min(max(layout.index_in_scene, 0), len(tokens) - 1)]
        restored = layout.layer_settings()
        panel = self.layers_panel
        for name, box in panel.toggles.items():
            box.value = getattr(restored, name)
        panel.color_mode.value = restored.color_mode
        panel.point_size.value = restored.point_size_m
        panel.min_visibility.value = next((k for k, v in VISIBILITY_CHOICES.items()
                                           if v == restored.box_min_visibility_pct), panel.min_visibility.value)
        panel.box_range.value = restored.box_range_m
        missing = []
        self.pick_compare(None)
        for fields_ in layout.compared:
            run = self.lookup(RunKey(token, Experiment.of_json(fields_)))
            if run is None:
                missing.append(fields_)
            else:
                self.add_compare(run)
        shown = self.lookup(RunKey(token, Experiment.of_json(layout.shown))) if layout.shown else None
        if layout.shown and shown is None:
            missing.append(layout.shown)
        self._pending_run = shown
        cam = layout.camera
        with self.client.atomic():
            self.client.camera.up_direction = cam["up"]
            self.client.camera.position = cam["position"]
            self.client.camera.look_at = cam["look_at"]
        self.timeline.set_position(layout.scene_name, layout.index_in_scene)
        if missing:
            names = "; ".join(f"{f['backbone']} · {f['method']} · {f['prompt_hash'][:6]}" for f in missing)
            self.notify("Layout opened without some runs", f"This server has no run of {names} on that keyframe: "
                        "run them again to see them.", False)

    # --- box picking ---------------------------------------------------------------------------------
    def select_box(self, ray_origin, ray_direction) -> None:
        """Show what the box under a click is: the nearest shown box (ground truth or detection) the ray enters."""
        view, det = self.view, self.detected
        if view is None:
            return
        gt = self.layers.shown_gt_boxes if self.settings.gt_boxes else []
        found = self.layers.shown_detections if det is not None else []
        boxes = gt + found
        i = pick_box(boxes, ray_origin, ray_direction)
        if i is None:
            return
        where = f"{as_markdown(view.frame.scene_name)} · keyframe {view.frame.index_in_scene}. "
        self.layers.show_selected(boxes[i])
        if i < len(gt):
            self.box_info.show(where + box_text(boxes[i], detected=False))
            return
        all_found = det.boxes
        index = next(k for k, b in enumerate(all_found) if b is boxes[i])
        self.box_info.show(where + box_text(boxes[i], True, matched_gt(all_found, index, view.frame)))

    # --- keyframes -----------------------------------------------------------------------------------
    def request_keyframe(self, scene_name: str, index: int) -> None:
        self._target = (scene_name, index)
        self._wake.set()

    def _draw_loop(self) -> None:
        while not self.closed:
            self._wake.wait()
            self._wake.clear()
            target = self._target
            if target is None or self.closed:
                continue
            try:
                self.show_keyframe(*target)
            except Exception as exc:  # noqa: BLE001 - one bad frame must not end the session
                traceback.print_exc()
                self.notify("Could not show keyframe", describe_failure(exc), True)

    def show_keyframe(self, scene_name: str, index: int) -> None:
        tokens = self.app.dataset.sample_tokens(scene_name)
        index = int(np.clip(index, 0, len(tokens) - 1))
        view = self.app.frames.get(tokens[index])
        self.view = view
        self.detected = None
        self.keyframe_changed(view)
        pending, self._pending_run = self._pending_run, None
        self.shown = pending if pending is not None and pending.record.sample_token == view.frame.sample_token \
            else self._current_run()
        self.compared = self._compared_for(view.frame.sample_token)
        self.redraw()
        with self._drawn:
            self._drawn.notify_all()
        self.app.frames.prefetch(tokens[index + 1:index + 3])  # after the drawing, which it would slow down
        self.detection.request(view)

    def wait_for_target(self, timeout_s: float) -> FrameView | None:
        """The view once the drawing thread has reached the requested keyframe (None: not within timeout_s)."""
        def reached() -> bool:
            v, t = self.view, self._target
            return self.closed or (v is not None and t is not None and (v.frame.scene_name, v.frame.index_in_scene)
                                   == (t[0], min(t[1], len(self.app.dataset.sample_tokens(t[0])) - 1)))
        with self._drawn:
            ok = self._drawn.wait_for(reached, timeout_s)
        return self.view if ok and not self.closed else None

    # --- identity of a run ----------------------------------------------------------------------------
    def _current_run(self) -> Run | None:
        """The cached run of the shown keyframe with the current inputs (one planned in play mode
        with a carried intent counts too)."""
        if self.view is None:
            return None
        for carried in (False, True):
            run = self.lookup(self.run_key(self.view.frame.sample_token, carried))
            if run is not None:
                return run
        return None

    def run_key(self, sample_token: str, carried: bool = False) -> RunKey:
        """The key of a run of `sample_token` started now, with the loaded backbone and this tab's inputs."""
        return RunKey(sample_token, self.experiment(carried))

    def experiment(self, carried: bool = False) -> Experiment:
        """What a run started now would be: the loaded backbone and this tab's inputs."""
        return Experiment.of(self.app.backbones.current.label, self.prompt_panel.method_name,
                             self.prompt_panel.prompts.hash, self.run_settings(carried).identity())

    def lookup(self, key: RunKey) -> Run | None:
        """A run of the shared store (this server's runs) or, failing that, of the files this tab opened."""
        return self.app.runs.lookup(key) or self.own_runs.lookup(key)

    def history(self, sample_token: str) -> list[Run]:
        return sorted(self.app.runs.history(sample_token) + self.own_runs.history(sample_token),
                      key=lambda r: r.run_id)

    def run_settings(self, carried: bool = False) -> RunSettings:
        """The RunSettings of a run started now: the Inputs panel plus the Model tab's temperature."""
        return self.inputs.run_settings(carried, self.backbone_panel.temperature_value)

    @property
    def compare(self) -> Run | None:
        """The first compared run on the shown keyframe (None: nothing compared, or no run of it here)."""
        compared = self.compared
        return compared[0] if compared else None

    def _compared_for(self, token: str) -> list[Run | None]:
        """Each compared variant's run on keyframe `token`: the run picked for it on the keyframe it was
        picked on, elsewhere the latest run of its experiment."""
        return [picked if picked.record.sample_token == token else self.lookup(RunKey(token, exp))
                for exp, picked in self._compared]

    def settings_changed(self) -> None:
        """Prompts or method changed: show the cached run of the new identity, if any."""
        self.update_run_buttons()
        if self.view is not None:
            self.shown = self._current_run()
            self.redraw()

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
            self.notify("Backbone changed", f"Another browser tab loaded {current.label}. The backbone is shared "
                        "by every tab of this inspector: your next run uses it.", False)
            self.redraw()

    def pick_run(self, run: Run | None) -> None:
        self.shown = run if run is not None else self._current_run()
        self.redraw()

    def pick_compare(self, run: Run | None) -> None:
        """Compare with `run` in the first slot, the other slots kept; None: stop comparing."""
        if run is None:
            self._set_compared([])
        else:
            exp = run.record.experiment
            self._set_compared([(exp, run)] + [s for s in self._compared[1:] if s[0] != exp])

    def add_compare(self, run: Run | None) -> None:
        """Add `run` to the comparison (a variant already compared takes the new run in its slot)."""
        if run is None:
            return
        exp = run.record.experiment
        slots = self._compared
        if any(e == exp for e, _ in slots):
            self._set_compared([(e, run if e == exp else picked) for e, picked in slots])
        elif len(slots) >= len(COMPARE_PALETTE):
            self.notify("Comparison full", f"At most {len(COMPARE_PALETTE)} runs are compared with the shown one. "
                        "Remove one in the Runs tab first.", False)
            self.redraw()  # the dropdown back to (none)
        else:
            self._set_compared(slots + [(exp, run)])

    def remove_compare(self, slot: int) -> None:
        self._set_compared([s for i, s in enumerate(self._compared) if i != slot])

    def _set_compared(self, slots: list[tuple[Experiment, Run]]) -> None:
        self._compared = slots
        view = self.view
        self.compared = self._compared_for(view.frame.sample_token) if view is not None else []
        self.redraw()

    def _compared_shown(self) -> list[Compared]:
        """The comparison slots as the panels draw them, with the names the Runs tab lists."""
        out = []
        for letter, rgb, (_, picked), run in zip(COMPARE_LETTERS, COMPARE_PALETTE, self._compared, self.compared):
            name = self.runs_panel.label_of(run) if run is not None else \
                f"no run on this keyframe (the variant of {self.runs_panel.label_of(picked).split(' · ')[0]})"
            out.append(Compared(letter, rgb, name, run.record if run is not None else None))
        return out

    def _scene_changes(self, view: FrameView, compared: list[Compared]) -> list[tuple[Compared, list]]:
        """Per compared slot, the keyframes of the scene with runs of both the shown run's variant and the
        compared one: (keyframe index, shown L2 3 s, compared L2 3 s)."""
        if self.shown is None or not compared:
            return []
        here, base_exp = view.frame.sample_token, self.shown.record.experiment
        tokens = self.app.dataset.sample_tokens(view.frame.scene_name)
        base = [self.shown if t == here else self.lookup(RunKey(t, base_exp)) for t in tokens]
        out = []
        for c, (exp, _) in zip(compared, self._compared):
            rows = []
            for i, (t, b) in enumerate(zip(tokens, base)):
                run = None if t == here else self.lookup(RunKey(t, exp))
                r = c.record if t == here else run.record if run is not None else None
                if b is not None and r is not None:
                    rows.append((i, b.record.l2.get("3s"), r.l2.get("3s")))
            out.append((c, rows))
        return out

    def compare_previous(self) -> None:
        """Compare with the newest run of this keyframe before the shown one; stop comparing if comparing."""
        if self._compared or self.view is None:
            self.pick_compare(None)
            return
        earlier = [r for r in self.history(self.view.frame.sample_token) if r is not self.shown]
        if self.shown is not None:
            earlier = [r for r in earlier if r.run_id < self.shown.run_id] or earlier
        if not earlier:
            self.notify("Nothing to compare", "This keyframe has no other run yet: press Run with other prompts "
                        "or another backbone first.", False)
            return
        self.pick_compare(earlier[-1])

    # --- results files ------------------------------------------------------------------------------
    def open_results_path(self, label: str) -> None:
        """Open a results file the server offers (by its label in the list)."""
        try:
            path = self.app.offers.results_file(label)
            records, skipped = read_records(path)
            self._list_results(self.app.add_results(label, records, self.own_runs, self.own_imported, skipped))
        except OSError as exc:
            self.notify("Could not open results", f"{label}: {describe_failure(exc)}", True)
        except ValueError as exc:
            self.notify("Could not open results", str(exc), True)

    def open_results_upload(self, name: str, content: bytes) -> None:
        try:
            records, skipped = parse_records(content, name)  # line by line; lines not UTF-8 JSON are counted
            self._list_results(self.app.add_results(name, records, self.own_runs, self.own_imported, skipped))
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
                    self.imported = ImportedPanel(self.client.gui, tab, self.imported_of)
            self.imported.list(self.imported_runs())

    def imported_runs(self) -> list[Run]:
        """The command line's imported runs and this tab's own, one per RunKey (this tab's last)."""
        return list({r.record.key: r for r in self.app.imported.runs() + self.own_imported.runs()}.values())

    def imported_of(self, sample_token: str) -> list[Run]:
        """The imported runs of one sample, one per experiment (this tab's last)."""
        runs = self.app.imported.history(sample_token) + self.own_imported.history(sample_token)
        return list({r.record.experiment: r for r in runs}.values())

    def jump_to_run(self, run: Run) -> None:
        """Show a stored run at its keyframe (no model runs)."""
        rec = run.record
        self._pending_run = run
        self.timeline.set_position(rec.scene_name, self.app.dataset.sample_tokens(rec.scene_name).index(rec.sample_token))

    # --- drawing -----------------------------------------------------------------------------------------
    def redraw(self) -> None:
        """Draw the shown keyframe, its runs and the panels that depend on them.

        The drawing, run and detection threads all call this; the lock makes each call read the
        state and draw it whole, so the last call always leaves the latest state on screen.
        """
        with self._redraw_lock:
            self._redraw()

    def show_strip(self) -> None:
        """The keyframe strip of the scene on screen, from its runs with the current inputs."""
        view = self.view
        if view is not None:
            scene = view.frame.scene_name
            self.strip.show(scene, self.scene_run.cells(scene), view.frame.index_in_scene)

    def _redraw(self) -> None:
        view = self.view
        if view is None:
            return
        rec = self.shown.record if self.shown else None
        compared = self._compared_shown()
        pred_xy = np.asarray(rec.trajectory_xy, float).reshape(-1, 2) if rec else None
        cmp_xy = [np.asarray(c.record.trajectory_xy, float).reshape(-1, 2) if c.record else None for c in compared]
        job = self.job
        running = job.label if job is not None and job.sample_token == view.frame.sample_token else None
        det = self.detected
        boxes = det.boxes if det is not None and self.settings.detections else []
        samples = [np.asarray(xy, float) for xy in rec.samples_xy] if rec else []
        xyxy = np.array([lb.box_xyxy for lb in det.lifted]) * view.K_image[0, 0] / view.frame.K[0, 0] \
            if det is not None and det.lifted else None
        hit = view.collision_box(rec.collision) if rec else None  # what the shown run first collides with
        with self.client.atomic():
            self.layers.show_frame(view, self.settings, boxes)
            self.layers.show_runs(pred_xy, cmp_xy, self.settings, samples)
            self.layers.show_collision(hit if self.settings.prediction else None)
            self.layers_panel.show_map_available(view.map is not None)
            self.image_panel.render(view, pred_xy, [(xy, c.rgb, c.letter, c.name) for xy, c in zip(cmp_xy, compared)],
                                    samples, boxes, xyxy if boxes else None,
                                    [lb.box.category.split(".")[-1] for lb in det.lifted] if boxes else None,
                                    self.settings.box_min_visibility_pct, self.settings.box_range_m, hit)
            self.results.show(view, rec, compared, running, det.quality if det is not None else None,
                              self.app.detector.is_demo, self._scene_changes(view, compared))
            self.runs_panel.set_history(self.history(view.frame.sample_token), self.shown,
                                        [(c.rgb, c.letter, c.name) for c in compared])
            self.stage1_editor.fill(rec)
            self.show_strip()

    # --- runs (the controllers report here) ------------------------------------------------------------
    @property
    def job(self) -> RunJob | None:
        return self.planning.job

    def set_running(self, running: bool) -> None:
        """Buttons and progress bar while a run is (or is no longer) in progress."""
        self.cancel_button.disabled = not running
        self.progress.visible = running
        if running:
            self.progress.value = 0.0
        self.update_run_buttons(running)

    def update_run_buttons(self, running: bool | None = None) -> None:
        """Run is off while a run is in progress, or while a prompt on screen is invalid (with the reason)."""
        running = bool(running) or self.job is not None or self.scene_run.busy
        problem = self.prompt_panel.problem
        off = running or problem is not None
        self.run_button.disabled = self.stage2_button.disabled = self.scene_run_button.disabled = off
        self.run_blocked.content = "" if problem is None else (
            f"<div style='font-size:0.8em;color:#c62828'>Run is off until the prompt is fixed: {as_html(problem)}"
            "</div>")

    def report_run(self, text: str, progress: float | None = None, error: bool = False) -> None:
        style = " style='color:#c62828'" if error else ""
        self.run_status.content = f"<small{style}>{as_html(text)}</small>"
        if progress is not None:
            self.progress.value = progress

    # --- misc ------------------------------------------------------------------------------------------
    def notify(self, title: str, body: str, error: bool = False) -> None:
        """A toast with the start of `body`; the whole text goes to the Messages folder."""
        self.messages.add(title, body, error)
        try:
            self.client.add_notification(title, toast_text(body), color="red" if error else "blue",
                                         with_close_button=True, auto_close_seconds=None if error else 6.0)
        except Exception:  # noqa: BLE001 - the client may have disconnected
            pass

    def close(self) -> None:
        self.closed = True
        self.planning.close()
        self.timeline.stop()
        self.app.backbones.remove_listener(self._backbone_changed)
        self._wake.set()
        with self._drawn:
            self._drawn.notify_all()
