"""Evaluation throughput: concurrency against an API server, and the Ray engine against the local one.

1. `openemma-eval`'s planning loop over the same samples at concurrency 1 and 8 against the test suite's
   OpenAI-compatible server on 127.0.0.1 answering after a fixed delay (4 requests a sample); target at
   least 6x.
2. `--engine ray` (a local Ray instance of two CPUs) with two workers against the local engine, on a tiny
   random-weight Qwen2-VL (tests/tiny_vlms.py), one thread per worker (OMP_NUM_THREADS=1, an actor per CPU);
   planning time only (model loads and actor starts are once per run); target at least 1.6x on two cores.
3. Ray's own cost per sample: the kinematic baseline on one long scene, one Ray worker against the local
   engine (planning time, batches of 8); target under 20 ms.

    python benchmarks/eval_bench.py [--delay-s 0.2 --samples 16] [--tiny-samples 20 --tiny-tokens 32]
        [--kinematic-samples 400] [--no-ray]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # one thread per worker: the local engine and each actor alike
os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import print_result  # noqa: E402

import numpy as np  # noqa: E402

import openemma.cli.eval as eval_cli  # noqa: E402
from openemma.cli.eval import EvalArgs, run  # noqa: E402
from tests.chat_server import ChatServer  # noqa: E402
from tests.dataroots import write_motion_dataroot  # noqa: E402
from tests.plan_frames import write_planning_dataroot  # noqa: E402
from tests.results_lines import first_difference, untimed_records  # noqa: E402
from tests.tiny_vlms import build_tiny_vlm  # noqa: E402


def throughput(root: Path, out: Path, server: ChatServer, concurrency: int, samples: int) -> float:
    args = EvalArgs(out=out, dataroot=root, backbone="openai-compatible", model="bench", base_url=server.url,
                    concurrency=concurrency, min_past=0, min_future=0, limit=samples, progress=False)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # the evaluation's own table
        code = run(args)
    if code != 0:
        raise SystemExit("evaluation reported errors")
    return samples / (time.perf_counter() - t0)


def planning_seconds(args: EvalArgs) -> tuple[float, int]:
    """(seconds in the planning loop, samples planned) of one evaluation: `run_samples`' own wall time, so
    that a model's load and the actors' start (once per run) are left out on both sides."""
    totals = []
    real = eval_cli.run_samples

    def timed(*a, **kw):
        totals.append(real(*a, **kw))
        return totals[-1]
    eval_cli.run_samples = timed
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            code = run(args)
    finally:
        eval_cli.run_samples = real
    if code != 0 or not totals or totals[0].n_errors:
        raise SystemExit(f"evaluation into {args.out} reported errors")
    return totals[0].wall_seconds, totals[0].n_planned


def ray_figures(work: Path, args) -> dict:
    """Ray with two workers against the local engine (tiny model), and Ray's cost per sample (kinematic)."""
    import ray
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        root = write_planning_dataroot(work / "planning")
        model = build_tiny_vlm("qwen2_vl", work / "models", hidden=64, layers=4)
        tiny = dict(dataroot=root, progress=False, backbone="transformers", model=str(model), min_past=0,
                    min_future=0, max_new_tokens=args.tiny_tokens, batch_size=2, limit=args.tiny_samples, retries=0)
        local_s, n_tiny = planning_seconds(EvalArgs(out=work / "tiny-local", **tiny))
        ray_s, n_ray = planning_seconds(EvalArgs(out=work / "tiny-ray", engine="ray", workers=2, gpus_per_worker=0,
                                                 **tiny))
        long_root = work / "long"
        n = args.kinematic_samples
        write_motion_dataroot(long_root, np.full(n, 8.0), np.full(n, 0.01))
        kin = dict(dataroot=long_root, progress=False, min_past=0, min_future=0, limit=n)
        kin_local_s, n_kin = planning_seconds(EvalArgs(out=work / "kin-local", **kin))
        kin_ray_s, _ = planning_seconds(EvalArgs(out=work / "kin-ray", engine="ray", workers=1, **kin))
    finally:
        ray.shutdown()
    for name in ("tiny", "kin"):
        where = first_difference(untimed_records(work / f"{name}-local"), untimed_records(work / f"{name}-ray"))
        if where is not None:
            raise SystemExit(f"{name}: the Ray engine's records differ from the local engine's at {where}")
    print(f"tiny Qwen2-VL (4 layers, up to {args.tiny_tokens} new tokens), {n_tiny} samples in batches of 2, "
          f"one thread per worker (load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs: other "
          f"processes' load takes the second worker's core):")
    print(f"  local engine, 1 worker: {n_tiny / local_s:6.2f} samples/s")
    print(f"  Ray, 2 workers:         {n_tiny / ray_s:6.2f} samples/s ({local_s / ray_s:.2f}x)")
    cost_ms = (kin_ray_s - kin_local_s) / n_kin * 1e3
    print(f"kinematic baseline, {n_kin} samples in batches of 8: local {kin_local_s / n_kin * 1e3:.1f} ms/sample, "
          f"Ray (1 worker) {kin_ray_s / n_kin * 1e3:.1f} ms/sample: Ray's own cost {cost_ms:.1f} ms/sample")
    return {"tiny_local_samples_per_s": n_tiny / local_s, "tiny_ray2_samples_per_s": n_tiny / ray_s,
            "ray2_vs_local1_ratio": local_s / ray_s, "target_ray2_vs_local1_ratio_min": 1.6,
            "kinematic_local_s_per_sample": kin_local_s / n_kin, "kinematic_ray_s_per_sample": kin_ray_s / n_kin,
            "ray_cost_s_per_sample": cost_ms / 1e3, "target_ray_cost_s_per_sample_max": 0.020}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delay-s", type=float, default=0.2)
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--tiny-samples", type=int, default=20)
    ap.add_argument("--tiny-tokens", type=int, default=32)
    ap.add_argument("--kinematic-samples", type=int, default=400)
    ap.add_argument("--no-ray", action="store_true", help="only the concurrency figures")
    args = ap.parse_args()
    server = ChatServer()
    server.delay_s = args.delay_s
    try:
        with tempfile.TemporaryDirectory() as tmp:
            root = write_planning_dataroot(Path(tmp) / "root")
            c1 = throughput(root, Path(tmp) / "c1", server, 1, args.samples)
            peak_c1 = server.max_in_flight
            server.max_in_flight = 0
            c8 = throughput(root, Path(tmp) / "c8", server, 8, args.samples)
            peak_c8 = server.max_in_flight
            figures = {} if args.no_ray else ray_figures(Path(tmp), args)
    finally:
        server.close()
    print(f"server delay {args.delay_s * 1e3:.0f} ms, {args.samples} samples, 4 requests each")
    print(f"  concurrency 1: {c1:6.2f} samples/s (peak {peak_c1} requests in flight)")
    print(f"  concurrency 8: {c8:6.2f} samples/s (peak {peak_c8} requests in flight)")
    print_result({"concurrency1_samples_per_s": c1, "concurrency8_samples_per_s": c8,
                  "concurrency8_vs_1_ratio": c8 / c1, "target_ratio_min": 6.0,
                  "peak_in_flight_c1": peak_c1, "peak_in_flight_c8": peak_c8, **figures})


if __name__ == "__main__":
    main()
