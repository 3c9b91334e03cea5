"""The inspector on the one real nuScenes keyframe: a scene of one keyframe and no ground-truth future, and no
map layer (its dataroot has no map expansion), which the Layers panel says."""
from __future__ import annotations

import pytest

from .browser import open_page, serve_inspector, wait_until

pytest.importorskip("playwright")


@pytest.fixture(scope="module")
def app(real_sample_root, tmp_path_factory):
    yield from serve_inspector(dataroot=real_sample_root, cache_dir=tmp_path_factory.mktemp("real-cache"))


def test_one_keyframe_gets_no_slider_and_no_failure_verdict_without_ground_truth(app, browser):
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    try:
        page.goto(f"http://127.0.0.1:{app.server.get_port()}")
        page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
        s = wait_until(lambda: next(iter(app.sessions.values()), None), what="a session")
        wait_until(lambda: s.view is not None, what="the keyframe")
        assert not s.timeline.slider.visible and not s.timeline.steps.visible
        page.get_by_text("1 keyframe").first.wait_for(timeout=30_000)
        page.get_by_role("button", name="Run", exact=True).click()
        wait_until(lambda: s.shown is not None and s.job is None, timeout_s=60, what="the kinematic run")
        assert s.shown.record.gt_future_xy == []  # nothing after the only keyframe
        assert ">ok<" not in s.results.metrics.content and "FAILED" not in s.results.metrics.content
    finally:
        page.close()


def test_the_real_sample_has_no_map_layer_and_says_so(app, browser):
    page, s = open_page(app, browser, 1600, 950)
    try:
        assert s.view.map is None
        assert not any(n.visible for n in (s.layers.map_drivable, s.layers.map_crossings,
                                           s.layers.map_lane_dividers, s.layers.map_road_dividers))
        assert all(s.layers_panel.toggles[name].disabled for name in ("map_drivable", "map_crossings", "map_dividers"))
        page.get_by_text("No map here").wait_for(timeout=30_000)
    finally:
        page.close()
