"""The LiDAR sweeps between keyframes on the timeline: step through them, or play them at the rate they
were recorded (20 Hz on nuScenes' car), with the camera frame shown at each (12 Hz where the dataroot has
them) and what is held from the keyframe said beside them."""
from __future__ import annotations

from collections.abc import Callable

import viser

from .play_loop import PlayLoop

NOTE_STYLE = "font-size:0.8em;line-height:1.5"


def position_html(keyframe: int, step: int, n_between: int, dt_s: float, camera_dt_s: float | None = None,
                  n_cameras: int = 0) -> str:
    """Where the sensor timeline is: the keyframe's own sweep, or sweep `step` of `n_between` after it, the
    camera frame shown then (`camera_dt_s` after the keyframe, one of `n_cameras` between keyframes; None: the
    keyframe's own image) and what is held from the keyframe there."""
    if n_between == 0:
        return (f"<div style='{NOTE_STYLE};color:#777'>No LiDAR sweeps between this keyframe and the next in this "
                "dataroot.</div>")
    cameras = f" and {n_cameras} camera frames" if n_cameras else ""
    if step == 0:
        return (f"<div style='{NOTE_STYLE}'>Keyframe {keyframe}: its own sweep · {n_between} sweeps{cameras} until "
                "the next keyframe.</div>")
    if not n_cameras:
        camera = (f"the camera image (this dataroot has no camera frames between keyframes {keyframe} and "
                  f"{keyframe + 1})")
    elif camera_dt_s is None:
        camera = "the camera image (its next camera frame comes after this sweep)"
    else:
        camera = None
    held = (f"Held from keyframe {keyframe}: boxes, map, trajectories, runs and {camera}." if camera else
            f"Camera frame at +{camera_dt_s:.2f} s. Held from keyframe {keyframe}: boxes, map, trajectories and "
            "runs, drawn on that camera frame from where the camera was then.")
    return (f"<div style='{NOTE_STYLE}'><b>Sweep {step} of {n_between}</b> after keyframe {keyframe} · "
            f"+{dt_s:.2f} s.<br><span style='color:#b26a00'>{held}</span></div>")


def image_note(keyframe: int, dt_s: float, camera_dt_s: float | None) -> str:
    """The line under the image while a sweep between keyframes is shown (`dt_s` after keyframe `keyframe`):
    the camera frame of `camera_dt_s` after it, or the keyframe's own image (None), and what is held."""
    if camera_dt_s is None:
        return f"Image of keyframe {keyframe} (+{dt_s:.2f} s after keyframe {keyframe}: its boxes, map and runs held)"
    return (f"camera +{camera_dt_s:.2f} s after keyframe {keyframe} (the sweep: +{dt_s:.2f} s): keyframe {keyframe}'s "
            "boxes, map, corridors and runs held, drawn from the camera's pose at its time")


class SensorStepsPanel:
    """`on_step(delta)` moves the sensor timeline by one sweep (crossing keyframes) and returns the seconds
    between the sweep it left and the one it reached (None: the scene's end); play waits that long between
    steps, so sweeps come at the rate they were recorded."""

    def __init__(self, gui: viser.GuiApi, on_step: Callable[[int], float | None]):
        self.steps = gui.add_button_group("Sweeps", ["◀ Sweep", "Sweep ▶"])
        self.play = gui.add_button("Sweeps in real time", icon=viser.Icon.PLAYER_PLAY, color="gray",
                                   hint="the LiDAR sweeps between keyframes at the rate they were recorded")
        self.position = gui.add_html("")
        self._player = PlayLoop(self.play, ("Sweeps in real time", "Stop the sweeps"), lambda: on_step(1),
                                "play-sweeps")
        self.steps.on_click(lambda e: on_step(-1 if e.target.value.startswith("◀") else 1))
        self.play.on_click(lambda _: self.toggle_play())

    def show(self, keyframe: int, step: int, n_between: int, dt_s: float, camera_dt_s: float | None = None,
             n_cameras: int = 0) -> None:
        html = position_html(keyframe, step, n_between, dt_s, camera_dt_s, n_cameras)
        if self.position.content != html:
            self.position.content = html

    @property
    def playing(self) -> bool:
        return self._player.playing

    def toggle_play(self) -> None:
        self._player.toggle()

    def stop(self) -> None:
        self._player.stop()
