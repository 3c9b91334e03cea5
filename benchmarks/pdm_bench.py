"""What NAVSIM's PDM terms cost inside a kinematic evaluation of the demo, against the rest of it.

Runs `openemma-eval` with the kinematic baseline on the demo dataset (which ships a map): since issue 26
every record carries the PDM terms (`plan_records` -> `pdm_columns.record_pdm`) and the summary scores
the ego-status baseline's plans too (`baseline._score_pdm`). Each evaluation times those two steps as it
runs them, so the PDM time and the rest of the same evaluation are measured side by side in one run;
each ratio is the median over the repeats of each run's own (`pdm_vs_evaluation_ratio`: the records' PDM terms
against the rest of the evaluation, the baseline's PDM terms counted in neither; target: under 0.25;
`pdm_with_baseline_vs_evaluation_ratio` adds the baseline's; `pdm_vs_evaluation_cpu_ratio`, the first of
this process's CPU time, steadier on a shared machine). It then scores the records again: each
keyframe's inputs read on its own (`cached=False`, the per-keyframe path), one at a time with
`pdm_scores` and in groups with `pdm_scores_many` (the group's keyframes of a scene read together, then
kept): all four must give the same scores, and the records' own.

    python benchmarks/pdm_bench.py [--repeats 5 --limit 80 --group 8]
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import io
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import print_result  # noqa: E402

import openemma.cli.eval as eval_cli  # noqa: E402
import openemma.evaluation.baseline as baseline_module  # noqa: E402
import openemma.evaluation.plan_records as plan_records_module  # noqa: E402
from openemma.data import demo_dataroot, open_dataset  # noqa: E402
from openemma.data.maps import MapLayer  # noqa: E402
from openemma.data.pdm_inputs import pdm_scores, pdm_scores_many  # noqa: E402

TIMED = {"records": (plan_records_module, "record_pdm"), "baseline": (baseline_module, "_score_pdm")}


@contextlib.contextmanager
def timed_steps():
    """Seconds spent in each step of TIMED while the block runs, of wall time and ("cpu " + step) of this
    process's CPU time (the steps themselves are unchanged)."""
    spent = dict.fromkeys([*TIMED, *(f"cpu {name}" for name in TIMED)], 0.0)
    originals = {name: getattr(module, attr) for name, (module, attr) in TIMED.items()}

    def timer(name, fn):
        @functools.wraps(fn)
        def wrapped(*args, **kwargs):
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - t0
                spent[f"cpu {name}"] += time.process_time() - c0
        return wrapped
    for name, (module, attr) in TIMED.items():
        setattr(module, attr, timer(name, originals[name]))
    try:
        yield spent
    finally:
        for name, (module, attr) in TIMED.items():
            setattr(module, attr, originals[name])


def evaluation_s(root: Path, out: Path, limit: int) -> tuple[dict, list[dict]]:
    """Seconds per sample of one kinematic evaluation into a fresh folder (its own dataset, so no input is
    cached from before): in all, in the records' PDM terms, in the baseline's; and the records it wrote."""
    args = eval_cli.EvalArgs(out=out, dataroot=root, limit=limit, progress=False)
    with contextlib.redirect_stdout(io.StringIO()), timed_steps() as spent:
        t0, c0 = time.perf_counter(), time.process_time()
        if eval_cli.run(args) != 0:
            raise SystemExit("evaluation reported errors")
        seconds, cpu_s = time.perf_counter() - t0, time.process_time() - c0
    with open(out / "results.jsonl", encoding="utf-8") as f:
        records = [json.loads(line) for line in f if line.strip()]
    return {"all": seconds / limit, "cpu all": cpu_s / limit, **{k: v / limit for k, v in spent.items()}}, records


def pdm_s(ds, maps, records: list[dict], group: int, cached: bool = True) -> tuple[float, list]:
    """Seconds per record of scoring every record (in scene order, so that EC has the keyframe before):
    `pdm_scores` one record at a time (group 1), else `pdm_scores_many` on groups of `group` records,
    as an evaluation's planning groups (`cached=False`: every keyframe's inputs read afresh)."""
    t0 = time.perf_counter()
    out = []
    for g in range(0, len(records), group):
        chunk = records[g:g + group]
        prev = out[-1].states if out and _consecutive(ds, records[g - 1], chunk[0]) else None
        if group == 1 and cached:
            out.append(pdm_scores(ds, chunk[0]["sample_token"], chunk[0]["pairs"], chunk[0]["gt_future_xy"], maps,
                                  previous=prev))
        else:
            out += pdm_scores_many(ds, [(r["sample_token"], r["pairs"], r["gt_future_xy"]) for r in chunk], maps,
                                   previous=[prev] + [None] * (len(chunk) - 1), cached=cached)
    return (time.perf_counter() - t0) / len(records), out


def _consecutive(ds, before: dict, after: dict) -> bool:
    tokens = ds.sample_tokens(after["scene_name"])
    return before["scene_name"] == after["scene_name"] and \
        tokens.index(before["sample_token"]) + 1 == tokens.index(after["sample_token"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--limit", type=int, default=80, help="samples per evaluation")
    ap.add_argument("--group", type=int, default=8, help="records scored together (an evaluation's planning group)")
    args = ap.parse_args()
    root = Path(demo_dataroot())
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        evaluation_s(root, Path(tmp) / "warm", args.limit)  # imports, the dataset index, the demo's files
        for i in range(args.repeats):
            seconds, records = evaluation_s(root, Path(tmp) / f"run{i}", args.limit)
            runs.append(seconds)
    med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    rest_s = statistics.median(r["all"] - r["records"] - r["baseline"] for r in runs)
    ratio = statistics.median(r["records"] / (r["all"] - r["records"] - r["baseline"]) for r in runs)
    with_baseline = statistics.median((r["records"] + r["baseline"]) / (r["all"] - r["records"] - r["baseline"])
                                      for r in runs)
    # the same ratio of CPU time (this process's): steadier where other processes share the cores, though
    # the rest's waits (files read and written) are not in it
    cpu_ratio = statistics.median(r["cpu records"] / (r["cpu all"] - r["cpu records"] - r["cpu baseline"])
                                  for r in runs)
    ds = open_dataset(root)
    maps = MapLayer(ds)
    fresh = pdm_s(ds, maps, records, args.group, cached=False)
    one, grouped, again = pdm_s(ds, maps, records, 1), pdm_s(ds, maps, records, args.group), \
        pdm_s(ds, maps, records, args.group)
    scores = [[s.to_json() for s in side[1]] for side in (fresh, one, grouped, again)]
    if any(s != scores[0] for s in scores[1:]):
        raise SystemExit("scores differ between groups, single records, cached and uncached inputs")
    stored = [r["pdm"] for r in records]
    if stored != [json.loads(json.dumps(s)) for s in scores[0]]:
        raise SystemExit("the evaluation's records hold other PDM scores than pdm_scores_many gives")
    computed = {k: sum(s[k].value is not None for s in grouped[1]) for k in grouped[1][0].terms}
    print(f"kinematic evaluation of {args.limit} demo samples, {args.repeats} runs; in each, the PDM steps timed "
          "as they ran")
    print(f"  per sample: evaluation {med['all'] * 1e3:.2f} ms = the records' PDM terms {med['records'] * 1e3:.2f} ms"
          f" + the baseline's PDM terms {med['baseline'] * 1e3:.2f} ms + the rest {rest_s * 1e3:.2f} ms")
    print(f"  the records' PDM terms / the rest: {ratio:.3f} (target < 0.25); with the baseline's: {with_baseline:.3f};"
          f" of CPU time: {cpu_ratio:.3f}")
    print(f"  scored again outside the evaluation (ms per record): inputs read afresh {fresh[0] * 1e3:.2f}, one at "
          f"a time {one[0] * 1e3:.2f}, in groups of {args.group} {grouped[0] * 1e3:.2f} (inputs cached) -- the same "
          "scores all four ways, and the records'")
    print(f"  terms computed (of {len(grouped[1])}): " + ", ".join(f"{k} {n}" for k, n in computed.items()))
    print_result({"pdm_vs_evaluation_ratio": ratio, "pdm_with_baseline_vs_evaluation_ratio": with_baseline,
                  "pdm_vs_evaluation_cpu_ratio": cpu_ratio,
                  "target_ratio_max": 0.25, "evaluation_s_per_sample": med["all"],
                  "pdm_s_per_sample": med["records"], "baseline_pdm_s_per_sample": med["baseline"],
                  "rest_s_per_sample": rest_s, "uncached_pdm_s_per_sample": fresh[0],
                  "single_cached_pdm_s_per_sample": one[0], "grouped_cached_pdm_s_per_sample": grouped[0],
                  "group_size": args.group})


if __name__ == "__main__":
    main()
