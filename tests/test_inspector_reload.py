"""Reloading the page during a long run (issue 25 item 6): the old page's session ends and its run is
cancelled, and the page that opens next says so, with how far it got; the runs made are kept."""
from __future__ import annotations

import time

import pytest

from .browser import serve_inspector, session, wait_until

pytest.importorskip("playwright")


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory, chat):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"),
                               api_server=(f"test-server={chat.url}",))


def open_inspector(app, browser):
    page = browser.new_page(viewport={"width": 1700, "height": 1000})
    n_before = len(app.sessions)
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Run scene").wait_for(timeout=60_000)
    wait_until(lambda: len(app.sessions) > n_before, what="the page's session")
    return page


def test_a_page_reloaded_during_run_every_scene_hears_it_was_cancelled_and_keeps_the_runs(app, browser, chat):
    app.backbones.load("openai-compatible", base_url=chat.url, model="served-model")
    chat.delay_s = 0.3
    page = open_inspector(app, browser)
    try:
        s = session(app)
        wait_until(lambda: s.view is not None, what="a keyframe")
        s.scene_panel.scope.value = "Every scene"
        s.start_scene_run()  # what the Run every scene button does (the click is not what this test is about)
        try:
            wait_until(lambda: s.scene_run.busy and "keyframe 3 of" in s.state.busy_progress, timeout_s=120,
                       what="a few keyframes planned")
        except AssertionError as exc:  # say where it was
            raise AssertionError(f"{exc}; the tab: {s.state.busy} {s.state.busy_progress!r}, "
                                 f"{s.run_status.content!r}, {[m[1:3] for m in s.messages.entries]}") from None
        page.reload()
        page.get_by_text("Cancelled when its page closed").first.wait_for(timeout=60_000)
        page.get_by_text("A page was closed during Run scene: it was cancelled at keyframe").first.wait_for(
            timeout=30_000)
        wait_until(lambda: s.closed, what="the old page's session to end")
        kept = [r for r in app.runs.runs() if r.record.backbone == "served-model"]
        assert len(kept) >= 3  # what it planned before the reload stays
        (new,) = [x for x in app.sessions.values() if x is not s]
        assert not new.scene_run.busy
        n_requests = len(chat.requests)
        time.sleep(3.0)  # a run still going would have sent several requests by now
        assert len(chat.requests) <= n_requests + 1  # at most the one in flight when the page closed
    finally:
        chat.delay_s = 0.0
        page.close()
