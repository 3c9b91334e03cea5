"""The Record tab's four outputs for the scene on screen, one method each, in a worker thread.

Files go to the recordings folder and download to the browser. Keyframes without a run with the
current backbone, prompts and inputs are planned first when the panel asks for it.
"""
from __future__ import annotations

import threading
import traceback
from pathlib import Path
from typing import Literal

from openemma.backbones import Cancelled
from openemma.evaluation.records import RunRecord

from ..messages import counted, describe_failure
from .scene_run import plan_keyframes

RecordingKind = Literal["video", "screenshot", "camera_path", "viser"]


class Recording:
    def __init__(self, session):
        self.s = session
        self._cancel = threading.Event()

    def cancel(self) -> None:
        self._cancel.set()

    def _check(self) -> None:
        if self._cancel.is_set() or self.s.closed:
            raise Cancelled("recording cancelled")

    def start(self, kind: RecordingKind) -> None:
        s = self.s
        if s.view is None:
            return
        make = {"video": self.scene_video, "screenshot": self.screenshot, "camera_path": self.camera_path_video,
                "viser": self.viser_file}[kind]
        self._cancel.clear()
        s.record_panel.set_busy(True)
        threading.Thread(target=self._run, args=(make, s.view.frame.scene_name), daemon=True,
                         name=f"record-{s.client.client_id}").start()

    def _run(self, make, scene_name: str) -> None:
        s, panel = self.s, self.s.record_panel
        try:
            files = make(scene_name)
            for f in files:
                s.client.send_file_download(f.name, f.read_bytes())
            s.notify("Recorded", "Downloaded and saved as " + " and ".join(str(f) for f in files) + ".", False)
            panel.status.content = "<small>" + "<br>".join(f"<code>{f}</code>" for f in files) + "</small>"
        except Cancelled:
            panel.status.content = "<small>cancelled; nothing was written</small>"
            s.notify("Recording cancelled", "No file was written; the runs planned so far are kept.", False)
        except Exception as exc:  # noqa: BLE001 - a failed recording is reported, nothing else changes
            traceback.print_exc()
            s.notify("Recording failed", describe_failure(exc), True)
        finally:
            panel.set_busy(False)
            s.report_run("")
            s.settings_changed()  # the keyframe on screen shows the run the recording planned for it

    def screenshot(self, scene_name: str) -> list[Path]:
        from PIL import Image
        w, h = self.s.record_panel.size_wh
        out = self.s.record_panel.path(scene_name, ".png")
        out.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(self.s.client.get_render(h, w)[..., :3]).save(out)
        return [out]

    def scene_video(self, scene_name: str) -> list[Path]:
        from openemma.render.composition import Layout, compose
        from openemma.render.video import VideoWriter
        s, panel = self.s, self.s.record_panel
        w, h = panel.size_wh
        records = self.scene_records(scene_name)
        out = panel.path(scene_name, ".mp4")
        tokens = s.app.dataset.sample_tokens(scene_name)
        try:
            with VideoWriter(out, panel.fps_value, (w, h)) as video:
                for i, token in enumerate(tokens):
                    self._check()
                    view = s.app.frames.get(token)
                    video.write(compose(view.frame, view.motion, records.get(token), layout=Layout(w, h),
                                        frame_map=view.map))
                    panel.report(i + 1, len(tokens), "frames")
        except Cancelled:
            out.unlink(missing_ok=True)
            raise
        return [out]

    def camera_path_video(self, scene_name: str) -> list[Path]:
        from ..recording import camera_path_video
        s, panel = self.s, self.s.record_panel
        out = panel.path(scene_name, "-3d.mp4")
        n = len(s.app.dataset.sample_tokens(scene_name))
        here = s.timeline.scene_name, s.timeline.index
        try:
            camera_path_video(s.client, lambda i: s.show_keyframe(scene_name, i), n, out, panel.size_wh,
                              panel.fps_value, lambda d, t: panel.report(d, t, "frames"),
                              lambda: s.closed or self._cancel.is_set())
        finally:
            s.request_keyframe(*here)  # back where the user was
        if self._cancel.is_set():
            out.unlink(missing_ok=True)
        self._check()
        return [out]

    def viser_file(self, scene_name: str) -> list[Path]:
        from ..recording import export_html, record_viser
        s, panel = self.s, self.s.record_panel
        records = self.scene_records(scene_name)
        out = record_viser(s.app.dataset, scene_name, records, panel.path(scene_name, ".viser"), panel.fps_value,
                           on_progress=lambda d, t: panel.report(d, t, "keyframes"))
        return [out, export_html(out, out.with_suffix(".html"))]

    def scene_records(self, scene_name: str) -> dict[str, RunRecord]:
        """The run of every keyframe of a scene with the current inputs, planning the missing ones if asked
        (a keyframe that fails to plan is drawn without a run, and said)."""
        s = self.s
        planned = plan_keyframes(s, s.app.dataset.sample_tokens(scene_name), self._cancel,
                                 lambda done, total, _: s.record_panel.report(done, total, "runs"),
                                 plan_missing=s.record_panel.plan_missing.value)
        if planned.errors:
            s.notify("Some keyframes were not planned", f"{counted(len(planned.errors), 'keyframe')} {'is' if len(planned.errors) == 1 else 'are'} drawn without a run; "
                     f"the first: {next(iter(planned.errors.values()))}", True)
        return {token: run.record for token, run in planned.runs.items()}
