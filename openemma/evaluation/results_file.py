"""Results folders: `results.jsonl` (one RunRecord a line), `errors.jsonl`, and where a path points.

Both files are append-only: each line is written whole, flushed and synced, so a kill loses at
most the samples in flight; a line cut by a kill is dropped when the file is reopened.
"""
from __future__ import annotations

import os
import threading
from pathlib import Path

from openemma.evaluation.records import Experiment, RecordError, RunKey, RunRecord, dumps, parse_jsonl, read_jsonl

RESULTS = "results.jsonl"
ERRORS = "errors.jsonl"


def results_path(path) -> Path:
    """The results.jsonl a user means by `path` (the file, or the folder holding it); FileNotFoundError if none."""
    p = Path(path).expanduser()
    if p.is_dir():
        p = p / RESULTS
    if not p.is_file():
        raise FileNotFoundError(f"no results file at {p}")
    return p


def read_records(path) -> tuple[list[RunRecord], int]:
    """The run records of a results file and the number of lines that are not one."""
    return _run_records(*read_jsonl(path))


def parse_records(text: str) -> tuple[list[RunRecord], int]:
    """The run records of a results file's text (an upload) and the number of lines that are not one;
    ValueError when no line is one."""
    records, bad = _run_records(*parse_jsonl(text.splitlines()))
    if bad and not records:
        raise ValueError(f"not a results.jsonl file: none of its {bad:,} lines is a run record")
    return records, bad


def _run_records(objects: list[dict], bad: int) -> tuple[list[RunRecord], int]:
    records = []
    for obj in objects:
        try:
            records.append(RunRecord.from_json(obj))
        except (RecordError, TypeError):
            bad += 1
    return records, bad


class ResultsFile:
    """Append-only, resumable per-sample JSON lines (results.jsonl, errors.jsonl); thread-safe `write`."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._drop_partial_tail()
        lines, self.n_bad_lines = read_jsonl(self.path) if self.path.exists() else ([], 0)
        self.records: list = []
        for line in lines:
            try:
                self.records.append(self.parse(line))
            except RecordError:
                self.n_bad_lines += 1
        self._done = {self.key(r) for r in self.records}
        self._lock = threading.Lock()
        self._fh = open(self.path, "a", encoding="utf-8")

    def _drop_partial_tail(self) -> None:
        """A kill during a write leaves a line without its newline: cut it so appends stay whole lines."""
        if not self.path.exists() or self.path.stat().st_size == 0:
            return
        with open(self.path, "rb+") as fh:
            data = fh.read()
            if data.endswith(b"\n"):
                return
            fh.truncate(data.rfind(b"\n") + 1)

    @staticmethod
    def parse(line: dict):
        """The record of a line (a RunRecord here; an error line stays a dict in ErrorsFile)."""
        return RunRecord.from_json(line)

    @staticmethod
    def key(record) -> RunKey:
        return record.key

    def done(self, key: RunKey) -> bool:
        return key in self._done

    def write(self, record) -> None:
        line = dumps(record) + "\n"
        with self._lock:
            self._fh.write(line)
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self.records.append(record)
            self._done.add(self.key(record))

    def close(self) -> None:
        self._fh.close()


class ErrorsFile(ResultsFile):
    """errors.jsonl: one line per sample whose planning raised (its experiment, the sample, the error)."""

    @staticmethod
    def parse(line: dict) -> dict:
        Experiment.of_json(line)
        if not isinstance(line.get("sample_token"), str) or not isinstance(line.get("error"), str):
            raise RecordError("not an error line: it needs sample_token and error")
        return line

    @staticmethod
    def key(line: dict) -> RunKey:
        return RunKey(line["sample_token"], Experiment.of_json(line))
