"""Run history of the shown keyframe, and the run to compare against (drawn in magenta)."""
from __future__ import annotations

from collections.abc import Callable

import viser

from ..run_store import Run

NONE = "(none)"
CURRENT = "(latest with current settings)"


class RunsPanel:
    """Lists runs under `label_of(run)` (their variant's name, time and L2); `on_listed(shown)` hears of
    every listing, so what depends on the shown run (the prompts it sent) follows it."""

    def __init__(self, gui: viser.GuiApi, on_show: Callable[[Run | None], None],
                 on_compare: Callable[[Run | None], None], label_of: Callable[[Run], str] = lambda r: r.label,
                 on_listed: Callable[[Run | None], None] = lambda _: None):
        self._runs: dict[str, Run] = {}
        self._suspend = False
        self.label_of, self._on_listed = label_of, on_listed
        gui.add_markdown("<small>Runs of this keyframe, newest last, by variant (name them in the prompt lab), "
                         "time and L2. The comparison follows you to other keyframes when a run with the same "
                         "backbone, prompts and method exists there.</small>")
        self.show = gui.add_dropdown("Show run", [CURRENT], initial_value=CURRENT)
        self.compare = gui.add_dropdown("Compare with", [NONE], initial_value=NONE)
        self.show.on_update(lambda _: None if self._suspend else on_show(self._runs.get(self.show.value)))
        self.compare.on_update(lambda _: None if self._suspend else on_compare(self._runs.get(self.compare.value)))

    def set_history(self, runs: list[Run], shown: Run | None, compare: Run | None) -> None:
        self._runs = {self.label_of(r): r for r in runs}
        labels = {r.run_id: label for label, r in self._runs.items()}
        self._suspend = True
        try:
            self.show.options = [CURRENT] + list(self._runs)
            self.show.value = labels.get(shown.run_id, CURRENT) if shown is not None else CURRENT
            self.compare.options = [NONE] + list(self._runs)
            self.compare.value = labels.get(compare.run_id, NONE) if compare is not None else NONE
        finally:
            self._suspend = False
        self._on_listed(shown)
