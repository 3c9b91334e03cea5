"""Cost of a closed-loop step apart from planning, beside the demo build's own time per keyframe, in one run.

A step renders CAM_FRONT (and writes its JPEG), sweeps LIDAR_TOP (and writes it), annotates the frame, builds
its EgoMotion, moves the other road users and checks collisions, the drivable area and progress: its cost
is the step's `timing` less `planner_s`. The build's time per keyframe is the demo generator writing the same
scene (`demo.build.generate`: a keyframe's image, its ten sweeps, annotations and tables), the interval
between its progress callbacks. Both run here on the same scene in turn; each figure is the median over
keyframes. The planner is the kinematic baseline (its own time is printed apart). Targets: a step under
0.5 s (`step_wall_s`, planning included) on two cores, and `step_vs_build_ratio` under 1.5.

    python benchmarks/closed_loop_bench.py [--scenes scene-0001 scene-0003] [--traffic reactive]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))
from common import print_result  # noqa: E402

from openemma.backbones import load_backbone  # noqa: E402
from openemma.closed_loop.runner import RolloutSpec, run_rollout  # noqa: E402
from openemma.closed_loop.sensors import camera  # noqa: E402
from openemma.demo.build import generate  # noqa: E402
from openemma.planner import Planner  # noqa: E402


def build_keyframe_seconds(scene: str, folder: str) -> list[float]:
    """Seconds between the demo build's keyframes of `scene` (the first, which includes setup, left out)."""
    stamps: list[float] = []
    generate(folder, scenes=[scene], progress=lambda done, total: stamps.append(time.perf_counter()))
    return [b - a for a, b in zip(stamps, stamps[1:])]


def rollout_step_seconds(scene: str, folder: str, traffic: str) -> tuple[list[dict], list[float]]:
    """Each step's timing and its wall time (from one step's line to the next: planning, files, all)."""
    walls: list[float] = []
    last = [time.perf_counter()]

    def on_step(line: dict) -> None:
        now = time.perf_counter()
        walls.append(now - last[0])
        last[0] = now

    camera()  # prepared once per process (as in any run), not counted against the first step
    outcome = run_rollout(RolloutSpec(scene, traffic=traffic), Planner(load_backbone("kinematic")), folder,
                          on_step=on_step)
    return [st["timing"] for st in outcome.steps], walls[1:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", nargs="+", default=["scene-0001", "scene-0003"])
    ap.add_argument("--traffic", default="log", choices=["log", "reactive"])
    args = ap.parse_args()
    build, timings, walls = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i, scene in enumerate(args.scenes):
            build += build_keyframe_seconds(scene, os.path.join(tmp, f"build-{i}"))
            t, w = rollout_step_seconds(scene, os.path.join(tmp, f"loop-{i}"), args.traffic)
            timings += t
            walls += w
    cost = [sum(v for k, v in t.items() if k != "planner_s") for t in timings]
    parts = {k: statistics.median(t[k] for t in timings) for k in timings[0]}
    figures = {
        "cpus": os.cpu_count(), "scenes": args.scenes, "traffic": args.traffic, "n_steps": len(timings),
        "n_build_keyframes": len(build),
        "step_cost_s": statistics.median(cost), "step_wall_s": statistics.median(walls),
        "build_keyframe_s": statistics.median(build),
        "step_vs_build_ratio": statistics.median(cost) / statistics.median(build),
        **{f"step_{k}": v for k, v in parts.items()},
    }
    for name, value in figures.items():
        print(f"{name:>24}: {value:.4f}" if isinstance(value, float) else f"{name:>24}: {value}")
    print_result(figures)


if __name__ == "__main__":
    main()
