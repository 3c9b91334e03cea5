"""Headless Chromium (Debian's, through Playwright) driving a viser page, as ENVIRONMENT.md advises."""
from __future__ import annotations

import os
import shutil
import socket
import tempfile
import time
from pathlib import Path

import pytest

# where browser tests leave screenshots for a person to look at (never compared): $OPENEMMA_TEST_SHOTS
SHOTS = Path(os.environ.get("OPENEMMA_TEST_SHOTS") or Path(tempfile.gettempdir()) / "openemma-test-shots")

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# Toasts (the app's and viser's own "WebGL is running in software mode", which SwiftShader always gets)
# stack over the panels for seconds and take the clicks a test aims at the control below: under load a
# test then waits out its click timeout. In test pages they let clicks through; they are still drawn
# and read as before.
TOASTS_CLICK_THROUGH = """document.addEventListener("DOMContentLoaded", () => {
  const style = document.createElement("style");
  style.textContent = ".mantine-Notifications-root, .mantine-Notifications-root * { pointer-events: none !important; }";
  document.head.appendChild(style);
});"""


class TestBrowser:
    """A Chromium whose every new page and context gets TOASTS_CLICK_THROUGH; otherwise the Browser itself."""

    def __init__(self, chromium):
        self._chromium = chromium

    def new_page(self, **kwargs):
        page = self._chromium.new_page(**kwargs)
        page.add_init_script(TOASTS_CLICK_THROUGH)
        return page

    def new_context(self, **kwargs):
        context = self._chromium.new_context(**kwargs)
        context.add_init_script(TOASTS_CLICK_THROUGH)
        return context

    def __getattr__(self, name):
        return getattr(self._chromium, name)


@pytest.fixture(scope="module")
def browser(app):
    """One headless Chromium per test module, started once the module's `app` fixture serves."""
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        chromium = launch_chromium(p)
        yield TestBrowser(chromium)
        chromium.close()


def launch_chromium(playwright):
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("Chromium not installed (./install.sh --browser installs Debian's chromium)")
    return playwright.chromium.launch(executable_path=exe, args=CHROMIUM_FLAGS)


def wait_until(predicate, timeout_s: float = 30.0, interval_s: float = 0.1, what: str = "condition"):
    """Poll `predicate()` until it returns a truthy value; fail with `what` after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval_s)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


def text_input(page, label: str):
    """The input of a viser text field. Its <label for=...> names an id that is not in the page
    (viser 1.1), so get_by_label finds nothing; the input sits in the label's row instead."""
    return page.locator(f"xpath=//label[normalize-space()='{label}']/ancestor::div[2]//input")


def serve_inspector(**args):
    """The inspector app on a free port for a module-scoped fixture: `yield from serve_inspector(...)`.
    `args` are InspectorArgs fields (dataroot, cache_dir, api_server, ...)."""
    from inspector.app import InspectorArgs, serve
    server, app = serve(InspectorArgs(port=free_port(), **args))
    try:
        yield app
    finally:
        server.stop()


def open_page(app, browser, width: int = 1700, height: int = 1000, settle_s: float = 1.0):
    """A new browser tab on `app`, returned with its Session once that session has drawn its first
    keyframe (and the 3D canvas its first frame)."""
    before = set(app.sessions)
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
    s = wait_until(lambda: next((app.sessions[k] for k in set(app.sessions) - before), None), what="a session")
    wait_until(lambda: s.view is not None, timeout_s=60, what="the first keyframe")
    s.client.get_render(64, 64)  # returns once the first 3D frame is drawn
    time.sleep(settle_s)
    return page, s


def session(app):
    """The Session of an app's one open tab."""
    return next(iter(app.sessions.values()))


def client(app):
    """The viser client of an app's one open tab (for `get_render`)."""
    return next(iter(app.server.get_clients().values()))


def keyframe_number(page):
    """The number box of the Scene tab's Keyframe slider (other tabs' number boxes are in the page too, once
    opened, and may come first)."""
    return page.locator("xpath=//label[normalize-space()='Keyframe']/ancestor::div[2]"
                        "//input[contains(@class, 'mantine-NumberInput-input')]").first


def go_to_keyframe(page, app, index: int):
    """Type a keyframe number into the Scene tab and wait until the tab has drawn it; returns the Session."""
    s = session(app)
    page.get_by_role("tab", name="Scene").click()
    number = keyframe_number(page)
    number.click()
    number.press("Control+A")
    number.press_sequentially(str(index))  # as a user types (a fill of a box the server has just set was undone)
    number.press("Enter")
    number.blur()  # a focused box keeps what was typed: a later move from code would not show in it
    wait_until(lambda: s.view is not None and s.view.frame.index_in_scene == index, what=f"keyframe {index}")
    if s.state.sensor is not None:  # a sweep after this very keyframe: the box held its number, nothing moved
        s.request_keyframe(s.view.frame.scene_name, index)
    wait_until(lambda: s.state.sensor is None, what=f"keyframe {index} itself, not a sweep after it")
    assert s.wait_for_target(30.0) is not None  # drawn, not only loaded
    return s


# --- state a test sets up itself (browser tests pass alone and in any order) ----------------------------------
def open_tab(page, name: str) -> None:
    """Select a tab of the control panel (selecting the selected tab keeps it) and wait until it is shown."""
    tab = page.get_by_role("tab", name=name, exact=True)
    tab.click()
    page.wait_for_function("e => e.getAttribute('aria-selected') === 'true'", arg=tab.element_handle())


def _xpath_literal(text: str) -> str:
    return f"'{text}'" if "'" not in text else f'"{text}"'


def folder_label(page, name: str):
    """The clickable title of a viser folder: a Paper holding the name and the chevron (Folder.tsx), so that
    neither a toast nor another panel's text of the same words matches."""
    return page.locator(f"xpath=//div[contains(@class, 'mantine-Paper-root')][normalize-space() = "
                        f"{_xpath_literal(name)}][*[local-name() = 'svg']]").first


# the folder's title shows a chevron up while it is open; open means the Collapse below it finished growing
_FOLDER_IS = """([e, open]) => {
  const up = e.querySelector('svg').classList.contains('tabler-icon-chevron-up');
  const c = e.nextElementSibling, h = c.getBoundingClientRect().height;
  return open ? up && c.scrollHeight > 0 && h >= c.scrollHeight - 1 : !up && h < 1;
}"""


def open_folder(page, name: str) -> None:
    """Open a viser folder unless it is open (a click on its title toggles it), and wait until it has opened."""
    _set_folder(page, name, True)


def close_folder(page, name: str) -> None:
    """Close a viser folder unless it is closed, and wait until it has closed."""
    _set_folder(page, name, False)


def _set_folder(page, name: str, open_: bool) -> None:
    label = folder_label(page, name)
    label.wait_for(timeout=30_000)
    handle = label.element_handle()
    if label.evaluate("e => e.querySelector('svg').classList.contains('tabler-icon-chevron-up')") != open_:
        label.click()
    page.wait_for_function(_FOLDER_IS, arg=[handle, open_], timeout=30_000)


def show_keyframe(s, scene_name: str, index: int):
    """Move tab `s` to a keyframe from code (Timeline.set_position, as a results row does) and wait until it
    is drawn; returns `s`."""
    s.timeline.set_position(scene_name, index)
    wait_until(lambda: s.view is not None and (s.view.frame.scene_name, s.view.frame.index_in_scene)
               == (scene_name, index), what=f"{scene_name} keyframe {index}")
    assert s.wait_for_target(30.0) is not None  # drawn, not only loaded
    return s


def use_backbone(app, s, key: str = "kinematic", **options) -> None:
    """Load a backbone through the app's BackboneManager (as tab `s`, so no other-tab notice) unless it is
    the one loaded, and wait until `s` plans with it."""
    current = app.backbones.current
    if current.key != key or current.options != options:
        wait_until(lambda: app.backbones.loading is None, timeout_s=120, what="an earlier load to end")
        app.backbones.load(key, by=s.client.client_id, **options)
    label = app.backbones.current.label
    wait_until(lambda: s.state.inputs.backbone == label, what=f"the tab to plan with {label}")
