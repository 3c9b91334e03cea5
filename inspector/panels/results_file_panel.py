"""Open an evaluation's results.jsonl: its samples worst L2 first; pick one to jump to its keyframe
and see the stored run (prompts, outputs, trajectories, metrics) without running the model."""
from __future__ import annotations

import math
from typing import Callable

import viser

from ..runs import Run

MAX_LISTED = 300
NONE = "(pick a sample)"


def badness(run: Run) -> float:
    """Sort key, worst first: unparsed and failed samples, then the highest L2 avg."""
    r = run.record
    l2 = r.get("l2") or {}
    avg = l2.get("avg")
    if avg is None or (isinstance(avg, float) and math.isnan(avg)):
        return math.inf
    return 1e6 + avg if l2.get("failed") else avg


def row_label(run: Run, index_in_scene: int) -> str:
    r = run.record
    l2 = r.get("l2") or {}
    score = f"L2 {l2['avg']:.2f} m" if l2.get("avg") is not None else r.get("status", "?")
    fail = " FAILED" if l2.get("failed") else ""
    return f"{score}{fail} · {r['scene_name']} #{index_in_scene} · {r['backbone']} · {r['method']} · #{run.run_id}"


class ResultsFilePanel:
    def __init__(self, gui: viser.GuiApi, default_path: str, open_path: Callable[[str], None],
                 open_upload: Callable[[str, bytes], None], jump: Callable[[Run], None]):
        self._runs: dict[str, Run] = {}
        self._jump = jump
        self.path = gui.add_text("Results file", default_path, hint="results.jsonl or its folder, on the server")
        self.open = gui.add_button("Open results", icon=viser.Icon.FOLDER_OPEN)
        self.upload = gui.add_upload_button("Upload results.jsonl", icon=viser.Icon.UPLOAD, mime_type=".jsonl")
        self.summary = gui.add_markdown("")
        self.samples = gui.add_dropdown("Samples, worst first", [NONE], initial_value=NONE)
        self.open.on_click(lambda _: open_path(self.path.value))
        self.upload.on_upload(lambda e: open_upload(e.target.value.name, e.target.value.content))
        self.samples.on_update(lambda _: self._picked())

    def _picked(self) -> None:
        run = self._runs.get(self.samples.value)
        if run is not None:
            self._jump(run)

    def show(self, name: str, runs: list[Run], index_of: Callable[[Run], int], skipped: int) -> None:
        ranked = sorted(runs, key=badness, reverse=True)[:MAX_LISTED]
        self._runs = {row_label(r, index_of(r)): r for r in ranked}
        self.samples.options = [NONE] + list(self._runs)
        self.samples.value = NONE
        note = f"; {skipped} lines name samples not in this dataset" if skipped else ""
        more = f" (the worst {MAX_LISTED} listed)" if len(runs) > MAX_LISTED else ""
        self.summary.content = f"<small>**{name}**: {len(runs)} samples{more}{note}</small>"
