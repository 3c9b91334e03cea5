"""The LiDAR sweeps between keyframes on the timeline: step through them, or play them at the rate they
were recorded (20 Hz on nuScenes' car), with what is held from the keyframe said beside them."""
from __future__ import annotations

import threading
import time
from collections.abc import Callable

import viser

NOTE_STYLE = "font-size:0.8em;line-height:1.5"


def position_html(keyframe: int, step: int, n_between: int, dt_s: float) -> str:
    """Where the sensor timeline is: the keyframe's own sweep, or sweep `step` of `n_between` after it and
    what is held from the keyframe there."""
    if n_between == 0:
        return (f"<div style='{NOTE_STYLE};color:#777'>No LiDAR sweeps between this keyframe and the next in this "
                "dataroot.</div>")
    if step == 0:
        return (f"<div style='{NOTE_STYLE}'>Keyframe {keyframe}: its own sweep · {n_between} sweeps until the "
                "next keyframe.</div>")
    return (f"<div style='{NOTE_STYLE}'><b>Sweep {step} of {n_between}</b> after keyframe {keyframe} · "
            f"+{dt_s:.2f} s.<br><span style='color:#b26a00'>Held from keyframe {keyframe}: boxes, map, "
            "trajectories, runs and the camera image (camera frames at keyframes only).</span></div>")


class SensorStepsPanel:
    """`on_step(delta)` moves the sensor timeline by one sweep (crossing keyframes) and returns the seconds
    between the sweep it left and the one it reached (None: the scene's end); play waits that long between
    steps, so sweeps come at the rate they were recorded."""

    def __init__(self, gui: viser.GuiApi, on_step: Callable[[int], float | None]):
        self._on_step = on_step
        self._playing = threading.Event()
        self.steps = gui.add_button_group("Sweeps", ["◀ Sweep", "Sweep ▶"])
        self.play = gui.add_button("Sweeps in real time", icon=viser.Icon.PLAYER_PLAY, color="gray",
                                   hint="the LiDAR sweeps between keyframes at the rate they were recorded")
        self.position = gui.add_html("")
        self.steps.on_click(lambda e: on_step(-1 if e.target.value.startswith("◀") else 1))
        self.play.on_click(lambda _: self.toggle_play())

    def show(self, keyframe: int, step: int, n_between: int, dt_s: float) -> None:
        html = position_html(keyframe, step, n_between, dt_s)
        if self.position.content != html:
            self.position.content = html

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def toggle_play(self) -> None:
        if self._playing.is_set():
            self._playing.clear()
            return
        self._playing.set()
        self.play.label, self.play.icon = "Stop the sweeps", viser.Icon.PLAYER_PAUSE
        threading.Thread(target=self._play_loop, daemon=True, name="play-sweeps").start()

    def _play_loop(self) -> None:
        try:
            while self._playing.is_set():
                t0 = time.perf_counter()
                dt_s = self._on_step(1)
                if dt_s is None:
                    break
                time.sleep(max(0.0, dt_s - (time.perf_counter() - t0)))
        finally:
            self._playing.clear()
            self.play.label, self.play.icon = "Sweeps in real time", viser.Icon.PLAYER_PLAY

    def stop(self) -> None:
        self._playing.clear()

