"""Imported runs: results-file records on samples the opened dataset does not hold (a published LightEMMA
run of nuScenes' test split, say), shown from the file alone, since there is no image, LiDAR or 3D
scene to draw them on. Opened with `--dataroot` of a dataset that holds the samples, the same
records are the inspector's own runs instead (Runs tab, jump to the keyframe).

The frames are listed worst first; the picked one opens in a window over the main area (the camera
column folds to its rail and the 3D view is covered, since neither has anything of this sample), where
every imported model that planned it is shown together, each in its own colour: scores, a large
bird's-eye plot of history, ground truth and predictions, speed and curvature over time, and per model
its stages (prompt and answer), parse status, implausible values and parsed pairs.
"""
from __future__ import annotations

import math
import threading
from collections import Counter
from collections.abc import Callable

import numpy as np
import viser
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from viser import uplot

from openemma.evaluation.records import Experiment, RunRecord
from openemma.kinematics import estimate_curvature
from openemma.metrics import ALL_CONVENTIONS, finite, format_m
from openemma.render.drawing import path_with_origin

from ..messages import counted
from ..run_store import Run, conventions_first, convention_name, l2_avg_text, parse_text, run_scores
from ..untrusted import as_html, as_markdown
from .results_file_panel import MAX_LISTED
from .results_panel import (
    DT_S,
    PLOT_PADDING,
    STAGE_TITLES,
    status_colour,
    value_axis,
    y_range,
)

NONE = "(pick a frame)"
NO_SENSORS = ("<div style='font-size:0.85em;padding:0 0.5em'>The opened dataset does not hold this sample: no "
              "camera image, LiDAR or 3D view. It is shown from the results file alone (its history, ground truth, "
              "predictions and texts).</div>")
EVERY_MODEL = "every model"
PALETTE = ("#1e8cff", "#eb3cc8", "#ff8c00", "#8a2be2", "#00a3a3", "#c62828", "#795548", "#607d8b")
HISTORY, GROUND_TRUTH = "#8c8c8c", "#28c85a"
SCORE_COLUMNS = (("1s", "1 s"), ("2s", "2 s"), ("3s", "3 s"), ("avg", "avg"), ("ade", "ADE"), ("fde", "FDE"),
                 ("miss_2m", "miss"), ("failed", "fail"))
SCORES_NOTE = ("L2 at 1, 2, 3 s, their avg, ADE and FDE in m; miss: a step over 2 m off; fail: L2 at 1 s over 10 m")
TABLE = "style='font-size:0.75em;border-collapse:collapse;width:100%'"


def scores_in(rec: RunRecord, convention: str | None = None) -> dict:
    """The record's scores in a convention, by default its method's own (`rec.convention`)."""
    return run_scores(rec, convention)


def model_conventions(rec: RunRecord) -> tuple[str, ...]:
    """Every convention, the record's own first, then stp3 and uniad, then the rest."""
    first = conventions_first(rec.convention)
    return first + tuple(c for c in ALL_CONVENTIONS if c not in first)


def badness(run: Run) -> float:
    """Sort key, worst first: unparsed frames, failed ones, then the highest L2 avg in the method's convention."""
    scores = scores_in(run.record)
    avg = finite(scores.get("avg"))
    if avg is None:
        return math.inf
    return 1e6 + avg if scores.get("failed") is True else avg


def frame_label(rec: RunRecord) -> str:
    index = rec.extra.get("frame_index")
    where = f"#{index}" if index is not None else rec.sample_token[:8]
    scores, l2 = scores_in(rec), l2_avg_text(rec)
    failed = " FAILED" if scores.get("failed") is True else ""
    score = f"no L2 ({rec.status})" if l2 is None else f"{l2}{failed}"
    return f"{rec.scene_name} {where} · {rec.backbone} · {score}"


def experiment_names(experiments) -> dict[Experiment, str]:
    """Each experiment by its backbone, with method and prompt hash where two share a backbone."""
    shared = Counter(e.backbone for e in experiments)
    return {e: e.backbone if shared[e.backbone] == 1 else f"{e.backbone} · {e.method} · {e.prompt_hash[:6]}"
            for e in experiments}


def floats(values, *shape: int) -> np.ndarray:
    """A record field as a float array of `shape` (-1: any length); empty where a file wrote something else."""
    try:
        return np.asarray(values, float).reshape(shape)
    except (TypeError, ValueError):
        return np.zeros([0 if n == -1 else n for n in shape])


def ground_truth_rates(rec: RunRecord) -> tuple[np.ndarray, np.ndarray, bool]:
    """True future speeds and curvatures: the stored ones, or (imported records store none) derived
    from the positions: each step's length over 0.5 s, the curvature of the path through its points.
    The flag says whether they were derived."""
    speed, curvature = floats(rec.gt_future_speed_mps, -1), floats(rec.gt_future_curvature_per_m, -1)
    gt = floats(rec.gt_future_xy, -1, 2)
    if len(speed) or not len(gt):
        return speed, curvature, False
    past = floats(rec.past_xy, -1, 2)
    path = np.vstack([past if len(past) else np.zeros((1, 2)), gt])  # past_xy ends at the origin, t = 0
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1) / DT_S
    return steps[-len(gt):], estimate_curvature(path)[-len(gt):], True


def time_plot_data(runs: list[Run]) -> tuple[np.ndarray, list[np.ndarray], list[np.ndarray], bool]:
    """Time axis (t <= 0: history, t > 0: future) and, for speed and curvature, the series history,
    ground truth, then one per run (NaN where a series has no value)."""
    first = runs[0].record
    past_v, past_k = floats(first.past_speed_mps, -1), floats(first.past_curvature_per_m, -1)
    gt_v, gt_k, derived = ground_truth_rates(first)
    pairs = [floats(r.record.pairs, -1, 2) for r in runs]
    n_past = max(len(past_v), len(past_k))
    n_future = max([len(gt_v)] + [len(p) for p in pairs])
    t = np.arange(-n_past + 1, n_future + 1) * DT_S if n_past + n_future else np.zeros(1)

    def place(values: np.ndarray, future: bool) -> np.ndarray:
        out = np.full(len(t), np.nan)
        start = n_past if future else n_past - len(values)
        out[start:start + len(values)] = values[:len(t) - start]
        return out

    speed = [place(past_v, False), place(gt_v, True)] + [place(p[:, 0], True) for p in pairs]
    curvature = [place(past_k, False), place(gt_k, True)] + [place(p[:, 1], True) for p in pairs]
    return t, speed, curvature, derived


def _legend_text(text: str) -> str:
    """File text as a matplotlib label: no mathtext ($), and not hidden from the legend (leading _)."""
    return text.replace("$", r"\$").lstrip("_")


def birdseye_image(rec: RunRecord, predictions: list[tuple[str, str, np.ndarray]]) -> np.ndarray:
    """RGB image of the frame from above in its ego frame, forward up and left to the left: history,
    ground truth and each (name, colour, xy) prediction, a dot every 0.5 s."""
    fig = Figure(figsize=(3.8, 4.4), dpi=200)  # about the panel's width in inches at 100 dpi: fonts stay legible
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.plot([0], [0], marker="^", color="black", ms=7, ls="none", label="ego at t = 0")
    past, gt = floats(rec.past_xy, -1, 2), floats(rec.gt_future_xy, -1, 2)
    lines = [(past, HISTORY, "history", 2.0, 1.0)] if len(past) else []
    if len(gt):  # wide and pale beneath the predictions: one drawn on top of it leaves it visible
        lines.append((path_with_origin(gt), GROUND_TRUTH, "ground truth", 4.5, 0.55))
    lines += [(path_with_origin(xy), colour, _legend_text(name), 1.5, 1.0)
              for name, colour, xy in predictions if len(xy)]
    for xy, colour, label, width, alpha in lines:
        ax.plot(xy[:, 1], xy[:, 0], "-o", color=colour, label=label, lw=width, ms=width + 1.0, alpha=alpha)
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_xaxis()
    ax.set_xlabel("y (m, left +)", fontsize=8)
    ax.set_ylabel("x (m, forward)", fontsize=8)
    ax.grid(alpha=0.3)
    ax.tick_params(labelsize=7)
    ax.legend(loc="best", fontsize=7, framealpha=0.85)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()


def _score_cell(key: str, scores: dict) -> str:
    value = scores.get(key)
    if key == "failed":  # only a scored sample passes or fails
        if not isinstance(value, bool) or finite(scores.get("1s")) is None:
            return "–"
        return "<b style='color:#c62828'>FAILED</b>" if value else "ok"
    if key == "miss_2m":
        v = finite(value)
        return "–" if v is None else "yes" if v else "no"
    return format_m(value)


def scores_table(rows: list[tuple[str, dict]]) -> str:
    """An HTML table of scores, one row per (first cell, already HTML; scores)."""
    head = "<tr><th></th>" + "".join(f"<th>{title}</th>" for _, title in SCORE_COLUMNS) + "</tr>"
    body = "".join(f"<tr><td>{first}</td>" + "".join(f"<td>{_score_cell(k, s)}</td>" for k, _ in SCORE_COLUMNS)
                   + "</tr>" for first, s in rows)
    return f"<table {TABLE}>{head}{body}</table>"


def status_html(rec: RunRecord, model_colour: str) -> str:
    """Parse status, its message and the implausible values, as the file has them."""
    colour = status_colour(rec)
    seconds = finite(rec.seconds)
    parts = [f"<span style='color:{model_colour}'>■</span> <b style='color:{colour}'>{as_html(parse_text(rec))}</b>"
             + (f" · {as_html(rec.message)}" if rec.message else "")
             + (f" · {seconds:.1f} s" if seconds else "")]
    if rec.implausible:
        flags = "".join(f"<li>{as_html(f)}</li>" for f in rec.implausible)
        parts.append(f"<div style='color:#b35900'><b>Implausible values</b> (scored as written):<ul "
                     f"style='margin:0'>{flags}</ul></div>")
    return f"<div style='font-size:0.85em'>{''.join(parts)}</div>"


def pairs_markdown(rec: RunRecord) -> str:
    pairs = floats(rec.pairs, -1, 2)
    if not len(pairs):
        return "_no pairs parsed_"
    def number(v: float, spec: str) -> str:
        return format(v, spec) if np.isfinite(v) else "–"

    rows = [f"| {(i + 1) * DT_S:.1f} | {number(v, '.3f')} | {number(k, '+.4f')} |" for i, (v, k) in enumerate(pairs)]
    return "\n".join(["| t (s) | speed (m/s) | curvature (1/m) |", "|---|---|---|", *rows])


def frame_header(rec: RunRecord) -> str:
    image = rec.extra.get("image_name")
    return (f"<div style='font-size:0.85em'><b>{as_html(rec.scene_name)}</b>"
            + (f" · frame {as_html(rec.extra['frame_index'])}" if "frame_index" in rec.extra else "")
            + f" · sample <code>{as_html(rec.sample_token)}</code>"
            + (f"<br>image <code>{as_html(image)}</code>" if image else "") + "</div>")


class ImportedPanel:
    def __init__(self, gui: viser.GuiApi, tab: viser.GuiTabHandle, runs_of: Callable[[str], list[Run]],
                 cover: Callable[[viser.PanelHandle], None], uncover: Callable[[viser.PanelHandle], None]):
        """`runs_of(sample_token)`: every imported run of a sample, one per experiment; `cover(window)` floats
        a window over the main area, `uncover(window)` gives the area back (AdaptiveCameraColumn)."""
        self.gui, self._runs_of, self._cover, self._uncover = gui, runs_of, cover, uncover
        self._lock = threading.Lock()  # one rebuild of the frame view at a time
        self._runs: list[Run] = []
        self._listed: dict[str, Run] = {}
        self._experiments: dict[str, Experiment] = {}  # model filter label -> experiment
        self._names: dict[Experiment, str] = {}
        self._colours: dict[Experiment, str] = {}
        self.token: str | None = None  # the frame shown
        self._frame: viser.GuiFolderHandle | None = None
        self.summary = gui.add_markdown("")
        self.model = gui.add_dropdown("List frames of", [EVERY_MODEL], initial_value=EVERY_MODEL)
        self.frames = gui.add_dropdown("Frames, worst first", [NONE], initial_value=NONE,
                                       hint="by L2 avg in each method's convention; unparsed frames first")
        self.reopen = gui.add_button("Show the picked frame", icon=viser.Icon.WINDOW_MAXIMIZE, visible=False)
        self.model.on_update(lambda _: self._list_frames())
        self.frames.on_update(lambda _: self._picked())
        self.reopen.on_click(lambda _: self.token is not None and self.show(self.token))
        self.window = gui.add_panel(visible=False)
        self._window_tab = self.window.add_tab("Imported frame", icon=viser.Icon.FILE_IMPORT)
        with self._window_tab:
            gui.add_html(NO_SENSORS)
            gui.add_button("Close the frame", icon=viser.Icon.X, color="gray").on_click(lambda _: self.close())

    def list(self, runs: list[Run]) -> None:
        """Every imported run of this tab (one per RunKey); a frame on screen is redrawn with them."""
        experiments = sorted({r.record.experiment for r in runs})
        self._runs = runs
        self._names = experiment_names(experiments)
        for e in experiments:  # a model keeps its colour when another file adds models
            self._colours.setdefault(e, PALETTE[len(self._colours) % len(PALETTE)])
        self._experiments = {self._names[e]: e for e in experiments}
        self.summary.content = self._summary(runs)
        self.model.options = [EVERY_MODEL] + list(self._experiments)
        self._list_frames()
        if self.token is not None:
            self.show(self.token)

    @property
    def listed(self) -> dict[str, Run]:
        """The frames listed, worst first, by their label in the list."""
        return dict(self._listed)

    def _list_frames(self) -> None:
        wanted = self._experiments.get(self.model.value)
        runs = [r for r in self._runs if wanted is None or r.record.experiment == wanted]
        ranked = sorted(runs, key=badness, reverse=True)[:MAX_LISTED]
        self._listed = {}
        for run in ranked:
            label = frame_label(run.record)
            self._listed[label if label not in self._listed else f"{label} · #{run.run_id}"] = run
        keep = self.frames.value if self.frames.value in self._listed else NONE
        self.frames.options = [NONE] + list(self._listed)
        self.frames.value = keep

    def _picked(self) -> None:
        run = self._listed.get(self.frames.value)
        if run is not None:
            self.show(run.record.sample_token)

    @staticmethod
    def _summary(runs: list[Run]) -> str:
        by_source: dict[str, list[Run]] = {}
        for run in runs:
            by_source.setdefault(run.source, []).append(run)
        files = "<br>".join(f"**{as_markdown(source)}**: {counted(len(rs), 'run')} of "
                            f"{counted(len({r.record.experiment for r in rs}), 'model')} on "
                            f"{counted(len({r.record.sample_token for r in rs}), 'sample')}"
                            for source, rs in by_source.items())
        listed = f" (the worst {MAX_LISTED} listed)" if len(runs) > MAX_LISTED else ""
        return (f"<small>{files}<br>Their samples are not in the opened dataset, so they are shown from the file "
                f"alone: no camera, LiDAR or 3D view. Pick a frame{listed} to see every model that planned it; "
                "start the inspector with `--dataroot` of the dataset holding them to open them in full.</small>")

    def show(self, sample_token: str) -> None:
        """The frame view of one sample: every imported model's run of it, together."""
        runs = sorted(self._runs_of(sample_token), key=lambda r: r.record.experiment)
        if not runs:
            return
        with self._lock:
            self.token = sample_token
            if self._frame is not None:
                self._frame.remove()
            first = runs[0].record
            index = first.extra.get("frame_index")
            with self._window_tab:
                self._frame = self.gui.add_folder(f"{first.scene_name} #{index}" if index is not None
                                                  else first.scene_name)
            with self._frame:
                self._build(runs)
            self._cover(self.window)
            self.window.visible = True
            self.reopen.visible = False

    @property
    def open(self) -> bool:
        """Whether the frame window is on screen."""
        return bool(self.window.visible)

    def close(self) -> None:
        """Close the frame window: the camera column and the 3D view come back (the pick is kept)."""
        self.window.visible = False
        self._uncover(self.window)
        self.reopen.visible = self.token is not None

    def _build(self, runs: list[Run]) -> None:
        gui, first = self.gui, runs[0].record
        named = [(self._names.get(r.record.experiment, r.record.backbone),
                  self._colours.get(r.record.experiment, PALETTE[0]), r.record) for r in runs]
        gui.add_html(frame_header(first))
        conventions = sorted({convention_name(rec.convention) for _, _, rec in named})
        rows = [(f"<span style='color:{c}'>■ {as_html(name)}</span>", scores_in(rec)) for name, c, rec in named]
        gui.add_html(f"<div style='font-size:0.8em'>Scores in each method's convention "
                     f"({as_html(', '.join(conventions))})</div>{scores_table(rows)}"
                     f"<div style='font-size:0.7em;color:#666'>{SCORES_NOTE}</div>")
        gui.add_image(birdseye_image(first, [(name, c, floats(rec.trajectory_xy, -1, 2)) for name, c, rec in named]),
                      label="Bird's-eye (ego frame at t = 0)", format="png")
        t, speed, curvature, derived = time_plot_data(runs)
        gt_label = "ground truth (from positions)" if derived else "ground truth"
        series = (uplot.Series(label="t (s)"), uplot.Series(label="history", stroke=HISTORY, width=2),
                  uplot.Series(label=gt_label, stroke=GROUND_TRUTH, width=2),
                  *(uplot.Series(label=name, stroke=c, width=2) for name, c, _ in named))
        x = uplot.Scale(time=False, auto=False, range=(float(t[0]), max(float(t[-1]), float(t[0]) + DT_S)))
        for title, data, pad in (("Speed (m/s)", speed, 0.5), ("Curvature (1/m, left +)", curvature, 0.005)):
            lo, hi = y_range(data, pad)
            gui.add_uplot((t, *data), series, title=title, aspect=1.6, padding=PLOT_PADDING,
                          scales={"x": x, "y": uplot.Scale(auto=False, range=(lo, hi))},
                          axes=(uplot.Axis(label="t (s)"), value_axis(lo, hi)))
        for name, colour, rec in named:
            with gui.add_folder(name):
                self._model(rec, colour)

    def _model(self, rec: RunRecord, colour: str) -> None:
        gui = self.gui
        gui.add_html(status_html(rec, colour))
        rows = [(("★ " if c == rec.convention else "") + as_html(convention_name(c)), scores_in(rec, c))
                for c in model_conventions(rec) if finite(scores_in(rec, c).get("1s")) is not None]
        if rows:
            gui.add_html("<div style='font-size:0.8em'>Scores in every convention (★ the method's)</div>"
                         + scores_table(rows))
        for key, stage in rec.stages.items():
            seconds = finite(stage.seconds)
            with gui.add_folder(STAGE_TITLES.get(key, key) + (f" · {seconds:.1f} s" if seconds else "")):
                with gui.add_folder("Prompt", expand_by_default=False):
                    gui.add_html(f"<div style='font-size:0.8em;white-space:pre-wrap'>{as_html(stage.prompt)}</div>")
                gui.add_markdown(as_markdown(stage.output) if stage.output else "_(empty)_")
        with gui.add_folder("Parsed pairs"):
            gui.add_markdown(pairs_markdown(rec))
