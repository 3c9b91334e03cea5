"""The inspector's window as a user meets it: the layout at a laptop's size, messages that can be
read whole, and keyframe input that is never dropped around a scene switch (issue 15, items 2, 11, 13)."""
from __future__ import annotations

import time

import pytest

from inspector.camera_column import CAMERA_PANEL_MAX_PX, camera_panel_px
from inspector.messages import TOAST_CHARS, as_sentence, describe_failure, toast_text

from .browser import keyframe_number, open_page, serve_inspector, text_input, wait_until

pytest.importorskip("playwright")


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"))


def canvas_width(page) -> float:
    return page.evaluate("Math.max(...[...document.querySelectorAll('canvas')].map(c => c.getBoundingClientRect().width))")


def test_the_3d_view_keeps_a_third_of_a_laptop_window(app, browser):
    """At 1280x800 the camera column shrinks so that 3D keeps >= a third of the window (it was 190 px);
    on a wide window it keeps its full width."""
    page, s = open_page(app, browser, 1280, 800)
    try:
        # the page lays its panels out more than once while it loads (the canvas passes through other widths):
        # the column must converge to the width for 1280, within a few pixels, with 3D keeping a third
        wait_until(lambda: canvas_width(page) >= 0.33 * 1280 and
                   abs(s.camera_column.width_px - camera_panel_px(1280)) <= 16, timeout_s=45,
                   what="the 3D view to widen")
        time.sleep(1.5)  # settled: no later message takes the width back
        assert canvas_width(page) >= 0.33 * 1280
        image_px = page.evaluate("Math.max(...[...document.querySelectorAll('img')].map(i => i.getBoundingClientRect().width))")
        assert image_px >= 300  # the camera image stays readable
        # panel titles are shown whole, not cut with an ellipsis
        for title in ("Front camera", "Results"):
            cut = page.get_by_text(title, exact=True).first.evaluate("e => e.scrollWidth > e.clientWidth")
            assert not cut, title
    finally:
        page.close()
    page, s = open_page(app, browser, 1920, 1080)
    try:
        time.sleep(3.0)
        assert s.camera_column.width_px == CAMERA_PANEL_MAX_PX
    finally:
        page.close()


def test_a_long_error_shows_its_title_and_its_whole_text_under_messages(app, browser):
    page, s = open_page(app, browser, 1280, 800)
    try:
        body = ("The model Qwen/Qwen2-VL-7B-Instruct has no weights on this machine. " * 5
                + "Download them with huggingface-cli download Qwen/Qwen2-VL-7B-Instruct, or pick a local folder")
        s.notify("Could not load Qwen2-VL-7B", body, True)
        toast = page.locator(".mantine-Notification-root", has_text="Could not load Qwen2-VL-7B")
        toast.wait_for(timeout=30_000)
        title = toast.locator(".mantine-Notification-title")
        # the title inside the toast's box, measured in one frame once the toast has slid in
        inside = ("e => { const t = e.querySelector('.mantine-Notification-title').getBoundingClientRect(), "
                  "r = e.getBoundingClientRect(); return t.top >= r.top && t.bottom <= r.bottom; }")
        assert title.is_visible()
        wait_until(lambda: toast.evaluate(inside), timeout_s=10, what="the toast's title inside it")
        shown = toast.locator(".mantine-Notification-description").inner_text()
        assert len(shown) < TOAST_CHARS + 60 and shown.endswith("under Messages, below Run.")
        assert toast.locator(".mantine-Notification-description").evaluate("e => e.scrollHeight <= e.clientHeight + 1")
        page.get_by_text("Messages (1, 1 error)").click()
        page.get_by_text("or pick a local folder.", exact=False).first.wait_for(timeout=10_000)  # all of it
    finally:
        page.close()


def test_a_keyframe_typed_while_a_scene_loads_is_applied(app, browser):
    """viser runs the scene switch and the keyframe input in its thread pool; under load the switch
    can still be running when the keyframe arrives. Here the switch is made slow on purpose: the
    keyframe typed meanwhile must win, not snap back to 0."""
    page, s = open_page(app, browser, 1700, 1000)
    try:
        timeline = s.timeline
        configure = timeline.configure_slider

        def slow_configure(scene):
            configure(scene)
            time.sleep(2.0)  # a scene switch on a loaded machine
        timeline.configure_slider = slow_configure
        target = app.scenes[1]
        page.get_by_label("Scene").click()
        page.get_by_role("option", name=target.name).click()
        time.sleep(0.5)  # the switch is under way
        number = keyframe_number(page)
        number.fill("25")
        number.press("Enter")
        wait_until(lambda: s.view.frame.scene_name == target.name and s.view.frame.index_in_scene == 25,
                   timeout_s=45, what="keyframe 25 of the new scene")
        time.sleep(3.0)
        assert (s.view.frame.scene_name, s.view.frame.index_in_scene, timeline.index) == (target.name, 25, 25)
        timeline.configure_slider = configure
        # a plain switch still starts the new scene at keyframe 0
        page.get_by_label("Scene").click()
        page.get_by_role("option", name=app.scenes[2].name).click()
        wait_until(lambda: s.view.frame.scene_name == app.scenes[2].name, what="the next scene")
        assert s.view.frame.index_in_scene == 0 and timeline.index == 0
    finally:
        page.close()


def test_messages_are_sentences_in_the_apps_terms():
    assert as_sentence("Nothing was stored") == "Nothing was stored."
    assert as_sentence("Done?") == "Done?"
    assert describe_failure(FileNotFoundError(2, "No such file or directory", "/x/y.json")) == \
        "No such file or directory (/x/y.json)."
    assert describe_failure(ValueError("the prompt is empty")) == "the prompt is empty."
    unexpected = describe_failure(KeyError("token"))
    assert "unexpected KeyError" in unexpected and "terminal running openemma-inspector" in unexpected
    short = "Wait for it or press Cancel."
    assert toast_text(short) == short
    long = "First sentence here. " * 20
    cut = toast_text(long)
    assert len(cut) <= TOAST_CHARS + 60 and cut.startswith("First sentence here.") and "Messages" in cut


def test_keyboard_shortcuts_step_play_run_and_compare(app, browser):
    page, s = open_page(app, browser, 1700, 1000)
    try:
        page.get_by_role("tab", name="Scene").click()
        page.get_by_role("button", name="Keyboard shortcuts").click()
        page.get_by_text("Previous keyframe").last.wait_for(timeout=10_000)  # the help dialog lists them
        page.get_by_role("button", name="Close").click()
        page.evaluate("document.activeElement && document.activeElement.blur()")  # no field has the focus
        start = s.view.frame.index_in_scene
        page.keyboard.press("L")
        wait_until(lambda: s.view.frame.index_in_scene == start + 1, what="the next keyframe")
        page.keyboard.press("J")
        wait_until(lambda: s.view.frame.index_in_scene == start, what="the previous keyframe")
        token = s.view.frame.sample_token
        for n in (1, 2):
            page.keyboard.press("r")
            wait_until(lambda n=n: len(s.history(token)) == n and s.job is None, what=f"run {n}")
        wait_until(lambda: s.shown is not None and s.shown.run_id == s.history(token)[-1].run_id, what="the new run")
        page.keyboard.press("c")
        wait_until(lambda: s.compare is not None, what="the comparison")
        assert s.compare.run_id == s.history(token)[0].run_id
        page.keyboard.press("c")
        wait_until(lambda: s.compare is None, what="the comparison to stop")
        page.keyboard.press("Space")
        wait_until(lambda: s.view.frame.index_in_scene > start, timeout_s=30, what="play to move on")
        page.keyboard.press("Space")
        wait_until(lambda: not s.timeline.playing, what="play to stop")
        # keys typed into a text field are text, not shortcuts
        page.get_by_role("tab", name="Prompts").click()
        page.get_by_text("Prompt-set file").first.click()  # the folder holding the field
        area = text_input(page, "File name").first
        area.click()
        here, runs = s.view.frame.index_in_scene, len(s.history(s.view.frame.sample_token))
        area.press("r")
        area.press("l")
        time.sleep(2.0)
        assert s.view.frame.index_in_scene == here and len(s.history(s.view.frame.sample_token)) == runs
    finally:
        page.close()
