"""The keyframe strip under the timeline, and the Scene runs folder: what Run scene plans, and its table.

The strip is one button per keyframe of the scene on screen, coloured by the keyframe's run with the
current inputs (L2 at 3 s in the method's convention; failed, unparsed, or no run), the keyframe on
screen outlined; a click goes to that keyframe. viser gives every button of a group one colour and sends
no clicks from HTML, so the buttons are a real button group (viser's own click callback) and their
colours a style element scoped to that group by its label's `for` attribute, by position. Were viser to
render the group otherwise, the buttons would still work, uncoloured.
"""
from __future__ import annotations

import math
import threading
from collections.abc import Callable

import viser

from openemma.data import SceneInfo
from openemma.evaluation.pdm_columns import SHOWN_TERMS, mean_cell
from openemma.metrics import finite, format_m

from ..run_store import OpenedResults
from ..tab_types import Cell, SceneRow
from ..untrusted import as_markdown
from ..viser_compat import input_row_selector

L2_BINS_M = ((1.0, "#2e7d32", "#ffffff"), (2.0, "#9ccc65", "#000000"), (4.0, "#ffb300", "#000000"),
             (math.inf, "#f4511e", "#ffffff"))  # (L2 at 3 s below, background, text)
FAILED_COLORS = ("#b71c1c", "#ffffff")
UNPARSED_COLORS = ("#6a1b9a", "#ffffff")
SHORT_COLORS = ("#b0bec5", "#000000")  # parsed, but the plan or the ground truth ends before 3 s
CURRENT_OUTLINE = "#1e8cff"  # the inspector's brand colour
STRIP_LABEL = "L2 at 3 s"


def cell_colors(cell: Cell) -> tuple[str, str] | None:
    """(background, text) of a strip button as CSS colours; None keeps viser's own (no run)."""
    if cell.state == "failed":
        return FAILED_COLORS
    if cell.state == "unparsed":
        return UNPARSED_COLORS
    if cell.state == "short":
        return SHORT_COLORS
    if cell.state == "scored":
        return next((bg, fg) for below, bg, fg in L2_BINS_M if cell.l2_3s_m < below)
    return None


def _swatch(bg: str, text: str) -> str:
    return (f"<span style='white-space:nowrap'><span style='display:inline-block;width:0.8em;height:0.8em;"
            f"border-radius:2px;vertical-align:-0.1em;background:{bg}'></span> {text}</span>")


LEGEND = ("<div style='font-size:0.75em;display:flex;flex-wrap:wrap;gap:0.1em 0.7em;padding:0 0.75em 0.5em'>"
          + _swatch(L2_BINS_M[0][1], "&lt; 1 m") + _swatch(L2_BINS_M[1][1], "1–2 m")
          + _swatch(L2_BINS_M[2][1], "2–4 m") + _swatch(L2_BINS_M[3][1], "≥ 4 m")
          + _swatch(FAILED_COLORS[0], "failed (L2 at 1 s over 10 m)") + _swatch(UNPARSED_COLORS[0], "unparsed")
          + _swatch(SHORT_COLORS[0], "under 3 s of plan or ground truth")
          + "<span>white: no run with these inputs; click a keyframe to go there.</span></div>")


class KeyframeStrip:
    """Calls `on_jump(scene_name, index)` when a keyframe's button is clicked in the browser."""

    def __init__(self, gui: viser.GuiApi, on_jump: Callable[[str, int], None]):
        self._on_jump = on_jump
        self._lock = threading.Lock()
        self._scene: str | None = None
        self._drawn: tuple | None = None
        self.buttons = gui.add_button_group(STRIP_LABEL, ["0"])
        self.legend = gui.add_html(LEGEND)
        self.buttons.on_click(self._clicked)

    def _clicked(self, event) -> None:
        scene = self._scene
        if event.client_id is not None and scene is not None:
            self._on_jump(scene, int(event.target.value))

    def show(self, scene_name: str, cells: list[Cell], current: int) -> None:
        """Draw the strip of a scene; sends nothing when it is already drawn so."""
        with self._lock:
            if (scene_name, tuple(cells), current) == self._drawn:
                return
            self._drawn = (scene_name, tuple(cells), current)
            if scene_name != self._scene or len(cells) != len(self.buttons.options):
                self.buttons.options = [str(i) for i in range(len(cells))]
                self._scene = scene_name
            self.legend.content = f"<style>{self._css(cells, current)}</style>{LEGEND}"

    def _css(self, cells: list[Cell], current: int) -> str:
        group = input_row_selector(self.buttons)
        rules = []
        for i, cell in enumerate(cells):
            colors = cell_colors(cell)
            if colors is not None:
                bg, fg = colors
                rules.append(f"{group} button:nth-child({i + 1}){{background:{bg}!important;color:{fg}!important;"
                             f"border-color:{bg}!important}}")
        rules.append(f"{group} button:nth-child({current + 1}){{outline:2px solid {CURRENT_OUTLINE}!important;"
                     "outline-offset:1px;font-weight:700}")  # !important: a clicked button's focus style drops outlines
        return "".join(rules)


THIS_SCENE, THESE_SCENES, EVERY_SCENE = "This scene", "These scenes", "Every scene"
RESULTS_FILE = "The opened results file's keyframes"
SCOPES = [THIS_SCENE, THESE_SCENES, EVERY_SCENE, RESULTS_FILE]  # the results file's: said when none is open
BUTTON_LABELS = {THIS_SCENE: "Run scene", THESE_SCENES: "Run these scenes", EVERY_SCENE: "Run every scene",
                 RESULTS_FILE: "Run the results file's keyframes"}


def _rate(row: dict | None) -> str:
    rate = finite(row["failure_rate"]) if row else None
    return "–" if rate is None else f"{100 * rate:.0f}% ({row['n_failed']}/{row['n_scored']})"


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "–"
    return f"{seconds * 1e3:.0f} ms" if seconds < 1.0 else f"{seconds:.1f} s"


def _cell(text: str) -> str:
    """Dataset text as one cell of a markdown table: escaped, its bars and line breaks kept in the cell."""
    return as_markdown(text).replace("|", "\\|").replace("\n", " ")


def _pdm_row(r: SceneRow, conventions: tuple[str, ...]) -> dict:
    """The PDM columns of a scene's line (`pdm_columns`: the same in every convention's row), {} with no runs."""
    return next((r.by_convention[c] for c in conventions if c in r.by_convention), {})


def _pdm(row: dict, name: str) -> str:
    """'0.912 (40)': a scene's mean of a PDM column over the records that have it; '–' where none has."""
    key = name if name in ("pdms", "epdms") else f"pdm_{name}"
    return mean_cell(row.get(key), row.get(f"n_{key}"))


def scene_table(rows: list[SceneRow], total: SceneRow | None, conventions: tuple[str, ...], variant: str) -> str:
    """The table as markdown: the runs of each scene with their PDMS and EPDMS, then L2 1/2/3 s per convention,
    then each PDM sub-score (all text escaped; '–' where no run of the scene has the score, never 0)."""
    lines = list(rows) + ([total] if total is not None else [])
    errors = any(r.n_errors for r in lines)
    out = [f"<small>{as_markdown(variant)}</small>", "",
           "| Scene | Runs | Planned now | Time / keyframe | PDMS | EPDMS |" + (" Errors |" if errors else ""),
           "|---|---|---|---|---|---|" + ("---|" if errors else "")]
    for r in lines:
        secs = _duration(r.seconds_per_keyframe)
        pdm = _pdm_row(r, conventions)
        out.append(f"| {_cell(r.name)} | {r.n_runs}/{r.n_keyframes} | {r.n_planned} | {secs} | {_pdm(pdm, 'pdms')} |"
                   f" {_pdm(pdm, 'epdms')} |" + (f" {r.n_errors} |" if errors else ""))
    for i, conv in enumerate(conventions):
        own = " (the method's)" if i == 0 else ""
        out += ["", f"**L2 (m), {conv} convention{own}**", "",
                "| Scene | 1 s | 2 s | 3 s | Failure rate | Unparsed |", "|---|---|---|---|---|---|"]
        for r in lines:
            row = r.by_convention.get(conv)
            l2 = " | ".join(format_m(row[k] if row else None) for k in ("l2_1s", "l2_2s", "l2_3s"))
            out.append(f"| {_cell(r.name)} | {l2} | {_rate(row)} | {row['n_unparsed'] if row else 0} |")
    out += ["", "**NAVSIM PDM sub-scores** (mean over the runs that have each; how many in brackets)", "",
            "| Scene | " + " | ".join(SHOWN_TERMS) + " |", "|---|" + "---|" * len(SHOWN_TERMS)]
    for r in lines:
        pdm = _pdm_row(r, conventions)
        out.append(f"| {_cell(r.name)} | " + " | ".join(_pdm(pdm, k) for k in SHOWN_TERMS) + " |")
    out += ["", ("<small>PDMS, EPDMS and sub-scores as openemma-eval's summary (docs/evaluation.md): '–' where no run "
                 "of the scene has the score: no map expansion in the dataroot, plans or annotations short of the "
                 "4 s horizon (a scene's last keyframes), EC without the run's plan at the keyframe before. Click "
                 "a keyframe for each term's reason under Results.</small>")]
    out += ["", ("<small>As Table 1 (openemma-eval's summary): L2 over the keyframes scored and not failed; failed: "
            "L2 at 1 s over 10 m; unparsed: no usable answer, or a plan or ground truth shorter than 3 s (a scene's "
            "last keyframes). Time: the planning time of each run, reused runs as they were planned.</small>")]
    return "\n".join(out)


class ScenePanel:
    """Which keyframes Run scene plans (the label of `run_button` follows), and the table of the last run."""

    def __init__(self, gui: viser.GuiApi, scenes: list[SceneInfo], run_button: viser.GuiButtonHandle):
        self.scene_names = [s.name for s in scenes]
        self._run_button = run_button
        self._results: OpenedResults | None = None
        self.scope = gui.add_dropdown("Keyframes", SCOPES, initial_value=THIS_SCENE,
                                      hint="what Run scene plans with the current backbone, prompts and inputs")
        self.scenes_text = gui.add_text("Scenes", "", visible=False, hint="scene names, separated by commas or spaces")
        self.table = gui.add_markdown("<small>Press Run scene to plan every keyframe of the scene on screen and "
                                      "score it here.</small>")
        self.scope.on_update(lambda _: self._scope_changed())

    def _scope_changed(self) -> None:
        self.scenes_text.visible = self.scope.value == THESE_SCENES
        self._run_button.label = BUTTON_LABELS[self.scope.value]

    @property
    def results(self) -> OpenedResults | None:
        """The opened results file whose keyframes Run scene can plan."""
        return self._results

    def set_results(self, opened: OpenedResults) -> None:
        """Offer the keyframes of a results file this tab opened (the latest one)."""
        self._results = opened

    def keyframes(self, scene_on_screen: str, tokens_of: Callable[[str], list[str]]) -> list[tuple[str, list[str]]]:
        """(scene name, sample tokens in time order) to plan, in the dataset's scene order; ValueError
        (a sentence for the user) when the choice names none."""
        scope = self.scope.value
        if scope == THIS_SCENE:
            return [(scene_on_screen, tokens_of(scene_on_screen))]
        if scope == EVERY_SCENE:
            return [(name, tokens_of(name)) for name in self.scene_names]
        if scope == RESULTS_FILE:
            if self._results is None:
                raise ValueError("No results file is open in this tab: open one under Runs › Results file "
                                 "(openemma-eval) first, then Run scene plans its keyframes.")
            if not self._results.runs:
                raise ValueError("The opened results file has no keyframes of this dataset.")
            wanted = {r.record.sample_token for r in self._results.runs}
            groups = [(name, [t for t in tokens_of(name) if t in wanted]) for name in self.scene_names]
            return [(name, tokens) for name, tokens in groups if tokens]
        typed = self.scenes_text.value.replace(",", " ").split()
        unknown = [n for n in typed if n not in self.scene_names]
        if unknown:
            raise ValueError(f"This dataset has no scene {', '.join(unknown)}. Its scenes: "
                             f"{', '.join(self.scene_names[:10])}{' …' if len(self.scene_names) > 10 else ''}.")
        if not typed:
            raise ValueError("Type the scene names under Scene runs › Scenes, or pick another choice of keyframes.")
        return [(name, tokens_of(name)) for name in self.scene_names if name in typed]

    def show_table(self, rows: list[SceneRow], total: SceneRow | None, conventions: tuple[str, ...],
                   variant: str) -> None:
        self.table.content = scene_table(rows, total, conventions, variant)
