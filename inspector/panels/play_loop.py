"""A play button's loop, shared by the keyframe timeline and the LiDAR sweeps between keyframes: a thread
that takes a step, waits out the rest of the step's time and takes the next, until the button is pressed
again or a step says the end is reached."""
from __future__ import annotations

import threading
import time
from collections.abc import Callable

import viser


class PlayLoop:
    """`step()` takes one step and returns the seconds from its start until the next one is due (None: the end,
    which stops the loop); the button reads `labels[0]` while stopped and `labels[1]` while playing."""

    def __init__(self, button: viser.GuiButtonHandle, labels: tuple[str, str], step: Callable[[], float | None],
                 thread_name: str):
        self._button, self._labels, self._step, self._thread_name = button, labels, step, thread_name
        self._playing = threading.Event()

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def toggle(self) -> None:
        if self._playing.is_set():
            self._playing.clear()
            return
        self._playing.set()
        self._button.label, self._button.icon = self._labels[1], viser.Icon.PLAYER_PAUSE
        threading.Thread(target=self._loop, daemon=True, name=self._thread_name).start()

    def stop(self) -> None:
        self._playing.clear()

    def _loop(self) -> None:
        try:
            while self._playing.is_set():
                t0 = time.perf_counter()
                wait_s = self._step()
                if wait_s is None:
                    break
                time.sleep(max(0.0, wait_s - (time.perf_counter() - t0)))
        finally:
            self._playing.clear()
            self._button.label, self._button.icon = self._labels[0], viser.Icon.PLAYER_PLAY
