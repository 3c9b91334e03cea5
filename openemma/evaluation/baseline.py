"""The ego-status baseline of every table: each frame's last history pair (speed, curvature) held.

Open-loop L2 on nuScenes no longer ranks planners: an ego-status model wins it (AD-MLP; "Is Ego
Status All You Need?"), and on LightEMMA's published runs holding the last speed and curvature ties
GPT-4o. So `openemma-eval` and `compare` print this plan's row on the same frames, and each run's gain
over it in L2 and PDMS (docs/evaluation.md, "The ego-status baseline").

Its plans are made from the records' own histories; where a dataset is at hand (`openemma-eval`, or
`compare --dataroot`) they get NAVSIM's PDM terms too, else those are "–".
"""
from __future__ import annotations

import logging
from collections.abc import Iterable, Sequence

from openemma.data import Dataset, DatasetError
from openemma.data.maps import MapLayer
from openemma.evaluation.pdm_columns import record_pdm, term_value
from openemma.evaluation.records import RunRecord
from openemma.metrics import ALL_CONVENTIONS, CONVENTIONS_BY_NAME, ConventionName, finite, score

log = logging.getLogger(__name__)

KINEMATIC_NAME = "kinematic baseline (last history pair held)"
BASELINE_BACKBONE = "baseline"
N_HELD = 10  # pairs held: the longest convention's horizon and NAVSIM's 4 s
PDM_GROUP = 64  # baseline plans scored together


def held_pairs(record: RunRecord, n_steps: int = N_HELD) -> list[list[float]]:
    """The frame's last history pair repeated `n_steps` times ([] without a history)."""
    if not record.past_speed_mps or not record.past_curvature_per_m:
        return []
    return [[record.past_speed_mps[-1], record.past_curvature_per_m[-1]]] * n_steps


def frame_score(record: RunRecord, convention: ConventionName) -> dict:
    """The frame's `metrics.score` in a convention: as stored, or from its pairs."""
    return record.l2_by_convention.get(convention) or score(record.pairs, record.gt_future_xy, convention)


def kinematic_score(record: RunRecord, convention: ConventionName) -> dict:
    """The frame scored as if the car held its last history pair over the convention's horizon ({} without one)."""
    held = held_pairs(record, CONVENTIONS_BY_NAME[convention].horizon_steps)
    return score(held, record.gt_future_xy, convention) if held else {}


def frame_l2(scores: dict, convention: ConventionName) -> float | None:
    """A frame's L2 avg where the convention's means count it (not a failure it leaves out), else None."""
    if scores.get("failed") and CONVENTIONS_BY_NAME[convention].excludes_failures:
        return None
    return finite(scores.get("avg"))


def _in_dataset(ds: Dataset, record: RunRecord) -> bool:
    try:
        return ds.scene_of(record.sample_token) == record.scene_name
    except DatasetError:
        return False


def baseline_records(records: Iterable[RunRecord], ds: Dataset | None = None, maps: MapLayer | None = None
                     ) -> list[RunRecord]:
    """The baseline's record of every frame of `records` (from the first record of each), with every
    convention's score; with `ds` and `maps`, the PDM terms of the frames that are in `ds` (EC against the
    baseline's plan at the keyframe before, where that frame is among them)."""
    first: dict[str, RunRecord] = {}
    for r in records:
        first.setdefault(r.sample_token, r)
    out = []
    for r in first.values():
        pairs = held_pairs(r)
        out.append(RunRecord(
            r.sample_token, r.scene_name, BASELINE_BACKBONE, KINEMATIC_NAME, "", {},
            status="complete" if pairs else "none", pairs=pairs, gt_future_xy=r.gt_future_xy, past_xy=r.past_xy,
            past_speed_mps=r.past_speed_mps, past_curvature_per_m=r.past_curvature_per_m, n_future=N_HELD,
            l2_by_convention={c: kinematic_score(r, c) for c in ALL_CONVENTIONS}, extra=dict(
                {k: r.extra[k] for k in ("frame_index",) if k in r.extra})))
    if ds is not None and maps is not None:
        _score_pdm(ds, maps, out)
    return out


def _score_pdm(ds: Dataset, maps: MapLayer, baseline: list[RunRecord]) -> None:
    """Fill the `pdm` of the baseline records whose frames are in `ds`, scene by scene in time order."""
    present = [r for r in baseline if r.pairs and _in_dataset(ds, r)]
    if len(present) < sum(1 for r in baseline if r.pairs):
        log.info("%d frames are not in the dataset: their baseline has no PDM terms",
                 sum(1 for r in baseline if r.pairs) - len(present))
    order: dict[str, int] = {}
    for r in present:
        order.setdefault(r.scene_name, len(order))
    present.sort(key=lambda r: (order[r.scene_name], ds.sample_tokens(r.scene_name).index(r.sample_token)))
    by_token = {r.sample_token: r for r in present}
    for g in range(0, len(present), PDM_GROUP):
        group = present[g:g + PDM_GROUP]
        fields = record_pdm(ds, [r.sample_token for r in group], [r.pairs for r in group], maps, by_token.get)
        for r, f in zip(group, fields):
            r.pdm = f


def gains(model: Sequence[RunRecord], baseline: Sequence[RunRecord], convention: ConventionName) -> dict:
    """A run's gain over the baseline on the frames both score: in L2 avg (the baseline's minus the run's,
    metres: positive is better) and in PDMS (the run's minus the baseline's), each with its frame count."""
    base = {r.sample_token: r for r in baseline}
    l2, pdms = [], []
    for r in model:
        b = base.get(r.sample_token)
        if b is None:
            continue
        mine, theirs = frame_l2(frame_score(r, convention), convention), frame_l2(frame_score(b, convention),
                                                                                    convention)
        if mine is not None and theirs is not None:
            l2.append(theirs - mine)
        mine, theirs = term_value(r, "pdms"), term_value(b, "pdms")
        if mine is not None and theirs is not None:
            pdms.append(mine - theirs)
    return {"l2_avg_gain_m": sum(l2) / len(l2) if l2 else None, "n_l2_gain": len(l2),
            "pdms_gain": sum(pdms) / len(pdms) if pdms else None, "n_pdms_gain": len(pdms)}
