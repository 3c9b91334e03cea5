"""The Record tab's four outputs for the scene on screen, one method each, in a worker thread.
Files go to the recordings folder and download to the browser. Keyframes without a run with the
current backbone, prompts and inputs are planned first when the request asks for it. The tab's `busy`
is "recording" meanwhile, so Run and Run scene wait for it.
"""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from openemma.backbones import Cancelled
from openemma.evaluation.records import RunRecord

from ..messages import counted, describe_failure
from ..tab_model import TabModel
from ..tab_types import RecordRequest
from .planning import Planning
from .scene_run import plan_keyframes
from .services import TabServices

log = logging.getLogger(__name__)


RECORDING_WHAT = {"video": "a scene video", "screenshot": "a screenshot", "camera_path": "a camera-path video",
                  "viser": "a .viser file"}  # what a recording makes, for a person


@dataclass(frozen=True)
class RecordingOutlets:
    """What a recording needs of the browser tab (the view provides them)."""
    send_file: Callable[[str, bytes], None]  # (name, content): a download in the browser
    render_3d: Callable[[int, int], np.ndarray]  # (height, width) -> the 3D view as an RGB(A) image
    # (scene, out, size_wh, fps, report(done, total), stop()) -> films the 3D view along the scene's keyframes
    camera_path: Callable[[str, Path, tuple[int, int], float, Callable[[int, int], None], Callable[[], bool]], None]


class Recording:
    def __init__(self, model: TabModel, services: TabServices, planning: Planning, outlets: RecordingOutlets):
        self.model, self.services, self.planning, self.outlets = model, services, planning, outlets
        self._cancel = threading.Event()

    def cancel(self) -> None:
        self._cancel.set()

    def _check(self) -> None:
        if self._cancel.is_set() or self.services.is_closed():
            raise Cancelled("recording cancelled")

    def start(self, request: RecordRequest) -> bool:
        """Record the scene on screen; False (with a message) when the tab is busy or shows nothing yet."""
        view = self.model.state.view
        if view is None:
            return False
        if request.kind == "viser" and self.model.rollout_named(view.frame.scene_name) is not None:
            self.services.notify("Not for a rollout", "A .viser file replays a scene of the dataset. Record the "
                                 "rollout's scene video or its 3D camera-path video instead.", True)
            return False
        refused = self.model.begin("recording", f"recording {RECORDING_WHAT[request.kind]}", plans=False)
        if refused is not None:
            self.services.notify(*refused, True)
            return False
        make = {"video": self.scene_video, "screenshot": self.screenshot, "camera_path": self.camera_path_video,
                "viser": self.viser_file}[request.kind]
        self._cancel.clear()
        threading.Thread(target=self._run, args=(make, request, view.frame.scene_name), daemon=True,
                         name=f"record-{self.services.client_id}").start()
        return True

    def _run(self, make, request: RecordRequest, scene_name: str) -> None:
        notify = self.services.notify
        try:
            files = make(request, scene_name)
            for f in files:
                self.outlets.send_file(f.name, f.read_bytes())
            notify("Recorded", "Downloaded and saved as " + " and ".join(str(f) for f in files) + ".", False)
            request.finished(files)
        except Cancelled:
            request.finished([])
            notify("Recording cancelled", "No file was written; the runs planned so far are kept.", False)
        except Exception as exc:  # noqa: BLE001 - a failed recording is reported, nothing else changes
            log.exception("a recording failed")
            notify("Recording failed", describe_failure(exc), True)
        finally:
            self.services.report_run("")
            self.model.end("recording")
            self.model.show_run(None)  # the keyframe on screen shows the run the recording planned for it

    def screenshot(self, request: RecordRequest, scene_name: str) -> list[Path]:
        from PIL import Image
        w, h = request.size_wh
        out = request.path(scene_name, ".png")
        out.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(self.outlets.render_3d(h, w)[..., :3]).save(out)
        return [out]

    def scene_video(self, request: RecordRequest, scene_name: str) -> list[Path]:
        """The scene's keyframes with their runs (planned first where asked), or a rollout's steps with the plans
        they executed (what openemma-record --rollout writes); a cancelled video leaves no file."""
        from openemma.closed_loop.replay import write_video
        from openemma.render.composition import Layout, compose
        from openemma.render.video import VideoWriter
        app, layout = self.services.app, Layout(*request.size_wh)
        out = request.path(scene_name, ".mp4")
        opened = self.model.rollout_named(scene_name)
        try:
            if opened is not None:
                write_video(opened.rollout, out, request.fps, layout,
                            on_frame=lambda done, total: (self._check(), request.report(done, total, "frames")))
                return [out]
            records = self.scene_records(request, scene_name)
            tokens = app.dataset.sample_tokens(scene_name)
            with VideoWriter(out, request.fps, request.size_wh) as video:
                for i, token in enumerate(tokens):
                    self._check()
                    view = app.frames.get(token)
                    video.write(compose(view.frame, view.motion, records.get(token), layout=layout,
                                        frame_map=view.map))
                    request.report(i + 1, len(tokens), "frames")
        except Cancelled:
            out.unlink(missing_ok=True)
            raise
        return [out]

    def camera_path_video(self, request: RecordRequest, scene_name: str) -> list[Path]:
        out = request.path(scene_name, "-3d.mp4")
        self.outlets.camera_path(scene_name, out, request.size_wh, request.fps,
                                 lambda d, t: request.report(d, t, "frames"),
                                 lambda: self.services.is_closed() or self._cancel.is_set())
        if self._cancel.is_set():
            out.unlink(missing_ok=True)
        self._check()
        return [out]

    def viser_file(self, request: RecordRequest, scene_name: str) -> list[Path]:
        from ..scene_recorder import export_html, record_viser
        records = self.scene_records(request, scene_name)
        out = record_viser(self.services.app.dataset, scene_name, records, request.path(scene_name, ".viser"),
                           request.fps, on_progress=lambda d, t: request.report(d, t, "keyframes"))
        return [out, export_html(out, out.with_suffix(".html"))]

    def scene_records(self, request: RecordRequest, scene_name: str) -> dict[str, RunRecord]:
        """The run of every keyframe of a scene with the current inputs, planning the missing ones if asked
        (a keyframe that fails to plan is drawn without a run, and said)."""
        planned = plan_keyframes(self.model, self.services, self.planning,
                                 self.services.app.dataset.sample_tokens(scene_name), self._cancel,
                                 lambda done, total, _: request.report(done, total, "runs"),
                                 plan_missing=request.plan_missing)
        if planned.errors:
            n = len(planned.errors)
            self.services.notify("Some keyframes were not planned", f"{counted(n, 'keyframe')} "
                                 f"{'is' if n == 1 else 'are'} drawn without a run; the first: "
                                 f"{next(iter(planned.errors.values()))}", True)
        return {token: run.record for token, run in planned.runs.items()}
