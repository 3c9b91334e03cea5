"""The prompt lab: a wide editor, the diff against a saved set, the prompts a run sent, named variants.

The Prompts tab's editors are a narrow column; engineering a prompt by hand needs the text wide,
the placeholders at hand, the edit seen as a diff, and the exact texts the shown run sent. The lab
is a floating window over the 3D view, opened from the Prompts tab. It edits the same prompts as
the tab (through `PromptPanel`, so validation and the Run button's refusal stay in one place).
viser's text box sends its text, not its cursor, so a placeholder button puts `{name}` where the user's last
edit ended (found from the text before and after it), or at the end before any.
Everything shown from prompts and runs is text a user or a model wrote: it goes through `as_html`.
"""
from __future__ import annotations

import difflib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import viser

from openemma.evaluation.records import Experiment, RunRecord
from openemma.planner import METHOD_SPECS
from openemma.planner.methods import TRAJECTORY
from openemma.planner.settings import RunSettings
from openemma.prompts import PLACEHOLDER_HELP, PLACEHOLDERS, PromptError, PromptSet

from ..backbone_manager import LoadedBackbone
from ..camera_column import AdaptiveCameraColumn
from ..messages import describe_failure
from ..run_store import Run
from ..untrusted import as_html
from ..variants import Variant, VariantBook, VariantError, clean_name
from ..viser_compat import MANTINE_SCROLL_CONTENT, MANTINE_TEXTAREA
from .prompt_panel import TITLES, PromptPanel, confirm_replace

DEFAULT_SET = "default set"
STAGE_TITLES = {"scene_description": "Stage 1 · scene description", "critical_objects": "Stage 1 · critical objects",
                "driving_intent": "Stage 1 · driving intent", TRAJECTORY: "Stage 2 · trajectory"}
PRE = ("<pre style='white-space:pre-wrap;user-select:text;font-size:0.8em;margin:0 0 0.6em 0;padding:0.4em;"
       "background:rgba(128,128,128,0.08);border-radius:4px'>{}</pre>")
# viser's text areas grow to 6 rows at most; the lab's editor takes the window's height instead. The rule
# applies to the text areas of the scroll area that holds the marker, i.e. the lab's Edit tab alone.
TALL_EDITOR = (f"<style>{MANTINE_SCROLL_CONTENT}:has(.oe-lab-editor) {MANTINE_TEXTAREA}"
               "{min-height:max(12em, calc(100vh - 380px)) !important;font-family:monospace}</style>"
               "<span class='oe-lab-editor'></span>")


def _update(handle, prop: str, value) -> None:
    """Set a prop only when it changes: the runs list refreshes the lab on every redraw."""
    if getattr(handle, prop) != value:
        setattr(handle, prop, value)


def diff_html(current: PromptSet, base: PromptSet, base_name: str) -> str:
    """The unified diff of every prompt that differs, as escaped HTML with + green and - red."""
    keys = current.differs_from(base)
    if not keys:
        return f"<div style='padding:0 0.5em'><small>The prompts on screen are the same as the " \
               f"{as_html(base_name)}.</small></div>"
    colours = {"+": "background:rgba(46,160,67,0.18)", "-": "background:rgba(248,81,73,0.18)", "@": "color:#888"}
    rows = []
    for key in keys:
        lines = difflib.unified_diff(base.prompts[key].splitlines(), current.prompts[key].splitlines(),
                                     fromfile=f"{base_name} · {TITLES[key]}", tofile=f"on screen · {TITLES[key]}",
                                     lineterm="", n=2)
        for line in lines:
            head = line.startswith(("---", "+++"))
            style = "font-weight:600" if head else colours.get(line[:1], "")
            rows.append(f"<div style='{style}'>{as_html(line) or '&nbsp;'}</div>")
        rows.append("<div>&nbsp;</div>")
    return ("<div style='font-family:monospace;font-size:0.78em;white-space:pre-wrap;padding:0 0.5em'>"
            + "".join(rows) + "</div>")


def image_note(n_images: int) -> str:
    """What went with each request besides its text."""
    if n_images <= 0:
        return "no image sent (this backbone reads text only)"
    if n_images == 1:
        return "image sent with this text: the front camera at this keyframe"
    before = n_images - 1
    return (f"{n_images} images sent with this text: the front camera at the {before} keyframe{'s' if before > 1 else ''} "
            "before this one, then at this one")


def sent_parts(record: RunRecord) -> list[tuple[str, str, bool]]:
    """(title, text, comes with the images) of each text the run sent, in order: the system prompt
    once when every stage had the same one, then each stage's prompt with its placeholders filled."""
    stages = list(record.stages.items())
    systems = {st.system for _, st in stages if not st.edited}
    shared = len(systems) == 1
    parts = [("System (sent with every request)", next(iter(systems)), False)] if shared else []
    for name, st in stages:
        title = STAGE_TITLES.get(name, name)
        if st.edited:
            parts.append((f"{title} · typed by hand, not sent", st.output, False))
            continue
        if not shared:
            parts.append((f"{title} · system", st.system, False))
        parts.append((title, st.prompt, True))
    return parts


def sent_html(record: RunRecord, heading: str) -> str:
    note = image_note(record.n_images)
    out = [(f"<div style='padding:0 0.5em'><div style='font-size:0.85em;margin-bottom:0.4em'><b>{as_html(heading)}"
           "</b></div>")]
    mark = "IMAGE" if record.n_images > 0 else "NO IMAGE"
    for title, text, with_images in sent_parts(record):
        badge = (f"<div style='font-size:0.75em;color:#1864ab;margin:0.1em 0'><b style='border:1px solid;"
                 f"border-radius:3px;padding:0 0.3em'>{mark}</b> {as_html(note)}</div>"
                 if with_images else "")
        out.append(f"<div style='font-size:0.8em;font-weight:600'>{as_html(title)}</div>{badge}"
                   + PRE.format(as_html(text)))
    if record.retries:
        out.append(f"<small>Stage 2 was asked {record.retries + 1:d} times; the text above is the last one sent."
                   "</small>")
    return "".join(out) + "</div>"


def sent_text(record: RunRecord, heading: str) -> str:
    """The same as plain text, for the download."""
    note = image_note(record.n_images)
    blocks = [heading]
    for title, text, with_images in sent_parts(record):
        blocks.append(f"===== {title} =====" + (f"\n[{note}]" if with_images else "") + "\n" + text)
    return "\n\n".join(blocks) + "\n"


def edit_end(before: str, after: str) -> int:
    """Where in `after` the edit that made it of `before` ends: the cursor after typing, pasting or deleting
    there (a text box's update carries its text, not its cursor)."""
    prefix = len(os.path.commonprefix([before, after]))
    suffix, room = 0, min(len(before), len(after)) - prefix
    while suffix < room and before[-1 - suffix] == after[-1 - suffix]:
        suffix += 1
    return len(after) - suffix


def insert_placeholder(text: str, at: int | None, placeholder: str) -> tuple[str, int]:
    """`text` with `placeholder` put at `at` (None: the end), a space between it and a word it would touch;
    and the position just after it."""
    at = len(text) if at is None else max(0, min(at, len(text)))
    before, after = text[:at], text[at:]
    head = "" if not before or before[-1] in " \n([" else " "
    tail = "" if not after or after[0] in " \n.,:;)]" else " "
    return before + head + placeholder + tail + after, len(before + head + placeholder)


@dataclass(frozen=True)
class LabServices:
    """What the lab needs of its tab besides the Prompts tab's panel it edits (the view provides it)."""
    camera_column: AdaptiveCameraColumn  # folds to its rail while the lab covers the page
    loaded: Callable[[], LoadedBackbone]  # the backbone a run started now uses
    run_settings: Callable[[], RunSettings]  # the planner inputs a run started now uses
    show_settings: Callable[[dict], None]  # a loaded variant's stored settings into the tab's switches
    notify: Callable[[str, str, bool], None]  # (title, body, error)
    redraw: Callable[[], None]


class PromptLab:
    """The lab window of one tab: opened from the Prompts tab, floating over the 3D view."""

    def __init__(self, gui: viser.GuiApi, prompt_panel: PromptPanel, services: LabServices, variants_dir: Path):
        self.gui, self.prompt_panel, self.services = gui, prompt_panel, services
        self.book = VariantBook(variants_dir)
        self.shown: Run | None = None
        self._last_text, self._caret = "", None  # the box's text as last seen, and where the user's last edit ended
        self._experiment: Experiment | None = None  # the current inputs' experiment, as last shown
        self._diff_bases: dict[str, PromptSet] = {}
        self.opener = gui.add_button("Open the prompt lab", icon=viser.Icon.FLASK,
                                     hint="a wide editor, the diff, the prompts the shown run sent, named variants")
        self.opener.on_click(lambda _: self.set_open(True))
        self.panel = gui.add_panel(visible=False)
        with self.panel.add_tab("Edit", icon=viser.Icon.PENCIL):
            gui.add_markdown("<small>The same prompts as the Prompts tab. A placeholder button puts the placeholder "
                             "where you last typed in the box (the page does not send where the cursor is; before "
                             "any typing, at the end); drag the box's corner to make it taller.</small>")
            self.key = gui.add_dropdown("Prompt", [TITLES["system"]], initial_value=TITLES["system"])
            self.insert = gui.add_button_group("Insert", ["{n_future}"])
            self.help = gui.add_html("")
            self.text = gui.add_text("Text", "", multiline=True)
            gui.add_html(TALL_EDITOR)
            self.error = gui.add_html("")
            self._close_button()
        with self.panel.add_tab("Diff", icon=viser.Icon.GIT_COMPARE):
            self.against = gui.add_dropdown("Against", [DEFAULT_SET], initial_value=DEFAULT_SET)
            rescan = gui.add_button("Rescan saved sets", icon=viser.Icon.REFRESH, color="gray")
            self.diff = gui.add_html("")
            self._close_button()
        with self.panel.add_tab("Sent", icon=viser.Icon.SEND):
            self.sent = gui.add_html("")
            self.download = gui.add_button("Download as text", icon=viser.Icon.DOWNLOAD, disabled=True)
            self._close_button()
        with self.panel.add_tab("Variants", icon=viser.Icon.TAGS):
            gui.add_markdown("<small>A variant is the prompts, the backbone with its options, the method and the "
                             "planner inputs. Runs are listed by their variant's name, time and L2.</small>")
            self.name = gui.add_text("Variant name", "")
            self.rename = gui.add_button("Name this variant", icon=viser.Icon.TAG)
            self.save = gui.add_button("Save variant", icon=viser.Icon.DEVICE_FLOPPY)
            self.holds = gui.add_html("")
            self.saved = gui.add_dropdown("Saved variants", ["(none saved)"], initial_value="(none saved)")
            self.load = gui.add_button("Load variant", icon=viser.Icon.FOLDER_OPEN)
            self._close_button()
        self.key.on_update(lambda _: self._show_key())
        self.insert.on_click(lambda e: self._insert(e.target.value))
        self.text.on_update(lambda e: self._typed(by_user=e.client is not None))
        self.against.on_update(lambda _: self._show_diff())
        rescan.on_click(lambda _: self._list_saved())
        self.download.on_click(lambda e: self._download(e.client))
        self.rename.on_click(lambda _: self.rename_variant())
        self.save.on_click(lambda _: self.save_variant())
        self.load.on_click(lambda _: self._load())
        prompt_panel.add_listener(self.refresh)
        self._list_saved()

    def _close_button(self) -> None:
        self.gui.add_button("Close the lab", icon=viser.Icon.X, color="gray").on_click(lambda _: self.set_open(False))

    # --- the window ---------------------------------------------------------------------------------
    def set_open(self, is_open: bool) -> None:
        """Show the lab as a window over most of the page: a float cannot cover docked panels, so the
        camera column folds to its rail while the lab is open (the Run button's panel stays)."""
        column = self.services.camera_column
        if is_open:
            column.cover(self.panel)
            self.refresh()
            self._list_saved()
        else:
            column.uncover(self.panel)
        self.panel.visible = is_open
        self.opener.disabled = is_open

    # --- the current inputs -------------------------------------------------------------------------
    def current(self) -> Variant:
        """The variant of a run started now, under its given or default name."""
        loaded = self.services.loaded()
        variant = Variant("", self.prompt_panel.prompts, loaded.label, self.prompt_panel.method_name,
                          self.services.run_settings().identity(), loaded.key, dict(loaded.options))
        variant.name = self.book.name_of(variant.experiment)
        return variant

    def refresh(self) -> None:
        """Follow the inputs: the prompt list of the method, the editor, the diff and the variant's name."""
        panel = self.prompt_panel
        self.book.remember(panel.prompts)
        used = ["system"] + [k for st in METHOD_SPECS[panel.method_name].stages for k in (st.key, st.carried_key) if k]
        titles = [TITLES[k] for k in used]
        if tuple(self.key.options) != tuple(titles):
            keep = self.key.value if self.key.value in titles else titles[-1]
            self.key.options = titles
            self.key.value = keep
        self._show_key()
        self._show_diff()
        variant = self.current()
        if variant.experiment != self._experiment:
            self._experiment = variant.experiment
            self.name.value = variant.name
            self.holds.content = self._holds_html(variant)

    def _key(self) -> str:
        return next(k for k, t in TITLES.items() if t == self.key.value)

    def _show_key(self) -> None:
        key = self._key()
        _update(self.insert, "options", tuple(f"{{{n}}}" for n in PLACEHOLDERS[key]))
        _update(self.help, "content", "<div style='padding:0 0.5em'><small>" + " · ".join(f"<code>{{{n}}}</code> {as_html(PLACEHOLDER_HELP[n])}"
                                                   for n in PLACEHOLDERS[key]) + "</small></div>")
        self.text.value = self.prompt_panel.editors[key].value
        problem = self.prompt_panel.problem_of(key)
        _update(self.error, "content",
                "" if problem is None else f"<div style='padding:0 0.5em;font-size:0.85em;color:#c62828'>⚠ "
                                           f"{as_html(problem)}</div>")

    def _typed(self, by_user: bool) -> None:
        """The box changed: where the user's edit ended is where a placeholder goes next (a text set from here,
        another prompt shown or a placeholder put in, sends it back to the end)."""
        self._caret = edit_end(self._last_text, self.text.value) if by_user else None
        self._last_text = self.text.value
        self.prompt_panel.editors[self._key()].value = self.text.value  # validated there; refresh follows

    def _insert(self, placeholder: str) -> None:
        text, caret = insert_placeholder(self.text.value, self._caret, placeholder)
        self.text.value = text
        self._caret = caret  # after it: the next one follows it

    # --- the diff -----------------------------------------------------------------------------------
    def _list_saved(self) -> None:
        """The sets the diff can be against: the default, the prompts folder's files, the saved variants."""
        bases = {DEFAULT_SET: PromptSet.default()}
        folder = self.prompt_panel.save_dir
        for path in sorted(folder.glob("*.y*ml")) if folder.is_dir() else []:
            try:
                bases[f"saved set {path.name}"] = PromptSet.load(path)
            except PromptError:
                continue
        saved = self.book.saved()
        for name, path in saved.items():
            try:
                bases[f"variant {name}"] = self.book.read(path).prompts
            except VariantError:
                continue
        self._diff_bases = bases
        keep = self.against.value if self.against.value in bases else DEFAULT_SET
        self.against.options = list(bases)
        self.against.value = keep
        names = list(saved) or ["(none saved)"]
        self.saved.options = names
        self.saved.value = self.saved.value if self.saved.value in names else names[0]
        self._show_diff()

    def _show_diff(self) -> None:
        base = self._diff_bases.get(self.against.value, PromptSet.default())
        _update(self.diff, "content", diff_html(self.prompt_panel.prompts, base, self.against.value))

    # --- the shown run ------------------------------------------------------------------------------
    def run_label(self, run: Run) -> str:
        """A run under its variant's name; one whose prompt texts this tab never had, under its experiment."""
        exp = run.record.experiment
        if self.book.is_named(exp) or self.book.prompts_of(exp.prompt_hash) is not None:
            return run.label_as(self.book.name_of(exp))
        return run.label

    def show_run(self, run: Run | None) -> None:
        """Show the exact prompts `run` sent (the runs list calls this whenever it is drawn)."""
        self.refresh()
        if run is self.shown and run is not None:
            return
        self.shown = run
        if run is None:
            self.sent.content = "<small>No run is shown on this keyframe: press Run, or pick one in the Runs tab.</small>"
        elif not run.record.stages:
            self.sent.content = "<small>This run stored no prompts (its results file has no stages).</small>"
        else:
            self.sent.content = sent_html(run.record, self.run_label(run))
        self.download.disabled = run is None or not run.record.stages

    def _download(self, client) -> None:
        run = self.shown
        if run is None or client is None:
            return
        client.send_file_download(f"run-{run.run_id}-prompts.txt",
                                  sent_text(run.record, self.run_label(run)).encode("utf-8"), save_immediately=True)

    # --- variants -----------------------------------------------------------------------------------
    @staticmethod
    def _holds_html(v: Variant) -> str:
        inputs = ", ".join(f"{k} {val}" for k, val in sorted(v.settings.items())) or "defaults"
        options = ", ".join(f"{k} {val}" for k, val in sorted(v.backbone_options.items())) or "none"
        return (f"<div style='padding:0 0.5em'><small>Backbone <b>{as_html(v.backbone)}</b> (options: {as_html(options)}) · method "
                f"{as_html(v.method)} · planner inputs: {as_html(inputs)} · prompts <code>{v.prompts.hash}</code>"
                "</small></div>")

    def _named_current(self, move_saved: bool) -> Variant | None:
        """Give the current inputs the typed name; `move_saved`: a file saved under the old name follows
        (a rename), else it stays (saving under a new name is a copy)."""
        try:
            name = clean_name(self.name.value)
        except VariantError as exc:
            self.services.notify("Could not name the variant", str(exc), True)
            return None
        variant = self.current()
        old = variant.name
        variant.name = name
        self.book.name(variant)
        if move_saved and old != name:
            self._move_saved(old, variant)
        self.services.redraw()  # the runs list takes the new name
        return variant

    def _move_saved(self, old: str, variant: Variant) -> None:
        """A renamed variant that this tab saved under its old name is saved under the new one instead."""
        try:
            moved = self.book.move_saved(old, variant)
        except VariantError as exc:
            self.services.notify("The saved variant did not move", str(exc), True)
            return
        except OSError as exc:
            self.services.notify("The saved variant did not move", describe_failure(exc), True)
            return
        if moved is not None:
            self._list_saved()

    def rename_variant(self) -> None:
        variant = self._named_current(move_saved=True)
        if variant is not None:
            self.services.notify("Variant named", f"Runs of these inputs are now listed as {variant.name}.", False)

    def save_variant(self) -> None:
        variant = self._named_current(move_saved=False)
        if variant is None:
            return
        try:
            path = self.book.path_of(variant.name)
        except VariantError as exc:
            self.services.notify("Could not save the variant", str(exc), True)
            return
        if path.exists():
            confirm_replace(self.gui, path.name, "A variant", lambda: self._write(variant))
        else:
            self._write(variant)

    def _write(self, variant: Variant) -> None:
        try:
            path = self.book.save(variant)
        except OSError as exc:
            self.services.notify("Could not save the variant", f"{variant.name}: {exc.strerror or exc}.", True)
            return
        self.services.notify("Variant saved", f"{variant.name} as {path.name} in the variants folder.", False)
        self._list_saved()

    def _load(self) -> None:
        path = self.book.saved().get(self.saved.value)
        if path is None:
            self.services.notify("Nothing to load", "Save a variant first, or rescan in the Diff tab.", True)
            return
        try:
            variant = self.book.load(path)
        except VariantError as exc:
            self.services.notify("Could not load the variant", str(exc), True)
            return
        self.prompt_panel.method.value = variant.method
        self.prompt_panel.set_prompts(variant.prompts)
        self.services.show_settings(variant.settings)
        loaded = self.services.loaded().label
        note = "" if loaded == variant.backbone else (
            f" It was made with {variant.backbone}; {loaded} is loaded. Load {variant.backbone} in the Model tab "
            "to run it as it was.")
        self.services.notify("Variant loaded", f"{variant.name}: its prompts, method and planner inputs are set.{note}", False)
        self.refresh()

