"""Run history of the shown keyframe, and the run to compare against (drawn in magenta)."""
from __future__ import annotations

from typing import Callable

import viser

from ..run_store import Run

NONE = "(none)"
CURRENT = "(latest with current settings)"


class RunsPanel:
    def __init__(self, gui: viser.GuiApi, on_show: Callable[[Run | None], None],
                 on_compare: Callable[[Run | None], None]):
        self._runs: dict[str, Run] = {}
        self._suspend = False
        gui.add_markdown("<small>Runs of this keyframe, newest last. The comparison follows you to other "
                         "keyframes when a run with the same backbone, prompts and method exists there.</small>")
        self.show = gui.add_dropdown("Show run", [CURRENT], initial_value=CURRENT)
        self.compare = gui.add_dropdown("Compare with", [NONE], initial_value=NONE)
        self.show.on_update(lambda _: None if self._suspend else on_show(self._runs.get(self.show.value)))
        self.compare.on_update(lambda _: None if self._suspend else on_compare(self._runs.get(self.compare.value)))

    def set_history(self, runs: list[Run], shown: Run | None, compare: Run | None) -> None:
        self._runs = {r.label: r for r in runs}
        self._suspend = True
        try:
            labels = list(self._runs)
            self.show.options = [CURRENT] + labels
            self.show.value = shown.label if shown is not None and shown.label in self._runs else CURRENT
            self.compare.options = [NONE] + labels
            self.compare.value = compare.label if compare is not None and compare.label in self._runs else NONE
        finally:
            self._suspend = False
