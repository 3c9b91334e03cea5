"""L2 displacement error at 1/2/3 s and the failure rate, as Table 1 of the paper reports them.

Both trajectories are sampled at t = 0.5, 1.0, ... s (index i is t = (i + 1) * 0.5 s) in the same
frame. Per-step error e_i = ||pred_i - gt_i|| in metres.
- "stp3" (the paper's, from ST-P3): L2@t is the mean of e_i over all steps with time <= t.
- "uniad": L2@t is e_i at the step with time t.
"avg" is the mean of the three horizons. A sample `failed` when its L2@1s in the chosen
convention exceeds 10 m. A horizon that either trajectory does not reach is NaN.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Literal, Mapping, get_args

import numpy as np

Convention = Literal["stp3", "uniad"]
CONVENTIONS: tuple[Convention, ...] = get_args(Convention)
HORIZONS_S = (1.0, 2.0, 3.0)
FAILURE_THRESHOLD_M = 10.0


def l2_errors(pred_xy, gt_xy, convention: Convention = "stp3", dt_s: float = 0.5) -> dict:
    """{"1s", "2s", "3s", "avg": metres (NaN where not covered), "failed": bool}."""
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown convention {convention!r}; choose one of {CONVENTIONS}")
    pred = np.asarray(pred_xy, dtype=float).reshape(-1, 2)
    gt = np.asarray(gt_xy, dtype=float).reshape(-1, 2)
    n = min(len(pred), len(gt))
    err = np.linalg.norm(pred[:n] - gt[:n], axis=1)
    out: dict = {}
    for h in HORIZONS_S:
        k = int(round(h / dt_s))  # number of steps up to and including t = h
        if k > n:
            out[f"{h:.0f}s"] = math.nan
        elif convention == "stp3":
            out[f"{h:.0f}s"] = float(err[:k].mean())
        else:
            out[f"{h:.0f}s"] = float(err[k - 1])
    values = [out[f"{h:.0f}s"] for h in HORIZONS_S]
    out["avg"] = float(np.mean(values))
    out["failed"] = bool(out["1s"] > FAILURE_THRESHOLD_M)
    return out


def finite(value) -> float | None:
    """`value` as a float when it is a finite number (a score), else None (missing, null or NaN)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    return float(value) if math.isfinite(value) else None


def format_m(value, signed: bool = False) -> str:
    """A distance in metres for people: "1.23" (or "+1.23"), and "–" where there is none; never "nan"."""
    v = finite(value)
    return "–" if v is None else f"{v:+.2f}" if signed else f"{v:.2f}"


@dataclass
class SummaryRow:
    """One row of Table 1 (see README, 'Metrics')."""
    convention: Convention
    l2_1s: float
    l2_2s: float
    l2_3s: float
    l2_avg: float
    failure_rate: float
    n_samples: int
    n_scored: int
    n_failed: int
    n_unparsed: int

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def summarize(records: Iterable[Mapping], convention: Convention = "stp3") -> SummaryRow:
    """Aggregate per-sample records into a Table 1 row.

    Each record has `trajectory_xy` (the prediction, possibly empty) and `gt_future_xy`, as
    `results.jsonl` lines do.
    A record whose prediction does not reach 3 s (unparsable or too short output) counts in
    `n_unparsed` and in no average. Of the rest (`n_scored`), those with L2@1s > 10 m count in
    `n_failed`; `failure_rate` = n_failed / n_scored; L2 is averaged over the scored samples that
    did not fail.
    """
    rows = [l2_errors(rec["trajectory_xy"], rec["gt_future_xy"], convention) for rec in records]
    n_samples = len(rows)
    scored = [r for r in rows if all(math.isfinite(r[f"{h:.0f}s"]) for h in HORIZONS_S)]
    kept = [r for r in scored if not r["failed"]]

    def mean(key):
        return float(np.mean([r[key] for r in kept])) if kept else math.nan

    n_failed = len(scored) - len(kept)
    return SummaryRow(convention=convention, l2_1s=mean("1s"), l2_2s=mean("2s"), l2_3s=mean("3s"),
                      l2_avg=mean("avg"),
                      failure_rate=(n_failed / len(scored)) if scored else math.nan,
                      n_samples=n_samples, n_scored=len(scored), n_failed=n_failed,
                      n_unparsed=n_samples - len(scored))
