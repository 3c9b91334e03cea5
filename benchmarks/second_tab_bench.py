"""How long a new browser tab takes to show its panels and its first keyframe while another tab is open.

The inspector on the demo, a first Chromium tab open on it; then, `--repeats` times, a second tab is
opened and timed from `page.goto` to: its Session made (the server heard the page), its panels on the page
(the Run button visible), its first keyframe drawn on the server (the view set) and in the page (the 3D
canvas rendered once: `get_render` answered). The first tab's own times are printed beside, from the same
run, and the ratio of the two. Target (issue 25 item 12): the second tab's first keyframe under 3 s on an
idle two-core machine.

    python benchmarks/second_tab_bench.py [--repeats 5]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

from playwright.sync_api import sync_playwright

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import print_result  # noqa: E402

from inspector.app import InspectorArgs, serve  # noqa: E402
from openemma.data import demo_dataroot  # noqa: E402
from tests.browser import free_port, launch_chromium, wait_until  # noqa: E402


def open_tab(browser, app, url: str) -> tuple[object, dict[str, float]]:
    """A new tab on `url`, and the seconds from its goto to each milestone."""
    before = set(app.sessions)
    page = browser.new_page(viewport={"width": 1600, "height": 900})
    t0 = time.perf_counter()
    page.goto(url)
    wait_until(lambda: set(app.sessions) - before, 120, 0.005, what="the tab's session")
    (client_id,) = set(app.sessions) - before
    session = app.sessions[client_id]
    t_session = time.perf_counter() - t0
    page.get_by_role("button", name="Run", exact=True).wait_for(timeout=120_000)
    t_panels = time.perf_counter() - t0
    wait_until(lambda: session.view is not None, 120, 0.005, what="its first keyframe")
    t_keyframe = time.perf_counter() - t0
    session.client.get_render(32, 32)  # answered once the page has drawn its 3D scene
    t_drawn = time.perf_counter() - t0
    return page, {"session_s": t_session, "panels_s": t_panels, "keyframe_s": t_keyframe, "drawn_s": t_drawn}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    demo = demo_dataroot()
    with tempfile.TemporaryDirectory() as tmp:
        server, app = serve(InspectorArgs(dataroot=demo, port=free_port(), cache_dir=tmp))
        url = f"http://127.0.0.1:{server.get_port()}"
        with sync_playwright() as p:
            browser = launch_chromium(p)
            first_page, first = open_tab(browser, app, url)
            time.sleep(2.0)  # the first tab idle, as a user's would be
            seconds: dict[str, list[float]] = {k: [] for k in first}
            for _ in range(args.repeats):
                page, times = open_tab(browser, app, url)
                for k, v in times.items():
                    seconds[k].append(v)
                page.close()
                wait_until(lambda: len(app.sessions) == 1, 60, 0.01, what="the tab's session to end")
            first_page.close()
            browser.close()
        server.stop()
    med = {k: statistics.median(v) for k, v in seconds.items()}
    print(f"a new tab with one tab open, median of {args.repeats} (the first tab of the same run beside it):")
    for key, label in (("session_s", "session made"), ("panels_s", "panels on the page"),
                       ("keyframe_s", "first keyframe drawn (server)"), ("drawn_s", "first 3D frame (page)")):
        print(f"  {label:32s} {med[key]:6.2f} s   (first tab {first[key]:6.2f} s, ratio {med[key] / first[key]:.2f})")
    print_result({**{f"second_tab_{k}": v for k, v in med.items()}, **{f"first_tab_{k}": v for k, v in first.items()},
                  "second_over_first_drawn_ratio": med["drawn_s"] / first["drawn_s"],
                  "target_second_tab_drawn_s": 3.0})


if __name__ == "__main__":
    main()
