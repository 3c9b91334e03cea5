"""How long a new browser tab takes to show its panels and its first keyframe while another tab is open.

The inspector on the demo, a first Chromium tab open on it; then, `--repeats` times, a second tab is
opened and timed from `page.goto` to each milestone, every one measured on its own (none waits for another),
and the CPU seconds Chromium's GPU process (SwiftShader draws every page's WebGL there), the pages and the
server used meanwhile, which say where the time went. Before each new tab it waits until Chromium idles
(`wait_idle`), so that no tab is timed against another's first seconds:

- session made (server): the server heard the page and built its Session;
- keyframe sent (server): the Session drew its first keyframe (`session.view` set, its messages queued);
- panels on the page: the Run button laid out in the page;
- camera image shown: the front camera's keyframe image loaded in the page (in place of its black
  placeholder);
- first keyframe drawn (3D): the page's WebGL drew the keyframe's LiDAR points (the first points draw of
  1,000 or more points), i.e. the 3D view shows the keyframe. This is the milestone of the target.

Page times come from the page's own clock (`performance.now()`, whose origin is the navigation), written
by an init script, so that a busy page answering Playwright late does not add to them. The first tab's
times are printed beside, from the same run, and the ratio. Target (issue 25 item 12): the second tab's
first keyframe drawn under 3 s on an idle two-core machine with one tab already open. By default both
pages stay visible, as two windows side by side (the first one draws once a second, viser's heartbeat);
`--first-hidden` freezes the first page, standing in for a tab behind the one in front, which a browser
hides and which then draws nothing (headless Chromium keeps every page visible). `--after-s 2` opens the
first new tab 2 s after the first tab drew instead (the later ones still once Chromium idles).

    python benchmarks/second_tab_bench.py [--repeats 5] [--first-hidden] [--after-s 2]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time

from playwright.sync_api import sync_playwright

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import print_result  # noqa: E402

from inspector.app import InspectorArgs, serve  # noqa: E402
from openemma.data import demo_dataroot  # noqa: E402
from tests.browser import free_port, launch_chromium, wait_until  # noqa: E402

# The page's milestones on its own clock (ms since navigation start), read back once all are in.
PAGE_MARKS = """(() => {
  const marks = window.__benchMarks = {};
  const mark = (name) => { if (marks[name] === undefined) marks[name] = performance.now(); };
  let placeholder = null;
  const look = () => {
    if (marks.panels === undefined) {
      for (const b of document.querySelectorAll("button")) {
        if (b.textContent.trim() === "Run" && b.getClientRects().length > 0) { mark("panels"); break; }
      }
    }
    if (marks.image === undefined) {  // the camera's first image replaces its black placeholder
      for (const img of document.querySelectorAll("img")) {
        if (!img.complete || img.naturalWidth < 160) continue;
        if (placeholder === null) placeholder = img.src;
        else if (img.src !== placeholder) { mark("image"); break; }
      }
    }
  };
  document.addEventListener("DOMContentLoaded", () => {
    new MutationObserver(look).observe(document.body, {subtree: true, childList: true, attributes: true});
    document.addEventListener("load", look, true);  // an <img> finished loading (load does not bubble)
  });
  for (const proto of [WebGL2RenderingContext.prototype, WebGLRenderingContext.prototype]) {
    const draw = proto.drawArrays;
    proto.drawArrays = function (mode, first, count) {
      if (mode === this.POINTS && count >= 1000) mark("points");
      return draw.call(this, mode, first, count);
    };
  }
})();"""
PAGE_KEYS = {"panels": "panels_s", "image": "image_s", "points": "drawn_s"}
IDLE_GPU_SHARE = 0.6  # the GPU process's share of a core below which the open pages count as idle
IDLE_MAX_S = 60.0
TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def _parent_pid(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def chromium_cpu_s() -> dict[str, float]:
    """CPU seconds used so far by the Chromium processes this benchmark started, by kind (gpu: the one GPU
    process, where SwiftShader draws every page's WebGL; renderer: the pages' own), and by this process
    (the inspector's server, with Playwright's client)."""
    me, out = os.getpid(), {"gpu": 0.0, "renderer": 0.0, "browser": 0.0, "server": time.process_time()}
    for name in os.listdir("/proc"):
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/cmdline") as f:
                cmd = f.read()
            if "chromium" not in cmd:
                continue
            pid = int(name)
            while pid > 1 and pid != me:
                pid = _parent_pid(pid)
            if pid != me:
                continue
            with open(f"/proc/{name}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, ValueError):
            continue  # a process that ended meanwhile
        kind = "gpu" if "--type=gpu" in cmd else "renderer" if "--type=renderer" in cmd else "browser"
        out[kind] += (int(fields[11]) + int(fields[12])) * TICK_S
    return out


def watch_server(app, before: set, t0: float, out: dict[str, float], stop: threading.Event) -> None:
    """The server's milestones of the one new session, polled every 5 ms beside the page's."""
    session = None
    while not stop.is_set() and "keyframe_s" not in out:
        if session is None:
            new = set(app.sessions) - before
            if new:
                session = app.sessions[next(iter(new))]
                out["session_s"] = time.perf_counter() - t0
        if session is not None and session.view is not None:
            out["keyframe_s"] = time.perf_counter() - t0
        time.sleep(0.005)


def open_tab(browser, app, url: str) -> tuple[object, dict[str, float]]:
    """A new tab on `url`, and the seconds from its goto to each milestone."""
    page = browser.new_page(viewport={"width": 1600, "height": 900})
    page.add_init_script(PAGE_MARKS)
    server_times: dict[str, float] = {}
    stop = threading.Event()
    cpu0 = chromium_cpu_s()
    t0 = time.perf_counter()
    watcher = threading.Thread(target=watch_server, args=(app, set(app.sessions), t0, server_times, stop))
    watcher.start()
    try:
        page.goto(url)
        page.wait_for_function("() => window.__benchMarks && Object.keys(window.__benchMarks).length === 3",
                               timeout=120_000, polling=100)
        watcher.join(60)
    finally:
        stop.set()
        watcher.join()
    cpu1 = chromium_cpu_s()
    marks = page.evaluate("window.__benchMarks")
    cpu = {f"cpu_{k}_s": cpu1[k] - cpu0[k] for k in cpu0}  # from goto to the last milestone, the first tab's too
    return page, {**server_times, **{PAGE_KEYS[k]: v / 1000.0 for k, v in marks.items()}, **cpu}


def wait_idle() -> float:
    """Seconds until Chromium's GPU process idles (under IDLE_GPU_SHARE of a core for two seconds running).
    A page keeps SwiftShader busy for seconds after its first frame (its environment map, its first shader
    programs): a tab opened meanwhile would be timed against that, not against an idle tab."""
    t0, calm, before = time.perf_counter(), 0, chromium_cpu_s()["gpu"]
    while calm < 2 and time.perf_counter() - t0 < IDLE_MAX_S:
        time.sleep(1.0)
        now = chromium_cpu_s()["gpu"]
        calm, before = (calm + 1 if now - before < IDLE_GPU_SHARE else 0), now
    return time.perf_counter() - t0


def hide(page) -> None:
    """The page frozen, standing in for a browser tab behind another (hidden: it draws nothing)."""
    cdp = page.context.new_cdp_session(page)
    cdp.send("Emulation.setFocusEmulationEnabled", {"enabled": False})
    cdp.send("Page.setWebLifecycleState", {"state": "frozen"})


LABELS = (("session_s", "session made (server)"), ("keyframe_s", "keyframe sent (server)"),
          ("panels_s", "panels on the page"), ("image_s", "camera image shown"),
          ("drawn_s", "first keyframe drawn (3D)"), ("cpu_gpu_s", "CPU s, Chromium's GPU process"),
          ("cpu_renderer_s", "CPU s, the pages"), ("cpu_server_s", "CPU s, server (this process)"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--first-hidden", action="store_true", help="the first tab in the background (frozen)")
    ap.add_argument("--after-s", type=float, default=None,
                    help="open the second tab this many seconds after the first drew, not once Chromium idles")
    args = ap.parse_args()
    demo = demo_dataroot()
    with tempfile.TemporaryDirectory() as tmp:
        server, app = serve(InspectorArgs(dataroot=demo, port=free_port(), cache_dir=tmp))
        url = f"http://127.0.0.1:{server.get_port()}"
        with sync_playwright() as p:
            browser = launch_chromium(p)
            first_page, first = open_tab(browser, app, url)
            if args.after_s is None:
                settle_s = [wait_idle()]  # the first tab done loading and idle, as a user's would be
            else:
                time.sleep(args.after_s)  # a tab opened right after another: still in its first seconds
                settle_s = [args.after_s]
            if args.first_hidden:
                hide(first_page)
            seconds: dict[str, list[float]] = {k: [] for k, _ in LABELS}
            for i in range(args.repeats):
                if i:
                    settle_s.append(wait_idle())
                page, times = open_tab(browser, app, url)
                for k in seconds:
                    seconds[k].append(times[k])
                page.close()
                wait_until(lambda: len(app.sessions) == 1, 60, 0.01, what="the tab's session to end")
            first_page.close()
            browser.close()
        server.stop()
    med = {k: statistics.median(v) for k, v in seconds.items()}
    where = "in the background" if args.first_hidden else "visible beside it"
    print(f"a new tab with one tab open ({where}), seconds from goto, median of {args.repeats} "
          "(the first tab of the same run beside it):")
    for key, label in LABELS:
        print(f"  {label:30s} {med[key]:6.2f} s   (first tab {first[key]:6.2f} s, ratio {med[key] / first[key]:.2f})"
              f"   all: {', '.join(f'{v:.2f}' for v in seconds[key])}")
    print(f"  waited for idle Chromium before each tab: {', '.join(f'{v:.0f}' for v in settle_s)} s")
    print(f"  target: first keyframe drawn (3D) under 3 s: {'met' if med['drawn_s'] < 3.0 else 'not met'}")
    print_result({**{f"second_tab_{k}": v for k, v in med.items()}, **{f"first_tab_{k}": v for k, v in first.items()},
                  "second_over_first_drawn_ratio": med["drawn_s"] / first["drawn_s"],
                  "target_second_tab_drawn_s": 3.0, "first_tab_hidden": args.first_hidden,
                  "idle_wait_s": settle_s})


if __name__ == "__main__":
    main()
