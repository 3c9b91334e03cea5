"""Scene picker, keyframe slider, previous/next and play/pause."""
from __future__ import annotations

import threading
from typing import Callable

import viser

from openemma.data import SceneInfo

from ..untrusted import as_markdown
from .play_loop import PlayLoop

PLAY_RATES_HZ = {"2 Hz (real time)": 2.0, "4 Hz": 4.0, "8 Hz": 8.0, "1 Hz": 1.0}


class TimelinePanel:
    """Calls `on_change(scene_name, index)` whenever the shown keyframe should change.

    viser runs each browser event's callback in a thread pool, so a scene switch and a keyframe
    typed right after it can run in either order or at once. Only browser events (client_id set)
    are handled here; code that moves the timeline emits itself. A scene switch resets the keyframe
    to 0 only when the user has not picked one since the switch arrived, so input typed during a
    scene load is applied, never dropped.
    """

    def __init__(self, gui: viser.GuiApi, scenes: list[SceneInfo], on_change: Callable[[str, int], None],
                 on_play_step: Callable[[], None] | None = None):
        self.scenes = {s.name: s for s in scenes}
        self._on_change = on_change
        self._on_play_step = on_play_step
        self._lock = threading.RLock()
        first = scenes[0]
        self.scene = gui.add_dropdown("Scene", [s.name for s in scenes], initial_value=first.name)
        self.description = gui.add_markdown(self._describe(first))
        self.slider = gui.add_slider("Keyframe", 0, max(first.n_keyframes - 1, 1), 1, 0)
        self.steps = gui.add_button_group("Step", ["◀ Prev", "Next ▶"])
        self.play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
        self.rate = gui.add_dropdown("Play rate", list(PLAY_RATES_HZ), initial_value="2 Hz (real time)")
        self.scene.on_update(lambda e: e.client_id is not None and self._scene_changed())
        self.slider.on_update(lambda e: e.client_id is not None and self._emit())
        self.steps.on_click(lambda e: self.step(-1 if e.target.value.startswith("◀") else 1))
        self._player = PlayLoop(self.play, ("Play", "Pause"), self._play_step, "play")
        self.play.on_click(lambda _: self.toggle_play())
        self.configure_slider(first)

    @staticmethod
    def _describe(s: SceneInfo) -> str:
        """The scene's name and description (the dataroot's text, shown as text) and its keyframe count."""
        count = "1 keyframe" if s.n_keyframes == 1 else f"{s.n_keyframes:,} keyframes"
        return f"**{as_markdown(s.name)}** · {count}  \n{as_markdown(s.description)}"

    @property
    def scene_name(self) -> str:
        return self.scene.value

    @property
    def index(self) -> int:
        return int(self.slider.value)

    def set_position(self, scene_name: str, index: int) -> None:
        """Jump to a keyframe from code (e.g. a results file row); emits one change. ValueError for a scene
        this dataset lacks (a note or layout of another dataset)."""
        if scene_name not in self.scenes:
            raise ValueError(f"This dataset has no scene {str(scene_name)[:80]}.")
        with self._lock:
            if scene_name != self.scene.value:
                self.scene.value = scene_name
                self.configure_slider(self.scenes[scene_name])
            self.slider.value = index
            self._emit()

    def put_scene(self, info: SceneInfo) -> None:
        """Add a scene (a closed-loop rollout, one keyframe per step) or update it as it grows."""
        with self._lock:
            self.scenes[info.name] = info
            if list(self.scene.options) != list(self.scenes):
                self.scene.options = list(self.scenes)
            if self.scene_name == info.name:
                self.configure_slider(info)

    def configure_slider(self, s: SceneInfo) -> None:
        """A scene of one keyframe gets no slider (a 0..1 slider whose 1 shows keyframe 0 misleads)."""
        self.description.content = self._describe(s)
        self.slider.max = max(s.n_keyframes - 1, 1)
        self.slider.visible = self.steps.visible = self.play.visible = s.n_keyframes > 1

    def _scene_changed(self) -> None:
        with self._lock:
            self.configure_slider(self.scenes[self.scene.value])
            if self.slider.update_timestamp <= self.scene.update_timestamp:  # no keyframe typed since the switch
                self.slider.value = 0
            self._emit()

    def _emit(self) -> None:
        with self._lock:
            self._on_change(self.scene_name, min(self.index, self.scenes[self.scene_name].n_keyframes - 1))

    def step(self, delta: int) -> bool:
        """Move by `delta` keyframes; False at either end of the scene."""
        n = self.scenes[self.scene_name].n_keyframes
        new = self.index + delta
        if not 0 <= new < n:
            return False
        with self._lock:
            self.slider.value = new
            self._emit()
        return True

    def _play_step(self) -> float | None:
        """One keyframe on, after the play chain's step (planning while playing); None at the scene's end."""
        if self._on_play_step is not None:
            self._on_play_step()
        return 1.0 / PLAY_RATES_HZ[self.rate.value] if self.step(1) else None

    @property
    def playing(self) -> bool:
        return self._player.playing

    def toggle_play(self) -> None:
        self._player.toggle()

    def stop(self) -> None:
        self._player.stop()
