"""Open an evaluation's results.jsonl: its samples worst L2 first; pick one to jump to its keyframe
and see the stored run (prompts, outputs, trajectories, metrics) without running the model.

Files are picked from the results folders the server offers, or uploaded from this browser (up to
MAX_UPLOAD_BYTES, refused as soon as the browser states a larger size)."""
from __future__ import annotations

import math
from typing import Callable

import viser

from openemma.evaluation.results_file import MAX_UPLOAD_BYTES, size_text
from openemma.evaluation.records import invalid_fields_note
from openemma.metrics import finite

from ..messages import counted
from ..offers import Offers
from ..run_store import OpenedResults, Run, l2_avg_text, run_scores
from ..untrusted import as_markdown
from ..uploads import refuse_uploads_over

MAX_LISTED = 300
NONE = "(pick a sample)"
NO_FILES = "(no results files found)"


def badness(run: Run) -> float:
    """Sort key, worst first: unparsed and failed samples, then the highest L2 avg (each run in its method's
    convention)."""
    l2 = run_scores(run.record)
    avg = finite(l2.get("avg"))
    if avg is None:
        return math.inf
    return 1e6 + avg if l2.get("failed") else avg


def row_label(run: Run, index_in_scene: int) -> str:
    r = run.record
    score = l2_avg_text(r) or r.status
    fail = " FAILED" if run_scores(r).get("failed") else ""
    return f"{score}{fail} · {r.scene_name} #{index_in_scene} · {r.backbone} · {r.method} · #{run.run_id}"


def opened_summary(opened: OpenedResults) -> str:
    """What a results file added, as markdown: its samples, its imported runs, its lines that are not a run
    record, and its fields of the wrong type (left out of the runs, named; the file's text escaped)."""
    notes = []
    if opened.imported:
        notes.append(f"{counted(len(opened.imported), 'run')} on samples not in this dataset, listed in the "
                     "**Imported runs** tab")
    if opened.n_not_records:
        notes.append(f"{counted(opened.n_not_records, 'line')} that {'is' if opened.n_not_records == 1 else 'are'} "
                     "not a run record")
    more = f" (the worst {MAX_LISTED} listed)" if len(opened.runs) > MAX_LISTED else ""
    invalid = invalid_fields_note([r.record for r in opened.runs + opened.imported])
    samples = f"{len(opened.runs):,} sample" + ("s" if len(opened.runs) != 1 else "")
    return (f"<small>**{as_markdown(opened.name)}**: {samples}{more}"
            + "".join(f"; {n}" for n in notes) + "</small>"
            + (f"\n\n<small style='color:#b35900'>⚠ {as_markdown(invalid)}</small>" if invalid else ""))


class ResultsFilePanel:
    def __init__(self, gui: viser.GuiApi, offers: Offers, open_path: Callable[[str], None],
                 open_upload: Callable[[str, bytes], None], jump: Callable[[Run], None],
                 notify: Callable[[str, str, bool], None]):
        self._runs: dict[str, Run] = {}  # the samples listed, worst first, by their label
        self._jump, self.offers, self._notify = jump, offers, notify
        roots = ", ".join(f"`{r}`" for r in offers.results_roots) or "none (start with --results-dir)"
        gui.add_markdown(f"<small>Results folders of this server: {as_markdown(roots)}</small>")
        self.file = gui.add_dropdown("Results file", [NO_FILES], initial_value=NO_FILES,
                                     hint="results.jsonl files found in the results folders, newest first")
        self.refresh = gui.add_button("Refresh list", icon=viser.Icon.REFRESH, color="gray")
        self.open = gui.add_button("Open results", icon=viser.Icon.FOLDER_OPEN)
        self.upload = gui.add_upload_button(
            "Upload results.jsonl", icon=viser.Icon.UPLOAD, mime_type=".jsonl",
            hint=f"A results.jsonl of at most {size_text(MAX_UPLOAD_BYTES)} from this computer")
        refuse_uploads_over(gui, self.upload, MAX_UPLOAD_BYTES, self._too_big)
        self.summary = gui.add_markdown("")
        self.samples = gui.add_dropdown("Samples, worst first", [NONE], initial_value=NONE)
        self.refresh.on_click(lambda _: self.list_files())
        self.open.on_click(lambda _: open_path(self.file.value))
        self.upload.on_upload(lambda e: open_upload(e.target.value.name, e.target.value.content))
        self.samples.on_update(lambda _: self._picked())

    @property
    def listed(self) -> dict[str, Run]:
        """The samples listed, worst first, by their label in the list."""
        return dict(self._runs)

    def _too_big(self, name: str, size_bytes: int) -> None:
        self._notify("Upload refused", f"{name} is {size_text(size_bytes)}; uploads are limited to "
                     f"{size_text(MAX_UPLOAD_BYTES)}. Put bigger results files in a results folder of this "
                     "server (--results-dir) and open them from the list.", True)

    def list_files(self) -> None:
        labels = list(self.offers.results_files()) or [NO_FILES]
        keep = self.file.value if self.file.value in labels else labels[0]
        self.file.options = labels
        self.file.value = keep

    def _picked(self) -> None:
        run = self._runs.get(self.samples.value)
        if run is not None:
            self._jump(run)

    def show(self, opened: OpenedResults, index_of: Callable[[Run], int]) -> None:
        runs = opened.runs
        ranked = sorted(runs, key=badness, reverse=True)[:MAX_LISTED]
        self._runs = {row_label(r, index_of(r)): r for r in ranked}
        self.samples.options = [NONE] + list(self._runs)
        self.samples.value = NONE
        self.summary.content = opened_summary(opened)

