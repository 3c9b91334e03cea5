"""Batch evaluation: the planner over many samples, one results line per sample as soon as it is planned.

Running again skips every sample already in the results file for the same experiment (backbone,
method, prompt hash, settings), so one output folder can hold several backbones or settings side
by side. A sample whose planning raised (server down, a deadline passed) gets a line in
`errors.jsonl` instead: it is counted and listed in the summary, and retried by the next run,
whose results line then supersedes the error.

`ServerPool` spreads the samples over several servers of one model (one vLLM server per GPU node,
or a deployment behind each URL): each sample goes whole to one server, and a server that fails a
sample hands it to the next.

One run at a time writes a results folder (`folder_lock`): a second one on the same folder is refused,
naming the first, or waits for it. A write that fails (a full disk, a quota) stops the run with a
`WriteFailed` naming the folder; no line is written after it, so the next run resumes from whole lines.
"""
from __future__ import annotations

import contextlib
import json
import os
import sys
import threading
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterator, Sequence

from filelock import FileLock, Timeout

from openemma.backbones import BackboneError, Cancelled
from openemma.evaluation.records import Experiment, RunKey, RunRecord
from openemma.evaluation.results_file import ErrorsFile, ResultsFile
from openemma.evaluation.terminal import terminal_text

LOCK = ".openemma-eval.lock"  # held (flock) by the run writing the folder; the OS frees it when that run dies
OWNER = ".openemma-eval.owner"  # who holds it: {"pid", "command", "started_unix"}, written once it is held
MAX_OWNER_BYTES = 4096


class FolderBusy(RuntimeError):
    """Another run holds the results folder's lock."""


class WriteFailed(RuntimeError):
    """A results folder that could not be written (a full disk, a quota, a read-only mount)."""

    def __init__(self, folder: Path, exc: OSError):
        super().__init__(f"cannot write to {folder}: {exc.strerror or exc}; every line written before is kept, "
                         f"and the same command resumes there once it can write")


def _owner(folder: Path) -> str:
    """Who holds the folder's lock, as people read it (the owner file is untrusted: bounded, escaped)."""
    try:
        with open(folder / OWNER, "rb") as fh:
            owner = json.loads(fh.read(MAX_OWNER_BYTES))
        pid, command = int(owner["pid"]), str(owner["command"])
    except (OSError, ValueError, TypeError, KeyError):
        return "another run (it has not said which yet)"
    command = terminal_text(command, keep_newlines=False)
    return f"another run (pid {pid}: {command[:300] + ('...' if len(command) > 300 else '')})"


@contextlib.contextmanager
def folder_lock(folder: Path, wait: bool = False, say: Callable[[str], None] = print) -> Iterator[None]:
    """Hold `folder`'s lock while writing it: FolderBusy naming the holder when another run has it, or with
    `wait`, `say` who it is and wait until it is done (two runs would each plan and write every sample)."""
    folder = Path(folder)
    lock = FileLock(str(folder / LOCK))
    try:
        folder.mkdir(parents=True, exist_ok=True)
        try:
            lock.acquire(timeout=0)
        except Timeout:
            holder = _owner(folder)
            if not wait:
                raise FolderBusy(f"{folder} is being written by {holder}; wait for it to end, or pass --wait "
                                 f"to start once it has") from None
            say(f"waiting for {holder} to finish with {folder}")
            lock.acquire()
        (folder / OWNER).write_text(json.dumps({"pid": os.getpid(), "command": " ".join(sys.argv),
                                                "started_unix": time.time()}) + "\n")
    except OSError as exc:  # a full disk, a read-only or missing parent: one line, not a traceback
        lock.release()
        raise WriteFailed(folder, exc) from None
    try:
        yield
    finally:
        lock.release()


@dataclass
class RunTotals:
    """Counts and timings of one `run_samples` call (printed at the end of an evaluation)."""
    n_eligible: int = 0
    n_skipped_done: int = 0
    n_planned: int = 0
    n_errors: int = 0
    stage_seconds: dict = field(default_factory=lambda: defaultdict(float))
    completion_tokens: int = 0
    generate_seconds: float = 0.0
    wall_seconds: float = 0.0
    errors: list[str] = field(default_factory=list)

    def text(self) -> str:
        """The run's counts and times as one line, for people."""
        stage = ", ".join(f"{k} {v:.1f} s" for k, v in self.stage_seconds.items()) or "–"
        return (f"planned {self.n_planned}, already done {self.n_skipped_done}, errors {self.n_errors}, "
                f"in {self.wall_seconds:.1f} s; time per stage (summed): {stage}; "
                f"{tokens_text(self.completion_tokens, self.generate_seconds)}")


def tokens_text(n_tokens: int, seconds: float) -> str:
    """How much the model wrote, for people (the kinematic baseline writes no tokens: no rate, no NaN)."""
    if n_tokens == 0 or seconds <= 0:
        return "no tokens generated (this backbone reports none)"
    return f"{n_tokens} tokens generated ({n_tokens / seconds:.1f} tokens/s)"


def _account(totals: RunTotals, record: RunRecord, lock: threading.Lock) -> None:
    with lock:
        totals.n_planned += 1
        for name, st in record.stages.items():
            totals.stage_seconds[name] += st.seconds or 0.0
            if st.completion_tokens:
                totals.completion_tokens += int(st.completion_tokens)
                totals.generate_seconds += st.seconds or 0.0


class DeadlineExceeded(RuntimeError):
    """Planning that took longer than its deadline (the sample is recorded as an error; the run goes on)."""


DEADLINE_POLL_S = 0.1  # how often a deadline's watcher looks at the caller's own cancel event


def plan_within(planner, items: list, deadline_s: float | None, cancel: threading.Event | None = None,
                on_stage: Callable | None = None) -> list:
    """`planner.plan_batch(items, cancel, on_stage)`, cancelled after `deadline_s` seconds (None: no deadline)
    with DeadlineExceeded, so that a hanging server costs a sample at most that long whatever the request
    timeout and retries. A set `cancel` raises Cancelled, deadline or not."""
    if deadline_s is None:
        return planner.plan_batch(items, cancel, on_stage)
    stop, finished = threading.Event(), threading.Event()
    timer = threading.Timer(deadline_s, stop.set)
    timer.daemon = True
    timer.start()
    if cancel is not None:  # the planner watches one event: the deadline's, which the caller's cancel sets too
        def relay() -> None:
            while not finished.wait(DEADLINE_POLL_S):
                if cancel.is_set():
                    stop.set()
                    return
        threading.Thread(target=relay, daemon=True, name="deadline-cancel").start()
    try:
        return planner.plan_batch(items, cancel=stop, on_stage=on_stage)
    except Cancelled:
        if cancel is not None and cancel.is_set():
            raise
        raise DeadlineExceeded(f"no plan within the sample deadline of {deadline_s:g} s "
                               f"(all stages and retries)") from None
    finally:
        finished.set()
        timer.cancel()


Group = list[tuple[str, str]]  # (scene_name, sample_token) of the samples planned together


class ServerPool:
    """Several servers of one model, `per_server` samples at a time on each (so `concurrency` in all).

    A sample goes whole (every stage, so its keyframe's image and system text stay in one server's prefix
    cache) to the server with the most free places, servers whose last sample failed last. When its server
    fails it (a BackboneError: refused, unreachable, HTTP 5xx after the retries, timed out) the sample is
    planned again on a server that has not failed it, and is an error only once every server has; a missed
    sample deadline is not retried elsewhere. Records name the server that planned them (`server`) unless
    `label_records` is off (the Ray engine's actors, whose records must equal the local engine's).
    """

    def __init__(self, names: Sequence[str], per_server: int, label_records: bool = True):
        self.names = list(names)
        self.per_server = max(1, int(per_server))
        self.label_records = label_records
        self._busy = [0] * len(self.names)
        self._failed_last = [False] * len(self.names)
        self._changed = threading.Condition()

    @property
    def concurrency(self) -> int:
        return self.per_server * len(self.names)

    def _take(self, exclude: set[int]) -> int:
        with self._changed:
            while True:
                free = [i for i in range(len(self.names)) if i not in exclude and self._busy[i] < self.per_server]
                if free:
                    i = min(free, key=lambda i: (self._failed_last[i], self._busy[i]))
                    self._busy[i] += 1
                    return i
                self._changed.wait()

    def _give_back(self, i: int, ok: bool) -> None:
        with self._changed:
            self._busy[i] -= 1
            self._failed_last[i] = not ok
            self._changed.notify_all()

    def spread(self, plan_on: Callable[[int, Group], list[RunRecord]]) -> Callable[[Group], list[RunRecord]]:
        """A `plan_group` for `run_samples` that plans each group with `plan_on(server index, group)`."""
        def plan_group(group: Group) -> list[RunRecord]:
            failed: dict[int, BackboneError] = {}
            while True:
                i = self._take(set(failed))
                try:
                    records = plan_on(i, group)
                except BackboneError as exc:
                    self._give_back(i, ok=False)
                    failed[i] = exc
                    if len(failed) == len(self.names):
                        if len(failed) == 1:
                            raise
                        raise BackboneError("every server failed this sample: " + "; ".join(
                            f"{self.names[j]}: {e}" for j, e in failed.items())) from exc
                    continue
                except BaseException:
                    self._give_back(i, ok=False)
                    raise
                self._give_back(i, ok=True)
                for record in records if self.label_records else ():
                    record.extra["server"] = self.names[i]
                return records
        return plan_group


def run_samples(samples: list[tuple[str, str]], plan_group: Callable[[list[tuple[str, str]]], list[RunRecord]],
                results: ResultsFile, experiment: Experiment, concurrency: int = 1, group_size: int = 1,
                progress: bool = True, max_consecutive_errors: int = 10,
                on_record: Callable[[RunRecord], None] | None = None, by_scene: bool = False,
                errors: ErrorsFile | None = None, stop: threading.Event | None = None) -> RunTotals:
    """Plan every sample not yet in `results`; write each record as soon as its group is done.

    `plan_group([(scene_name, sample_token), ...])` returns one results record per sample, in order:
    groups of `group_size` samples let a local model batch across samples, `concurrency` workers
    keep an API server busy; `by_scene` makes each scene one group, in time order (for the intent
    carried from keyframe to keyframe). An exception in a group is counted and reported for each of its
    samples, and written to `errors` (they are retried by the next run); after `max_consecutive_errors`
    in a row the run stops, since the backbone is then most likely unreachable. A write that fails stops
    the run too: WriteFailed, raised once the samples in flight are done (and not written). `stop`: the event
    the run sets when it stops early (a caller's `plan_group` that waits on another group watches it).
    """
    from tqdm.auto import tqdm

    totals = RunTotals(n_eligible=len(samples))
    todo = [(scene, tok) for scene, tok in samples if not results.done(RunKey(tok, experiment))]
    totals.n_skipped_done = len(samples) - len(todo)
    if by_scene:
        groups: list[list[tuple[str, str]]] = []
        for item in todo:
            if groups and groups[-1][0][0] == item[0]:
                groups[-1].append(item)
            else:
                groups.append([item])
    else:
        groups = [todo[i:i + max(1, group_size)] for i in range(0, len(todo), max(1, group_size))]
    lock = threading.Lock()
    stop = stop if stop is not None else threading.Event()
    consecutive = [0]
    bar = tqdm(total=len(todo), disable=not progress, unit="sample", dynamic_ncols=True, desc="planning")
    t0 = time.perf_counter()

    write_failed: list[WriteFailed] = []
    write_lock = threading.Lock()

    def write(file: ResultsFile, line) -> bool:
        """Write one line, unless a write has failed: it may have left a torn line, which the next run cuts
        off with whatever follows it, so the run stops writing and planning at the first failure."""
        with write_lock:
            if write_failed:
                return False
            try:
                file.write(line)
            except OSError as exc:
                write_failed.append(WriteFailed(file.path.parent, exc))
                stop.set()
                return False
        return True

    def work(group: list[tuple[str, str]]) -> None:
        if stop.is_set():
            return
        try:
            records = plan_group(group)
        except Exception as exc:  # noqa: BLE001 - counted, reported, retried by the next run
            error = f"{type(exc).__name__}: {exc}"
            if errors is not None:
                for scene, tok in group:
                    write(errors, {"sample_token": tok, "scene_name": scene, **experiment.fields(), "error": error,
                                   "created_unix": time.time()})
            with lock:
                totals.n_errors += len(group)
                consecutive[0] += len(group)
                totals.errors += [f"{tok}: {error}" for _, tok in group]
                if consecutive[0] >= max_consecutive_errors:
                    stop.set()
            bar.update(len(group))
            return
        for record in records:
            if not write(results, record):
                return
            _account(totals, record, lock)
            if on_record is not None:
                on_record(record)
        with lock:
            consecutive[0] = 0
        bar.update(len(group))
        bar.set_postfix(planned=totals.n_planned, errors=totals.n_errors, refresh=False)

    try:
        if concurrency <= 1:
            for group in groups:
                work(group)
        else:
            with ThreadPoolExecutor(max_workers=concurrency, thread_name_prefix="eval") as pool:
                list(pool.map(work, groups))
    finally:
        bar.close()
        totals.wall_seconds = time.perf_counter() - t0
    if write_failed:
        raise write_failed[0]
    return totals
