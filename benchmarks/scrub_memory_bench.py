"""Resident memory while a user scrubs through keyframes with detected boxes on.

Each switch used to queue a detection job holding a whole keyframe (RSS 968 -> 2,938 MB over 600
switches); a tab now has at most one job waiting. This switches keyframes as fast as the drawing
thread draws them, with a real Chromium connected and the demo detector on, and prints the
resident memory after 100 switches and after the last, and the jobs ever waiting at once.
Target: RSS after 1,000 switches within 200 MB of RSS after 100.

    python benchmarks/scrub_memory_bench.py [--switches 1000]
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time

import psutil
from playwright.sync_api import sync_playwright

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import print_result  # noqa: E402

from inspector.app import InspectorArgs, serve  # noqa: E402
from openemma.data import demo_dataroot  # noqa: E402
from tests.browser import free_port, launch_chromium, wait_until  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--switches", type=int, default=1000)
    args = ap.parse_args()
    server, app = serve(InspectorArgs(dataroot=demo_dataroot(), port=free_port(), cache_dir=tempfile.mkdtemp()))
    proc = psutil.Process()
    with sync_playwright() as p:
        browser = launch_chromium(p)
        page = browser.new_page()
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        wait_until(lambda: app.sessions, timeout_s=120, what="a session")
        s = next(iter(app.sessions.values()))
        wait_until(lambda: s.view is not None, timeout_s=120, what="the first keyframe")
        keyframes = [(sc.name, i) for sc in app.scenes for i in range(sc.n_keyframes)]
        rss, most_waiting, t0 = {}, 0, time.perf_counter()
        for n in range(1, args.switches + 1):
            s.show_keyframe(*keyframes[n % len(keyframes)])
            most_waiting = max(most_waiting, app.detection_pool._work_queue.qsize())
            if n in (100, args.switches):
                rss[n] = proc.memory_info().rss / 1e6
        seconds = time.perf_counter() - t0
        browser.close()
    server.stop()
    growth = rss[args.switches] - rss[100]
    print(f"{args.switches} switches in {seconds:.0f} s; RSS after 100: {rss[100]:.0f} MB, after "
          f"{args.switches}: {rss[args.switches]:.0f} MB (growth {growth:+.0f} MB, target under 200); "
          f"detection jobs waiting at most: {most_waiting}")
    print_result({"rss_after_100_mb": rss[100], "rss_after_last_mb": rss[args.switches], "rss_growth_mb": growth,
                  "detection_jobs_waiting_max": most_waiting, "switches": args.switches, "wall_s": seconds})


if __name__ == "__main__":
    main()
