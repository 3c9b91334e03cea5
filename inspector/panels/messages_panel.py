"""Every message this tab was shown, in full, newest first, below the Run buttons."""
from __future__ import annotations

import threading
import time
from collections import deque

import viser

from ..messages import as_sentence, counted
from ..untrusted import as_html

KEPT = 30


class MessagesPanel:
    """A folder that appears with the first message; its label counts them and marks errors."""

    def __init__(self, gui: viser.GuiApi):
        self.entries: deque[tuple[str, str, str, bool]] = deque(maxlen=KEPT)
        self._lock = threading.Lock()
        self.folder = gui.add_folder("Messages", expand_by_default=False, visible=False)
        with self.folder:
            self.log = gui.add_html("")

    def add(self, title: str, body: str, error: bool) -> None:
        with self._lock:
            self.entries.appendleft((time.strftime("%H:%M:%S"), title, as_sentence(body), error))
            n_errors = sum(e[3] for e in self.entries)
            self.folder.label = f"Messages ({len(self.entries)}" + (f", {counted(n_errors, 'error')})" if n_errors else ")")
            self.folder.visible = True
            self.log.content = "".join(
                f"<div style='font-size:0.8em;margin:0 0 0.5em 0;{'color:#c62828' if err else ''}'>"
                f"<b>{t} · {as_html(title)}</b><br><span style='white-space:pre-wrap'>{as_html(b)}</span></div>"
                for t, title, b, err in self.entries)
