"""One browser tab's inspector: its own panels, 3D scene, keyframe and runs.

Each client gets a Session, so a run or a keyframe switch in one browser never changes what
another shows. Keyframe requests are coalesced: dragging the slider queues only the latest
target, and one drawing thread per session renders it. A run happens in its own thread, for
the keyframe it started on; the session keeps responding meanwhile.
"""
from __future__ import annotations

import threading
import time
import traceback
from dataclasses import dataclass

import numpy as np
import viser

from openemma.backbones import Cancelled
from openemma.planner import Planner
from openemma.evaluation.records import plan_record, read_jsonl

from .backbone_manager import BackboneChanged, LoadedBackbone
from .frames import FrameView
from .layers import LayerSettings, SceneLayers
from .panels.backbone_panel import BackbonePanel
from .panels.image_panel import ImagePanel
from .panels.inputs_panel import InputsPanel
from .panels.layers_panel import LayersPanel
from .panels.prompt_panel import PromptPanel, Stage1Editor
from .panels.record_panel import RecordPanel
from .panels.results_file_panel import ResultsFilePanel
from .panels.results_panel import ResultsPanel
from .panels.runs_panel import RunsPanel
from .panels.timeline import TimelinePanel
from .runs import Run, RunStore, run_key

VIEWS = {
    "Chase": dict(position=(-18.0, -0.01, 14.0), look_at=(18.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)),
    "Bird's-eye": dict(position=(18.0, 0.0, 75.0), look_at=(18.0, 0.0, 0.0), up=(1.0, 0.0, 0.0)),
    "Front": dict(position=(1.7, 0.0, 1.6), look_at=(20.0, 0.0, 1.0), up=(0.0, 0.0, 1.0)),
}


@dataclass
class RunJob:
    sample_token: str
    cancel: threading.Event
    label: str
    backbone: LoadedBackbone  # the one the user saw when pressing Run; the run uses no other
    intent: str | None = None  # set when the run has finished


class Session:
    def __init__(self, app, client: viser.ClientHandle):
        self.app, self.client = app, client
        self.settings = LayerSettings()
        self.view: FrameView | None = None
        self.shown: Run | None = None  # the run drawn in blue
        self.compare: Run | None = None  # the run drawn in magenta
        self._compare_key: tuple | None = None  # (backbone, prompt hash, method, settings) to follow
        self.job: RunJob | None = None
        self.detected = None  # FrameDetections of the shown keyframe, once the detector is done
        self._play_chain: tuple[str, int, str | None] | None = None  # (scene, keyframe, intent) last planned in play
        self._pending_run: Run | None = None  # a stored run to show once its keyframe is drawn
        self.own_runs = RunStore()  # results files this tab opened or uploaded: seen by this tab alone
        self._detect_lock = threading.Lock()
        self._detect_wanted: FrameView | None = None  # the keyframe whose boxes are wanted next
        self._detect_busy = False  # this session has a detection job in the pool
        self._redraw_lock = threading.RLock()
        self._target: tuple[str, int] | None = None
        self._wake = threading.Event()
        self._closed = False
        gui = client.gui
        gui.configure_theme(control_width="large", show_share_button=False, brand_color=(30, 140, 255))
        gui.main_panel.dock_right()
        gui.set_panel_label("OpenEMMA Inspector")
        self.layers = SceneLayers(client.scene)

        camera = gui.add_panel()
        with camera.add_tab("Front camera", icon=viser.Icon.CAMERA):
            self.image_panel = ImagePanel(gui, self.redraw)
        camera.dock_left()
        camera.set_width(700)
        reasoning = gui.add_panel()
        with reasoning.add_tab("Reasoning and results", icon=viser.Icon.BULB):
            self.results = ResultsPanel(gui)
        reasoning.dock_below(camera)

        self.run_button = gui.add_button("Run", icon=viser.Icon.PLAYER_PLAY, hint="plan this keyframe")
        self.stage2_button = gui.add_button("Run stage 2 only", icon=viser.Icon.PLAYER_TRACK_NEXT, color="cyan",
                                            hint="reuse the stage-1 texts of the Prompts tab, edited or not")
        self.cancel_button = gui.add_button("Cancel", icon=viser.Icon.PLAYER_STOP, color="red", disabled=True)
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.run_status = gui.add_markdown("")
        self.run_button.on_click(lambda _: self.start_run(stage2_only=False))
        self.stage2_button.on_click(lambda _: self.start_run(stage2_only=True))
        self.cancel_button.on_click(lambda _: self.cancel_run())

        tabs = gui.add_tab_group()
        with tabs.add_tab("Scene", icon=viser.Icon.ROAD):
            self.timeline = TimelinePanel(gui, app.scenes, self.request_keyframe, self._play_step)
            with gui.add_folder("Layers"):
                self.layers_panel = LayersPanel(gui, self.settings, self.redraw, self.set_view)
        with tabs.add_tab("Model", icon=viser.Icon.CPU):
            self.backbone_panel = BackbonePanel(gui, app.backbones, app.offers, client.client_id, self.notify)
            self.backbone_panel.temperature.on_update(lambda _: self.settings_changed())
        with tabs.add_tab("Prompts", icon=viser.Icon.PENCIL):
            self.prompt_panel = PromptPanel(gui, self.settings_changed, self.notify, app.cache_dir / "prompts")
            with gui.add_folder("Planner inputs", expand_by_default=False):
                self.inputs = InputsPanel(gui, self.settings_changed, app.detector_note)
            with gui.add_folder("Stage-1 text for 'Run stage 2 only'", expand_by_default=False):
                self.stage1_editor = Stage1Editor(gui)
        with tabs.add_tab("Runs", icon=viser.Icon.HISTORY):
            self.runs_panel = RunsPanel(gui, self.pick_run, self.pick_compare)
            with gui.add_folder("Results file (openemma-eval)"):
                self.results_file = ResultsFilePanel(gui, app.offers, self.open_results_path,
                                                     self.open_results_upload, self.jump_to_run)
                self.results_file.list_files()
        with tabs.add_tab("Record", icon=viser.Icon.MOVIE):
            self.record_panel = RecordPanel(gui, self.start_recording, app.cache_dir / "recordings")
        self._backbone_seen = app.backbones.current
        app.backbones.on_change(self._backbone_changed)

        for name, runs, skipped in app.opened_results:
            self._list_results(name, runs, skipped)
        self.set_view("Chase")
        threading.Thread(target=self._draw_loop, daemon=True, name=f"draw-{client.client_id}").start()
        self.request_keyframe(self.timeline.scene_name, 0)

    # --- camera ------------------------------------------------------------------------------------
    def set_view(self, name: str) -> None:
        v = VIEWS[name]
        cam = self.client.camera
        with self.client.atomic():
            cam.up_direction = v["up"]
            cam.position = v["position"]
            cam.look_at = v["look_at"]

    # --- keyframes -----------------------------------------------------------------------------------
    def request_keyframe(self, scene_name: str, index: int) -> None:
        self._target = (scene_name, index)
        self._wake.set()

    def _draw_loop(self) -> None:
        while not self._closed:
            self._wake.wait()
            self._wake.clear()
            target = self._target
            if target is None or self._closed:
                continue
            try:
                self.show_keyframe(*target)
            except Exception as exc:  # noqa: BLE001 - one bad frame must not end the session
                traceback.print_exc()
                self.notify("Could not show keyframe", f"{type(exc).__name__}: {exc}", True)

    def show_keyframe(self, scene_name: str, index: int) -> None:
        tokens = self.app.dataset.sample_tokens(scene_name)
        index = int(np.clip(index, 0, len(tokens) - 1))
        view = self.app.frames.get(tokens[index])
        self.app.frames.prefetch(tokens[index + 1:index + 3])
        self.view = view
        self.detected = None
        pending, self._pending_run = self._pending_run, None
        self.shown = pending if pending is not None and pending.record["sample_token"] == view.frame.sample_token \
            else self._current_run()
        self.compare = self._compare_for(view.frame.sample_token)
        self.redraw()
        self._detect(view)

    def _detect(self, view: FrameView) -> None:
        """Ask for the detector's boxes of `view` off the drawing thread; they are drawn when they arrive.

        A session has at most one job in the shared pool: scrubbing through keyframes replaces the
        wanted keyframe instead of queueing one job (holding a whole keyframe) per step."""
        if not (self.settings.detections and self.app.detector.available):
            return
        with self._detect_lock:
            self._detect_wanted = view
            if self._detect_busy:
                return
            self._detect_busy = True
        self.app.detection_pool.submit(self._detect_latest)

    def _detect_latest(self) -> None:
        while True:
            with self._detect_lock:
                view, self._detect_wanted = self._detect_wanted, None
                if view is None or self._closed:
                    self._detect_busy = False
                    return
            try:
                found = self.app.detector.get(view.frame)
            except Exception as exc:  # noqa: BLE001 - no boxes for this frame; the rest stays
                self.notify("Detector failed", f"{type(exc).__name__}: {exc}", True)
                continue
            if self.view is view and not self._closed:
                self.detected = found
                self.redraw()

    # --- identity of a run ----------------------------------------------------------------------------
    def _current_run(self) -> Run | None:
        """The cached run of the shown keyframe with the current inputs (one planned in play mode
        with a carried intent counts too)."""
        if self.view is None:
            return None
        for carried in (False, True):
            run = self._lookup(self.view.frame.sample_token, self.app.backbones.current.label,
                               self.prompt_panel.prompts.hash, self.prompt_panel.method.value,
                               self._settings(carried).identity())
            if run is not None:
                return run
        return None

    def _lookup(self, *key) -> Run | None:
        """A run of the shared store (this server's runs) or, failing that, of the files this tab opened."""
        return self.app.runs.lookup(*key) or self.own_runs.lookup(*key)

    def _history(self, sample_token: str) -> list[Run]:
        return sorted(self.app.runs.history(sample_token) + self.own_runs.history(sample_token),
                      key=lambda r: r.run_id)

    def _settings(self, carried: bool = False):
        """The RunSettings of a run started now: the Inputs panel plus the Model tab's temperature."""
        return self.inputs.run_settings(carried, float(self.backbone_panel.temperature.value))

    def _compare_for(self, token: str) -> Run | None:
        if self._compare_key is None:
            return None
        return self._lookup(token, *self._compare_key)

    def settings_changed(self) -> None:
        """Prompts or method changed: show the cached run of the new identity, if any."""
        if self.view is not None:
            self.shown = self._current_run()
            self.redraw()

    def _backbone_changed(self) -> None:
        """Every tab hears of a load. One made in another tab is announced; the run shown here stays."""
        if self._closed:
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
        self.compare = run
        self._compare_key = run_key(run.record)[1:] if run is not None else None
        self.redraw()

    # --- results files ------------------------------------------------------------------------------
    def open_results_path(self, label: str) -> None:
        """Open a results file the server offers (by its label in the list)."""
        try:
            path = self.app.offers.results_file(label)
            records, _ = read_jsonl(path)
            self._list_results(*self.app.add_results(label, records, self.own_runs))
        except OSError as exc:
            self.notify("Could not open results", f"{label}: {exc.strerror or exc}", True)
        except ValueError as exc:
            self.notify("Could not open results", str(exc), True)

    def open_results_upload(self, name: str, content: bytes) -> None:
        try:
            records = self.app.read_results_upload(content.decode("utf-8"))
            self._list_results(*self.app.add_results(name, records, self.own_runs))
        except UnicodeDecodeError:
            self.notify("Could not open results", f"{name} is not a UTF-8 text file.", True)
        except ValueError as exc:
            self.notify("Could not open results", str(exc), True)

    def _list_results(self, name: str, runs: list[Run], skipped: int) -> None:
        self.results_file.show(name, runs, lambda r: self.app.dataset.sample_tokens(
            r.record["scene_name"]).index(r.record["sample_token"]), skipped)

    def jump_to_run(self, run: Run) -> None:
        """Show a stored run at its keyframe (no model runs)."""
        rec = run.record
        self._pending_run = run
        self.timeline.set_position(rec["scene_name"],
                                   self.app.dataset.sample_tokens(rec["scene_name"]).index(rec["sample_token"]))

    # --- drawing -----------------------------------------------------------------------------------------
    def redraw(self) -> None:
        """Draw the shown keyframe, its runs and the panels that depend on them.

        The drawing, run and detection threads all call this; the lock makes each call read the
        state and draw it whole, so the last call always leaves the latest state on screen.
        """
        with self._redraw_lock:
            self._redraw()

    def _redraw(self) -> None:
        view = self.view
        if view is None:
            return
        rec = self.shown.record if self.shown else None
        cmp = self.compare.record if self.compare and self.compare is not self.shown else None
        pred_xy = np.asarray(rec["trajectory_xy"], float).reshape(-1, 2) if rec else None
        cmp_xy = np.asarray(cmp["trajectory_xy"], float).reshape(-1, 2) if cmp else None
        running = None
        if self.job is not None:
            running = self.job.label if self.job.sample_token == view.frame.sample_token else None
        det = self.detected
        boxes = det.boxes if det is not None and self.settings.detections else []
        samples = [np.asarray(xy, float) for xy in (rec or {}).get("samples_xy") or []]
        xyxy = np.array([lb.box_xyxy for lb in det.lifted]) * view.K_image[0, 0] / view.frame.K[0, 0] \
            if det is not None and det.lifted else None
        with self.client.atomic():
            self.layers.show_frame(view, self.settings, boxes)
            self.layers.show_runs(pred_xy, cmp_xy, self.settings, samples)
            self.image_panel.render(view, pred_xy, cmp_xy, samples, boxes, xyxy if boxes else None,
                                    [lb.box.category.split(".")[-1] for lb in det.lifted] if boxes else None)
            self.results.show(view, rec, cmp, running, det.quality if det is not None else None)
            self.runs_panel.set_history(self._history(view.frame.sample_token), self.shown, self.compare)
            self.stage1_editor.fill(rec)

    # --- runs ----------------------------------------------------------------------------------------------
    def start_run(self, stage2_only: bool, prev_intent: str | None = None) -> RunJob | None:
        """Start planning the shown keyframe in a worker thread; None when it cannot start."""
        if self.job is not None:
            self.notify("A run is in progress", "Wait for it or press Cancel.", True)
            return None
        view = self.view
        if view is None:
            return None
        method = self.prompt_panel.method.value
        if stage2_only and method != "openemma":
            self.notify("Nothing to reuse", "Method 'zero-shot' has no stage 1; pick 'openemma'.", True)
            return None
        stage1 = self.stage1_editor.values() if stage2_only else None
        if stage2_only and not any(t.strip() for t in stage1.values()):
            self.notify("No stage-1 text", "Run the whole pipeline once, or type the stage-1 texts.", True)
            return None
        settings = self._settings(carried=prev_intent is not None)
        seen = self.app.backbones.current
        job = RunJob(view.frame.sample_token, threading.Event(),
                     f"running {seen.label} on keyframe {view.frame.index_in_scene}", seen)
        self.job = job
        self.run_button.disabled = self.stage2_button.disabled = True
        self.cancel_button.disabled = False
        self.progress.visible, self.progress.value = True, 0.0
        prompts = self.prompt_panel.prompts
        threading.Thread(target=self._run, args=(job, view, prompts, method, stage1, settings, prev_intent),
                         daemon=True, name=f"run-{self.client.client_id}").start()
        self.redraw()
        return job

    def _run(self, job: RunJob, view: FrameView, prompts, method: str, stage1, settings: dict,
             prev_intent: str | None) -> None:
        total = 4 if method == "openemma" and stage1 is None else 1
        done = []

        def on_stage(name, out) -> None:
            done.append(name)
            self.progress.value = 100.0 * min(len(done), total) / total
            self.run_status.content = f"<small>{name}: {out.seconds:.2f} s</small>"

        try:
            self.run_status.content = "<small>waiting for the backbone…</small>"
            run, result = self._plan(view, prompts, method, settings, prev_intent, job.cancel, stage1, on_stage,
                                     expected=job.backbone)
            job.intent = result.intent
            self.run_status.content = f"<small>done: {result.status} in {result.seconds:.1f} s</small>"
            if self.view is not None and self.view.frame.sample_token == job.sample_token:
                self.shown = run
            else:
                self.notify("Run finished", f"keyframe {view.frame.index_in_scene} of {view.frame.scene_name}: "
                            f"{result.status}; it shows when you go back there.", False)
        except Cancelled:
            self.run_status.content = "<small>cancelled</small>"
            self.notify("Run cancelled", "Nothing was stored.", False)
        except BackboneChanged as exc:
            self.run_status.content = "<small>not run: the backbone changed</small>"
            self.notify("Run not started", str(exc), True)
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, the session goes on
            traceback.print_exc()
            self.run_status.content = f"<small style='color:#c62828'>failed: {type(exc).__name__}</small>"
            self.notify("Run failed", f"{type(exc).__name__}: {exc}", True)
        finally:
            self.job = None
            if not self._closed:
                self.run_button.disabled = self.stage2_button.disabled = False
                self.cancel_button.disabled = True
                self.progress.visible = False
                self.redraw()

    def _plan(self, view: FrameView, prompts, method: str, settings: dict, prev_intent: str | None,
              cancel: threading.Event, stage1=None, on_stage=None, expected: LoadedBackbone | None = None):
        """Plan one keyframe with the loaded backbone and the Inputs panel; store and return the run.

        With `expected`, raise BackboneChanged instead of running on any other backbone."""
        while not self.app.backbones.lock.acquire(timeout=0.2):
            if cancel.is_set():
                raise Cancelled("cancelled before the backbone was free")
        try:
            current = self.app.backbones.current
            if expected is not None and current is not expected:
                raise BackboneChanged(f"While this run waited, another browser tab loaded {current.label} in place "
                                      f"of {expected.label}. Press Run again to plan with {current.label}.")
            backbone = current.backbone
            self.run_status.content = f"<small>running {backbone.name}…</small>"
            planner = Planner(backbone, prompts, method, **settings.planner_options())
            item, extra = settings.plan_item(self.app.dataset, view.frame.sample_token, backbone.uses_images,
                                             self.app.detect, view.frame, view.motion)
            item.prev_intent, item.stage1 = prev_intent, stage1
            (result,) = planner.plan_batch([item], cancel, on_stage)
        finally:
            self.app.backbones.lock.release()
        for note in result.notes:
            self.notify("Note", note, False)
        record = plan_record(view.frame.sample_token, view.frame.scene_name, view.motion, result,
                             settings.identity(), previous_intent=prev_intent, **extra)
        return self.app.runs.add(record), result

    # --- recordings -----------------------------------------------------------------------------------
    def start_recording(self, kind: str) -> None:
        if self.view is None:
            return
        self.record_panel.set_busy(True)
        threading.Thread(target=self._record, args=(kind, self.view.frame.scene_name), daemon=True,
                         name=f"record-{self.client.client_id}").start()

    def _scene_records(self, scene_name: str, plan_missing: bool) -> dict[str, dict]:
        """The run of every keyframe of a scene with the current identity, planning the missing ones."""
        prompts, method = self.prompt_panel.prompts, self.prompt_panel.method.value
        settings = self._settings()
        tokens = self.app.dataset.sample_tokens(scene_name)
        records = {}
        for i, token in enumerate(tokens):
            run = self._lookup(token, self.app.backbones.current.label, prompts.hash, method, settings.identity())
            if run is None and plan_missing:
                run, _ = self._plan(self.app.frames.get(token), prompts, method, settings, None, threading.Event())
            if run is not None:
                records[token] = run.record
            self.record_panel.report(i + 1, len(tokens), "runs")
        return records

    def _record(self, kind: str, scene_name: str) -> None:
        from openemma.render.composition import Layout, compose
        from openemma.render.video import VideoWriter

        from .recording import camera_path_video, export_html, record_viser
        panel = self.record_panel
        w, h = panel.size_wh
        fps = float(panel.fps.value)
        try:
            if kind == "screenshot":
                out = panel.path(scene_name, ".png")
                from PIL import Image
                out.parent.mkdir(parents=True, exist_ok=True)
                Image.fromarray(self.client.get_render(h, w)[..., :3]).save(out)
                files = [out]
            elif kind == "video":
                records = self._scene_records(scene_name, bool(panel.plan_missing.value))
                out = panel.path(scene_name, ".mp4")
                tokens = self.app.dataset.sample_tokens(scene_name)
                with VideoWriter(out, fps, (w, h)) as video:
                    for i, token in enumerate(tokens):
                        view = self.app.frames.get(token)
                        video.write(compose(view.frame, view.motion, records.get(token), layout=Layout(w, h)))
                        panel.report(i + 1, len(tokens), "frames")
                files = [out]
            elif kind == "camera_path":
                out = panel.path(scene_name, "-3d.mp4")
                n = len(self.app.dataset.sample_tokens(scene_name))
                camera_path_video(self.client, lambda i: self.show_keyframe(scene_name, i), n, out, (w, h), fps,
                                  lambda d, t: panel.report(d, t, "frames"), lambda: self._closed)
                files = [out]
            else:
                records = self._scene_records(scene_name, bool(panel.plan_missing.value))
                out = record_viser(self.app.dataset, scene_name, records, panel.path(scene_name, ".viser"), fps,
                                   on_progress=lambda d, t: panel.report(d, t, "keyframes"))
                files = [out, export_html(out, out.with_suffix(".html"))]
            for f in files:
                self.client.send_file_download(f.name, f.read_bytes())
            self.notify("Recorded", ", ".join(str(f) for f in files), False)
            panel.status.content = "<small>" + "<br>".join(f"<code>{f}</code>" for f in files) + "</small>"
        except Exception as exc:  # noqa: BLE001 - a failed recording is reported, nothing else changes
            traceback.print_exc()
            self.notify("Recording failed", f"{type(exc).__name__}: {exc}", True)
        finally:
            panel.set_busy(False)

    def _play_step(self) -> None:
        """Called by the timeline before each step while playing: plan the shown keyframe first
        when 'Plan while playing' is on, feeding it the intent of the keyframe planned just before
        (a chain starts afresh wherever playing starts). A cached run with the same inputs and a
        carried intent is reused."""
        if not self.inputs.plan_while_playing.value or self._closed:
            self._play_chain = None
            return
        wait_until = time.monotonic() + 5.0
        while (self.view is None or self._target is None or self.view.frame.index_in_scene != self._target[1]) \
                and time.monotonic() < wait_until:
            time.sleep(0.02)  # the drawing thread is still on its way to this keyframe
        view = self.view
        here = (view.frame.scene_name, view.frame.index_in_scene)
        chain = self._play_chain
        follows = chain is not None and chain[0] == here[0] and chain[1] == here[1] - 1
        prev = chain[2] if follows and self.inputs.carry_intent.value else None
        carried = prev is not None
        run = self._lookup(view.frame.sample_token, self.app.backbones.current.label,
                           self.prompt_panel.prompts.hash, self.prompt_panel.method.value,
                           self._settings(carried).identity())
        if run is not None and (not carried or run.record.get("previous_intent") == prev):
            intent = run.record.get("intent")
        else:
            job = self.start_run(stage2_only=False, prev_intent=prev)
            if job is None:
                self._play_chain = None
                return
            while self.job is job and not self._closed:
                time.sleep(0.05)
            intent = job.intent
        self._play_chain = (here[0], here[1], intent)

    def cancel_run(self) -> None:
        if self.job is not None:
            self.job.cancel.set()

    # --- misc ------------------------------------------------------------------------------------------
    def notify(self, title: str, body: str, error: bool = False) -> None:
        try:
            self.client.add_notification(title, body, color="red" if error else "blue", with_close_button=True,
                                         auto_close_seconds=None if error else 5.0)
        except Exception:  # noqa: BLE001 - the client may have disconnected
            pass

    def close(self) -> None:
        self._closed = True
        self.cancel_run()
        self.timeline.stop()
        self.app.backbones.remove_listener(self._backbone_changed)
        self._wake.set()
