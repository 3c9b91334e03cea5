"""Runs the inspector has made or opened, keyed so that a revisit shows the last result at once.

A run is a results record (`openemma.evaluation.records`). The key is (sample, backbone, prompt hash,
method, settings): the same inputs give the same cached run. Every run is also kept in a
per-sample history, for the comparison view, and appended to a JSONL file in the user cache so
that runs survive a restart and the recorder can draw from them. Results files a browser tab
opens go into that tab's own store, never the shared one: what one tab uploads cannot show up in
another as its cached run. Run ids are unique across stores.
"""
from __future__ import annotations

import itertools
import json
import threading
from dataclasses import dataclass
from pathlib import Path

from openemma.evaluation.records import dumps, read_jsonl

_run_ids = itertools.count(1)  # shared by every store, so labels never collide


def run_key(record: dict) -> tuple:
    settings = json.dumps(record.get("settings") or {}, sort_keys=True)
    return (record["sample_token"], record["backbone"], record["prompt_hash"], record["method"], settings)


@dataclass
class Run:
    run_id: int
    record: dict
    source: str  # "inspector" or the results file it came from

    @property
    def label(self) -> str:
        r = self.record
        l2 = r.get("l2") or {}
        l2_text = f"L2 {l2['avg']:.2f} m" if isinstance(l2.get("avg"), (int, float)) else r.get("status", "?")
        return f"#{self.run_id} {r['backbone']} · {r['method']} · {r['prompt_hash'][:6]} · {l2_text}"


class RunStore:
    """Thread-safe run cache shared by all sessions."""

    def __init__(self, path: Path | None = None):
        self.path = path
        self._lock = threading.Lock()
        self._by_key: dict[tuple, Run] = {}
        self._history: dict[str, list[Run]] = {}
        if path is not None and path.is_file():
            records, _ = read_jsonl(path)
            for rec in records:
                self._add(rec, "inspector", persist=False)

    def add(self, record: dict, source: str = "inspector", persist: bool = True) -> Run:
        return self._add(record, source, persist)

    def _add(self, record: dict, source: str, persist: bool) -> Run:
        with self._lock:
            run = Run(next(_run_ids), record, source)
            self._by_key[run_key(record)] = run
            self._history.setdefault(record["sample_token"], []).append(run)
            if persist and self.path is not None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                with open(self.path, "a", encoding="utf-8") as fh:
                    fh.write(dumps(record) + "\n")
            return run

    def lookup(self, sample_token: str, backbone: str, prompt_hash: str, method: str, settings: dict) -> Run | None:
        key = (sample_token, backbone, prompt_hash, method, json.dumps(settings or {}, sort_keys=True))
        with self._lock:
            return self._by_key.get(key)

    def history(self, sample_token: str) -> list[Run]:
        with self._lock:
            return list(self._history.get(sample_token, []))
