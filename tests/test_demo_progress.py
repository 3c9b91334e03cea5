"""The demo build shows a keyframe progress bar on a terminal (issue 15 item 18), and none in a log.

One scene is built (the real generator, limited to scene-0002: 40 keyframes, and not a scene that may carry the
12 Hz camera frames between keyframes, which cost more than the keyframes) into a fresh cache, with stderr a
pseudo-terminal, then a plain file.
"""
import contextlib
import fcntl
import functools
import io
import os
import pty
import struct
import sys
import termios
import threading
from pathlib import Path

import pytest

from openemma.demo import build, cache


@pytest.fixture
def one_scene_build(tmp_path, monkeypatch):
    monkeypatch.setenv("OPENEMMA_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(cache, "generate", functools.partial(build.generate, scenes=["scene-0002"]))


@contextlib.contextmanager
def _terminal():
    """A pseudo-terminal (120 columns, as a real one has) as a writable file; a thread keeps reading its
    output (so a long bar never fills its buffer), which `shown` holds once the block ends."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))  # rows, columns
    chunks: list[bytes] = []

    def drain():
        while True:
            try:
                chunk = os.read(master, 1 << 16)
            except OSError:  # the slave side was closed
                return
            if not chunk:
                return
            chunks.append(chunk)
    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    shown: list[str] = []
    try:
        with open(slave, "w", buffering=1) as file:
            yield file, shown
    finally:
        reader.join(timeout=10)
        os.close(master)
        shown.append(b"".join(chunks).decode(errors="replace"))


def test_a_terminal_sees_the_build_progress(one_scene_build, monkeypatch):
    with _terminal() as (file, shown), monkeypatch.context() as patch:  # stderr is restored before it closes
        patch.setattr(sys, "stderr", file)
        root = cache.demo_dataroot()
    (shown,) = shown
    assert not cache.problems(Path(root), cache.content_key())
    assert "openemma: building the synthetic demo dataset" in shown
    assert "openemma: demo dataset: 100%" in shown and "40/40" in shown and "keyframe" in shown
    assert "openemma: demo dataset ready in" in shown


def test_a_log_file_gets_the_two_lines_and_no_bar(one_scene_build, monkeypatch):
    log = io.StringIO()
    monkeypatch.setattr(sys, "stderr", log)
    cache.demo_dataroot()
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith("openemma: building") and lines[1].startswith("openemma: demo dataset ready")
