"""Planner time per sample: stage 1 as one batch of 3 against three sequential calls, stage 1 against one
question alone, and the planner's own overhead without generation.

The model is a random-weight Qwen2-VL built offline (tests/tiny_vlms.py) with enough layers that
`generate` dominates, on CPU with one thread; every call makes exactly `--tokens` new tokens.
Stage 1's batch shares one image across its three questions, which the backbone encodes once, so
`stage1_vs_one_question_ratio` (stage 1 over one of the sequential calls) says what the two other
questions add. Overhead is a plan with the kinematic backbone minus the time spent in its `generate`.
Targets: batched at least 1.5x faster; overhead under 5 ms per sample.

    python benchmarks/planner_bench.py [--layers 4 --hidden 64 --tokens 128 --repeats 5]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))
from common import interleaved_medians, print_result  # noqa: E402

import torch  # noqa: E402

from openemma.backbones import load_backbone  # noqa: E402
from openemma.data import open_dataset  # noqa: E402
from openemma.planner import Planner  # noqa: E402
from tests.plan_frames import write_planning_dataroot  # noqa: E402
from tests.tiny_vlms import build_tiny_vlm  # noqa: E402


def stage1_seconds(result) -> float:
    """Time in stage-1 generate calls (the three stages of one batch share one time)."""
    return sum({result.stages[k].seconds for k in result.stages if k != "trajectory"})


def generate_seconds(result) -> float:
    """Time inside backbone.generate for one plan."""
    return stage1_seconds(result) + sum(a.seconds for a in result.attempts)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layers", type=int, default=4)
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--tokens", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--overhead-repeats", type=int, default=300)
    args = ap.parse_args()
    torch.set_num_threads(1)
    work = tempfile.mkdtemp(prefix="planner_bench_")
    ds = open_dataset(write_planning_dataroot(os.path.join(work, "data")))
    token = ds.sample_tokens("scene-test")[12]
    frame, motion = ds.frame(token), ds.ego_motion(token)

    model_dir = build_tiny_vlm("qwen2_vl", os.path.join(work, "models"), hidden=args.hidden, layers=args.layers)
    bb = load_backbone("transformers", model=str(model_dir), max_new_tokens=args.tokens,
                       generate_kwargs={"min_new_tokens": args.tokens})
    planners = {"batched": Planner(bb, retries=0), "sequential": Planner(bb, retries=0, batch_stage1=False)}
    results: dict[str, list] = {name: [] for name in planners}
    t = interleaved_medians({name: (lambda p=p, out=results[name]: out.append(p.plan(frame, motion)))
                             for name, p in planners.items()}, repeats=args.repeats, warmup=1)
    s1 = {name: statistics.median(stage1_seconds(r) for r in rs[-args.repeats:]) for name, rs in results.items()}
    one_question_s = statistics.median(r.stages[k].seconds for r in results["sequential"][-args.repeats:]
                                       for k in r.stages if k != "trajectory")
    bb.close()

    kinematic = Planner(load_backbone("kinematic"))
    overhead = []
    for _ in range(args.overhead_repeats):
        t0 = time.perf_counter()
        r = kinematic.plan(frame, motion)
        overhead.append(time.perf_counter() - t0 - generate_seconds(r))
    overhead_s = statistics.median(overhead)

    ratio = t["sequential"] / t["batched"]
    print(f"tiny Qwen2-VL ({args.layers} layers, hidden {args.hidden}), {args.tokens} new tokens per call, CPU, 1 thread")
    print(f"  stage 1 batched (1 generate of 3) + stage 2: {t['batched'] * 1e3:8.1f} ms/sample "
          f"(stage 1 {s1['batched'] * 1e3:.1f} ms)")
    print(f"  stage 1 sequential (3 generates)  + stage 2: {t['sequential'] * 1e3:8.1f} ms/sample "
          f"(stage 1 {s1['sequential'] * 1e3:.1f} ms)")
    print(f"  -> per sample batched is {ratio:.2f}x faster (target >= 1.5); stage 1 alone "
          f"{s1['sequential'] / s1['batched']:.2f}x")
    print(f"  stage 1 batched against one question alone ({one_question_s * 1e3:.1f} ms): "
          f"{s1['batched'] / one_question_s:.2f}x")
    print(f"  planner overhead without generate (kinematic): {overhead_s * 1e3:.3f} ms/sample (target < 5)")
    print_result({"batched_s": t["batched"], "sequential_s": t["sequential"], "batched_speedup_ratio": ratio,
                  "stage1_batched_s": s1["batched"], "stage1_sequential_s": s1["sequential"],
                  "stage1_speedup_ratio": s1["sequential"] / s1["batched"], "one_question_s": one_question_s,
                  "stage1_vs_one_question_ratio": s1["batched"] / one_question_s,
                  "target_ratio_min": 1.5, "planner_overhead_s": overhead_s, "target_overhead_max_s": 0.005,
                  "layers": args.layers, "hidden": args.hidden, "new_tokens": args.tokens})


if __name__ == "__main__":
    main()
