"""NAVSIM's PDM terms of planned samples (the record's `pdm` field) and their table columns.

A record's `pdm` is `openemma.pdm.PdmScores.to_json()`: each term's value or why it is absent, PDMS,
EPDMS, the terms EPDMS was taken without, and the terms the human filter set to 1. A table's mean of a
term is over the records that have a value for it, and says over how many; a term no record has is "–"
(never 0): a record written before the PDM terms (no `pdm`), a plan short of NAVSIM's 4 s horizon, a
dataroot without the map expansion, an EC with no plan of the same run at the keyframe before.
"""
from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Sequence

from openemma.data import Dataset
from openemma.data.maps import MapLayer
from openemma.data.pdm_inputs import pdm_scores_many, plan_states
from openemma.metrics import finite

SHOWN_TERMS = ("NC", "DAC", "DDC", "TTC", "EP", "LK", "HC", "EC")  # TLC: never computable on nuScenes
SCORES = ("pdms", "epdms")


def keyframe_before(ds: Dataset, sample_token: str) -> str | None:
    """The token of the keyframe before this one in its scene (None at the scene's first)."""
    tokens = ds.sample_tokens(ds.scene_of(sample_token))
    i = tokens.index(sample_token)
    return tokens[i - 1] if i > 0 else None


def record_pdm(ds: Dataset, sample_tokens: Sequence[str], pairs: Sequence, maps: MapLayer | None,
               previous_record: Callable[[str], object | None] | None = None) -> list[dict]:
    """The `pdm` fields of one run's plans ((speed, curvature) pairs) on these keyframes, scored in one pass
    against the dataset's logged trajectories. EC takes the same run's plan at the keyframe before: the
    group's request before where it is that keyframe, else `previous_record(token)`'s pairs (the run's
    stored record of that keyframe, None where it planned none: EC absent, and why)."""
    previous = []
    for r, token in enumerate(sample_tokens):
        before = keyframe_before(ds, token)
        record = None
        if before is not None and previous_record is not None and (r == 0 or sample_tokens[r - 1] != before):
            record = previous_record(before)
        previous.append(plan_states(ds, before, record.pairs) if record is not None and record.pairs else None)
    scores = pdm_scores_many(ds, [(token, p, None) for token, p in zip(sample_tokens, pairs)], maps,
                             previous=previous)
    return [s.to_json() for s in scores]


def term_value(record, name: str) -> float | None:
    """A record's value of a PDM term (or of "pdms", "epdms"), None where it has none."""
    pdm = record.pdm or {}
    if name in SCORES:
        return finite(pdm.get(name))
    return finite(((pdm.get("terms") or {}).get(name) or {}).get("value"))


def _mean(values: list[float]) -> float | None:
    return sum(values) / len(values) if values else None


def pdm_columns(records) -> dict:
    """A table row's PDM columns: PDMS, EPDMS and each term's mean (None where no record has one) with the
    records it is over (`n_pdms`, `n_pdm_NC`, ...), the records scored at all (`n_pdm_scored`), and the
    human filter's work: the records it changed and how often it set each term to 1."""
    records = list(records)
    out: dict = {}
    for name in SCORES:
        values = [v for v in (term_value(r, name) for r in records) if v is not None]
        out[name], out[f"n_{name}"] = _mean(values), len(values)
    for name in SHOWN_TERMS:
        values = [v for v in (term_value(r, name) for r in records) if v is not None]
        out[f"pdm_{name}"], out[f"n_pdm_{name}"] = _mean(values), len(values)
    filtered = [list((r.pdm or {}).get("human_filtered") or ()) for r in records]
    out["n_pdm_scored"] = sum(1 for r in records if r.pdm)
    out["n_pdm_human_filtered"] = sum(1 for f in filtered if f)
    out["pdm_human_filtered_terms"] = dict(sorted(Counter(t for f in filtered for t in f).items()))
    return out


def mean_cell(value, n: int | None = None) -> str:
    """"0.912 (40)": a mean and the records it is over; "–" where there is none."""
    v = finite(value)
    if v is None:
        return "–"
    return f"{v:.3f}" + (f" ({n})" if n is not None else "")


def gain_cell(value, n: int | None = None, unit: str = "") -> str:
    """"+0.041 (40)": a signed gain over the baseline and the frames it is over; "–" where there is none."""
    v = finite(value)
    if v is None:
        return "–"
    return f"{round(v, 3) + 0.0:+.3f}{unit}" + (f" ({n})" if n is not None else "")  # + 0.0: no "-0.000"


def filter_text(columns: dict) -> str:
    """What the human filter changed: "3 records (DAC 2, HC 1)", or "none"."""
    n = columns.get("n_pdm_human_filtered") or 0
    if not n:
        return "none"
    terms = ", ".join(f"{k} {v}" for k, v in (columns.get("pdm_human_filtered_terms") or {}).items())
    return f"{n} record{'s' * (n != 1)} ({terms})"
