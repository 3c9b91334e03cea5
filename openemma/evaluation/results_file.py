"""Results folders: `results.jsonl` (one RunRecord a line), `errors.jsonl`, and where a path points.

Both files are append-only: each line is written whole, flushed and synced, so a kill loses at
most the samples in flight; a line cut by a kill is dropped when the file is reopened.

Results files come from other people (uploads, shared folders), so reading one is bounded: only a
regular file is opened (never a FIFO or a device, and without blocking), it has a size cap, lines
are parsed one at a time with a cap each, and a line too long, not JSON or nested deeper than
MAX_DEPTH is counted as a line that is not a record.
"""
from __future__ import annotations

import errno
import io
import json
import os
import stat
import threading
from pathlib import Path
from typing import BinaryIO, Iterable, Iterator

from openemma.evaluation.records import Experiment, RecordError, RunKey, RunRecord, dumps

RESULTS = "results.jsonl"
ERRORS = "errors.jsonl"
MAX_FILE_BYTES = 1_000_000_000  # a results file read from disk: about 100,000 samples at 10 kB a line
MAX_UPLOAD_BYTES = 64_000_000  # a results file uploaded from a browser: a whole nuScenes val run (6,019 samples)
MAX_LINE_BYTES = 1_000_000  # one record: about 10 kB; the longest of LightEMMA's 3,908 gpt-4o frames is 28 kB
MAX_DEPTH = 32  # nesting of lists and objects in one line; a record nests 4 deep


class FileRefused(ValueError):
    """A path that is not a regular file (inside the folder it was offered from), or one over its size cap."""

    def __init__(self, path, reason: str):
        super().__init__(f"{path} {reason}")
        self.reason = reason


def size_text(n_bytes: int) -> str:
    """A size as people read it (MB are 10^6 bytes, as browsers and file managers show them)."""
    return f"{n_bytes / 1e6:,.1f} MB" if n_bytes >= 100_000 else f"{n_bytes:,} bytes"


def open_regular(path, max_bytes: int, inside=None) -> BinaryIO:
    """`path` opened for binary reading if it is a regular file of at most `max_bytes` that resolves inside
    the folder `inside` (when given); FileRefused otherwise. A FIFO or a device is never read (opened
    without blocking, checked with fstat), and a link swapped in after the check is refused, not followed."""
    try:
        real = Path(path).expanduser().resolve()
    except RuntimeError:  # Python 3.11's answer to a loop of links
        raise FileRefused(path, "is a loop of links; it was not read") from None
    if inside is not None and not real.is_relative_to(Path(inside).expanduser().resolve()):
        raise FileRefused(path, f"leads outside {inside} (a link): only files inside the folder are read")
    try:
        fd = os.open(real, os.O_RDONLY | os.O_NONBLOCK | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise FileRefused(path, "became a link while it was opened; it was not read") from None
        raise
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise FileRefused(path, "is not a regular file (a device, a pipe or a folder); it was not read")
        if info.st_size > max_bytes:
            raise FileRefused(path, f"is {size_text(info.st_size)}; files of at most {size_text(max_bytes)} "
                              "are read")
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def read_bounded(path, max_bytes: int, inside=None) -> bytes:
    """The bytes of a regular file (see open_regular); FileRefused when it has grown past `max_bytes`."""
    with open_regular(path, max_bytes, inside) as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise FileRefused(path, f"grew past {size_text(max_bytes)} while it was read")
    return data


def results_path(path) -> Path:
    """The results.jsonl a user means by `path` (the file, or the folder holding it), links resolved;
    FileNotFoundError if none. In a folder, a results.jsonl linking outside it is refused (FileRefused):
    a folder's contents may come from someone else, a file named on the command line is the user's choice."""
    p = Path(path).expanduser()
    folder = p if p.is_dir() else None
    if folder is not None:
        p = p / RESULTS
    if not p.exists():
        raise FileNotFoundError(f"no results file at {p}")
    real = p.resolve()
    if folder is not None and not real.is_relative_to(folder.resolve()):
        raise FileRefused(p, f"links outside {folder}; name the file itself to read it")
    if not real.is_file():
        raise FileRefused(p, "is not a regular file (a device, a pipe or a folder); it was not read")
    return real


def read_records(path, max_bytes: int = MAX_FILE_BYTES, inside=None) -> tuple[list[RunRecord], int]:
    """The run records of a results file and the number of lines that are not one (see open_regular)."""
    with open_regular(path, max_bytes, inside) as fh:
        return _run_records(json_lines(fh, max_bytes))


def parse_records(content: bytes | str, name: str = "the file") -> tuple[list[RunRecord], int]:
    """The run records of a results file's content (an upload), parsed line by line, and the number of
    lines that are not one; ValueError naming `name` when no line is one."""
    data = content.encode("utf-8") if isinstance(content, str) else content
    records, bad = _run_records(json_lines(io.BytesIO(data), len(data)))
    if bad and not records:
        lines = "its one line is not" if bad == 1 else f"none of its {bad:,} lines is"
        raise ValueError(f"{name} is not a results.jsonl file: {lines} a run record")
    return records, bad


def json_lines(fh: BinaryIO, max_bytes: int) -> Iterator[dict | None]:
    """The JSON object of each non-empty line of at most the first `max_bytes` of `fh`, None for a line
    that is not one: longer than MAX_LINE_BYTES (skipped unparsed), not UTF-8 JSON, not an object, or
    nested deeper than MAX_DEPTH (which would exhaust the stack of whoever walks it later)."""
    budget = max_bytes
    while budget > 0:
        line = fh.readline(min(MAX_LINE_BYTES + 1, budget))
        if not line:
            return
        budget -= len(line)
        if len(line) > MAX_LINE_BYTES:
            while budget > 0 and not line.endswith(b"\n"):  # the rest of the long line, a chunk at a time
                line = fh.readline(min(MAX_LINE_BYTES, budget))
                if not line:
                    break
                budget -= len(line)
            yield None
            continue
        line = line.strip()
        if not line:
            continue
        try:
            value = json.loads(line)
        except (ValueError, RecursionError):  # ValueError: not JSON or not UTF-8
            yield None
            continue
        yield value if isinstance(value, dict) and not nested_deeper_than(value, MAX_DEPTH) else None


def nested_deeper_than(value: dict | list, limit: int) -> bool:
    """Whether lists and objects nest more than `limit` levels in `value` (itself level 1); walked with
    a stack of our own, so any depth is measured."""
    stack = [(value, 1)]
    while stack:
        container, depth = stack.pop()
        if depth > limit:
            return True
        for child in container.values() if type(container) is dict else container:
            if type(child) in (dict, list):
                stack.append((child, depth + 1))
    return False


def _run_records(objects: Iterable[dict | None]) -> tuple[list[RunRecord], int]:
    records, bad = [], 0
    for obj in objects:
        try:
            if obj is None:
                raise RecordError("not a JSON object")
            records.append(RunRecord.from_json(obj))
        except (ValueError, TypeError, AttributeError, RecursionError):  # ValueError: RecordError
            bad += 1
    return records, bad


class ResultsFile:
    """Append-only, resumable per-sample JSON lines (results.jsonl, errors.jsonl); thread-safe `write`."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._drop_partial_tail()
        self._read()
        self._fh = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 - held for appends, closed by close()

    def _read(self) -> None:
        """The file's records as they are (a line that is not a record counted in `n_bad_lines`)."""
        self.records: list = []
        self.n_bad_lines = 0
        if self.path.exists():
            with open_regular(self.path, MAX_FILE_BYTES) as fh:
                for line in json_lines(fh, MAX_FILE_BYTES):
                    try:
                        if line is None:
                            raise RecordError("not a JSON object")
                        self.records.append(self.parse(line))
                    except (ValueError, TypeError, AttributeError, RecursionError):
                        self.n_bad_lines += 1
        self._latest = {self.key(r): r for r in self.records}
        self._done = set(self._latest)
        self._lock = threading.Lock()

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

    def latest(self, key: RunKey):
        """The last record written of `key` (None: none yet)."""
        with self._lock:
            return self._latest.get(key)

    def write(self, record, line: str | None = None, sync: bool = True) -> None:
        """Append `record` (`line`: its `dumps`, when the caller made it already). With `sync`, the line is on
        disk when this returns, so a killed evaluation resumes after it; an import, which is simply run again,
        passes sync=False and is synced once at `close`."""
        line = (line if line is not None else dumps(record)) + "\n"
        with self._lock:
            self._fh.write(line)
            if sync:
                self._fh.flush()
                os.fsync(self._fh.fileno())
            self.records.append(record)
            key = self.key(record)
            self._done.add(key)
            self._latest[key] = record

    def close(self) -> None:
        with self._lock:
            if self._fh.closed:
                return
            self._fh.flush()
            os.fsync(self._fh.fileno())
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
