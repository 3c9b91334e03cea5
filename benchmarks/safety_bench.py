"""What the collision and off-road checks add to an evaluation with the kinematic baseline.

Runs `openemma-eval` on the demo dataset (which ships a map) with `--collision none` and with
`--collision polygon`, interleaved in one process so machine noise hits both alike, and prints the
seconds per sample of each and their ratio (target: the checks add under 10 %, a ratio below 1.10).
Also prints the per-keyframe cost of the parts: the map around the keyframe and the future boxes.

    python benchmarks/safety_bench.py [--repeats 3 --limit 40]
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

from openemma.cli.eval import EvalArgs, run  # noqa: E402
from openemma.data import demo_dataroot, open_dataset  # noqa: E402
from openemma.data.future_boxes import future_boxes  # noqa: E402
from openemma.data.maps import MapLayer  # noqa: E402


def evaluation_s(root: Path, out: Path, collision: str, limit: int) -> float:
    """Seconds per sample of one kinematic evaluation (a fresh output folder: nothing resumed)."""
    args = EvalArgs(out=out, dataroot=root, collision=collision, limit=limit, progress=False)
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(io.StringIO()):
        if run(args) != 0:
            raise SystemExit("evaluation reported errors")
    return (time.perf_counter() - t0) / limit


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--limit", type=int, default=40)
    args = ap.parse_args()
    root = Path(demo_dataroot())
    times: dict[str, list[float]] = {"none": [], "polygon": []}
    with tempfile.TemporaryDirectory() as tmp:
        evaluation_s(root, Path(tmp) / "warm", "polygon", 4)  # imports, dataset index, map load
        for i in range(args.repeats):
            for collision in times:
                times[collision].append(evaluation_s(root, Path(tmp) / f"{collision}{i}", collision, args.limit))
    plain, checked = (statistics.median(times[k]) for k in ("none", "polygon"))

    ds = open_dataset(root)
    maps = MapLayer(ds)
    tokens = ds.sample_tokens(ds.scenes()[0].name)[5:25]
    frames = [ds.frame(t) for t in tokens]
    parts = interleaved_medians({
        "map": lambda: [maps.frame_map(f) for f in frames],
        "future_boxes": lambda: [future_boxes(ds, t) for t in tokens],
    }, repeats=5, warmup=1)
    print(f"kinematic evaluation of {args.limit} demo samples, median of {args.repeats} runs each")
    print(f"  --collision none:    {plain * 1e3:7.1f} ms per sample")
    print(f"  --collision polygon: {checked * 1e3:7.1f} ms per sample (ratio {checked / plain:.3f})")
    print(f"  of which per keyframe: map {parts['map'] / len(frames) * 1e3:.2f} ms, "
          f"future boxes {parts['future_boxes'] / len(tokens) * 1e3:.2f} ms")
    print_result({"sample_s_without_checks": plain, "sample_s_with_checks": checked,
                  "checks_vs_plain_ratio": checked / plain, "target_ratio_max": 1.10,
                  "map_per_keyframe_s": parts["map"] / len(frames),
                  "future_boxes_per_keyframe_s": parts["future_boxes"] / len(tokens)})


if __name__ == "__main__":
    main()
