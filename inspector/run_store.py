"""Runs the inspector has made or opened, keyed so that a revisit shows the last result at once.

A run is a results record (`openemma.evaluation.records`). The key is (sample, backbone, prompt hash,
method, settings): the same inputs give the same cached run. Every run is also kept in a
per-sample history, for the comparison view, and appended to a JSONL file in the user cache so
that runs survive a restart and the recorder can draw from them. Results files a browser tab
opens go into that tab's own store, never the shared one: what one tab uploads cannot show up in
another as its cached run. Records on samples the opened dataset does not hold (imported runs of
another split) go into stores of their own, shown in the Imported runs tab. Run ids are unique
across stores.
"""
from __future__ import annotations

import itertools
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from openemma.evaluation.records import RunKey, RunRecord, dumps
from openemma.evaluation.results_file import read_records
from openemma.metrics import format_m
from openemma.render.composition import CONVENTION_NAMES, record_scores

_run_ids = itertools.count(1)  # shared by every store, so labels never collide
BESIDE_OWN = ("stp3", "uniad")  # the conventions shown after a run's own: every record has them stored
DEFAULT_CONVENTION = "stp3"  # the paper's: a label names any other


def conventions_first(own: str) -> tuple[str, ...]:
    """`own` first, then stp3 and uniad: the rows of a run's (or a scene's) scores."""
    return (own,) + tuple(c for c in BESIDE_OWN if c != own)


def run_conventions(record: RunRecord) -> tuple[str, ...]:
    """The conventions a run is shown in: its method's own (`record.convention`) first."""
    return conventions_first(record.convention)


def convention_name(convention: str) -> str:
    """'LightEMMA' for "lightemma": how tables and labels name a convention."""
    return CONVENTION_NAMES.get(convention, convention)


def run_scores(record: RunRecord, convention: str | None = None) -> dict:
    """A run's scores in `convention`, by default its method's own (composition.record_scores)."""
    return record_scores(record, convention)


def parse_text(record: RunRecord) -> str:
    """What the parser made of the answer, counted against the pairs the run's method asked for
    ('parsed: 6 of 6 pairs' for a lightemma run, 10 for openemma)."""
    got, asked = len(record.pairs), record.n_future
    return {"complete": f"parsed: {got} of {asked} pairs", "partial": f"partial answer: {got} of {asked} pairs",
            "none": "no answer found", "invalid": "invalid values"}.get(record.status, str(record.status))


def l2_avg_text(record: RunRecord) -> str | None:
    """'L2 1.23 m' (stp3) or 'L2 1.23 m (LightEMMA)': the run's L2 avg in its own convention; None unscored."""
    avg = format_m(run_scores(record).get("avg"))
    if avg == "–":
        return None
    return f"L2 {avg} m" + ("" if record.convention == DEFAULT_CONVENTION else f" ({convention_name(record.convention)})")


@dataclass
class Run:
    run_id: int
    record: RunRecord
    source: str  # "inspector" or the results file it came from

    @property
    def label(self) -> str:
        """The label of a run no variant names (one from a results file): named by its experiment."""
        r = self.record
        return self.label_as(f"{r.backbone} · {r.method} · {r.prompt_hash[:6]}")

    def label_as(self, variant_name: str) -> str:
        """'#id <variant> · HH:MM · L2 x.xx m' (in the run's own convention, l2_avg_text); the id keeps two
        runs of one variant apart."""
        r = self.record
        made = time.strftime("%H:%M", time.localtime(r.created_unix)) if r.created_unix > 0 else ""
        return " · ".join(p for p in (f"#{self.run_id} {variant_name}", made, l2_avg_text(r) or r.status) if p)


@dataclass
class OpenedResults:
    """What one results file added: runs on samples of the opened dataset, runs on samples it does not
    hold (shown in the Imported runs tab), and its lines that are not a run record."""
    name: str
    runs: list[Run]
    imported: list[Run]
    n_not_records: int


class RunStore:
    """Thread-safe run cache, by RunKey, with each sample's history."""

    def __init__(self, path: Path | None = None):
        self.path = path
        self._lock = threading.Lock()
        self._by_key: dict[RunKey, Run] = {}
        self._history: dict[str, list[Run]] = {}
        if path is not None and path.is_file():
            for rec in read_records(path)[0]:
                self._add(rec, "inspector", persist=False)

    def add(self, record: RunRecord, source: str = "inspector", persist: bool = True) -> Run:
        return self._add(record, source, persist)

    def _add(self, record: RunRecord, source: str, persist: bool) -> Run:
        with self._lock:
            run = Run(next(_run_ids), record, source)
            self._by_key[record.key] = run
            self._history.setdefault(record.sample_token, []).append(run)
            if persist and self.path is not None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                with open(self.path, "a", encoding="utf-8") as fh:
                    fh.write(dumps(record) + "\n")
            return run

    def lookup(self, key: RunKey) -> Run | None:
        with self._lock:
            return self._by_key.get(key)

    def history(self, sample_token: str) -> list[Run]:
        with self._lock:
            return list(self._history.get(sample_token, []))

    def runs(self) -> list[Run]:
        """The latest run of every key."""
        with self._lock:
            return list(self._by_key.values())
