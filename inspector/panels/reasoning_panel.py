"""The Grounding tab beside Results: the shown run's scene description and critical objects with the objects
they name marked (matched, hallucinated, unverifiable: inspector.grounding_layer), one button per matched
mention that selects and outlines its box, the switch of the missed-boxes layer, and each compared run's
marks below.
"""
from __future__ import annotations

import threading
from collections.abc import Callable, Sequence

import viser

from openemma.evaluation.grounding import GROUNDED_STAGES

from ..grounding_layer import MISSED_RGB, RunMarks
from ..untrusted import as_markdown

STAGE_TITLES = {"scene_description": "Scene description", "critical_objects": "Critical objects"}
PICK_LABEL = "Select the box of"
NO_CHOICE = "–"  # the button group's one option while no mention is matched
LEGEND = ("<div style='font-size:0.8em'>Green, numbered: matched to a box (its button below selects it); red, "
          "struck through: no such object in view; grey: nothing a box can show (traffic lights, signs). Rules: "
          "docs/grounding.md.</div>")


class GroundingPanel:
    """Calls `on_pick(box_token)` when a matched mention's button is clicked, `on_missed(shown)` when the
    missed-boxes layer is switched."""

    def __init__(self, gui: viser.GuiApi, on_pick: Callable[[str], None], on_missed: Callable[[bool], None]):
        self._on_pick = on_pick
        self._lock = threading.Lock()
        self._choices: dict[str, str] = {}
        self.counts = gui.add_html("<i>No run yet.</i>")
        self.stage_md = {}
        for stage in GROUNDED_STAGES:
            self.stage_md[stage] = gui.add_markdown("", visible=False)
        self.pick = gui.add_button_group(PICK_LABEL, [NO_CHOICE], visible=False)
        self.missed = gui.add_checkbox("Missed boxes layer", False,
                                       hint=f"boxes the text should have named, dashed in rgb{MISSED_RGB}")
        self.legend = gui.add_html(LEGEND)
        self.compared = gui.add_markdown("", visible=False)
        self.pick.on_click(self._clicked)
        self.missed.on_update(lambda _: on_missed(bool(self.missed.value)))

    def _clicked(self, event) -> None:
        with self._lock:
            token = self._choices.get(event.target.value)
        if event.client_id is not None and token is not None:
            self._on_pick(token)

    @property
    def missed_shown(self) -> bool:
        return bool(self.missed.value)

    def show(self, marks: RunMarks, compared: Sequence[tuple[str, RunMarks]] = ()) -> None:
        """Draw the shown run's marks and, below, each compared run's (column letter, marks)."""
        with self._lock:
            self._choices = dict(marks.choices)
            labels = list(marks.choices) or [NO_CHOICE]
            if list(self.pick.options) != labels:
                self.pick.options = labels
            self.pick.visible = bool(marks.choices)
        self.counts.content = marks.counts_html
        for stage, md in self.stage_md.items():
            text = marks.stage_markdown.get(stage)
            md.visible = text is not None
            if text is not None:
                md.content = f"**{STAGE_TITLES[stage]}**\n\n{text}"
        parts = []
        for letter, m in compared:
            parts.append(f"#### {as_markdown(letter)}\n\n{m.counts_html}")
            parts += [f"**{STAGE_TITLES[s]}**\n\n{t}" for s, t in m.stage_markdown.items()]
        self.compared.content = "\n\n".join(parts)
        self.compared.visible = bool(parts)
