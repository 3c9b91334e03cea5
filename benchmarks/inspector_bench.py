"""Server-side time of an inspector keyframe switch beside the devkit's own rendering, and memory.

A switch is what happens when the slider moves to a keyframe not seen before: load the Frame
(image, LiDAR, boxes, ego motion), update every 3D node and redraw the image panel, with a real
Chromium client connected (so every message is serialized and sent). The baseline is the devkit's
`render_sample_data` of the same CAM_FRONT (image + boxes) and `render_pointcloud_in_image` (LiDAR
projected into it), each saved to a PNG with matplotlib's Agg backend. Interleaved, one run.
Then Run scene: every keyframe of a scene not seen before (40 in the demo) planned with the kinematic
baseline through the session's scene run, frames loaded as it goes, timed from the press to the end.
Then the same switch with six runs on screen (issue 17, item 4): the scene run's runs shown and five
other models' runs of a results file compared with them (each drawn in 3D, on the image and in the plots,
their texts side by side, the scene's better and worse keyframes), interleaved with the switch showing the
scene run's runs alone.
Targets: switch / render_sample_data at most 0.1; median switch under 100 ms on 2 cores;
resident memory with the demo loaded and no model under 1.5 GB; the scene run under 5 s; the switch with
six runs compared under 100 ms.

    python benchmarks/inspector_bench.py [--keyframes 20]
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import psutil  # noqa: E402
from playwright.sync_api import sync_playwright  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import print_result  # noqa: E402

from inspector.app import InspectorArgs, serve  # noqa: E402
from openemma.data import demo_dataroot  # noqa: E402
from tests.browser import free_port, launch_chromium, wait_until  # noqa: E402
from tests.test_inspector_compare import OTHER_MODELS, other_model_record  # noqa: E402


def settle(app, session) -> None:
    """Wait for what the last switch started in the background to end, the neighbours' prefetch and the
    detector's boxes (a user steps at human pace, while this loop would switch again at once), then
    forget every loaded keyframe: the next one loads."""
    wait_until(lambda: not app.frames._pending and not session.detection.busy, 60, 0.005, what="the background")
    app.frames._views.clear()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keyframes", type=int, default=20)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        server, app = serve(InspectorArgs(dataroot=demo_dataroot(), port=free_port(), cache_dir=tmp))
        with sync_playwright() as p:
            browser = launch_chromium(p)
            page = browser.new_page(viewport={"width": 1600, "height": 900})
            page.goto(f"http://127.0.0.1:{server.get_port()}")
            wait_until(lambda: app.sessions and next(iter(app.sessions.values())).view is not None, 120,
                       what="the first keyframe")
            session = next(iter(app.sessions.values()))
            time.sleep(3.0)
            nusc = app.dataset.nusc
            scene = app.scenes[1].name
            tokens = app.dataset.sample_tokens(scene)[: args.keyframes]
            switch, render, lidar_img = [], [], []
            for i, token in enumerate(tokens):
                settle(app, session)  # a keyframe not seen before, the server otherwise idle: loading counts
                t0 = time.perf_counter()
                session.show_keyframe(scene, i)
                switch.append(time.perf_counter() - t0)
                sample = nusc.get("sample", token)
                t0 = time.perf_counter()
                nusc.render_sample_data(sample["data"]["CAM_FRONT"], out_path=os.path.join(tmp, "rsd.png"),
                                        verbose=False)
                plt.close("all")
                render.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                nusc.render_pointcloud_in_image(token, camera_channel="CAM_FRONT",
                                                out_path=os.path.join(tmp, "pc.png"), verbose=False)
                plt.close("all")
                lidar_img.append(time.perf_counter() - t0)
            rss_gb = psutil.Process().memory_info().rss / 1e9
            run_scene = app.scenes[2].name  # no keyframe of it loaded or planned yet
            session.timeline.set_position(run_scene, 0)
            session.wait_for_target(30.0)
            n_run = len(app.dataset.sample_tokens(run_scene))
            app.frames._views.clear()
            t0 = time.perf_counter()
            session.start_scene_run()  # Keyframes: This scene (the default), the scene on screen
            wait_until(lambda: not session.scene_run.busy, 300, 0.005, what="the scene run")
            scene_run_s = time.perf_counter() - t0
            planned = sum(session.lookup(session.run_key(t)) is not None for t in app.dataset.sample_tokens(run_scene))
            torch_loaded = "torch" in sys.modules
            compare_tokens = app.dataset.sample_tokens(run_scene)[: args.keyframes]
            ours = [session.lookup(session.run_key(t)).record for t in app.dataset.sample_tokens(run_scene)]
            app.add_results("other models", [other_model_record(r, name, f) for name, f in OTHER_MODELS.items()
                                             for r in ours], session.own_runs, session.own_imported, 0)
            others = session.own_runs.history(compare_tokens[0])
            slots = others
            six, shown_only = [], []
            for i in range(len(compare_tokens)):
                for compared, times in ((others, six), ([], shown_only)):
                    session.pick_compare(None)
                    for run in compared:
                        session.add_compare(run)
                    settle(app, session)
                    t0 = time.perf_counter()
                    session.show_keyframe(run_scene, i)
                    times.append(time.perf_counter() - t0)
                    assert sum(r is not None for r in session.compared) == len(compared)
            browser.close()
        server.stop()
    med = {k: statistics.median(v) for k, v in (("switch", switch), ("render", render), ("lidar", lidar_img))}
    print(f"{len(tokens)} keyframes of {scene}, Chromium connected")
    print(f"  inspector keyframe switch (load + every node + image panel): median {med['switch'] * 1e3:7.1f} ms, "
          f"max {max(switch) * 1e3:.1f} ms")
    print(f"  devkit render_sample_data(CAM_FRONT):                          median {med['render'] * 1e3:7.1f} ms")
    print(f"  devkit render_pointcloud_in_image(CAM_FRONT):                  median {med['lidar'] * 1e3:7.1f} ms")
    print(f"  resident memory with the demo loaded, no model: {rss_gb:.2f} GB (torch imported: {torch_loaded})")
    print(f"  keyframe switch with 6 runs (1 shown + {len(slots)} compared), {len(six)} keyframes of {run_scene}: "
          f"median {statistics.median(six) * 1e3:.1f} ms, max {max(six) * 1e3:.1f} ms "
          f"(the shown run alone, interleaved: median {statistics.median(shown_only) * 1e3:.1f} ms)")
    print(f"  Run scene, kinematic baseline: {planned} of {n_run} keyframes of {run_scene} planned in "
          f"{scene_run_s:.2f} s "
          f"({scene_run_s / n_run * 1e3:.0f} ms per keyframe)")
    print_result({"switch_median_s": med["switch"], "switch_max_s": max(switch),
                  "render_sample_data_median_s": med["render"], "render_pointcloud_in_image_median_s": med["lidar"],
                  "switch_vs_render_sample_data_ratio": med["switch"] / med["render"],
                  "switch_vs_render_pointcloud_in_image_ratio": med["switch"] / med["lidar"],
                  "switch_6_runs_median_s": statistics.median(six), "switch_6_runs_max_s": max(six),
                  "switch_shown_only_median_s": statistics.median(shown_only),
                  "rss_gb": rss_gb, "scene_run_keyframes": n_run, "scene_run_s": scene_run_s,
                  "target_ratio_max": 0.1, "target_switch_median_s": 0.1, "target_rss_gb": 1.5,
                  "target_scene_run_s": 5.0,
                  "target_switch_6_runs_median_s": 0.1})


if __name__ == "__main__":
    main()
