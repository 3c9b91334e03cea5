"""Evaluation throughput against a local OpenAI-compatible server that answers after a fixed delay.

Runs `openemma-eval`'s planning loop over the same samples at concurrency 1 and 8 in one process
and prints samples per second for each and their ratio (target: at least 6x). The server is the
test suite's real HTTP server on 127.0.0.1; every sample sends 4 requests (3 stage-1 + stage 2).

    python benchmarks/eval_bench.py [--delay-s 0.2 --samples 16]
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

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import print_result  # noqa: E402

from openemma.cli.eval import EvalArgs, run  # noqa: E402
from tests.chat_server import ChatServer  # noqa: E402
from tests.plan_frames import write_planning_dataroot  # noqa: E402


def throughput(root: Path, out: Path, server: ChatServer, concurrency: int, samples: int) -> float:
    args = EvalArgs(out=out, dataroot=root, backbone="openai-compatible", model="bench", base_url=server.url,
                    concurrency=concurrency, min_past=0, min_future=0, limit=samples, progress=False)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):  # the evaluation's own table
        code = run(args)
    if code != 0:
        raise SystemExit("evaluation reported errors")
    return samples / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delay-s", type=float, default=0.2)
    ap.add_argument("--samples", type=int, default=16)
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
    finally:
        server.close()
    print(f"server delay {args.delay_s * 1e3:.0f} ms, {args.samples} samples, 4 requests each")
    print(f"  concurrency 1: {c1:6.2f} samples/s (peak {peak_c1} requests in flight)")
    print(f"  concurrency 8: {c8:6.2f} samples/s (peak {peak_c8} requests in flight)")
    print_result({"concurrency1_samples_per_s": c1, "concurrency8_samples_per_s": c8,
                  "concurrency8_vs_1_ratio": c8 / c1, "target_ratio_min": 6.0,
                  "peak_in_flight_c1": peak_c1, "peak_in_flight_c8": peak_c8})


if __name__ == "__main__":
    main()
