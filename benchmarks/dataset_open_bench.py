"""Opening a trainval-sized dataroot: our table index (cold: build; warm: reuse) beside `nuscenes.NuScenes`.

Each open runs in a fresh process, timed around the open call only (imports excluded on both sides)
with the process's peak resident memory. The warm process also loads the first frame (the
CAM_FRONT image decoded, the LiDAR sweep loaded) and times keyframe switches, as does one on the
demo dataset for comparison. Then the inspector itself: `openemma-inspector` started as a user
starts it, with Chromium already open (a user's browser is), from the process start to the first
keyframe on the page (its image caption shown), on the warm index and on the demo. The tables come
from `trainval_tables.py` (real row counts by default).
The devkit runs under an address-space limit, so that a load too big for the machine fails alone.
Targets: a warm open at most 0.05x the devkit's time and at most 0.25x its memory; the first frame
within 10 s of start; a keyframe switch as fast as on the demo.

    python benchmarks/dataset_open_bench.py [--fraction 1.0] [--devkit-fraction F] [--workdir DIR]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))
from common import print_result
from trainval_tables import VERSION, copy_frame_files, write_tables

REPO = os.path.join(os.path.dirname(__file__), "..")
REAL_SAMPLE = os.path.join(REPO, "..", "shared", "nuscenes-real-sample")

OURS = r"""
import json, resource, statistics, sys, time
t_start = time.perf_counter()
from openemma.data import open_dataset
t0 = time.perf_counter()
ds = open_dataset(sys.argv[1] or None, sys.argv[2])  # "" opens the demo
open_s = time.perf_counter() - t0
out = {"open_s": open_s}
if sys.argv[3] == "frames":
    tokens = ds.sample_tokens(ds.scenes()[0].name)
    f = ds.frame(tokens[0]); f.image_rgb; f.points_ego; ds.ego_motion(tokens[0])
    out["first_frame_since_start_s"] = time.perf_counter() - t_start
    switch = []
    for token in tokens[1:11]:
        t1 = time.perf_counter()
        f = ds.frame(token); f.image_rgb; f.points_ego; ds.ego_motion(token)
        switch.append(time.perf_counter() - t1)
    out["switch_s"] = statistics.median(switch)
out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(out))
"""

DEVKIT = r"""
import json, resource, sys, time
from nuscenes.nuscenes import NuScenes
t0 = time.perf_counter()
nusc = NuScenes(version=sys.argv[1], dataroot=sys.argv[2], verbose=False)
print(json.dumps({"open_s": time.perf_counter() - t0,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def _child(code: str, args: list[str], env: dict, limit_gb: float | None = None) -> dict:
    def limit():
        if limit_gb:
            resource.setrlimit(resource.RLIMIT_AS, (int(limit_gb * 2**30), int(limit_gb * 2**30)))
    proc = subprocess.run([sys.executable, "-c", code, *args], check=False, capture_output=True, text=True, env=env,
                          cwd=REPO, preexec_fn=limit)
    if proc.returncode:
        return {"error": (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def inspector_first_frame_s(dataroot: str | None, version: str, env: dict, timeout_s: float = 180.0) -> float:
    """Seconds from starting `openemma-inspector` to its first keyframe shown in an open Chromium tab."""
    from playwright.sync_api import sync_playwright
    sys.path.insert(0, REPO)
    from tests.browser import free_port, launch_chromium

    port = free_port()
    cmd = [sys.executable, "-m", "inspector.app", "--port", str(port)]
    if dataroot:
        cmd += ["--dataroot", dataroot, "--version", version]
    with sync_playwright() as p:
        browser = launch_chromium(p)
        page = browser.new_page(viewport={"width": 1600, "height": 900})
        t0 = time.perf_counter()
        server = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:
            while True:  # the page as a user reloads it until the server answers
                if server.poll() is not None:
                    raise SystemExit(f"the inspector exited: {server.stderr.read().decode()[-2000:]}")
                try:
                    page.goto(f"http://127.0.0.1:{port}", timeout=2_000)
                    break
                except Exception:  # noqa: BLE001 - not listening yet
                    if time.perf_counter() - t0 > timeout_s:
                        raise
                    time.sleep(0.05)
            page.get_by_text("CAM_FRONT ·").first.wait_for(timeout=timeout_s * 1000)
            return time.perf_counter() - t0
        finally:
            server.terminate()
            server.wait(30)
            browser.close()


def _tables(root: str, fraction: float) -> None:
    if not os.path.isfile(os.path.join(root, VERSION, "sample_annotation.json")):
        print(f"writing {fraction:g}x trainval tables into {root} ...", file=sys.stderr, flush=True)
        write_tables(root, fraction)
        if os.path.isdir(REAL_SAMPLE):
            copy_frame_files(root, REAL_SAMPLE)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fraction", type=float, default=1.0, help="of trainval's row counts for our index")
    ap.add_argument("--devkit-fraction", type=float, default=None,
                    help="of trainval's row counts for the devkit (and our index beside it); default --fraction")
    ap.add_argument("--devkit-memory-gb", type=float, default=16.0, help="address-space limit of the devkit process")
    ap.add_argument("--workdir", default=None, help="where the tables go (kept); default a temp dir, removed")
    args = ap.parse_args()
    work = args.workdir or tempfile.mkdtemp(prefix="trainval-bench-")
    devkit_fraction = args.devkit_fraction or args.fraction
    env = dict(os.environ, OPENEMMA_CACHE=os.path.join(work, "cache"))
    shutil.rmtree(env["OPENEMMA_CACHE"], ignore_errors=True)
    try:
        root = os.path.join(work, f"tables-{args.fraction:g}")
        _tables(root, args.fraction)
        cold = _child(OURS, [root, VERSION, "open"], env)
        warm = _child(OURS, [root, VERSION, "frames"], env)
        demo = _child(OURS, ["", "", "frames"], dict(os.environ))  # the user's cache: its demo is reused
        shown = {"trainval": inspector_first_frame_s(root, VERSION, env),
                 "demo": inspector_first_frame_s(None, VERSION, dict(os.environ))}
        dk_root = root if devkit_fraction == args.fraction else os.path.join(work, f"tables-{devkit_fraction:g}")
        _tables(dk_root, devkit_fraction)
        if dk_root != root:
            _child(OURS, [dk_root, VERSION, "open"], env)  # builds its index
        warm_dk = warm if dk_root == root else _child(OURS, [dk_root, VERSION, "open"], env)
        devkit = _child(DEVKIT, [VERSION, dk_root], env, args.devkit_memory_gb)
    finally:
        if not args.workdir:
            shutil.rmtree(work, ignore_errors=True)
    rows = [("index, cold (build)", args.fraction, cold), ("index, warm", args.fraction, warm),
            *([("index, warm", devkit_fraction, warm_dk)] if warm_dk is not warm else []),
            ("nuscenes.NuScenes", devkit_fraction, devkit)]
    print(f"{'open':24s} {'size':>10s} {'time s':>9s} {'peak RSS MB':>12s}")
    for name, fraction, r in rows:
        print(f"{name:24s} {fraction:9.3g}x {r.get('open_s', float('nan')):9.2f} "
              f"{r.get('peak_rss_mb', float('nan')):12.0f} {r.get('error', '')}")
    print(f"first frame since start (warm): {warm['first_frame_since_start_s']:.2f} s; keyframe switch "
          f"(frame, image, LiDAR, ego motion): {warm['switch_s'] * 1e3:.1f} ms, demo {demo['switch_s'] * 1e3:.1f} ms")
    print(f"openemma-inspector started to its first keyframe on the page (Chromium open): "
          f"{shown['trainval']:.2f} s on the warm index (target 10 s), {shown['demo']:.2f} s on the demo")
    figures = {"fraction": args.fraction, "devkit_fraction": devkit_fraction, "cold_open_s": cold["open_s"],
               "warm_open_s": warm["open_s"], "cold_peak_rss_mb": cold["peak_rss_mb"],
               "warm_peak_rss_mb": warm["peak_rss_mb"], "first_frame_since_start_s": warm["first_frame_since_start_s"],
               "switch_s": warm["switch_s"], "demo_switch_s": demo["switch_s"],
               "switch_vs_demo_ratio": warm["switch_s"] / demo["switch_s"], "devkit_error": devkit.get("error"),
               "inspector_first_frame_s": shown["trainval"], "demo_inspector_first_frame_s": shown["demo"]}
    if "open_s" in devkit:
        figures.update(devkit_open_s=devkit["open_s"], devkit_peak_rss_mb=devkit["peak_rss_mb"],
                       warm_open_vs_devkit_ratio=warm_dk["open_s"] / devkit["open_s"],
                       rss_vs_devkit_ratio=warm_dk["peak_rss_mb"] / devkit["peak_rss_mb"])
    print_result(figures)


if __name__ == "__main__":
    main()
