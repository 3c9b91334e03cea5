"""Run history of the shown keyframe, and the runs compared with the shown one (up to five, each in its
colour on the image, in 3D and in the plots)."""
from __future__ import annotations

from collections.abc import Callable

import viser

from openemma.render.drawing import COMPARE_LETTERS

from ..run_store import Run
from ..untrusted import as_html
from .layers_panel import swatch

NONE = "(none)"
CURRENT = "(latest with current settings)"


class RunsPanel:
    """Lists runs under `label_of(run)` (their variant's name, time and L2); `on_listed(shown)` hears of
    every listing, so what depends on the shown run (the prompts it sent) follows it. Picking a run under
    "Compare with" adds it to the comparison (`on_compare`); each compared run has a Remove button
    (`on_remove(slot)`)."""

    def __init__(self, gui: viser.GuiApi, on_show: Callable[[Run | None], None],
                 on_compare: Callable[[Run | None], None], label_of: Callable[[Run], str] = lambda r: r.label,
                 on_listed: Callable[[Run | None], None] = lambda _: None,
                 on_remove: Callable[[int], None] = lambda _: None):
        self._runs: dict[str, Run] = {}
        self._suspend = False
        self.label_of, self._on_listed = label_of, on_listed
        gui.add_markdown("<small>Runs of this keyframe, newest last, by variant (name them in the prompt lab), "
                         "time and L2. Compare with adds a run to the comparison, up to five beside the shown "
                         "one. The comparison follows you to other keyframes: each compared variant shows its "
                         "run there when one with the same backbone, prompts, method and inputs exists.</small>")
        self.show = gui.add_dropdown("Show run", [CURRENT], initial_value=CURRENT)
        self.compare = gui.add_dropdown("Compare with", [NONE], initial_value=NONE,
                                        hint="adds the run to the comparison (up to five)")
        self.compared = gui.add_html("")
        self.remove = [gui.add_button(f"Remove {letter}", icon=viser.Icon.X, color="gray", visible=False)
                       for letter in COMPARE_LETTERS]
        for i, button in enumerate(self.remove):
            button.on_click(lambda _, i=i: on_remove(i))
        self.show.on_update(lambda _: None if self._suspend else on_show(self._runs.get(self.show.value)))
        self.compare.on_update(lambda _: None if self._suspend else on_compare(self._runs.get(self.compare.value)))

    def set_history(self, runs: list[Run], shown: Run | None, compared=()) -> None:
        """List `runs`; `compared` holds each comparison slot as (rgb, letter, name)."""
        self._runs = {self.label_of(r): r for r in runs}
        labels = {r.run_id: label for label, r in self._runs.items()}
        self._suspend = True
        try:
            self.show.options = [CURRENT] + list(self._runs)
            self.show.value = labels.get(shown.run_id, CURRENT) if shown is not None else CURRENT
            self.compare.options = [NONE] + list(self._runs)
            self.compare.value = NONE
        finally:
            self._suspend = False
        self.compared.content = (
            "<div style='font-size:0.8em;line-height:1.6'><b>Compared with the shown run</b>"
            + "".join(f"<div>{swatch(rgb)}<b>{as_html(letter)}</b> {as_html(name)}</div>" for rgb, letter, name in compared)
            + "</div>") if compared else ""
        for i, button in enumerate(self.remove):
            button.visible = i < len(compared)
        self._on_listed(shown)
