"""Paired comparison of two evaluations: which samples got better, which got worse, by how much.

Samples are paired by sample token. The per-sample score is L2 avg (ST-P3 by default); a sample
without a score on one side (unparsed, or failed over 10 m) is reported in its own column, not
averaged.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

from openemma.evaluation.records import RunRecord
from openemma.evaluation.results_file import read_records, results_path
from openemma.metrics import Convention, finite

TIE_M = 0.05  # differences below 5 cm count as unchanged


def load_results(path, select: str | None = None) -> tuple[list[RunRecord], str]:
    """Records of one experiment from a results file or folder; `select` picks among several by substring."""
    path = results_path(path)
    records, _ = read_records(path)
    groups: dict[str, list[RunRecord]] = {}
    for r in records:
        groups.setdefault(r.experiment.label, []).append(r)
    names = [n for n in groups if select is None or select in n]
    if len(names) != 1:
        listing = "\n  ".join(f"{n} ({len(groups[n])} samples)" for n in groups)
        what = "no experiment matches" if not names else "several experiments match"
        raise ValueError(f"{path}: {what} {select!r}; pick one with a substring of:\n  {listing}")
    return groups[names[0]], names[0]


def _score(rec: RunRecord, convention: Convention) -> float | None:
    """L2 avg of a sample that was scored and did not fail, else None."""
    l2 = rec.l2_in(convention)
    return None if l2.get("failed") else finite(l2.get("avg"))


@dataclass
class Comparison:
    name_a: str
    name_b: str
    rows: list[dict]  # per paired sample: token, scene, a, b, delta (b - a) or None, outcome
    counts: Counter
    mean_delta: float
    unpaired_a: int
    unpaired_b: int

    def markdown(self, top: int = 10) -> str:
        c = self.counts
        lines = [f"A: {self.name_a}", f"B: {self.name_b}", "",
                 f"paired samples: {len(self.rows)} (only in A: {self.unpaired_a}, only in B: {self.unpaired_b})",
                 f"mean change of L2 avg (B - A) over samples scored in both: {self.mean_delta:+.3f} m", "",
                 "| outcome | samples |", "|---|---|"]
        lines += [f"| {k} | {c.get(k, 0)} |" for k in ("better", "worse", "same", "only A scored", "only B scored",
                                                         "neither scored")]
        scored = sorted((r for r in self.rows if r["delta"] is not None), key=lambda r: r["delta"])
        for title, subset in (("most improved", scored[:top]), ("most worsened", scored[::-1][:top])):
            lines += ["", f"{title}:", "", "| sample | scene | A (m) | B (m) | B - A (m) |", "|---|---|---|---|---|"]
            lines += [f"| {r['sample_token'][:12]} | {r['scene_name']} | {r['a']:.2f} | {r['b']:.2f} | "
                      f"{r['delta']:+.2f} |" for r in subset]
        return "\n".join(lines) + "\n"


def compare(a_records: list[RunRecord], b_records: list[RunRecord], name_a: str = "A", name_b: str = "B",
            convention: Convention = "stp3") -> Comparison:
    a = {r.sample_token: r for r in a_records}
    b = {r.sample_token: r for r in b_records}
    rows, counts, deltas = [], Counter(), []
    for token in sorted(set(a) & set(b), key=lambda t: (a[t].scene_name, t)):
        sa, sb = _score(a[token], convention), _score(b[token], convention)
        delta = None if sa is None or sb is None else sb - sa
        if delta is None:
            outcome = ("neither scored" if sa is None and sb is None else
                       "only A scored" if sb is None else "only B scored")
        else:
            deltas.append(delta)
            outcome = "better" if delta < -TIE_M else "worse" if delta > TIE_M else "same"
        counts[outcome] += 1
        rows.append({"sample_token": token, "scene_name": a[token].scene_name, "a": sa, "b": sb,
                     "delta": delta, "outcome": outcome})
    mean = sum(deltas) / len(deltas) if deltas else math.nan
    return Comparison(name_a, name_b, rows, counts, mean, len(set(a) - set(b)), len(set(b) - set(a)))
