"""Batch evaluation: the planner over a split, one results line per sample, Table 1 from the lines.

`results.jsonl` is append-only: each line is written whole and flushed, so a kill loses at most
the samples in flight; a line cut by a kill is dropped when the file is reopened. Running again
skips every sample already in the file for the same run identity (backbone, method, prompt
hash, settings), so one output folder can hold several backbones or settings side by side.
A sample whose planning raised (server down, a deadline passed) gets a line in `errors.jsonl`
instead: it is counted and listed in the summary, and retried by the next run, whose results
line then supersedes the error. The summary is always recomputed from the files, never from memory.
"""
from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Mapping

from nuscenes.utils.splits import create_splits_scenes

from openemma.backbones import Cancelled
from openemma.data import Dataset, DatasetError
from openemma.metrics import CONVENTIONS, summarize
from openemma.evaluation.records import dumps, json_safe, read_jsonl

RESULTS = "results.jsonl"
ERRORS = "errors.jsonl"
SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
IDENTITY = ("backbone", "method", "prompt_hash", "settings")


def identity(record: Mapping) -> tuple:
    """What makes two results lines the same experiment (one Table 1 row)."""
    return (record["backbone"], record["method"], record["prompt_hash"],
            json.dumps(record.get("settings") or {}, sort_keys=True))


# --- which samples --------------------------------------------------------------------------------------
def select_scenes(ds: Dataset, split: str | None = None, scenes: Iterable[str] | None = None) -> list[str]:
    """Scene names of an official devkit split, an explicit list, or (neither) every scene of the dataroot."""
    present = [s.name for s in ds.scenes()]
    if scenes:
        scenes = list(scenes)
        missing = [s for s in scenes if s not in present]
        if missing:
            raise DatasetError(f"scenes not in {ds.version}: {missing}")
        return scenes
    if split is None:
        return present
    splits = create_splits_scenes()
    if split not in splits:
        raise DatasetError(f"unknown split {split!r}; the devkit's splits are {sorted(splits)}")
    chosen = [s for s in present if s in set(splits[split])]
    if not chosen:
        raise DatasetError(f"no scene of split {split!r} ({len(splits[split])} scenes) is in {ds.dataroot} "
                           f"({ds.version}); it holds {present[:5]}...")
    return chosen


@dataclass
class Eligibility:
    samples: list[tuple[str, str]]  # (scene_name, sample_token) in scene and time order
    n_keyframes: int
    n_too_short: int  # keyframes without enough past or future


def eligible_samples(ds: Dataset, scene_names: list[str], min_past: int = 10, min_future: int = 10) -> Eligibility:
    """Keyframes with `min_past` keyframes of history and `min_future` of ground truth (the paper's windows)."""
    samples, total = [], 0
    for scene in scene_names:
        tokens = ds.sample_tokens(scene)
        total += len(tokens)
        samples += [(scene, t) for i, t in enumerate(tokens) if i >= min_past and len(tokens) - 1 - i >= min_future]
    return Eligibility(samples, total, total - len(samples))


# --- the results file ---------------------------------------------------------------------------------------
class ResultsFile:
    """Append-only, resumable per-sample JSON lines (results.jsonl, errors.jsonl); thread-safe `write`."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._drop_partial_tail()
        self.records, self.n_bad_lines = read_jsonl(self.path) if self.path.exists() else ([], 0)
        self._done = {(identity(r), r["sample_token"]) for r in self.records}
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

    def done(self, ident: tuple, sample_token: str) -> bool:
        return (ident, sample_token) in self._done

    def write(self, record: dict) -> None:
        clean = json_safe(record)
        line = dumps(clean) + "\n"
        with self._lock:
            self._fh.write(line)
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self.records.append(clean)
            self._done.add((identity(record), record["sample_token"]))

    def close(self) -> None:
        self._fh.close()


# --- Table 1 ---------------------------------------------------------------------------------------------------
def unresolved_errors(records: list[dict], errors: Iterable[dict]) -> dict[tuple, dict[str, dict]]:
    """Per experiment, the samples with an error line and no results line: sample token -> latest error line."""
    done = {(identity(r), r["sample_token"]) for r in records}
    failed: dict[tuple, dict[str, dict]] = defaultdict(dict)
    for e in errors:
        if (identity(e), e["sample_token"]) not in done:
            failed[identity(e)][e["sample_token"]] = e
    return dict(failed)


def summary_rows(records: list[dict], errors: Iterable[dict] = ()) -> list[dict]:
    """One row per (experiment, convention) with the Table 1 columns and every count; an experiment
    whose samples all failed with errors still gets its rows."""
    failed = unresolved_errors(records, errors)
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        groups[identity(r)].append(r)
    for ident in failed:
        groups.setdefault(ident, [])
    rows = []
    for (backbone, method, prompt_hash, settings), recs in sorted(groups.items()):
        for conv in CONVENTIONS:
            s = summarize(recs, conv)
            unparsable = sum(1 for r in recs if r.get("status") in ("none", "invalid"))
            rows.append({"method": method, "backbone": backbone, "prompt_hash": prompt_hash,
                         "settings": json.loads(settings), "convention": conv,
                         "l2_1s": s.l2_1s, "l2_2s": s.l2_2s, "l2_3s": s.l2_3s, "l2_avg": s.l2_avg,
                         "failure_rate": s.failure_rate, "n_samples": s.n_samples, "n_scored": s.n_scored,
                         "n_failed": s.n_failed, "n_unparsed": s.n_unparsed, "n_unparsable_status": unparsable,
                         "n_errors": len(failed.get((backbone, method, prompt_hash, settings), {}))})
    return rows


def _cell(v: float, pct: bool = False) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{100 * v:.1f}%" if pct else f"{v:.2f}"


def _experiment(backbone: str, method: str, prompt_hash: str, settings: Mapping) -> list[str]:
    """The cells that name an experiment in summary.md."""
    return [method, backbone, prompt_hash[:8], ", ".join(f"{k}={v}" for k, v in settings.items()) or "–"]


MAX_ERRORS_LISTED = 20  # per experiment in summary.md; errors.jsonl has them all


def summary_markdown(rows: list[dict], errors: Mapping[tuple, Mapping[str, dict]] | None = None) -> str:
    """Table 1's layout, one table per metric convention; then the samples that failed with an error
    (`errors` as `unresolved_errors` gives them)."""
    out = []
    for conv, title in (("stp3", "ST-P3 convention (the paper's: mean L2 up to t)"),
                        ("uniad", "UniAD convention (L2 at t)")):
        out += [f"### {title}", "",
                "| Method | Backbone | Prompts | Settings | L2 1 s (m) | L2 2 s (m) | L2 3 s (m) | L2 avg (m) "
                "| Failure rate | Samples | Failed | Unparsed | Errors |",
                "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            if r["convention"] != conv:
                continue
            names = _experiment(r["backbone"], r["method"], r["prompt_hash"], r["settings"])
            out.append(f"| {' | '.join(names)} | {_cell(r['l2_1s'])} "
                       f"| {_cell(r['l2_2s'])} | {_cell(r['l2_3s'])} | {_cell(r['l2_avg'])} "
                       f"| {_cell(r['failure_rate'], True)} | {r['n_samples']} | {r['n_failed']} | {r['n_unparsed']} "
                       f"| {r['n_errors']} |")
        out.append("")
    out.append("L2 is averaged over samples that were parsed, reach 3 s and did not fail; a sample fails when its "
               "L2 at 1 s exceeds 10 m; failure rate = failed / scored; unparsed samples (no or invalid answer, "
               "or shorter than 3 s) are counted on their own and enter no average. Errors: samples whose planning "
               "failed with an error (listed below; they are not among the samples, and the next run retries them).")
    for (backbone, method, prompt_hash, settings), failed in sorted((errors or {}).items()):
        names = _experiment(backbone, method, prompt_hash, json.loads(settings))
        out += ["", f"### Samples that failed with an error: {' / '.join(names)}", ""]
        out += [f"- `{token}` ({e.get('scene_name')}): {' '.join(e['error'].split())}" for token, e in
                list(failed.items())[:MAX_ERRORS_LISTED]]
        if len(failed) > MAX_ERRORS_LISTED:
            out.append(f"- ... and {len(failed) - MAX_ERRORS_LISTED} more in {ERRORS}")
    return "\n".join(out) + "\n"


def write_summary(out_dir: Path, records: list[dict], errors: Iterable[dict] = ()) -> list[dict]:
    errors = list(errors)
    rows = summary_rows(records, errors)
    (out_dir / SUMMARY_JSON).write_text(json.dumps(json_safe(rows), indent=1, allow_nan=False) + "\n")
    (out_dir / SUMMARY_MD).write_text(summary_markdown(rows, unresolved_errors(records, errors)))
    return rows


# --- running ------------------------------------------------------------------------------------------------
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

    @property
    def tokens_per_s(self) -> float:
        return self.completion_tokens / self.generate_seconds if self.generate_seconds > 0 else math.nan


def _account(totals: RunTotals, record: dict, lock: threading.Lock) -> None:
    with lock:
        totals.n_planned += 1
        for name, st in (record.get("stages") or {}).items():
            totals.stage_seconds[name] += st.get("seconds") or 0.0
            if st.get("completion_tokens"):
                totals.completion_tokens += int(st["completion_tokens"])
                totals.generate_seconds += st.get("seconds") or 0.0


class DeadlineExceeded(RuntimeError):
    """Planning that took longer than its deadline (the sample is recorded as an error; the run goes on)."""


def plan_within(planner, items: list, deadline_s: float | None) -> list:
    """`planner.plan_batch(items)`, cancelled after `deadline_s` seconds (None: no deadline), so that a
    hanging server costs a sample at most that long whatever the request timeout and retries."""
    if deadline_s is None:
        return planner.plan_batch(items)
    cancel = threading.Event()
    timer = threading.Timer(deadline_s, cancel.set)
    timer.daemon = True
    timer.start()
    try:
        return planner.plan_batch(items, cancel=cancel)
    except Cancelled:
        raise DeadlineExceeded(f"no plan within the sample deadline of {deadline_s:g} s "
                               f"(all stages and retries)") from None
    finally:
        timer.cancel()


def run_samples(samples: list[tuple[str, str]], plan_group: Callable[[list[tuple[str, str]]], list[dict]],
                results: ResultsFile, ident: tuple, concurrency: int = 1, group_size: int = 1, progress: bool = True,
                max_consecutive_errors: int = 10, on_record: Callable[[dict], None] | None = None,
                by_scene: bool = False, errors: ResultsFile | None = None) -> RunTotals:
    """Plan every sample not yet in `results`; write each record as soon as its group is done.

    `plan_group([(scene_name, sample_token), ...])` returns one results record per sample, in order:
    groups of `group_size` samples let a local model batch across samples, `concurrency` workers
    keep an API server busy; `by_scene` makes each scene one group, in time order (for the intent
    carried from keyframe to keyframe). An exception in a group is counted and reported for each of its
    samples, and written to `errors` (they are retried by the next run); after `max_consecutive_errors`
    in a row the run stops, since the backbone is then most likely unreachable.
    """
    from tqdm.auto import tqdm

    totals = RunTotals(n_eligible=len(samples))
    todo = [(scene, tok) for scene, tok in samples if not results.done(ident, tok)]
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
    lock, stop = threading.Lock(), threading.Event()
    consecutive = [0]
    experiment = {**dict(zip(IDENTITY, ident)), "settings": json.loads(ident[3])}  # an error line's identity
    bar = tqdm(total=len(todo), disable=not progress, unit="sample", dynamic_ncols=True, desc="planning")
    t0 = time.perf_counter()

    def work(group: list[tuple[str, str]]) -> None:
        if stop.is_set():
            return
        try:
            records = plan_group(group)
        except Exception as exc:  # noqa: BLE001 - counted, reported, retried by the next run
            error = f"{type(exc).__name__}: {exc}"
            if errors is not None:
                for scene, tok in group:
                    errors.write({"sample_token": tok, "scene_name": scene, **experiment, "error": error,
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
            results.write(record)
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
    return totals
