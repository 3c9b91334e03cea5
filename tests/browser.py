"""Headless Chromium (Debian's, through Playwright) driving a viser page, as ENVIRONMENT.md advises."""
from __future__ import annotations

import shutil
import socket
import time

import pytest

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def browser(app):
    """One headless Chromium per test module, started once the module's `app` fixture serves."""
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        chromium = launch_chromium(p)
        yield chromium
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
