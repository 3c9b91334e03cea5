"""The reasoning tied to the scene: a record's `grounding` (openemma.evaluation.grounding) as marks in the
stage texts, the choices that select a matched mention's box, and the missed boxes as a 3D layer.

The marking and the choices are pure functions of the record (tested without a browser); the layer only
draws what `missed_boxes` gives. A record's grounding comes from a file: every span is checked against the
text it marks (a mention whose span does not hold its words is left unmarked), every word escaped.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import viser

from openemma.data import Box3D
from openemma.evaluation.grounding import GROUNDED_STAGES, MentionMark, grounding_of, mention_marks
from openemma.render.drawing import MISSED_RGB

from .layers import box_segments, dashed
from .untrusted import as_html, as_markdown

MATCHED_CSS = "#2e7d32"  # green: a mention matched to a box in view
HALLUCINATED_CSS = "#c62828"  # red: no such object in view
UNVERIFIABLE_CSS = "#757575"  # grey: nothing a box can confirm (traffic lights, signs)
STATUS_CSS = {"matched": MATCHED_CSS, "hallucinated": HALLUCINATED_CSS, "unverifiable": UNVERIFIABLE_CSS}
STATUS_TITLE = {"matched": "matched to a box in view", "hallucinated": "no such object in view",
                "unverifiable": "not a box nuScenes annotates"}


def marked_markdown(text: str, marks: Sequence[MentionMark]) -> str:
    """A stage text as markdown with its mentions marked: matched in green with their number (the button that
    selects the box), hallucinated in red and struck through, unverifiable in grey; the text escaped."""
    out, pos = [], 0
    for mk in marks:
        out.append(as_markdown(text[pos:mk.start]))
        word = as_markdown(text[mk.start:mk.end])
        css, title = STATUS_CSS[mk.status], STATUS_TITLE[mk.status]
        if mk.status == "hallucinated":
            out.append(f"<span title='{title}' style='color:{css};text-decoration:line-through wavy'>{word}</span>")
        elif mk.number is not None:
            out.append(f"<mark title='{title}' style='background:#c8e6c9;color:{css}'>{word}<sup>{mk.number}</sup>"
                       "</mark>")
        else:
            out.append(f"<span title='{title}' style='color:{css};font-style:italic'>{word}</span>")
        pos = mk.end
    out.append(as_markdown(text[pos:]))
    return "".join(out)


def mention_choices(marks: Mapping[str, Sequence[MentionMark]]) -> dict[str, str]:
    """Button label -> the box token it selects, one per numbered mention: "1 car", "2 pedestrian"."""
    return {f"{mk.number} {mk.kind}": mk.box_tokens[0] for stage in marks.values() for mk in stage
            if mk.number is not None}


def counts_html(grounding: Mapping) -> str:
    """One line: mentions matched, hallucinated, unverifiable, boxes missed; or why not computable."""
    if not grounding.get("computable"):
        return f"<i>Grounding not computable: {as_html(grounding.get('why', ''))}.</i>"
    n_must, n_missed = grounding.get("n_must_name", 0), grounding.get("n_missed", 0)
    return (f"<span style='color:{MATCHED_CSS}'>{grounding.get('n_matched', 0)} matched</span> · "
            f"<span style='color:{HALLUCINATED_CSS}'>{grounding.get('n_hallucinated', 0)} hallucinated</span> · "
            f"<span style='color:{UNVERIFIABLE_CSS}'>{grounding.get('n_unverifiable', 0)} unverifiable</span> · "
            f"<span style='color:rgb{MISSED_RGB}'>{n_missed} of {n_must} boxes to name missed</span>")


@dataclass(frozen=True)
class RunMarks:
    """What the panel draws of one run: its counts line, each grounded stage's marked text, the choices."""
    counts_html: str
    stage_markdown: dict[str, str]
    choices: dict[str, str]
    missed_tokens: tuple[str, ...]


def run_marks(record) -> RunMarks:
    """The marks of a record (None: no run) for the panel."""
    if record is None:
        return RunMarks("<i>No run.</i>", {}, {}, ())
    g = grounding_of(record)
    texts = {k: st.output for k, st in record.stages.items()}
    marks = mention_marks(g, texts) if g.get("computable") else {}
    md = {stage: marked_markdown(texts.get(stage) or "", marks.get(stage, ())) for stage in GROUNDED_STAGES
          if texts.get(stage)}
    missed = tuple(m["token"] for m in g.get("missed") or () if isinstance(m, dict) and isinstance(m.get("token"), str))
    return RunMarks(counts_html(g), md, mention_choices(marks), missed)


def boxes_by_token(boxes: Sequence[Box3D], tokens: Sequence[str]) -> list[Box3D]:
    """The keyframe's boxes with these tokens, in their order (tokens of no box left out)."""
    by = {b.token: b for b in boxes}
    return [by[t] for t in tokens if t in by]


class MissedBoxesLayer:
    """The boxes the shown run's reasoning should have named and did not, as thick orange dashes."""

    def __init__(self, scene: viser.SceneApi):
        self.node = scene.add_line_segments("/grounding/missed", np.zeros((0, 2, 3), np.float32), MISSED_RGB,
                                            thickness=4.0, thickness_units="screen", visible=False)
        self.shown: list[Box3D] = []

    def show(self, boxes: Sequence[Box3D], visible: bool) -> None:
        self.shown = list(boxes) if visible else []
        if self.shown:
            self.node.points = dashed(box_segments(self.shown)[0], 0.4, 0.25).astype(np.float32)
        self.node.visible = bool(self.shown)
