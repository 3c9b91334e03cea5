"""Tab and button icons read from one open archive, not one archive opening per icon.

viser 1.1 reads each icon by opening its 1.9 MB `tabler-icons.zip` and parsing the archive's whole
index of ~5,000 entries, 90 ms per icon on these machines; the page uses about 30 icons, so the first
tab of a server spent 2.5 s on it before drawing anything. `use_one_archive()` gives viser's modules a
reader that parses the index once and keeps it (through `viser_compat`'s icon hooks). If a viser version
no longer has the archive, it changes nothing.
"""
from __future__ import annotations

import threading
import zipfile
from functools import lru_cache

from .viser_compat import icon_archive, icon_reader, replace_icon_reader


class _Archive:
    def __init__(self, path):
        self._path, self._zip, self._lock = path, None, threading.Lock()

    def read(self, name: str) -> str:
        with self._lock:  # ZipFile reads are not thread-safe; viser builds tabs from many threads
            if self._zip is None:
                self._zip = zipfile.ZipFile(self._path)
            return self._zip.read(f"{name}.svg").decode("utf-8")


def use_one_archive() -> None:
    path = icon_archive()
    if path is None or getattr(icon_reader(), "one_archive", False):
        return
    archive = _Archive(path)

    @lru_cache(maxsize=None)
    def svg_from_icon(icon_name) -> str:
        assert isinstance(icon_name, str)
        return archive.read(icon_name)

    svg_from_icon.one_archive = True
    replace_icon_reader(svg_from_icon)
