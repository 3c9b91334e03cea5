"""The static report of the three shared LightEMMA runs (3 x 3,908 frames, no images): its size and build time.

Imports the runs (`../shared/lightemma-runs` or OPENEMMA_LIGHTEMMA_RUNS) into a temporary folder once, then
builds the report `--repeats` times into a fresh folder each (`report_build_s`: the median; `report_mb`: its
size). The tests build a report of three scenes of each run (tests/test_report.py): the same wiring; the
full runs' size and time are this script's. Stops when the report is wrong: not 3,908 frames of 3 models,
or 100 MB or more. Targets (issue 30 item 3): built in under 60 s, under 100 MB.

    python benchmarks/report_bench.py [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import print_result  # noqa: E402

from openemma.evaluation.lightemma import import_lightemma  # noqa: E402
from openemma.report import build_report  # noqa: E402

RUNS = Path(os.environ.get("OPENEMMA_LIGHTEMMA_RUNS", Path(__file__).resolve().parents[2] / "shared" / "lightemma-runs"))
N_FRAMES, N_MODELS, MAX_BYTES = 3908, 3, 100e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="report builds (the median is reported)")
    args = parser.parse_args()
    if not (RUNS / "gpt-4o" / "output").is_dir():
        sys.exit(f"the shared LightEMMA runs are not at {RUNS} (set OPENEMMA_LIGHTEMMA_RUNS)")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        import_lightemma(RUNS, Path(tmp) / "imported")
        import_s = time.perf_counter() - t0
        build_s, n_bytes = [], 0
        for i in range(args.repeats):
            stats = build_report([Path(tmp) / "imported"], Path(tmp) / f"report-{i}", title="LightEMMA")
            if (stats.n_frames, stats.n_runs, stats.n_images) != (N_FRAMES, N_MODELS, 0) or stats.n_bytes >= MAX_BYTES:
                sys.exit(f"wrong report: {stats}")
            build_s.append(stats.seconds)
            n_bytes = stats.n_bytes
            print(f"build {i + 1}: {stats.seconds:.1f} s, {stats.n_bytes / 1e6:.1f} MB", flush=True)
    print_result({"import_s": round(import_s, 2), "report_build_s": round(statistics.median(build_s), 2),
                  "report_mb": round(n_bytes / 1e6, 2), "load_average_1min": round(os.getloadavg()[0], 2)})


if __name__ == "__main__":
    main()
