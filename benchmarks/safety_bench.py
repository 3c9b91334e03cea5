"""What the collision and off-road checks add to an evaluation with the kinematic baseline.

Runs `openemma-eval` on the demo dataset (which ships a map) with `--collision polygon` and measures,
inside each run, the time spent in the checks (`group_safety`) against the rest of that same run: the
share they add is a ratio of two times taken side by side, immune to the machine's drift from run to
run (on these shared 2-core machines a whole evaluation's time varies by +-15 % between runs, more
than the checks cost). For reference it also times runs with `--collision none` and `polygon`
interleaved, the order alternating, and prints their ratio of medians. Target: the checks add under
10 % (a ratio below 1.10). Also prints the per-keyframe cost of the map clip (the inspector's
drawing, not used by the checks) and of the future boxes.

    python benchmarks/safety_bench.py [--repeats 9 --limit 80]
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import interleaved_medians, print_result  # noqa: E402

import openemma.cli.eval as eval_cli  # noqa: E402
import openemma.evaluation.plan_records as plan_records  # noqa: E402
from openemma.data import demo_dataroot, open_dataset  # noqa: E402
from openemma.data.future_boxes import future_boxes  # noqa: E402
from openemma.data.maps import MapLayer  # noqa: E402


class CheckTimer:
    """Seconds spent in the evaluation's safety checks, summed (wraps `group_safety` where eval calls it)."""

    def __init__(self):
        self.seconds, self._checks = 0.0, plan_records.group_safety

    def __enter__(self):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return self._checks(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0
        plan_records.group_safety = timed
        return self

    def __exit__(self, *exc):
        plan_records.group_safety = self._checks


def evaluation_s(root: Path, out: Path, collision: str, limit: int) -> tuple[float, float]:
    """Seconds per sample of one kinematic evaluation (a fresh output folder: nothing resumed), and of
    that the seconds per sample in the safety checks."""
    args = eval_cli.EvalArgs(out=out, dataroot=root, collision=collision, limit=limit, progress=False)
    with CheckTimer() as checks, contextlib.redirect_stdout(io.StringIO()):
        t0 = time.perf_counter()
        if eval_cli.run(args) != 0:
            raise SystemExit("evaluation reported errors")
        total = time.perf_counter() - t0
    return total / limit, checks.seconds / limit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--limit", type=int, default=80, help="samples per evaluation (80: all of the demo's)")
    args = ap.parse_args()
    root = Path(demo_dataroot())
    times: dict[str, list[float]] = {"none": [], "polygon": []}
    shares = []
    with tempfile.TemporaryDirectory() as tmp:
        evaluation_s(root, Path(tmp) / "warm", "polygon", 4)  # imports, dataset index, map load
        for i in range(args.repeats):  # the order alternates, so that neither side always runs first
            for collision in (("none", "polygon") if i % 2 == 0 else ("polygon", "none")):
                total, checks = evaluation_s(root, Path(tmp) / f"{collision}{i}", collision, args.limit)
                times[collision].append(total)
                if collision == "polygon":
                    shares.append((total, checks))
    plain, checked = (statistics.median(times[k]) for k in ("none", "polygon"))
    in_run = statistics.median(total / (total - checks) for total, checks in shares)
    checks_s = statistics.median(checks for _, checks in shares)

    ds = open_dataset(root)
    maps = MapLayer(ds)
    tokens = ds.sample_tokens(ds.scenes()[0].name)[5:25]
    frames = [ds.frame(t) for t in tokens]
    parts = interleaved_medians({
        "map": lambda: [maps.frame_map(f) for f in frames],
        "future_boxes": lambda: [future_boxes(ds, t) for t in tokens],
    }, repeats=5, warmup=1)
    print(f"kinematic evaluation of {args.limit} demo samples, {args.repeats} runs of each")
    print(f"  in each --collision polygon run: checks {checks_s * 1e3:.2f} ms per sample, "
          f"the rest {(checked - checks_s) * 1e3:.2f} ms: the checks add {100 * (in_run - 1):.1f} % "
          f"(ratio {in_run:.3f}, target < 1.10)")
    print(f"  interleaved runs, medians: --collision none {plain * 1e3:.2f} ms, polygon {checked * 1e3:.2f} ms "
          f"per sample (ratio {checked / plain:.3f}; run-to-run noise is +-15 %)")
    print(f"  per keyframe: future boxes {parts['future_boxes'] / len(tokens) * 1e3:.2f} ms; "
          f"the map clip the inspector draws {parts['map'] / len(frames) * 1e3:.2f} ms")
    print_result({"checks_vs_rest_ratio": in_run, "target_ratio_max": 1.10,
                  "checks_s_per_sample": checks_s, "sample_s_with_checks": checked,
                  "sample_s_without_checks": plain, "interleaved_ratio": checked / plain,
                  "map_clip_per_keyframe_s": parts["map"] / len(frames),
                  "future_boxes_per_keyframe_s": parts["future_boxes"] / len(tokens)})


if __name__ == "__main__":
    main()
