"""What NAVSIM's PDM terms (`openemma.data.pdm_inputs.pdm_scores`) cost against a kinematic evaluation.

Runs `openemma-eval` with the kinematic baseline on the demo dataset (which ships a map), then scores
every record it wrote, one at a time with `pdm_scores` and in groups of 8 with `pdm_scores_many` (the
plan's pairs against the logged trajectory, EC against the same scene's previous keyframe), the three
rotating in each repeat so that the machine's drift hits all alike; the ratio is of the medians per
sample, `pdm_vs_evaluation_ratio` the groups'. The two must give the same scores. Target: the PDM
terms under 25 % of the evaluation (a ratio below 0.25). The location's lanes are decoded once before
(as an evaluation keeps one `MapLayer`); that one-time cost is printed apart.

    python benchmarks/pdm_bench.py [--repeats 7 --limit 80 --group 8]
"""
from __future__ import annotations

import argparse
import contextlib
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
from openemma.data import demo_dataroot, open_dataset  # noqa: E402
from openemma.data.maps import MapLayer  # noqa: E402
from openemma.data.pdm_inputs import lane_map, pdm_scores, pdm_scores_many  # noqa: E402


def evaluation_s(root: Path, out: Path, limit: int) -> tuple[float, list[dict]]:
    """Seconds per sample of one kinematic evaluation into a fresh folder, and the records it wrote."""
    args = eval_cli.EvalArgs(out=out, dataroot=root, limit=limit, progress=False)
    with contextlib.redirect_stdout(io.StringIO()):
        t0 = time.perf_counter()
        if eval_cli.run(args) != 0:
            raise SystemExit("evaluation reported errors")
        seconds = time.perf_counter() - t0
    with open(out / "results.jsonl", encoding="utf-8") as f:
        records = [json.loads(line) for line in f if line.strip()]
    return seconds / limit, records


def pdm_s(ds, maps, records: list[dict], group: int) -> tuple[float, list]:
    """Seconds per record of scoring every record (in scene order, so that EC has the keyframe before):
    `pdm_scores` one record at a time (group 1), else `pdm_scores_many` on groups of `group` records,
    as an evaluation's planning groups."""
    t0 = time.perf_counter()
    out = []
    for g in range(0, len(records), group):
        chunk = records[g:g + group]
        prev = out[-1].states if out and _consecutive(ds, records[g - 1], chunk[0]) else None
        if group == 1:
            out.append(pdm_scores(ds, chunk[0]["sample_token"], chunk[0]["pairs"], chunk[0]["gt_future_xy"], maps,
                                  previous=prev))
        else:
            out += pdm_scores_many(ds, [(r["sample_token"], r["pairs"], r["gt_future_xy"]) for r in chunk], maps,
                                   previous=[prev] + [None] * (len(chunk) - 1))
    return (time.perf_counter() - t0) / len(records), out


def _consecutive(ds, before: dict, after: dict) -> bool:
    tokens = ds.sample_tokens(after["scene_name"])
    return before["scene_name"] == after["scene_name"] and \
        tokens.index(before["sample_token"]) + 1 == tokens.index(after["sample_token"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--limit", type=int, default=80, help="samples per evaluation")
    ap.add_argument("--group", type=int, default=8, help="records scored together (an evaluation's planning group)")
    args = ap.parse_args()
    root = Path(demo_dataroot())
    ds = open_dataset(root)
    maps = MapLayer(ds)
    t0 = time.perf_counter()
    lane_map(ds, maps, ds.sample_tokens(ds.scenes()[0].name)[0])  # the location's lanes, decoded once
    decode_s = time.perf_counter() - t0
    evaluation, pdm = [], {1: [], args.group: []}
    with tempfile.TemporaryDirectory() as tmp:
        _, records = evaluation_s(root, Path(tmp) / "warm", args.limit)  # imports, dataset index, map load
        for group in pdm:
            pdm_s(ds, maps, records, group)
        sides = ["eval", *pdm]
        for i in range(args.repeats):  # the order rotates, so that no side always runs first
            for side in sides[i % len(sides):] + sides[:i % len(sides)]:
                if side == "eval":
                    seconds, records = evaluation_s(root, Path(tmp) / f"run{i}", args.limit)
                    evaluation.append(seconds)
                else:
                    seconds, scores = pdm_s(ds, maps, records, side)
                    pdm[side].append(seconds)
    one, batched = pdm_s(ds, maps, records, 1)[1], pdm_s(ds, maps, records, args.group)[1]
    if [s.to_json() for s in one] != [s.to_json() for s in batched]:
        raise SystemExit("scores of groups differ from scores one at a time")
    eval_s = statistics.median(evaluation)
    single_s, group_s = statistics.median(pdm[1]), statistics.median(pdm[args.group])
    ratio = group_s / eval_s
    computed = {k: sum(s[k].value is not None for s in batched) for k in batched[0].terms}
    print(f"kinematic evaluation of {args.limit} demo samples and the PDM terms of its records, "
          f"{args.repeats} runs of each, interleaved")
    print(f"  evaluation {eval_s * 1e3:.2f} ms per sample | PDM terms one sample at a time "
          f"{single_s * 1e3:.2f} ms (ratio {single_s / eval_s:.3f}) | in groups of {args.group} "
          f"{group_s * 1e3:.2f} ms (ratio {ratio:.3f}, target < 0.25); the same scores both ways")
    print(f"  decoding the location's lanes once: {decode_s * 1e3:.0f} ms; terms computed (of {len(batched)}): "
          + ", ".join(f"{k} {n}" for k, n in computed.items()))
    print_result({"pdm_vs_evaluation_ratio": ratio, "single_pdm_vs_evaluation_ratio": single_s / eval_s,
                  "target_ratio_max": 0.25, "evaluation_s_per_sample": eval_s, "pdm_s_per_sample": group_s,
                  "single_pdm_s_per_sample": single_s, "group_size": args.group, "lane_decode_once_s": decode_s})

if __name__ == "__main__":
    main()
