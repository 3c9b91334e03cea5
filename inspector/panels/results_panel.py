"""What the model thought and how well it did: stage outputs, parsed pairs, L2s, collision and off-road
in words, speed/curvature plot.

Everything here is drawn from a results record (`openemma.evaluation.records`), so a fresh run, a cached
run and a run read from a results file look the same.
"""
from __future__ import annotations

import numpy as np
import viser
from viser import uplot

from openemma.evaluation.records import RunRecord
from openemma.metrics import finite, format_m
from openemma.planner import METHOD_SPECS, past_steps
from openemma.render.composition import safety_text

from ..untrusted import as_html, as_markdown

STAGE_TITLES = {"scene_description": "Scene description", "critical_objects": "Critical objects",
                "driving_intent": "Driving intent", "trajectory": "Stage 2: speed and curvature"}
STATUS_STYLE = {"complete": ("#1a7f37", "parsed: 10 of 10 pairs"), "partial": ("#b35900", "partial answer"),
                "none": ("#c62828", "no answer found"), "invalid": ("#c62828", "invalid values")}
DT_S = 0.5
X_SCALE = {"x": uplot.Scale(time=False, auto=False, range=(-5.0, 5.0))}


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


def metrics_html(runs: list[tuple[str, str, RunRecord | None]]) -> str:
    """A table of L2 (both conventions) and failure flags for one or two (name, colour, record)."""
    rows = []
    for name, colour, rec in runs:
        if rec is None:
            continue
        status_colour, status_text = STATUS_STYLE.get(rec.status, ("#555", str(rec.status)))
        for conv, key in (("ST-P3", "stp3"), ("UniAD", "uniad")):
            l2 = rec.l2_in(key)
            failed = l2.get("failed") if finite(l2.get("1s")) is not None else None
            rows.append(
                f"<tr><td style='color:{colour}'>■ {as_html(name)}</td><td>{conv}</td>"
                + "".join(f"<td>{format_m(l2.get(h))}</td>" for h in ("1s", "2s", "3s", "avg"))
                + f"<td>{'<b style=color:#c62828>FAILED</b>' if failed else 'ok' if failed is not None else '–'}</td>"
                + (f"<td rowspan=2 style='color:{status_colour}'>{as_html(status_text)}"
                   f"{f' · {rec.retries} retries' if rec.retries else ''}</td>" if conv == "ST-P3" else "")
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
            f"{q['n_tp']} of {q['n_gt']} found, {q['n_pred']} detected · precision {f(q['precision'], '{:.0%}')} · "
            f"recall {f(q['recall'], '{:.0%}')} · translation {f(q['mean_translation_error_m'], '{:.2f} m')} · "
            f"scale {f(q['mean_scale_error'], '{:.2f}')} · orientation "
            f"{f(q['mean_orientation_error_rad'], '{:.2f} rad')}{flip}{demo}</div>")


def pairs_markdown(rec: RunRecord) -> str:
    pairs, gt_v, gt_k = rec.pairs, rec.gt_future_speed_mps, rec.gt_future_curvature_per_m
    if not pairs:
        return "_no pairs parsed_"
    lines = ["| t (s) | speed (m/s) | curvature (1/m) | GT speed | GT curvature |", "|---|---|---|---|---|"]
    for i, (v, k) in enumerate(pairs):
        gv = f"{gt_v[i]:.2f}" if i < len(gt_v) else "–"
        gk = f"{gt_k[i]:+.4f}" if i < len(gt_k) else "–"
        lines.append(f"| {(i + 1) * DT_S:.1f} | {v:.2f} | {k:+.4f} | {gv} | {gk} |")
    return "\n".join(lines)


def plot_series(rec: RunRecord | None, motion_past_v, motion_past_k, gt_v, gt_k, compare: RunRecord | None):
    """uPlot data over t = -5 .. 5 s: history, ground truth, prediction, comparison (NaN = no value)."""
    t = np.arange(-10, 11) * DT_S
    n_past = len(motion_past_v)

    def place(values, start_index):
        out = np.full(len(t), np.nan)
        values = np.asarray(values, float)[: len(t) - start_index]
        out[start_index:start_index + len(values)] = values
        return out

    hist_v, hist_k = place(motion_past_v, 10 - n_past + 1), place(motion_past_k, 10 - n_past + 1)
    out = {"t": t, "hist_v": hist_v, "hist_k": hist_k, "gt_v": place(gt_v, 11), "gt_k": place(gt_k, 11)}
    for name, r in (("pred", rec), ("cmp", compare)):
        pairs = np.asarray(r.pairs if r is not None else [], float).reshape(-1, 2)
        out[f"{name}_v"], out[f"{name}_k"] = place(pairs[:, 0], 11), place(pairs[:, 1], 11)
    return out


class ResultsPanel:
    def __init__(self, gui: viser.GuiApi):
        self.gui = gui
        self.header = gui.add_html("<i>No run yet.</i>")
        self.metrics = gui.add_html("")
        self.safety = gui.add_html("")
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

    def _plot(self, title: str) -> viser.GuiUplotHandle:
        t = np.arange(-10, 11) * DT_S
        empty = np.full(len(t), np.nan)
        series = (uplot.Series(label="t (s)"),
                  uplot.Series(label="history", stroke="#8c8c8c", width=2),
                  uplot.Series(label="ground truth", stroke="#28c85a", width=2),
                  uplot.Series(label="prediction", stroke="#1e8cff", width=2),
                  uplot.Series(label="comparison", stroke="#eb3cc8", width=2, dash=(6, 4)))
        return self.gui.add_uplot((t, empty, empty, empty, empty), series, title=title, aspect=1.6,
                                  scales=X_SCALE, padding=PLOT_PADDING,
                                  axes=(uplot.Axis(label="t (s)"), value_axis(-1.0, 1.0)))

    def show(self, view, rec: RunRecord | None, compare: RunRecord | None, running: str | None = None,
             detection_quality: dict | None = None, demo_weights: bool = False) -> None:
        m = view.motion
        past_v, past_k = past_steps(m)
        data = plot_series(rec, past_v, past_k, m.future_speed_mps, m.future_curvature_per_m, compare)
        for plot, key, pad in ((self.speed_plot, "v", 0.5), (self.curv_plot, "k", 0.005)):
            series = (data[f"hist_{key}"], data[f"gt_{key}"], data[f"pred_{key}"], data[f"cmp_{key}"])
            lo, hi = y_range(series, pad)
            plot.data = (data["t"], *series)
            plot.scales = {**X_SCALE, "y": uplot.Scale(auto=False, range=(lo, hi))}
            plot.axes = (plot.axes[0], value_axis(lo, hi))
        runs = [("prediction", "#1e8cff", rec), ("comparison", "#eb3cc8", compare)]
        self.metrics.content = metrics_html(runs)
        self.safety.content = safety_html(view, runs)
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
        colour, text = STATUS_STYLE.get(rec.status, ("#555", str(rec.status)))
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
