"""The shown run's record as JSON, as `results.jsonl` holds it (pretty-printed): a collapsed folder with the
text, a Copy button and a Download button, for whoever wants the raw fields rather than the panels' reading.

The text is escaped into a `<pre>`; the Copy button's script is ours and fixed, and copies that element's
text (the clipboard API where the page is a secure context, else a selection and the copy command)."""
from __future__ import annotations

import itertools
import json
from collections.abc import Callable

import viser

from openemma.evaluation.records import RunRecord

from ..run_store import Run
from ..untrusted import as_html

_ids = itertools.count(1)  # one element id per panel, so two panels on a page never copy each other's text
EMPTY = "<div style='font-size:0.8em;color:#777'>No run shown on this keyframe: Run, or pick one above.</div>"
PRE_STYLE = ("max-height:420px;overflow:auto;font-size:0.72em;line-height:1.35;margin:0;padding:6px;"
             "background:#f6f6f6;border:1px solid #ddd;border-radius:4px;white-space:pre")


def record_json_text(record: RunRecord) -> str:
    """The record as `results.jsonl` writes it, indented, characters beyond ASCII kept as they are."""
    return json.dumps(record.to_json(), indent=2, ensure_ascii=False)


def record_json_file_name(run: Run) -> str:
    return f"run-{run.run_id}-{run.record.sample_token[:8]}.json"


def _copy_script(element_id: str) -> str:
    """The Copy button's onclick: the element's text to the clipboard, then a word on the button."""
    return ("const e=document.getElementById('" + element_id + "'),b=this,t=e.textContent;"
            "const done=()=>{b.textContent='Copied';setTimeout(()=>{b.textContent='Copy'},1500)};"
            "const fallback=()=>{const r=document.createRange();r.selectNodeContents(e);"
            "const s=window.getSelection();s.removeAllRanges();s.addRange(r);document.execCommand('copy');done()};"
            "if(navigator.clipboard&&window.isSecureContext){navigator.clipboard.writeText(t).then(done,fallback)}"
            "else{fallback()}")


def record_json_html(text: str, element_id: str, title: str) -> str:
    """The JSON text escaped into a scrolling `<pre>` under its title, with a Copy button."""
    button = (f"<button type='button' onclick=\"{as_html(_copy_script(element_id))}\" style='font-size:0.8em;"
              "padding:2px 10px;margin:0 0 4px 0;cursor:pointer'>Copy</button>")
    return (f"<div style='font-size:0.8em;margin-bottom:4px'>{as_html(title)} · {len(text.encode('utf-8')):,} "
            f"bytes</div>{button}<pre id='{element_id}' style='{PRE_STYLE}'>{as_html(text)}</pre>")


class RecordJsonPanel:
    """A folder (collapsed) with the shown run's record: `show(run, title)` on every redraw sends the text
    only when the shown run changed; Download sends it as a file through `send_file(name, bytes)`."""

    def __init__(self, gui: viser.GuiApi, send_file: Callable[[str, bytes], None]):
        self.element_id = f"openemma-record-json-{next(_ids)}"
        self._send_file = send_file
        self._shown: tuple[int, int] | None = None  # (run id, id of its record) on screen
        self.run: Run | None = None
        self.text = ""
        with gui.add_folder("Shown run's record (JSON)", expand_by_default=False):
            self.download = gui.add_button("Download JSON", icon=viser.Icon.DOWNLOAD, disabled=True,
                                           hint="the shown run's record as a .json file")
            self.body = gui.add_html(EMPTY)
        self.download.on_click(lambda _: self._download())

    def show(self, run: Run | None, title: str = "") -> None:
        key = (run.run_id, id(run.record)) if run is not None else None
        if key == self._shown:
            return
        self._shown, self.run = key, run
        self.text = record_json_text(run.record) if run is not None else ""
        self.download.disabled = run is None
        self.body.content = record_json_html(self.text, self.element_id, title) if run is not None else EMPTY

    def _download(self) -> None:
        run, text = self.run, self.text
        if run is not None:
            self._send_file(record_json_file_name(run), text.encode("utf-8"))
