"""What NAVSIM's PDM terms (`openemma.data.pdm_inputs.pdm_scores`) cost against a kinematic evaluation.

Runs `openemma-eval` with the kinematic baseline on the demo dataset (which ships a map), then scores
every record it wrote with `pdm_scores` (the plan's pairs against the logged trajectory, EC against the
same scene's previous keyframe), the two alternating in each repeat so that the machine's drift hits
both alike; the ratio is of the medians per sample. Target: the PDM terms under 25 % of the
evaluation (a ratio below 0.25). The location's lanes are decoded once before (as an evaluation keeps
one `MapLayer`); that one-time cost is printed apart.

    python benchmarks/pdm_bench.py [--repeats 7 --limit 80]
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
from openemma.data.pdm_inputs import lane_map, pdm_scores  # noqa: E402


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


def pdm_s(ds, maps, records: list[dict]) -> tuple[float, list]:
    """Seconds per record of `pdm_scores` on every record (in scene order, so that EC has the keyframe before)."""
    t0 = time.perf_counter()
    out, previous = [], {}
    for rec in records:
        prev = previous.get(rec["scene_name"])
        tokens = ds.sample_tokens(rec["scene_name"])
        consecutive = prev is not None and tokens.index(prev[0]) + 1 == tokens.index(rec["sample_token"])
        s = pdm_scores(ds, rec["sample_token"], rec["pairs"], rec["gt_future_xy"], maps,
                       previous=prev[1].states if consecutive else None)
        previous[rec["scene_name"]] = (rec["sample_token"], s)
        out.append(s)
    return (time.perf_counter() - t0) / len(records), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--limit", type=int, default=80, help="samples per evaluation (80: all of the demo's)")
    args = ap.parse_args()
    root = Path(demo_dataroot())
    ds = open_dataset(root)
    maps = MapLayer(ds)
    t0 = time.perf_counter()
    lane_map(ds, maps, ds.sample_tokens(ds.scenes()[0].name)[0])  # the location's lanes, decoded once
    decode_s = time.perf_counter() - t0
    evaluation, pdm = [], []
    with tempfile.TemporaryDirectory() as tmp:
        _, records = evaluation_s(root, Path(tmp) / "warm", args.limit)  # imports, dataset index, map load
        pdm_s(ds, maps, records)
        for i in range(args.repeats):  # the order alternates, so that neither side always runs first
            for side in (("eval", "pdm") if i % 2 == 0 else ("pdm", "eval")):
                if side == "eval":
                    seconds, records = evaluation_s(root, Path(tmp) / f"run{i}", args.limit)
                    evaluation.append(seconds)
                else:
                    seconds, scores = pdm_s(ds, maps, records)
                    pdm.append(seconds)
    eval_s, pdm_per_s = statistics.median(evaluation), statistics.median(pdm)
    ratio = pdm_per_s / eval_s
    computed = {k: sum(s[k].value is not None for s in scores) for k in scores[0].terms}
    print(f"kinematic evaluation of {args.limit} demo samples and the PDM terms of its records, "
          f"{args.repeats} runs of each, interleaved")
    print(f"  evaluation {eval_s * 1e3:.2f} ms per sample | PDM terms {pdm_per_s * 1e3:.2f} ms per sample: "
          f"ratio {ratio:.3f} (target < 0.25)")
    print(f"  decoding the location's lanes once: {decode_s * 1e3:.0f} ms; terms computed (of {len(scores)}): "
          + ", ".join(f"{k} {n}" for k, n in computed.items()))
    print_result({"pdm_vs_evaluation_ratio": ratio, "target_ratio_max": 0.25, "evaluation_s_per_sample": eval_s,
                  "pdm_s_per_sample": pdm_per_s, "lane_decode_once_s": decode_s})


if __name__ == "__main__":
    main()
