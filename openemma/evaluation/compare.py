"""Comparison of evaluations: one row per run, best first, then which frames got better or worse.

A run is one experiment of one results file (a file holding several experiments gives several
runs). A frame's score is `metrics.score` in the chosen convention, as the record stores it, or
from its pairs for a record older than the convention. A run *parsed* a frame when that score
reaches 3 s; with `common`, every run is scored only on the frames that every run parsed
(LightEMMA's rule for a fair table). The kinematic baseline holds each frame's last history pair
(speed, curvature) over the convention's horizon, from the frame's own record.

Frame by frame, runs are paired by sample token; the per-frame score is L2 avg, and a frame
without one on a side (unparsed, or failed over 10 m where the convention leaves failures out of
its means) is counted on its own, not averaged. Frames are named "scene #index (token prefix)":
the keyframe index the record stores (`frame_index`, as imports have it), else the frame's place
among its scene's records in the file (time order for a run planned at --concurrency 1).

Ablations: a run whose settings withhold an input (`ablate_image`, `ablate_history`: RunSettings'
image_ablation and history_ablation) is paired with the run of the same backbone, method, prompts and
other settings that withholds nothing (its plain run), frame by frame (`ablation_rows`). Per pair: the
share of frames whose parsed plan changed, the mean change in L2 (3 s and avg, this convention) and in
PDMS, the mean distance between the two plans at 3 s, and reliance = that distance over the plain run's
mean L2 at 3 s on the same frames (docs/evaluation.md, Ablations). A plain run whose records were sent no
image (the kinematic baseline) is listed as not affected by the image ablation, not re-run.
"""
from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from openemma.data import Dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.baseline import (KINEMATIC_NAME, baseline_records, frame_score, gains,  # noqa: F401
                                         kinematic_score)  # kinematic_score: kept importable from here
from openemma.evaluation.pdm_columns import SHOWN_TERMS, filter_text, gain_cell, mean_cell, pdm_columns, term_value
from openemma.evaluation.records import Experiment, RunRecord
from openemma.evaluation.results_file import read_records, results_path
from openemma.evaluation.safety_scores import SAFETY_CONVENTIONS, safety_columns
from openemma.evaluation.terminal import terminal_text
from openemma.metrics import (CONVENTIONS_BY_NAME, ConventionName, ScoreSummary, finite, format_m, summarize_scores)

TIE_M = 0.05  # differences below 5 cm count as unchanged
Baseline = Literal["kinematic"]
ABLATION_KEYS = {"ablate_image": "image", "ablate_history": "history"}  # identity key -> input withheld
RELIANCE_T_S = 3.0  # the plan change and the plain run's L2 of the reliance figures, at this time
RELIANCE_STEP_S = 0.5  # the trajectories' step (keyframes at 2 Hz; index i is t = (i + 1) * 0.5 s)
PLAN_SAME_TOL = 1e-6  # parsed values closer than this are the same plan
NOT_RERUN = "reads no image: not affected, not re-run"


def _experiments(path, select: str | None) -> tuple[Path, list[tuple[Experiment, list[RunRecord]]]]:
    """The experiments of a results file or folder, in file order, those whose label contains `select`."""
    path = results_path(path)
    groups: dict[Experiment, list[RunRecord]] = {}
    for r in read_records(path)[0]:
        groups.setdefault(r.experiment, []).append(r)
    chosen = [(e, recs) for e, recs in groups.items() if select is None or select in e.label]
    if not chosen:
        listing = "\n  ".join(f"{terminal_text(e.label, keep_newlines=False)} ({len(recs)} sample{'s' * (len(recs) != 1)})"
                               for e, recs in groups.items())
        raise ValueError(f"{path}: no experiment matches {select!r}; pick one with a substring of:\n  {listing}")
    return path, chosen


def load_results(path, select: str | None = None) -> tuple[list[RunRecord], str]:
    """Records of one experiment from a results file or folder; `select` picks among several by substring."""
    path, chosen = _experiments(path, select)
    if len(chosen) != 1:
        listing = "\n  ".join(f"{terminal_text(e.label, keep_newlines=False)} ({len(recs)} sample{'s' * (len(recs) != 1)})"
                               for e, recs in chosen)
        raise ValueError(f"{path}: several experiments match {select!r}; pick one with a substring of:\n  {listing}")
    experiment, records = chosen[0]
    return records, experiment.label


def frame_names(records: list[RunRecord]) -> dict[str, str]:
    """sample token -> "scene-0003 #12 (c0be823a)" (see the module's docstring for the index)."""
    placed: Counter = Counter()
    names: dict[str, str] = {}
    for r in records:
        if r.sample_token in names:
            continue
        index = r.extra.get("frame_index")
        names[r.sample_token] = (f"{r.scene_name} #{index if isinstance(index, int) else placed[r.scene_name]} "
                                 f"({r.sample_token[:8]})")
        placed[r.scene_name] += 1
    return names


@dataclass
class Run:
    """One row of a comparison: its records by sample token, and each one's score in one convention."""
    name: str
    records: dict[str, RunRecord]
    scores: dict[str, dict]
    frames: dict[str, str]  # sample token -> the frame's name
    convention: ConventionName
    plans_recorded: bool = True  # whether the records' collision and off-road fields are this run's plans'

    @classmethod
    def of(cls, name: str, records: list[RunRecord], convention: ConventionName) -> Run:
        by_token = {r.sample_token: r for r in records}
        return cls(name, by_token, {t: frame_score(r, convention) for t, r in by_token.items()},
                   frame_names(records), convention)

    def parsed(self) -> set[str]:
        """The frames whose score reaches 3 s."""
        return {t for t, s in self.scores.items() if all(finite(s.get(k)) is not None for k in ("1s", "2s", "3s"))}

    def only(self, tokens: set[str]) -> Run:
        """The run on these frames alone."""
        return replace(self, records={t: r for t, r in self.records.items() if t in tokens},
                       scores={t: s for t, s in self.scores.items() if t in tokens})

    def value(self, token: str) -> float | None:
        """The frame's L2 avg where the convention's means count it, else None."""
        s = self.scores[token]
        return None if s.get("failed") and CONVENTIONS_BY_NAME[self.convention].excludes_failures \
            else finite(s.get("avg"))


def _names(sources: list[tuple[Path, Experiment]]) -> list[str]:
    """Row names, as short as tells the runs apart: backbone · method [· settings] [· prompts] [· file]."""
    def name(path: Path, e: Experiment, detail: int) -> str:
        parts = [e.backbone, e.method] + ([", ".join(f"{k}={v}" for k, v in e.settings.items())] if e.settings else [])
        return " · ".join(parts + [e.prompt_hash[:8], str(path)][:detail])
    for detail in range(3):
        names = [name(p, e, detail) for p, e in sources]
        if len(set(names)) == len(names):
            return names
    return [f"{n} [{i}]" for i, n in enumerate(names, 1)]  # the same file given twice


def load_runs(paths, select: str | None = None, convention: ConventionName = "stp3") -> list[Run]:
    """One run per experiment of each results file or folder (those whose label contains `select`), in order."""
    sources = []
    for p in paths:
        path, chosen = _experiments(p, select)
        sources += [(path, e, recs) for e, recs in chosen]
    names = _names([(path, e) for path, e, _ in sources])
    return [Run.of(n, recs, convention) for n, (_, _, recs) in zip(names, sources)]


def kinematic_baseline(runs: list[Run], ds: Dataset | None = None, maps: MapLayer | None = None) -> Run:
    """The kinematic baseline on every frame of the runs, from each frame's record in the first run holding it
    (`baseline.baseline_records`: with `ds` and `maps`, its PDM terms on the frames in `ds`)."""
    records = {r.sample_token: r for r in baseline_records([r for run in runs for r in run.records.values()],
                                                           ds, maps)}
    convention = runs[0].convention
    return Run(KINEMATIC_NAME, records, {t: r.l2_by_convention.get(convention) or {} for t, r in records.items()},
               {t: n for run in reversed(runs) for t, n in run.frames.items()}, convention, plans_recorded=False)


@dataclass
class Comparison:
    """Two runs paired frame by frame."""
    name_a: str
    name_b: str
    rows: list[dict]  # per paired sample: token, scene, frame (its name), a, b, delta (b - a) or None, outcome
    counts: Counter
    mean_delta: float
    unpaired_a: int
    unpaired_b: int

    def markdown(self, top: int = 10) -> str:
        """Counts per outcome, then the most improved and most worsened frames (only those beyond TIE_M); names
        from the files with their control characters escaped (`terminal_text`)."""
        c = self.counts
        lines = [f"A: {terminal_text(self.name_a, keep_newlines=False)}",
                 f"B: {terminal_text(self.name_b, keep_newlines=False)}", "",
                 f"paired samples: {len(self.rows)} (only in A: {self.unpaired_a}, only in B: {self.unpaired_b})",
                 f"mean change of L2 avg (B - A) over samples scored in both: {self.mean_delta:+.3f} m", "",
                 "| outcome | samples |", "|---|---|"]
        lines += [f"| {k} | {c.get(k, 0)} |" for k in ("better", "worse", "same", "only A scored", "only B scored",
                                                         "neither scored")]
        scored = sorted((r for r in self.rows if r["delta"] is not None), key=lambda r: r["delta"])
        for title, subset in ((f"most improved (B better by over {TIE_M:.2f} m)",
                               [r for r in scored if r["outcome"] == "better"][:top]),
                              (f"most worsened (B worse by over {TIE_M:.2f} m)",
                               [r for r in scored[::-1] if r["outcome"] == "worse"][:top])):
            if not subset:
                continue
            lines += ["", f"{title}:", "", "| frame | A (m) | B (m) | B - A (m) |", "|---|---|---|---|"]
            lines += [f"| {terminal_text(r['frame'], keep_newlines=False)} | {r['a']:.2f} | {r['b']:.2f} | "
                      f"{r['delta']:+.2f} |" for r in subset]
        return terminal_text("\n".join(lines) + "\n")


def compare_runs(a: Run, b: Run) -> Comparison:
    """Pair two runs frame by frame (B - A of L2 avg; below TIE_M is "same")."""
    rows, counts, deltas = [], Counter(), []
    for token in sorted(set(a.records) & set(b.records), key=lambda t: (a.records[t].scene_name, t)):
        sa, sb = a.value(token), b.value(token)
        delta = None if sa is None or sb is None else sb - sa
        if delta is None:
            outcome = ("neither scored" if sa is None and sb is None else
                       "only A scored" if sb is None else "only B scored")
        else:
            deltas.append(delta)
            outcome = "better" if delta < -TIE_M else "worse" if delta > TIE_M else "same"
        counts[outcome] += 1
        rows.append({"sample_token": token, "scene_name": a.records[token].scene_name,
                     "frame": a.frames.get(token) or b.frames[token], "a": sa, "b": sb, "delta": delta,
                     "outcome": outcome})
    mean = sum(deltas) / len(deltas) if deltas else math.nan
    return Comparison(a.name, b.name, rows, counts, mean, len(set(a.records) - set(b.records)),
                      len(set(b.records) - set(a.records)))


def compare(a_records: list[RunRecord], b_records: list[RunRecord], name_a: str = "A", name_b: str = "B",
            convention: ConventionName = "stp3") -> Comparison:
    """Pair two lists of records frame by frame."""
    return compare_runs(Run.of(name_a, a_records, convention), Run.of(name_b, b_records, convention))


@dataclass
class RunRow:
    """A run's row of the table."""
    name: str
    summary: ScoreSummary  # over the frames scored (with `common`: those every run parsed)
    n_frames: int  # the run's frames
    n_unparsed: int  # of those, the ones whose score does not reach 3 s
    safety: dict  # summary.safety_columns over the frames scored ({} for the baseline: its plans have no checks)
    pdm: dict  # pdm_columns.pdm_columns over the frames scored
    gain: dict  # baseline.gains over the baseline on the frames scored ({} for the baseline, or without one)
    is_baseline: bool = False


@dataclass
class AblationRow:
    """A plain run against one of its ablations (or, `note` set, an ablation that was not run, and why)."""
    model: str  # the plain run's name
    ablation: str  # "image=blank", "history=no-history"
    kind: str  # the input withheld: image or history
    n_paired: int = 0  # frames in both runs
    n_changed: int = 0  # of those, the frames whose parsed plan differs (a plan on one side only counts)
    n_answer_changed: int = 0  # the frames whose final answer's text differs (a plan or not)
    l2_3s_change_m: float | None = None  # mean (ablated - plain) L2 at 3 s over the frames both scored
    l2_avg_change_m: float | None = None
    n_l2: int = 0
    pdms_change: float | None = None  # mean (ablated - plain) PDMS over the frames both have it
    n_pdms: int = 0
    plan_change_3s_m: float | None = None  # mean distance between the two plans at 3 s
    plain_l2_3s_m: float | None = None  # the plain run's mean L2 at 3 s, on the same frames
    n_reliance: int = 0  # frames both plans and the ground truth reach 3 s
    note: str = ""  # NOT_RERUN for a backbone that reads no image

    @property
    def changed_share(self) -> float | None:
        return self.n_changed / self.n_paired if self.n_paired else (0.0 if self.note else None)

    @property
    def answer_changed_share(self) -> float | None:
        return self.n_answer_changed / self.n_paired if self.n_paired else (0.0 if self.note else None)

    @property
    def reliance(self) -> float | None:
        """The mean plan change at 3 s over the plain run's mean L2 at 3 s (0 for a backbone not affected)."""
        if self.note:
            return 0.0
        if self.plan_change_3s_m is None or not self.plain_l2_3s_m:
            return None
        return self.plan_change_3s_m / self.plain_l2_3s_m


def _plain_settings(settings: dict) -> dict:
    return {k: v for k, v in settings.items() if k not in ABLATION_KEYS}


def _experiment_of(run: Run) -> Experiment | None:
    return next(iter(run.records.values())).experiment if run.records and run.plans_recorded else None


def _point_at(xy, t_s: float):
    i = round(t_s / RELIANCE_STEP_S) - 1
    return (float(xy[i][0]), float(xy[i][1])) if len(xy) > i else None


def _same_plan(a: RunRecord, b: RunRecord) -> bool:
    if len(a.pairs) != len(b.pairs):
        return False
    return all(abs(float(x) - float(y)) <= PLAN_SAME_TOL for pa, pb in zip(a.pairs, b.pairs) for x, y in zip(pa, pb))


def _answer(r: RunRecord) -> str:
    stage = (r.stages or {}).get("trajectory")
    return stage.output if stage is not None else ""


def _mean_or_none(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def ablation_row(plain: Run, ablated: Run, ablation: str, kind: str) -> AblationRow:
    """A plain run against one ablation of it, frame by frame (see the module's docstring)."""
    row = AblationRow(plain.name, ablation, kind)
    l2_3s, l2_avg, pdms, change, base = [], [], [], [], []
    for token in set(plain.records) & set(ablated.records):
        p, a = plain.records[token], ablated.records[token]
        row.n_paired += 1
        row.n_changed += not _same_plan(p, a)
        row.n_answer_changed += _answer(p) != _answer(a)
        sp, sa = plain.scores[token], ablated.scores[token]
        if plain.value(token) is not None and ablated.value(token) is not None:
            l2_avg.append(ablated.value(token) - plain.value(token))
            if finite(sp.get("3s")) is not None and finite(sa.get("3s")) is not None:
                l2_3s.append(finite(sa["3s"]) - finite(sp["3s"]))
        vp, va = term_value(p, "pdms"), term_value(a, "pdms")
        if vp is not None and va is not None:
            pdms.append(va - vp)
        xp, xa, gt = (_point_at(r, RELIANCE_T_S) for r in (p.trajectory_xy, a.trajectory_xy, p.gt_future_xy))
        if xp is not None and xa is not None and gt is not None:
            change.append(math.dist(xp, xa))
            base.append(math.dist(xp, gt))
    row.l2_3s_change_m, row.l2_avg_change_m, row.n_l2 = _mean_or_none(l2_3s), _mean_or_none(l2_avg), len(l2_avg)
    row.pdms_change, row.n_pdms = _mean_or_none(pdms), len(pdms)
    row.plan_change_3s_m, row.plain_l2_3s_m, row.n_reliance = _mean_or_none(change), _mean_or_none(base), len(change)
    return row


def ablation_rows(runs: list[Run]) -> list[AblationRow]:
    """Every ablated run against its plain run (same backbone, method, prompts and other settings, nothing
    withheld), in the runs' order, and for a plain run sent no image (the kinematic baseline) without an
    image ablation: a row saying it is not affected and was not re-run. Empty when no run is an ablation."""
    experiments = [(run, _experiment_of(run)) for run in runs]
    plains = {(e.backbone, e.method, e.prompt_hash, json.dumps(e.settings, sort_keys=True)): run
              for run, e in experiments if e is not None and not set(e.settings) & ABLATION_KEYS.keys()}
    rows: list[AblationRow] = []
    image_ablated: set[str] = set()
    for run, e in experiments:
        if e is None or not set(e.settings) & ABLATION_KEYS.keys():
            continue
        plain = plains.get((e.backbone, e.method, e.prompt_hash, json.dumps(_plain_settings(e.settings), sort_keys=True)))
        if plain is None:
            continue
        withheld = [(kind, e.settings[key]) for key, kind in ABLATION_KEYS.items() if key in e.settings]
        rows.append(ablation_row(plain, run, ", ".join(f"{k}={v}" for k, v in withheld),
                                 withheld[0][0] if len(withheld) == 1 else "both"))
        image_ablated.update(plain.name for k, _ in withheld if k == "image")
    if not rows:
        return []
    for plain in plains.values():
        if plain.name not in image_ablated and all(r.n_images == 0 for r in plain.records.values()):
            rows.append(AblationRow(plain.name, "image (any)", "image", note=NOT_RERUN))
    return rows


def ablations_markdown(rows: list[AblationRow]) -> list[str]:
    """The Ablations section of a comparison (no lines without ablations)."""
    if not rows:
        return []
    lines = ["", "Ablations: each run against the same run with an input withheld, frame by frame "
             "(docs/evaluation.md, Ablations):", "",
             "| Model | Ablation | Frames paired | Plan changed | Answer changed | L2 3 s change (m) | L2 avg change (m) "
             "| PDMS change | Plan change 3 s (m) | Plain L2 3 s (m) | Image reliance | History reliance |",
             "|---" * 12 + "|"]
    for r in rows:
        reliance = "–" if r.reliance is None else f"{r.reliance:.2f}"
        if r.note:
            lines.append(f"| {terminal_text(r.model, keep_newlines=False)} | {r.ablation} | – | 0.0% | – | – | – | – "
                         f"| – | – | {reliance} ({r.note}) | |")
            continue
        lines.append(
            f"| {terminal_text(r.model, keep_newlines=False)} | {terminal_text(r.ablation, keep_newlines=False)} "
            f"| {r.n_paired} | {_percent(r.changed_share)} | {_percent(r.answer_changed_share)} "
            f"| {gain_cell(r.l2_3s_change_m)} | {gain_cell(r.l2_avg_change_m, r.n_l2)} "
            f"| {gain_cell(r.pdms_change, r.n_pdms)} | {mean_cell(r.plan_change_3s_m, r.n_reliance)} "
            f"| {mean_cell(r.plain_l2_3s_m)} | {reliance if r.kind == 'image' else ''} "
            f"| {reliance if r.kind == 'history' else ''} |")
    lines += ["", "Reliance: the mean distance between the plain plan and the ablated plan at 3 s over the plain "
              "run's mean L2 at 3 s, on the frames where both plans and the ground truth reach 3 s; 0: the plans "
              "ignore the input, 1: withholding it moves the plan as far as the plan's own error. Changes are "
              "ablated minus plain (positive L2: worse without the input)."]
    return lines


@dataclass
class Table:
    """Runs scored by the same rules, best first, and the reference run against each other run."""
    convention: ConventionName
    rows: list[RunRow]
    n_frames: int  # distinct frames over all runs
    n_common: int | None  # with `common`: the frames every run parsed, the only ones scored
    comparisons: list[Comparison]
    ablations: list[AblationRow] = field(default_factory=list)  # each ablated run against its plain run

    def markdown(self, top: int = 10) -> str:
        """The table, then each comparison; names from the files with their control characters escaped."""
        conv = CONVENTIONS_BY_NAME[self.convention]
        miss = "miss_2m" in conv.metrics
        scope = (f"every run scored on the {self.n_common} frames that every run parsed (of {self.n_frames})"
                 if self.n_common is not None else f"each run scored on the frames it parsed ({self.n_frames} in all)")
        rate_title = "Miss rate (2 m)" if miss else "Failure rate"
        safety = self.convention in SAFETY_CONVENTIONS
        base = any(r.is_baseline for r in self.rows)
        lines = [f"Convention: {conv.name} ({conv.source}); {scope}; best (lowest L2 avg) first.", "",
                 (f"| Run | L2 1 s (m) | L2 2 s (m) | L2 3 s (m) | L2 avg (m) | {rate_title} | Frames scored "
                  "| Frames unparsed |" + (" Collision 1 / 2 / 3 s | Off-road 1 / 2 / 3 s |" if safety else "")
                  + " PDMS | EPDMS |" + (" L2 avg gain (m) | PDMS gain |" if base else "")),
                 "|---" * (10 + 2 * safety + 2 * base) + "|"]
        for r in self.rows:
            s = r.summary
            rate = finite(s.miss_rate_2m if miss else s.failure_rate)
            gain = ""
            if base:
                gain = (" – | – |" if r.is_baseline else
                        f" {gain_cell(r.gain.get('l2_avg_gain_m'), r.gain.get('n_l2_gain'))} | "
                        f"{gain_cell(r.gain.get('pdms_gain'), r.gain.get('n_pdms_gain'))} |")
            lines.append(f"| {terminal_text(r.name, keep_newlines=False)} | {format_m(s.l2_1s)} | "
                         f"{format_m(s.l2_2s)} | {format_m(s.l2_3s)} | "
                         f"{format_m(s.l2_avg)} | {_percent(rate)} | {s.n_scored} | {r.n_unparsed} of {r.n_frames} |"
                         + (f" {_rates(r.safety, 'collision')} | {_rates(r.safety, 'off_road')} |" if safety else "")
                         + f" {mean_cell(r.pdm.get('pdms'), r.pdm.get('n_pdms'))} |"
                         f" {mean_cell(r.pdm.get('epdms'), r.pdm.get('n_epdms'))} |" + gain)
        lines += ["", "PDMS, EPDMS: NAVSIM's scores (4 s at 10 Hz, docs/evaluation.md), each mean with the frames it is "
                  "over; – where no frame of the run has one (records written before them, plans short of 4 s, no map)."
                  + (f" Gains over the '{KINEMATIC_NAME}' row, on the frames both score: its L2 avg minus the run's "
                     "(positive: the run is better), the run's PDMS minus its." if base else "")]
        if base and not any(r.pdm.get("n_pdms") for r in self.rows if r.is_baseline):
            lines.append("The baseline's PDM terms need the runs' dataset: give --dataroot.")
        if safety:
            lines += ["", "Collision and off-road: the share of frames whose plan hits a true future box (leaves the "
                      "drivable area) where the ground truth does not, "
                      + ("at t" if self.convention == "uniad" else "averaged over the steps up to t")
                      + "; – where none of a run's frames was checked (no future boxes, no map)"
                      + (f", and in the row '{KINEMATIC_NAME}': its plans are made here, from the records' "
                         "histories, and are not checked for collisions"
                         if base else "") + "."]
        lines += ["", "NAVSIM's terms, each mean with the frames it is over:", "",
                  "| Run | " + " | ".join(SHOWN_TERMS) + " | Human filter |", "|---" * (2 + len(SHOWN_TERMS)) + "|"]
        lines += [f"| {terminal_text(r.name, keep_newlines=False)} | "
                  + " | ".join(mean_cell(r.pdm.get(f"pdm_{k}"), r.pdm.get(f"n_pdm_{k}")) for k in SHOWN_TERMS)
                  + f" | {filter_text(r.pdm)} |" for r in self.rows]
        lines += ablations_markdown(self.ablations)
        return terminal_text("\n".join(lines + [""] + [c.markdown(top) for c in self.comparisons]))


def _percent(value) -> str:
    v = finite(value)
    return "–" if v is None else f"{100 * v:.1f}%"


def _rates(columns: dict, name: str) -> str:
    """"0.0% / 2.5% / 7.5%" for a metric's 1/2/3 s rates, "–" where it was not checked."""
    values = [finite(columns.get(f"{name}_{h}")) for h in ("1s", "2s", "3s")]
    return "–" if all(v is None for v in values) else " / ".join(_percent(v) for v in values)


def compare_all(runs: list[Run], common: bool = False, baseline: Baseline | None = None,
                ds: Dataset | None = None, maps: MapLayer | None = None) -> Table:
    """The table of `runs` (and the baseline, with its PDM terms where `ds` and `maps` are given), best first;
    frame by frame, the baseline (else the first run) against each other run, in the table's order."""
    if baseline is not None:
        runs = [kinematic_baseline(runs, ds, maps)] + runs
    n_frames = len({t for run in runs for t in run.records})
    shared = set.intersection(*(run.parsed() for run in runs)) if common else None
    scored = [run.only(shared) if common else run for run in runs]
    base = scored[0] if baseline is not None else None
    rows = [RunRow(run.name, summarize_scores(s.scores.values(), run.convention), len(run.records),
                   len(run.records) - len(run.parsed()),
                   safety_columns(s.records.values(), run.convention) if run.plans_recorded else {},
                   pdm_columns(s.records.values()),
                   gains(list(s.records.values()), list(base.records.values()), run.convention)
                   if base is not None and s is not base else {}, base is not None and s is base)
            for run, s in zip(runs, scored)]
    order = sorted(range(len(runs)), key=lambda i: (finite(rows[i].summary.l2_avg) is None,
                                                    finite(rows[i].summary.l2_avg) or 0.0))
    comparisons = [compare_runs(scored[0], scored[i]) for i in order if i != 0]
    return Table(runs[0].convention, [rows[i] for i in order], n_frames, len(shared) if common else None,
                 comparisons, ablation_rows([s for s in scored if s.plans_recorded]))
