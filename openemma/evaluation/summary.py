"""Table 1 from a results folder: one row per experiment and convention, written as JSON and markdown.

Always recomputed from the files, never from memory.
"""
from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Iterable, Mapping

from openemma.evaluation.baseline import BASELINE_BACKBONE, KINEMATIC_NAME, gains
from openemma.evaluation.grounding import grounding_columns, grounding_table
from openemma.evaluation.pdm_columns import SHOWN_TERMS, filter_text, gain_cell, mean_cell, pdm_columns
from openemma.evaluation.records import Experiment, RunRecord, json_safe
from openemma.evaluation.results_file import ERRORS, ErrorsFile
from openemma.evaluation.runner import WriteFailed
from openemma.evaluation.safety_scores import SAFETY_CONVENTIONS, SAFETY_KEYS, safety_columns
from openemma.evaluation.terminal import terminal_text
from openemma.metrics import (ALL_CONVENTIONS, CONVENTIONS, CONVENTIONS_BY_NAME, ConventionName, finite, format_m,
                              score, summarize, summarize_scores)

SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
BASELINE_JSON = "baseline.json"  # the ego-status baseline's rows, as summary.json's


def unresolved_errors(records: list[RunRecord], errors: Iterable[dict]) -> dict[Experiment, dict[str, dict]]:
    """Per experiment, the samples with an error line and no results line: sample token -> latest error line."""
    done = {r.key for r in records}
    failed: dict[Experiment, dict[str, dict]] = defaultdict(dict)
    for e in errors:
        key = ErrorsFile.key(e)
        if key not in done:
            failed[key.experiment][key.sample_token] = e
    return dict(failed)


def sample_score(record: RunRecord, convention: ConventionName) -> dict:
    """A record's score in a convention: as stored, or from its pairs for a file older than the convention."""
    return record.l2_by_convention.get(convention) or score(record.pairs, record.gt_future_xy, convention)


def summary_rows(records: list[RunRecord], errors: Iterable[dict] = (), exclude_implausible: bool = False,
                 baseline: list[RunRecord] | None = None) -> list[dict]:
    """One row per (experiment, convention of metrics.ALL_CONVENTIONS) with the Table 1 columns and
    every count; an experiment whose samples all failed with errors still gets its rows.

    stp3 and uniad score each record's stored trajectory (as every results file since the first);
    the other conventions integrate the pairs their own way (`metrics.score`). Samples whose parsed
    values are implausible (a negative speed, ...) are scored as written, as every peer scores them,
    and counted (`n_implausible`); `exclude_implausible` leaves them out of every mean instead.
    Each row has the collision and off-road rates at 1/2/3 s (`safety_columns`: in stp3 and uniad,
    NaN in the others and where no record has them) and NAVSIM's PDMS, EPDMS and term means, each with
    the records it is over (`pdm_columns`, the same in every convention), and the reasoning's hallucination
    and miss rates (`grounding.grounding_columns`, likewise). `baseline` (the records of
    `baseline.baseline_records`): its rows first (`is_baseline`), and each experiment's gain over it on
    the frames both score (`baseline.gains`: L2 avg in the row's convention, PDMS)."""
    failed = unresolved_errors(records, errors)
    groups: dict[Experiment, list[RunRecord]] = defaultdict(list)
    for r in records:
        groups[r.experiment].append(r)
    for ident in failed:
        groups.setdefault(ident, [])
    rows = []
    if baseline is not None:
        for conv in ALL_CONVENTIONS:
            s = summarize_scores([b.l2_by_convention.get(conv) or {} for b in baseline], conv)
            row = {"backbone": BASELINE_BACKBONE, "method": KINEMATIC_NAME, "prompt_hash": "", "settings": {},
                   "convention": conv, "is_baseline": True,
                   "l2_1s": s.l2_1s, "l2_2s": s.l2_2s, "l2_3s": s.l2_3s, "l2_avg": s.l2_avg,
                   "failure_rate": s.failure_rate, "n_samples": s.n_samples, "n_scored": s.n_scored,
                   "n_failed": s.n_failed, "n_unparsed": s.n_unparsed, "n_unparsable_status": 0, "n_errors": 0,
                   "n_implausible": 0, "implausible_excluded": exclude_implausible}
            if "ade" in CONVENTIONS_BY_NAME[conv].metrics:
                row.update(ade=s.ade, fde=s.fde, miss_rate_2m=s.miss_rate_2m)
            rows.append({**row, **safety_columns(baseline, conv), **pdm_columns(baseline),
                         **grounding_columns(baseline)})
    for experiment, recs in sorted(groups.items()):
        n_implausible = sum(1 for r in recs if r.implausible)
        if exclude_implausible:
            recs = [r for r in recs if not r.implausible]
        scored = [{"trajectory_xy": r.trajectory_xy, "gt_future_xy": r.gt_future_xy} for r in recs]
        unparsable = sum(1 for r in recs if r.status in ("none", "invalid"))
        for conv in ALL_CONVENTIONS:
            s = summarize(scored, conv) if conv in CONVENTIONS else \
                summarize_scores([sample_score(r, conv) for r in recs], conv)
            row = {**experiment.fields(), "convention": conv, "is_baseline": False,
                   "l2_1s": s.l2_1s, "l2_2s": s.l2_2s, "l2_3s": s.l2_3s, "l2_avg": s.l2_avg,
                   "failure_rate": s.failure_rate, "n_samples": s.n_samples, "n_scored": s.n_scored,
                   "n_failed": s.n_failed, "n_unparsed": s.n_unparsed, "n_unparsable_status": unparsable,
                   "n_errors": len(failed.get(experiment, {})), "n_implausible": n_implausible,
                   "implausible_excluded": exclude_implausible}
            if "ade" in CONVENTIONS_BY_NAME[conv].metrics:
                row.update(ade=s.ade, fde=s.fde, miss_rate_2m=s.miss_rate_2m)
            rows.append({**row, **safety_columns(recs, conv), **pdm_columns(recs), **grounding_columns(recs),
                         **(gains(recs, baseline, conv) if baseline is not None else {})})
    return rows


def _cell(v: float, pct: bool = False) -> str:
    if pct:
        return "–" if finite(v) is None else f"{100 * v:.1f}%"
    return format_m(v)


def _experiment(backbone: str, method: str, prompt_hash: str, settings: Mapping) -> list[str]:
    """The cells that name an experiment in summary.md, each on one line."""
    cells = [method, backbone, prompt_hash[:8] or "–", ", ".join(f"{k}={v}" for k, v in settings.items()) or "–"]
    return [terminal_text(c, keep_newlines=False) for c in cells]


MAX_ERRORS_LISTED = 20  # per experiment in summary.md; errors.jsonl has them all


TITLES = {"stp3": "ST-P3 convention (the paper's: mean L2 up to t)", "uniad": "UniAD convention (L2 at t)",
          "lightemma": "LightEMMA convention (mean L2 of the steps in each second, 3 s; ADE, FDE, miss rate at 2 m)",
          "openemma-reference": "The original OpenEMMA code's convention (its integration and slicing; not 0 "
                                "for a perfect plan)"}
DEFAULT_PRINTED = ("stp3", "uniad")


SAFETY_HOW = {"stp3": "mean of the per-step rates up to t", "uniad": "rate at t"}


def _safety_table(rows: list[dict], conv: ConventionName) -> list[str]:
    """The collision and off-road columns of a convention's rows, as a table of their own."""
    out = [f"Collision and off-road ({SAFETY_HOW[conv]}):", "",
           ("| Method | Backbone | Prompts | Settings | Collision 1 s | Collision 2 s | Collision 3 s | Off-road 1 s "
            "| Off-road 2 s | Off-road 3 s | Checked | GT collides | GT off-road |"), "|---" * 13 + "|"]
    for r in rows:
        if r["convention"] != conv:
            continue
        names = _experiment(r["backbone"], r["method"], r["prompt_hash"], r["settings"])
        gt_off = r["n_gt_off_road"] if r["n_off_road_scored"] else "–"  # nothing checked: no count of 0
        gt_col = r["n_gt_collides"] if r["n_collision_scored"] else "–"
        out.append(f"| {' | '.join(names)} | " + " | ".join(_cell(r[k], True) for k in SAFETY_KEYS)
                   + f" | {r['n_collision_scored']} | {gt_col} | {gt_off} |")
    return out + [""]


def _pdm_table(rows: list[dict]) -> list[str]:
    """NAVSIM's PDMS, EPDMS and term means of each experiment (and the baseline), with the records each is
    over; the PDMS gain over the baseline where there is one."""
    conv = rows[0]["convention"] if rows else None
    mine = [r for r in rows if r["convention"] == conv]
    gain = any(r.get("is_baseline") for r in mine)
    out = ["### NAVSIM PDM score (4 s at 10 Hz; each mean with the records it is over)", "",
           "| Method | Backbone | Prompts | Settings | PDMS | " + ("PDMS gain | " if gain else "") + "EPDMS | "
           + " | ".join(SHOWN_TERMS) + " | Human filter |", "|---" * (7 + gain + len(SHOWN_TERMS)) + "|"]
    for r in mine:
        names = _experiment(r["backbone"], r["method"], r["prompt_hash"], r["settings"])
        cells = [mean_cell(r.get("pdms"), r.get("n_pdms"))]
        if gain:
            cells.append("–" if r.get("is_baseline") else gain_cell(r.get("pdms_gain"), r.get("n_pdms_gain")))
        cells.append(mean_cell(r.get("epdms"), r.get("n_epdms")))
        cells += [mean_cell(r.get(f"pdm_{k}"), r.get(f"n_pdm_{k}")) for k in SHOWN_TERMS]
        out.append(f"| {' | '.join(names)} | " + " | ".join(cells) + f" | {filter_text(r)} |")
    return out + ["", "PDMS = NC x DAC x (5 TTC + 5 EP + 2 HC) / 12; EPDMS = NC x DAC x DDC x (5 EP + 5 TTC + 2 LK + "
                  "2 HC + 2 EC) / 16, over 14 where EC is absent; TLC is left out (nuScenes has no traffic light "
                  "states). A term is averaged over the records that have it; – where none has it (records "
                  "written before the PDM terms, plans shorter than 4 s, no map, EC without the run's plan at the "
                  "keyframe before). Human filter: records where the logged trajectory itself fails a term, "
                  "which is then 1 for the plan (NAVSIM's rule), and how often per term."
                  + (" PDMS gain: the run's PDMS minus the baseline's on the frames both have one." if gain else ""),
                  ""]


def summary_markdown(rows: list[dict], errors: Mapping[Experiment, Mapping[str, dict]] | None = None,
                     conventions: Iterable[ConventionName] = DEFAULT_PRINTED) -> str:
    """Table 1's layout, one table per chosen convention; then the samples that failed with an error
    (`errors` as `unresolved_errors` gives them). Names and errors come from files: their control characters
    are escaped (`terminal_text`), as the table is printed and summary.md may be."""
    out = []
    gain = any(r.get("is_baseline") for r in rows)
    for conv in conventions:
        extra = "ade" in CONVENTIONS_BY_NAME[conv].metrics
        out += [f"### {TITLES[conv]}", "",
                "| Method | Backbone | Prompts | Settings | L2 1 s (m) | L2 2 s (m) | L2 3 s (m) | L2 avg (m) "
                + ("| L2 avg gain (m) " if gain else "") + ("| ADE (m) | FDE (m) | Miss rate " if extra else "")
                + "| Failure rate | Samples | Failed | Unparsed | Errors | Implausible |",
                "|---" * (14 + 3 * extra + gain) + "|"]
        for r in rows:
            if r["convention"] != conv:
                continue
            names = _experiment(r["backbone"], r["method"], r["prompt_hash"], r["settings"])
            displacement = (f"| {_cell(r['ade'])} | {_cell(r['fde'])} | {_cell(r['miss_rate_2m'], True)} "
                            if extra else "")
            better = ""
            if gain:
                better = "| – " if r.get("is_baseline") else \
                    f"| {gain_cell(r.get('l2_avg_gain_m'), r.get('n_l2_gain'))} "
            out.append(f"| {' | '.join(names)} | {_cell(r['l2_1s'])} "
                       f"| {_cell(r['l2_2s'])} | {_cell(r['l2_3s'])} | {_cell(r['l2_avg'])} {better}{displacement}"
                       f"| {_cell(r['failure_rate'], True)} | {r['n_samples']} | {r['n_failed']} | {r['n_unparsed']} "
                       f"| {r['n_errors']} | {r['n_implausible']} |")
        out.append("")
        if gain:
            out += [f"L2 avg gain: the {KINEMATIC_NAME}'s L2 avg minus the run's, on the frames both score (in "
                    "brackets; positive: the run is better). Open-loop L2 alone no longer ranks planners: an ego-status "
                    "plan like this one wins it (docs/evaluation.md).", ""]
        if conv in SAFETY_CONVENTIONS:
            out += _safety_table(rows, conv)
    out += _pdm_table(rows)
    out += grounding_table(rows, lambda r: _experiment(r["backbone"], r["method"], r["prompt_hash"], r["settings"]))
    out.append("L2 is averaged over samples that were parsed, reach 3 s and did not fail; a sample fails when its "
               "L2 at 1 s exceeds 10 m; failure rate = failed / scored; unparsed samples (no or invalid answer, "
               "or shorter than 3 s) are counted on their own and enter no average. Errors: samples whose planning "
               "failed with an error (listed below; they are not among the samples, and the next run retries them). "
               "Implausible: samples whose answer has values no car drives (a negative speed, a curvature beyond "
               "0.5 1/m), scored as written unless --implausible exclude. The LightEMMA and original-OpenEMMA "
               "conventions average failed samples too, as their code does. Collision and off-road: the share of "
               "samples whose plan hits a true future box (leaves the drivable area) where the ground truth does not, "
               "at 1 / 2 / 3 s in UniAD's convention, averaged over the steps up to then in ST-P3's; a step where the "
               "ground truth itself collides (is off-road) counts against no plan; – where not checked (no map, "
               "no future boxes).")
    for experiment, failed in sorted((errors or {}).items()):
        names = _experiment(experiment.backbone, experiment.method, experiment.prompt_hash, experiment.settings)
        out += ["", f"### Samples that failed with an error: {' / '.join(names)}", ""]
        out += [f"- `{token}` ({e.get('scene_name')}): {' '.join(e['error'].split())}" for token, e in
                list(failed.items())[:MAX_ERRORS_LISTED]]
        if len(failed) > MAX_ERRORS_LISTED:
            out.append(f"- ... and {len(failed) - MAX_ERRORS_LISTED} more in {ERRORS}")
    return terminal_text("\n".join(out) + "\n")


def write_summary(out_dir: Path, records: list[RunRecord], errors: Iterable[dict] = (),
                  exclude_implausible: bool = False, baseline: list[RunRecord] | None = None) -> list[dict]:
    """Write summary.json and summary.md of `out_dir` and return the rows (`baseline`: as `summary_rows`; its
    rows go to baseline.json, so that summary.json keeps one row per experiment and convention); a failed
    write (a full disk) is a WriteFailed naming the folder, told as one line."""
    errors = list(errors)
    rows = summary_rows(records, errors, exclude_implausible, baseline)
    try:
        experiments = [r for r in rows if not r["is_baseline"]]  # summary.json: one row per experiment, as ever
        (out_dir / SUMMARY_JSON).write_text(json.dumps(json_safe(experiments), indent=1, allow_nan=False) + "\n")
        if baseline is not None:
            (out_dir / BASELINE_JSON).write_text(json.dumps(json_safe([r for r in rows if r["is_baseline"]]),
                                                            indent=1, allow_nan=False) + "\n")
        else:
            (out_dir / BASELINE_JSON).unlink(missing_ok=True)  # no stale baseline beside a summary without one
        (out_dir / SUMMARY_MD).write_text(summary_markdown(rows, unresolved_errors(records, errors), ALL_CONVENTIONS))
    except OSError as exc:
        raise WriteFailed(out_dir, exc) from None
    return rows
