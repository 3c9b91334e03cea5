"""The table index's damage check: a warm open with the check (`load_index` as it is) beside the same
open without it, and what an open costs when it must hash (one array touched; every array).

The tables come from `trainval_tables.py` (a fraction of trainval's row counts; 0.25 makes a 57 MB
index of 26 arrays, in about 4 minutes on 2 busy cores, most of it writing the tables). Warm opens run
in this process, interleaved, with the index in the page cache: "without the check" is the open
before it, every `.npy` memory-mapped with `np.load` beside meta.json and the tables' manifest. The
hashing opens read the page cache too (a cold disk is slower). The build's time includes hashing
every array once.

    python benchmarks/index_check_bench.py [--fraction 0.1] [--repeats 30] [--workdir DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))
import numpy as np  # noqa: E402
from common import interleaved_medians, print_result  # noqa: E402
from trainval_tables import VERSION, write_tables  # noqa: E402


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fraction", type=float, default=0.1, help="of trainval's row counts")
    ap.add_argument("--repeats", type=int, default=30, help="warm opens of each kind")
    ap.add_argument("--workdir", default=None, help="where the tables go (kept); default a temp dir, removed")
    args = ap.parse_args()
    work = args.workdir or tempfile.mkdtemp(prefix="index-check-bench-")
    os.environ["OPENEMMA_CACHE"] = os.path.join(work, "cache")
    from openemma.data import index as table_index  # after the cache is set

    root = os.path.join(work, f"tables-{args.fraction:g}")
    try:
        if not os.path.isfile(os.path.join(root, VERSION, "sample_annotation.json")):
            print(f"writing {args.fraction:g}x trainval tables into {root} ...", file=sys.stderr, flush=True)
            write_tables(root, args.fraction)
        shutil.rmtree(table_index.index_dir(root, VERSION), ignore_errors=True)
        build_s = _timed(lambda: table_index.load_index(root, VERSION))
        folder = table_index.index_dir(root, VERSION)
        files = sorted(folder.glob("*.npy"))
        index_mb = sum(p.stat().st_size for p in files) / 2**20
        time.sleep(0.05)  # past the clock tick of the build's record (the index module's docstring)

        def checked():
            return table_index.load_index(root, VERSION)

        def unchecked():
            manifest = table_index._manifest(root, VERSION)
            assert table_index._current(folder, manifest)
            json.loads((folder / "meta.json").read_bytes().partition(b"\n")[2])
            return {p.stem: np.load(p, mmap_mode="r") for p in folder.glob("*.npy")}

        warm = interleaved_medians({"checked": checked, "unchecked": unchecked}, repeats=args.repeats)
        largest = max(files, key=lambda p: p.stat().st_size)

        def touched():
            os.utime(largest)  # bytes intact: hashed again, kept
            return _timed(checked)

        touched_s = statistics.median(touched() for _ in range(5))

        def everything():
            (folder / "verified.json").unlink()
            return _timed(checked)

        full_s = statistics.median(everything() for _ in range(3))
        largest_mb = largest.stat().st_size / 2**20
    finally:
        if not args.workdir:
            shutil.rmtree(work, ignore_errors=True)
    ratio = warm["checked"] / warm["unchecked"]
    print(f"index: {len(files)} arrays, {index_mb:.0f} MB ({args.fraction:g}x trainval); build {build_s:.1f} s")
    print(f"{'warm open':40s} {'time ms':>9s}")
    print(f"{'without the check (np.load of each)':40s} {warm['unchecked'] * 1e3:9.2f}")
    print(f"{'with the check':40s} {warm['checked'] * 1e3:9.2f}   ratio {ratio:.2f}")
    print(f"{'one array touched (' + largest.name + ')':40s} {touched_s * 1e3:9.2f}")
    print(f"{'every array hashed (no verified.json)':40s} {full_s * 1e3:9.2f}   "
          f"{index_mb / full_s:.0f} MB/s")
    print_result({"fraction": args.fraction, "index_mb": index_mb, "n_arrays": len(files), "build_s": build_s,
                  "warm_open_unchecked_s": warm["unchecked"], "warm_open_checked_s": warm["checked"],
                  "warm_check_vs_unchecked_ratio": ratio, "touched_array_open_s": touched_s,
                  "touched_array": largest.name, "touched_array_mb": largest_mb,
                  "full_verify_open_s": full_s, "full_verify_mb_per_s": index_mb / full_s})


if __name__ == "__main__":
    main()
