"""Record tab: the scene as an mp4 (camera, bird's-eye, reasoning), a screenshot of the 3D view,
a camera-path video captured from this browser, and a `.viser` recording with its HTML page.

Files go to <cache>/recordings and are also sent to the browser as downloads.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import viser

from openemma.paths import plain_file_name

from ..tab_types import RecordingKind
from ..untrusted import as_html


RESOLUTIONS = {"1280 x 720": (1280, 720), "1920 x 1080": (1920, 1080), "960 x 540": (960, 540)}


class RecordPanel:
    """Buttons and options; `start(kind)` asks for a recording, which reports back here (`report`, `show_files`)."""

    def __init__(self, gui: viser.GuiApi, start: Callable[[RecordingKind], None], out_dir: Path):
        self.out_dir = out_dir
        gui.add_markdown("<small>Outputs go to the recordings folder below and download to this browser.</small>")
        self.resolution = gui.add_dropdown("Resolution", list(RESOLUTIONS), initial_value="1280 x 720")
        self.fps = gui.add_number("Frames per second", 2.0, min=0.5, max=30.0, step=0.5,
                                  hint="2 is real time for nuScenes keyframes")
        self.plan_missing = gui.add_checkbox("Plan keyframes without a run", True,
                                             hint="with the loaded backbone, prompts and inputs (slow for big models)")
        self.video = gui.add_button("Record scene video (mp4)", icon=viser.Icon.MOVIE)
        self.screenshot = gui.add_button("Save screenshot of the 3D view", icon=viser.Icon.CAMERA)
        self.camera_path = gui.add_button("3D camera-path video", icon=viser.Icon.VIDEO)
        self.viser_file = gui.add_button("3D recording (.viser + HTML)", icon=viser.Icon.PLAYER_RECORD)
        self.cancel = gui.add_button("Cancel recording", icon=viser.Icon.PLAYER_STOP, color="red", visible=False)
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.status = gui.add_markdown(f"<small>Folder: <code>{out_dir}</code></small>")
        for button, kind in ((self.video, "video"), (self.screenshot, "screenshot"),
                             (self.camera_path, "camera_path"), (self.viser_file, "viser")):
            button.on_click(lambda _, kind=kind: start(kind))

    @property
    def fps_value(self) -> float:
        return float(self.fps.value)

    @property
    def size_wh(self) -> tuple[int, int]:
        return RESOLUTIONS[self.resolution.value]

    def path(self, scene_name: str, suffix: str) -> Path:
        """A new file directly inside the recordings folder, whatever the dataset calls the scene."""
        return self.out_dir / plain_file_name(f"{scene_name}-{time.strftime('%Y%m%d-%H%M%S')}{suffix}", (suffix,))

    def set_busy(self, recording: bool, any_busy: bool) -> None:
        """`recording`: this tab records (Cancel and progress shown); `any_busy`: it does anything (buttons off)."""
        for b in (self.video, self.screenshot, self.camera_path, self.viser_file):
            b.disabled = any_busy
        self.progress.visible = self.cancel.visible = recording
        if recording:
            self.progress.value = 0.0

    def show_files(self, files: list[Path]) -> None:
        """The files a recording wrote ([]: it was cancelled)."""
        self.status.content = "<small>" + ("<br>".join(f"<code>{as_html(str(f))}</code>" for f in files)
                                           if files else "cancelled; nothing was written") + "</small>"

    def report(self, done: int, total: int, what: str) -> None:
        self.progress.value = 100.0 * done / max(total, 1)
        self.status.content = f"<small>{what}: {done}/{total}</small>"
