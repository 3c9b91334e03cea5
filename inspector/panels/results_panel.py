"""What the model thought and how well it did: stage outputs, parsed pairs, L2s, collision and off-road
in words, NAVSIM's PDMS, EPDMS and sub-scores (`pdm_html`: each run's, "–" with its reason where a term is
absent, the failed terms in words), speed/curvature plot.

Everything here is drawn from a results record (`openemma.evaluation.records`), so a fresh run, a cached
run and a run read from a results file look the same.
"""
from __future__ import annotations


import numpy as np
import viser
from viser import uplot

from openemma.evaluation.pdm_columns import SCORES, SHOWN_TERMS, term_value
from openemma.evaluation.records import RunRecord
from openemma.metrics import finite, format_m
from openemma.planner import METHOD_SPECS, past_steps
from openemma.render.composition import safety_text
from openemma.render.drawing import COMPARE_LETTERS, COMPARE_PALETTE, PRED_RGB
from openemma.render.violations import TERM_NAMES, violation_text, violations

from ..messages import counted
from ..run_store import convention_name, parse_text, run_conventions, run_scores
from ..tab_types import Compared
from ..untrusted import as_html, as_markdown

STAGE_TITLES = {"scene_description": "Scene description", "critical_objects": "Critical objects",
                "driving_intent": "Driving intent", "trajectory": "Stage 2: speed and curvature"}
STATUS_COLOURS = {"complete": "#1a7f37", "partial": "#b35900", "none": "#c62828", "invalid": "#c62828"}
UNKNOWN_STATUS_COLOUR = "#555"
DT_S = 0.5
X_SCALE = {"x": uplot.Scale(time=False, auto=False, range=(-5.0, 5.0))}
SIDE_BY_SIDE_CHARS = 400  # of each stage's text in the side-by-side table; the whole text is in a folder below
SCENE_CHANGES_SHOWN = 5  # keyframes listed each way


def css(rgb) -> str:
    """'#1e8cff' for (30, 140, 255)."""
    r, g, b = rgb
    return f"#{r:02x}{g:02x}{b:02x}"


PRED_CSS = css(PRED_RGB)


# uPlot's y axis is 50 px whatever its labels say, with no padding at the panel's edges: "-0.025" loses its
# minus sign on the left and a tick near the top loses its upper half. The plots pick their own ticks and
# size the axis for the longest label (uPlot's 12 px font is under 8 px a character).
PLOT_PADDING = (10, 24, 0, 6)  # top, right, bottom, left in CSS pixels
AXIS_TICK_GAP_PX = 16  # uPlot's tick length and gap between tick and label
LABEL_CHAR_PX = 8
MAX_Y_TICKS = 4


def value_axis(lo: float, hi: float) -> uplot.Axis:
    """A y axis with round ticks inside (lo, hi), labelled with as many decimals as the step needs."""
    span = max(hi - lo, 1e-9)
    exponent = int(np.floor(np.log10(span / MAX_Y_TICKS)))
    steps = [(mantissa * 10.0 ** e, max(0, extra - e)) for e in (exponent, exponent + 1)
             for mantissa, extra in ((1.0, 0), (2.0, 0), (2.5, 1), (5.0, 0))]
    step, decimals = next((step, d) for step, d in steps if span / step < MAX_Y_TICKS)
    ticks = np.arange(np.ceil(lo / step), np.floor(hi / step) + 1) * step
    labels = tuple(tick_label(v, decimals) for v in ticks)
    width = AXIS_TICK_GAP_PX + LABEL_CHAR_PX * max((len(label) for label in labels), default=1)
    return uplot.Axis(splits=tuple(float(v) for v in ticks), values=labels, size=width)


def tick_label(value: float, decimals: int) -> str:
    """'-0.025', '0', '2.5': the decimals the step needs, without trailing zeros or a '-0'."""
    text = f"{value:.{decimals}f}"
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def y_range(series, pad: float) -> tuple[float, float]:
    """A y range over the finite values (uPlot's auto range gives up on the NaN gaps)."""
    values = np.concatenate([np.asarray(s, float) for s in series])
    values = values[np.isfinite(values)]
    if values.size == 0:
        return (-pad, pad)
    lo, hi = float(values.min()), float(values.max())
    margin = max(pad, 0.1 * (hi - lo))
    return (lo - margin, hi + margin)


PDM_FAILED_CSS = "#c62828"
NO_PDM = ("no PDM terms: a run without the map expansion, or a record written before the PDM terms")


def _pdm_term(rec: RunRecord, name: str) -> dict:
    terms = (rec.pdm or {}).get("terms") if isinstance(rec.pdm, dict) else None
    t = terms.get(name) if isinstance(terms, dict) else None
    return t if isinstance(t, dict) else {}


def _text(value) -> str:
    return value if isinstance(value, str) else ""


def pdm_cell(rec: RunRecord, name: str) -> str:
    """One PDM cell as HTML: the value (PDMS, EPDMS and EP to 3 decimals, the others as they are: 0, 0.5,
    1), red where a term failed and its detail on hover; '–' with the reason on hover where absent (never
    0 or NaN); '1*' where the human filter set it (the logged drive fails it too)."""
    value = term_value(rec, name)
    if name in SCORES:
        if value is None:
            left = [k for k in ("NC", "DAC", "TTC", "EP", "HC", "DDC", "LK") if term_value(rec, k) is None]
            why = ("not computable without " + ", ".join(left)) if left and rec.pdm else NO_PDM
            return f"<td title='{as_html(why)}'>–</td>"
        return f"<td><b>{value:.3f}</b></td>"
    t = _pdm_term(rec, name)
    if value is None:
        why = _text(t.get("why_absent")) or (NO_PDM if not rec.pdm else "not computed")
        return f"<td title='{as_html(f'{name}: {why}')}'>–</td>"
    shown = f"{value:.3f}" if name == "EP" and value not in (0.0, 1.0) else f"{value:g}"
    if t.get("filtered") is True:
        return (f"<td title='{as_html(f'{name}: the human filter set it to 1 (the logged drive scores 0 too)')}'>"
                f"{shown}*</td>")
    if value < 1.0:
        when = f" at {finite(t.get('t_s')):.1f} s" if finite(t.get("t_s")) is not None else ""
        hover = f"{name} ({TERM_NAMES.get(name, name)}){when}: {_text(t.get('detail'))}"
        return f"<td style='color:{PDM_FAILED_CSS}' title='{as_html(hover)}'><b>{shown}</b></td>"
    return f"<td>{shown}</td>"


def absent_reasons(rec: RunRecord) -> list[str]:
    """'EC: no plan of the same run at the keyframe before', one line per reason, the terms that share it
    together (TLC, never computable on nuScenes, left out)."""
    if not rec.pdm:
        return [NO_PDM]
    by_reason: dict[str, list[str]] = {}
    for name in SHOWN_TERMS:
        if term_value(rec, name) is None:
            why = _text(_pdm_term(rec, name).get("why_absent")) or "not computed"
            by_reason.setdefault(why, []).append(name)
    return [f"{', '.join(names)}: {why}" for why, names in by_reason.items()]


def pdm_html(runs: list[tuple[str, str, RunRecord | None]]) -> str:
    """NAVSIM's PDMS, EPDMS and each sub-score of each (name, colour, record), one row per run; below, in
    words, the first run's failed terms (where and when), its absent terms and why, the human filter's work."""
    rows = []
    for name, colour, rec in runs:
        if rec is None:
            continue
        rows.append(f"<tr><td style='color:{colour}'>■ {as_html(name)}</td>"
                    + "".join(pdm_cell(rec, k) for k in (*SCORES, *SHOWN_TERMS)) + "</tr>")
    if not rows:
        return ""
    head = ("<tr><th></th><th>PDMS</th><th>EPDMS</th>" + "".join(f"<th title='{as_html(TERM_NAMES[k])}'>{k}</th>"
                                                                 for k in SHOWN_TERMS) + "</tr>")
    first = next(rec for _, _, rec in runs if rec is not None)
    notes = [f"<div style='color:{PDM_FAILED_CSS}'>✗ {as_html(violation_text(v))}</div>"
             for v in violations(first.pdm)]
    notes += [f"<div>– {as_html(line)}</div>" for line in absent_reasons(first)]
    filtered = [k for k in (first.pdm or {}).get("human_filtered") or () if isinstance(k, str)]
    if filtered:
        notes.append(f"<div>* human filter: {as_html(', '.join(filtered))} set to 1 (the logged drive fails "
                     "them too)</div>")
    left_out = [k for k in (first.pdm or {}).get("left_out") or () if isinstance(k, str)]
    if first.pdm:
        notes.append(f"<div>EPDMS without {as_html(', '.join(left_out) or 'none')} (TLC: nuScenes has no traffic "
                     "light states); hover a cell for its detail.</div>")
    return (f"<div style='font-size:0.8em'><b>NAVSIM PDM score</b> (4 s at 10 Hz)</div>"
            f"<table style='font-size:0.8em;border-collapse:collapse;width:100%'>{head}{''.join(rows)}</table>"
            f"<div style='font-size:0.75em;color:#555'>{''.join(notes)}</div>")


def status_colour(rec: RunRecord) -> str:
    return STATUS_COLOURS.get(rec.status, UNKNOWN_STATUS_COLOUR)


def metrics_html(runs: list[tuple[str, str, RunRecord | None]]) -> str:
    """A table of L2 and failure flags for each (name, colour, record), each in its method's conventions,
    its own first (run_store.run_conventions): every row for the first run and for one or two runs, beyond
    that the own row only, so that six runs stay readable; the parse status counts the method's pairs."""
    rows = []
    for i, (name, colour, rec) in enumerate(runs):
        if rec is None:
            continue
        convs = run_conventions(rec)[:None if i == 0 or len(runs) <= 2 else 1]
        for j, conv in enumerate(convs):
            l2 = run_scores(rec, conv)
            failed = l2.get("failed") if finite(l2.get("1s")) is not None else None
            rows.append(
                f"<tr><td style='color:{colour}'>■ {as_html(name)}</td><td>{as_html(convention_name(conv))}</td>"
                + "".join(f"<td>{format_m(l2.get(h))}</td>" for h in ("1s", "2s", "3s", "avg"))
                + f"<td>{'<b style=color:#c62828>FAILED</b>' if failed else 'ok' if failed is not None else '–'}</td>"
                + (f"<td rowspan={len(convs)} style='color:{status_colour(rec)}'>{as_html(parse_text(rec))}"
                   f"{f' · {rec.retries:d} retries' if rec.retries else ''}</td>" if j == 0 else "")
                + "</tr>")
    if not rows:
        return ""
    head = ("<tr><th></th><th>conv.</th><th>L2 1 s</th><th>2 s</th><th>3 s</th><th>avg</th><th>&gt;10 m @1 s</th>"
            "<th>parse</th></tr>")
    return (f"<table style='font-size:0.8em;border-collapse:collapse;width:100%'>{head}{''.join(rows)}</table>")


def safety_html(view, runs: list[tuple[str, str, RunRecord | None]]) -> str:
    """Collision and off-road of each (name, colour, record), in words, with how far from the ego now
    the object hit is at that step (from the keyframe's future boxes)."""
    lines = []
    for name, colour, rec in runs:
        if rec is None:
            continue
        box = view.collision_box(rec.collision)
        distance = float(np.hypot(*box.center[:2])) if box is not None else None
        unsafe = (rec.collision or {}).get("first_step") or (rec.off_road or {}).get("first_step")
        text = as_html(safety_text(rec, distance))
        lines.append(f"<div><span style='color:{colour}'>■ {as_html(name)}</span> "
                     + (f"<b style='color:#c62828'>{text}</b>" if unsafe else text) + "</div>")
    return f"<div style='font-size:0.8em'>{''.join(lines)}</div>" if lines else ""


def spread_html(rec: RunRecord | None) -> str:
    """Self-consistency: how many samples parsed and how far apart their trajectories are."""
    spread = rec.spread if rec is not None else {}
    if not spread:
        return ""
    xy = spread.get("xy_m") or []
    at = {t: xy[i] for t, i in (("1 s", 1), ("3 s", 5), ("5 s", 9)) if i < len(xy)}
    cells = " · ".join(f"{t} {v:.2f} m" for t, v in at.items())
    n = len(rec.samples)
    return (f"<div style='font-size:0.8em'><b>Self-consistency:</b> median of {n} parsed samples "
            f"(faint lines); position spread (std) {cells}</div>")


def detection_html(q: dict | None, demo_weights: bool = False) -> str:
    """Detection quality of this keyframe against the ground truth (nuScenes 2 m centre rule), with what
    a reader needs to read it: the demo weights saw synthetic frames only, and an orientation error
    near 1.57 or 3.14 rad is a box seen sideways or back to front, not a small misalignment."""
    if not q:
        return ""

    def f(v, fmt):
        return "–" if finite(v) is None else fmt.format(v)

    orientation = finite(q.get("mean_orientation_error_rad"))
    flip = (" (about π/2 or π: boxes turned sideways or back to front, the usual ambiguity of a single image)"
            if orientation is not None and orientation > 1.2 else "")
    demo = (" · <i>demo weights, trained on synthetic frames only: expect few matches on real images; "
            "pass --detector-weights for real ones</i>" if demo_weights else "")
    return (f"<div style='font-size:0.8em'><b>Detections vs ground truth</b> (2 m rule, in view, 50 m): "
            f"{q['n_tp']:d} of {q['n_gt']:d} found, {q['n_pred']:d} detected · precision {f(q['precision'], '{:.0%}')} · "
            f"recall {f(q['recall'], '{:.0%}')} · translation {f(q['mean_translation_error_m'], '{:.2f} m')} · "
            f"scale {f(q['mean_scale_error'], '{:.2f}')} · orientation "
            f"{f(q['mean_orientation_error_rad'], '{:.2f} rad')}{flip}{demo}</div>")


def pdm_difference_cell(shown: RunRecord, other: RunRecord, name: str) -> str:
    """A comparison row's PDMS or EPDMS: the run's value and, for a compared run, its change from the shown
    run's (positive: better, green); '–' with the reason on hover where either has none."""
    value = term_value(other, name)
    if value is None:
        return pdm_cell(other, name)
    if other is shown:
        return f"<td>{value:.3f}</td>"
    base = term_value(shown, name)
    if base is None:
        return f"<td title='{as_html('the shown run has no ' + name.upper())}'>{value:.3f}</td>"
    d = value - base
    colour = "" if abs(d) < 0.0005 else " style='color:#1a7f37'" if d > 0 else " style='color:#c62828'"
    return f"<td{colour}>{value:.3f} ({round(d, 3) + 0.0:+.3f})</td>"


def failure_text(rec: RunRecord, convention: str | None = None) -> str:
    """'FAILED' (more than 10 m off at 1 s in `convention`, by default the run's own), 'ok', or '–' when
    nothing was scored."""
    l2 = run_scores(rec, convention)
    if finite(l2.get("1s")) is None:
        return "–"
    return "FAILED" if l2.get("failed") else "ok"


def differences_html(rec: RunRecord | None, compared: list[Compared]) -> str:
    """Each compared run against the shown one, all in the shown run's convention (its method's): ΔL2 at
    1, 2 and 3 s (negative: closer to the ground truth than the shown run), its failure flag and what its
    parser made of the answer, counted against its own method's pairs."""
    if not compared:
        return ""
    if rec is None:
        return ("<div style='font-size:0.8em'><i>No run is shown on this keyframe, so there is nothing to "
                "take differences to: press Run, or pick a run under Show run.</i></div>")
    conv = rec.convention
    shown = run_scores(rec, conv)
    rows = [f"<tr><td style='color:{PRED_CSS}'>■ shown</td>"
            + "".join(f"<td>{format_m(shown.get(h))}</td>" for h in ("1s", "2s", "3s"))
            + "".join(pdm_difference_cell(rec, rec, k) for k in SCORES)
            + f"<td>{failure_text(rec, conv)}</td><td>{as_html(parse_text(rec))}</td></tr>"]
    for c in compared:
        head = f"<td style='color:{css(c.rgb)}'>■ {as_html(c.letter)}</td>"
        if c.record is None:
            rows.append(f"<tr>{head}<td colspan=7><i>no run on this keyframe</i></td></tr>")
            continue
        other = run_scores(c.record, conv)
        cells = []
        for h in ("1s", "2s", "3s"):
            a, b = finite(shown.get(h)), finite(other.get(h))
            d = None if a is None or b is None else b - a
            colour = "" if d is None or abs(d) < 0.005 else " style='color:#1a7f37'" if d < 0 else \
                " style='color:#c62828'"
            cells.append(f"<td{colour}>{format_m(d, signed=True)}</td>")
        cells += [pdm_difference_cell(rec, c.record, k) for k in SCORES]
        rows.append(f"<tr>{head}{''.join(cells)}<td>{failure_text(c.record, conv)}</td>"
                    f"<td>{as_html(parse_text(c.record))}</td></tr>")
    head = ("<tr><th></th><th>ΔL2 1 s</th><th>Δ 2 s</th><th>Δ 3 s</th><th>PDMS</th><th>EPDMS</th>"
            "<th>&gt;10 m @1 s</th><th>parse</th></tr>")
    names = "".join(f"<div><span style='color:{css(c.rgb)}'>■ {as_html(c.letter)}</span> {as_html(c.name)}</div>"
                    for c in compared)
    return (f"<div style='font-size:0.8em'>{names}<b>Differences to the shown run</b> "
            f"({as_html(convention_name(conv))} convention, the shown run's; m; negative: "
            f"closer to the ground truth; PDMS and EPDMS with their change, higher is better)</div><table style='font-size:0.8em;width:100%'>{head}{''.join(rows)}</table>")


def scene_changes_html(scene: list[tuple[Compared, list[tuple[int, float | None, float | None]]]]) -> str:
    """Over the scene, per compared variant: on which keyframes its L2 at 3 s is lower (better) or higher
    (worse) than the shown run's variant, the largest differences first. `scene` holds, per slot, the
    keyframes where both variants have a run: (keyframe index, shown L2 3 s, compared L2 3 s)."""
    blocks = []
    for c, rows in scene:
        diffs = [(i, b - a) for i, a, b in rows if finite(a) is not None and finite(b) is not None]
        name = f"<span style='color:{css(c.rgb)}'>■ {as_html(c.letter)}</span>"
        if not diffs:
            blocks.append(f"<div>{name}: no keyframe of this scene has runs of both variants.</div>")
            continue
        better = sorted((d for d in diffs if d[1] < -0.005), key=lambda d: d[1])
        worse = sorted((d for d in diffs if d[1] > 0.005), key=lambda d: -d[1])

        def listed(items):
            return ", ".join(f"{i} ({format_m(d, signed=True)})" for i, d in items[:SCENE_CHANGES_SHOWN]) or "none"
        blocks.append(f"<div>{name} on {counted(len(diffs), 'keyframe')}: better on {len(better)}, worse on {len(worse)}."
                      f"<br>&nbsp;&nbsp;better: {listed(better)}<br>&nbsp;&nbsp;worse: {listed(worse)}</div>")
    if not blocks:
        return ""
    return ("<div style='font-size:0.8em'><b>Over the scene</b> (L2 at 3 s against the shown run's variant; "
            f"keyframe (Δ m), largest first)</div><div style='font-size:0.8em'>{''.join(blocks)}</div>")


def table_cell(text: str) -> str:
    """Model text as one cell of a markdown table: escaped, cut to SIDE_BY_SIDE_CHARS, lines as <br>."""
    text = text.strip()
    cut = text[:SIDE_BY_SIDE_CHARS] + (" …" if len(text) > SIDE_BY_SIDE_CHARS else "")
    return as_markdown(cut).replace("|", "\\|").replace("\n", "<br>")


def reasoning_markdown(runs: list[tuple[str, RunRecord | None]]) -> str:
    """Each stage's output side by side, one column per (column head, record), stages in pipeline order;
    the heads are HTML (a coloured letter: the names are listed under Comparison)."""
    keys = [k for k in STAGE_TITLES if any(r is not None and k in r.stages for _, r in runs)]
    if not keys:
        return "_No stage texts in these runs._"
    head = "| stage | " + " | ".join(title for title, _ in runs) + " |"
    lines = [head, "|" + "---|" * (len(runs) + 1)]
    for k in keys:
        cells = []
        for _, r in runs:
            st = r.stages.get(k) if r is not None else None
            cells.append("–" if st is None else table_cell(st.output) if st.output else "_(empty)_")
        lines.append(f"| **{STAGE_TITLES[k]}** | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def full_texts_markdown(compared: list[Compared]) -> str:
    """The compared runs' whole stage texts (the side-by-side table cuts them)."""
    parts = []
    for c in compared:
        if c.record is None:
            continue
        parts.append(f"#### {as_markdown(c.title)}")
        for k, title in STAGE_TITLES.items():
            st = c.record.stages.get(k)
            if st is not None:
                parts.append(f"**{title}**\n\n{as_markdown(st.output) if st.output else '_(empty)_'}")
    return "\n\n".join(parts) or "–"


def pairs_markdown(rec: RunRecord) -> str:
    """The parsed pairs beside the ground truth, under how many the run's method asked for."""
    pairs, gt_v, gt_k = rec.pairs, rec.gt_future_speed_mps, rec.gt_future_curvature_per_m
    if not pairs:
        return "_no pairs parsed_"
    lines = [f"_{as_markdown(parse_text(rec))}, {rec.n_future * DT_S:g} s ahead_", "",
             "| t (s) | speed (m/s) | curvature (1/m) | GT speed | GT curvature |", "|---|---|---|---|---|"]
    for i, (v, k) in enumerate(pairs):
        gv = f"{gt_v[i]:.2f}" if i < len(gt_v) else "–"
        gk = f"{gt_k[i]:+.4f}" if i < len(gt_k) else "–"
        lines.append(f"| {(i + 1) * DT_S:.1f} | {v:.2f} | {k:+.4f} | {gv} | {gk} |")
    return "\n".join(lines)


def plot_series(rec: RunRecord | None, motion_past_v, motion_past_k, gt_v, gt_k,
                compared: list[RunRecord | None] = ()):
    """uPlot data over t = -5 .. 5 s: history, ground truth, prediction, then one series per comparison
    slot, cmp0 .. cmp4 (NaN = no value)."""
    t = np.arange(-10, 11) * DT_S
    n_past = len(motion_past_v)

    def place(values, start_index):
        out = np.full(len(t), np.nan)
        values = np.asarray(values, float)[: len(t) - start_index]
        out[start_index:start_index + len(values)] = values
        return out

    hist_v, hist_k = place(motion_past_v, 10 - n_past + 1), place(motion_past_k, 10 - n_past + 1)
    out = {"t": t, "hist_v": hist_v, "hist_k": hist_k, "gt_v": place(gt_v, 11), "gt_k": place(gt_k, 11)}
    slots = list(compared) + [None] * (len(COMPARE_PALETTE) - len(compared))
    for name, r in (("pred", rec), *((f"cmp{i}", c) for i, c in enumerate(slots))):
        pairs = np.asarray(r.pairs if r is not None else [], float).reshape(-1, 2)
        out[f"{name}_v"], out[f"{name}_k"] = place(pairs[:, 0], 11), place(pairs[:, 1], 11)
    return out


class ResultsPanel:
    def __init__(self, gui: viser.GuiApi):
        self.gui = gui
        self.header = gui.add_html("<i>No run yet.</i>")
        self.metrics = gui.add_html("")
        self.safety = gui.add_html("")
        self.pdm = gui.add_html("")
        self.spread = gui.add_html("")
        self.detection = gui.add_html("")
        self.speed_plot = self._plot("Speed (m/s)")
        self.curv_plot = self._plot("Curvature (1/m, left +)")
        self.stage_md: dict[str, viser.GuiMarkdownHandle] = {}
        for key, title in STAGE_TITLES.items():
            with gui.add_folder(title, expand_by_default=key in ("driving_intent", "trajectory")):
                self.stage_md[key] = gui.add_markdown("–")
        with gui.add_folder("Parsed pairs", expand_by_default=False):
            self.pairs = gui.add_markdown("–")
        # the comparison: hidden until runs are compared
        self.comparison = gui.add_folder("Comparison", visible=False)
        with self.comparison:
            self.differences = gui.add_html("")
            self.scene_changes = gui.add_html("")
        self.side_by_side = gui.add_folder("Reasoning side by side", visible=False)
        with self.side_by_side:
            self.side_by_side_md = gui.add_markdown("–")
        self.full_texts = gui.add_folder("Compared runs' full texts", expand_by_default=False, visible=False)
        with self.full_texts:
            self.full_texts_md = gui.add_markdown("–")

    def _plot(self, title: str) -> viser.GuiUplotHandle:
        t = np.arange(-10, 11) * DT_S
        empty = np.full(len(t), np.nan)
        series = (uplot.Series(label="t (s)"),
                  uplot.Series(label="history", stroke="#8c8c8c", width=2),
                  uplot.Series(label="ground truth", stroke="#28c85a", width=2),
                  uplot.Series(label="prediction", stroke=PRED_CSS, width=2),
                  *(uplot.Series(label=letter, stroke=css(rgb), width=2, dash=(6, 4))
                    for letter, rgb in zip(COMPARE_LETTERS, COMPARE_PALETTE)))
        return self.gui.add_uplot((t,) + (empty,) * (len(series) - 1), series, title=title, aspect=1.6,
                                  scales=X_SCALE, padding=PLOT_PADDING,
                                  axes=(uplot.Axis(label="t (s)"), value_axis(-1.0, 1.0)))

    def show(self, view, rec: RunRecord | None, compared: list[Compared] = (), running: str | None = None,
             detection_quality: dict | None = None, demo_weights: bool = False,
             scene: list[tuple[Compared, list]] = ()) -> None:
        """Draw the shown run `rec` and the `compared` runs (one per comparison slot, in slot order);
        `scene` as scene_changes_html takes it."""
        compared = list(compared or ())
        m = view.motion
        past_v, past_k = past_steps(m)
        data = plot_series(rec, past_v, past_k, m.future_speed_mps, m.future_curvature_per_m,
                           [c.record for c in compared])
        for plot, key, pad in ((self.speed_plot, "v", 0.5), (self.curv_plot, "k", 0.005)):
            series = (data[f"hist_{key}"], data[f"gt_{key}"], data[f"pred_{key}"],
                      *(data[f"cmp{i}_{key}"] for i in range(len(COMPARE_PALETTE))))
            lo, hi = y_range(series, pad)
            plot.data = (data["t"], *series)
            plot.scales = {**X_SCALE, "y": uplot.Scale(auto=False, range=(lo, hi))}
            plot.axes = (plot.axes[0], value_axis(lo, hi))
        runs = [("prediction", PRED_CSS, rec), *((c.letter, css(c.rgb), c.record) for c in compared)]
        self.metrics.content = metrics_html(runs)
        self.safety.content = safety_html(view, runs)
        self.pdm.content = pdm_html(runs)
        self.comparison.visible = self.side_by_side.visible = self.full_texts.visible = bool(compared)
        if compared:
            self.differences.content = differences_html(rec, compared)
            self.scene_changes.content = scene_changes_html(list(scene))
            self.side_by_side_md.content = reasoning_markdown(
                [(f"<span style='color:{PRED_CSS}'>■</span> shown", rec),
                 *((f"<span style='color:{css(c.rgb)}'>■</span> {as_html(c.letter)}", c.record) for c in compared)])
            self.full_texts_md.content = full_texts_markdown(compared)
        if running:
            self.header.content = f"<b style='color:#1e8cff'>⏳ {as_html(running)}</b>"
        elif rec is None:
            self.header.content = "<i>No run for this keyframe with the current backbone, prompts and method.</i>"
        else:
            self.header.content = self._header(rec)
        stages = rec.stages if rec is not None else {}
        for key, md in self.stage_md.items():
            st = stages.get(key)
            if st is None:
                spec = METHOD_SPECS.get(rec.method) if rec is not None else None
                md.content = f"_{as_markdown(rec.method)}: no stage 1_" if spec and not spec.reasoning and \
                    key != "trajectory" else "–"
                continue
            note = " · _edited by hand_" if st.edited else ""
            warn = ""
            if key == "trajectory" and st.status not in (None, "complete"):
                warn = f"\n\n> ⚠️ **{as_markdown(st.status)}**: {as_markdown(st.message)}"
            output = as_markdown(st.output) if st.output else "_(empty)_"
            md.content = f"**{st.seconds:.2f} s**{note}{warn}\n\n{output}"
        self.pairs.content = pairs_markdown(rec) if rec else "–"
        self.spread.content = spread_html(rec)
        self.detection.content = detection_html(detection_quality, demo_weights)

    @staticmethod
    def _header(rec: RunRecord) -> str:
        colour, text = status_colour(rec), parse_text(rec)
        msg, intent, prev = rec.message, rec.intent, rec.previous_intent
        intent_html = ""
        if intent:
            arrow = f"<i>{as_html(str(prev)[:200])}</i> → " if prev else ""
            intent_html = f"<div style='font-size:0.85em'><b>Intent:</b> {arrow}{as_html(str(intent)[:300])}</div>"
        return (f"<div style='font-size:0.9em'><b>{as_html(rec.backbone)}</b> · {as_html(rec.method)} · "
                f"prompts {as_html(rec.prompt_hash[:8])} · {rec.seconds:.1f} s · "
                f"<span style='color:{colour}'><b>{as_html(text)}</b></span>"
                + (f"<div style='color:{colour};font-size:0.85em'>{as_html(msg)}</div>"
                   if rec.status != "complete" else "")
                + f"</div>{intent_html}")
