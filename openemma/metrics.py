"""L2 displacement error at 1/2/3 s, the failure rate and Table 1 rows, in each paper's convention.

A convention (docs/evaluation.md, "Definitions"; `CONVENTIONS_BY_NAME`) fixes how predicted (speed, curvature)
pairs become points, since sources integrate them differently, and which per-step errors
e_i = ||pred_i - gt_i|| (m, step i at t = (i + 1) * 0.5 s) make L2@t:
- "stp3" (the paper's, from ST-P3): the mean of e_i over all steps with time <= t.
- "uniad": e_i at the step with time t.
- "lightemma": the mean of e_i over the second before t; also ADE, FDE and the 2 m miss.
- "openemma-reference": the original OpenEMMA code's numbers, which score a perfect prediction above 0.
"avg" is the mean of the three horizons. A sample `failed` when its L2@1s in the convention
exceeds 10 m. A horizon that either trajectory does not reach is NaN. `l2_errors` scores given
positions in stp3 or uniad, as records store them; `score` scores pairs in any convention.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Literal, Mapping, get_args

import numpy as np

from openemma.kinematics import integrate

Convention = Literal["stp3", "uniad"]  # what l2_errors scores: given positions, today's records
CONVENTIONS: tuple[Convention, ...] = get_args(Convention)
ConventionName = Literal["stp3", "uniad", "lightemma", "openemma-reference"]  # what score scores
ALL_CONVENTIONS: tuple[ConventionName, ...] = get_args(ConventionName)
Window = Literal["up-to", "at", "last-second"]
HORIZONS_S = (1.0, 2.0, 3.0)
FAILURE_THRESHOLD_M = 10.0
MISS_THRESHOLD_M = 2.0
L2_KEYS = ("1s", "2s", "3s", "avg", "failed")
DISPLACEMENT_KEYS = ("ade", "fde", "miss_2m")
REFERENCE_INTEGRATION = "openemma-reference"  # not a kinematics method: it is no trajectory at t = dt .. T dt


@dataclass(frozen=True)
class ScoringConvention:
    """One publication's way from predicted pairs to scores, so that its numbers can be reproduced."""
    name: ConventionName
    source: str
    integration: str  # a kinematics.integrate method, or REFERENCE_INTEGRATION
    horizon_steps: int  # pairs integrated, and true points compared, at most
    window: Window  # the true points behind L2@t: all up to t, the one at t, or those in (t - 1 s, t]
    pred_shift: tuple[int, int, int] = (0, 0, 0)  # index of the predicted point minus the true one's, per horizon
    metrics: tuple[str, ...] = L2_KEYS
    excludes_failures: bool = True  # whether summaries leave failed samples out of the L2 means


CONVENTIONS_BY_NAME: dict[ConventionName, ScoringConvention] = {c.name: c for c in (
    ScoringConvention("stp3", "ST-P3 (Hu et al., ECCV 2022), as the OpenEMMA paper's Table 1 reports L2",
                      "paper", 10, "up-to"),
    ScoringConvention("uniad", "UniAD (Hu et al., CVPR 2023): L2 at the horizon step", "paper", 10, "at"),
    ScoringConvention("lightemma", "LightEMMA (Qiao et al., arXiv 2505.00284; github.com/michigan-traffic-lab/"
                      "LightEMMA, utils.py: integrate_driving_commands, compute_metrics)",
                      "lightemma", 6, "last-second", metrics=L2_KEYS + DISPLACEMENT_KEYS, excludes_failures=False),
    ScoringConvention("openemma-reference", "the original OpenEMMA code (github.com/taco-group/OpenEMMA, "
                      "main.py and utils.py: IntegrateCurvatureForPoints)",
                      REFERENCE_INTEGRATION, 10, "up-to", pred_shift=(1, 0, 0), excludes_failures=False),
)}


def _convention(name) -> ScoringConvention:
    if name not in CONVENTIONS_BY_NAME:
        raise ValueError(f"unknown convention {name!r}; choose one of {ALL_CONVENTIONS}")
    return CONVENTIONS_BY_NAME[name]


def _horizon_l2(pred: np.ndarray, gt: np.ndarray, conv: ScoringConvention, dt_s: float) -> dict:
    """L2@1/2/3 s, avg and failed of aligned point arrays, in `conv`'s windows."""
    out: dict = {}
    for h, shift in zip(HORIZONS_S, conv.pred_shift):
        stop = int(round(h / dt_s))  # number of steps up to and including t = h
        start = {"up-to": 0, "at": stop - 1, "last-second": stop - int(round(1.0 / dt_s))}[conv.window]
        if stop > len(gt) or stop + shift > len(pred):
            out[f"{h:.0f}s"] = math.nan
        else:
            err = np.linalg.norm(pred[start + shift:stop + shift] - gt[start:stop], axis=1)
            out[f"{h:.0f}s"] = float(err.mean())
    out["avg"] = float(np.mean([out[f"{h:.0f}s"] for h in HORIZONS_S]))
    out["failed"] = bool(out["1s"] > FAILURE_THRESHOLD_M)
    return out


def l2_errors(pred_xy, gt_xy, convention: Convention = "stp3", dt_s: float = 0.5) -> dict:
    """{"1s", "2s", "3s", "avg": metres (NaN where not covered), "failed": bool}."""
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown convention {convention!r}; choose one of {CONVENTIONS}")
    pred = np.asarray(pred_xy, dtype=float).reshape(-1, 2)
    gt = np.asarray(gt_xy, dtype=float).reshape(-1, 2)
    return _horizon_l2(pred, gt, CONVENTIONS_BY_NAME[convention], dt_s)


def _cumulative_trapezoid(f: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum((f[1:] + f[:-1]) / 2 * np.diff(t))])


def _openemma_reference_points(speed_mps: np.ndarray, curvature_per_m: np.ndarray, dt_s: float) -> np.ndarray:
    """The original code's integration of N pairs: (N, 2) points, the first at the origin.

    Its speeds are metres per frame, and it integrates them with the cumulative trapezoid over
    np.linspace(0, N, N): N points spanning N frames, so point j lies j * N / (N - 1) frames out,
    where the true point j is j + 1 frames out.
    """
    if speed_mps.size == 0:
        return np.zeros((0, 2))
    m_per_frame = speed_mps * dt_s
    t_frames = np.linspace(0.0, m_per_frame.size, m_per_frame.size)
    heading = _cumulative_trapezoid(curvature_per_m * m_per_frame, t_frames)
    x = _cumulative_trapezoid(m_per_frame * np.cos(heading), t_frames)
    y = _cumulative_trapezoid(m_per_frame * np.sin(heading), t_frames)
    return np.stack([x, y], axis=1)


def score(pairs, gt_future_xy, convention: ConventionName, dt_s: float = 0.5) -> dict:
    """Score predicted (speed m/s, curvature 1/m) pairs against the true future in one convention.

    The trajectory starts at the origin of `gt_future_xy`'s frame heading along +x, and is
    integrated the convention's way from its first `horizon_steps` pairs; true point i is at
    t = (i + 1) * dt_s. Returns the convention's `metrics`: L2s in metres (NaN where either side
    does not reach), "failed"; for "lightemma" also "ade", "fde" (metres) and "miss_2m" (1.0 when
    a step is more than 2 m off, else 0.0; NaN unless both sides reach `horizon_steps`).
    """
    conv = _convention(convention)
    arr = np.asarray(pairs, dtype=float).reshape(-1, 2)[:conv.horizon_steps]
    gt = np.asarray(gt_future_xy, dtype=float).reshape(-1, 2)[:conv.horizon_steps]
    if conv.integration == REFERENCE_INTEGRATION:
        pred = _openemma_reference_points(arr[:, 0], arr[:, 1], dt_s)
    else:
        pred = integrate(arr[:, 0], arr[:, 1], dt_s, method=conv.integration)
    out = _horizon_l2(pred, gt, conv, dt_s)
    if "ade" in conv.metrics:
        n = conv.horizon_steps
        if len(pred) < n or len(gt) < n:
            out.update(ade=math.nan, fde=math.nan, miss_2m=math.nan)
        else:
            err = np.linalg.norm(pred[:n] - gt[:n], axis=1)
            out.update(ade=float(err.mean()), fde=float(err[-1]), miss_2m=float(err.max() > MISS_THRESHOLD_M))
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
    """One row of Table 1 (docs/evaluation.md, 'Definitions')."""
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


@dataclass
class ScoreSummary(SummaryRow):
    """A Table 1 row in any convention, with mean ADE, FDE and miss rate where it defines them (else NaN)."""
    convention: ConventionName
    ade: float = math.nan
    fde: float = math.nan
    miss_rate_2m: float = math.nan


def _aggregate(scores: list[Mapping], conv: ScoringConvention) -> dict:
    """The fields of a summary row: counts, and means of every metric `conv` reports."""
    scored = [s for s in scores if all(finite(s.get(f"{h:.0f}s")) is not None for h in HORIZONS_S)]
    n_failed = sum(bool(s.get("failed")) for s in scored)
    kept = [s for s in scored if not (conv.excludes_failures and s.get("failed"))]

    def mean(key):
        values = [finite(s.get(key)) for s in kept]
        values = [v for v in values if v is not None]
        return float(np.mean(values)) if values else math.nan

    row = dict(convention=conv.name, l2_1s=mean("1s"), l2_2s=mean("2s"), l2_3s=mean("3s"), l2_avg=mean("avg"),
               failure_rate=(n_failed / len(scored)) if scored else math.nan, n_samples=len(scores),
               n_scored=len(scored), n_failed=n_failed, n_unparsed=len(scores) - len(scored))
    if "ade" in conv.metrics:
        row.update(ade=mean("ade"), fde=mean("fde"), miss_rate_2m=mean("miss_2m"))
    return row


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
    return SummaryRow(**_aggregate(rows, _convention(convention)))


def summarize_scores(scores: Iterable[Mapping], convention: ConventionName) -> ScoreSummary:
    """Aggregate per-sample `score` results of one convention (records' `l2_by_convention[name]`).

    `summarize`'s rules: a score that does not reach 3 s (missing, null or NaN) is `n_unparsed`
    and in no mean; of the rest (`n_scored`), `n_failed` have L2@1s > 10 m. stp3 and uniad leave
    the failed ones out of the means. lightemma and openemma-reference do not: LightEMMA's means
    are over every frame it could parse, failures included, and the original OpenEMMA averages
    every frame that gave pairs. ADE, FDE and the miss rate (the fraction of frames with a step
    more than 2 m off) are means over the same frames as the L2s.
    """
    return ScoreSummary(**_aggregate(list(scores), _convention(convention)))
