"""Edit every prompt of the set live, see the allowed placeholders, reset, save and load sets."""
from __future__ import annotations

import html
from collections.abc import Callable
from pathlib import Path

import viser

from openemma.evaluation.records import RunRecord
from openemma.evaluation.results_file import size_text
from openemma.paths import plain_file_name
from openemma.planner import METHOD_SPECS, METHODS, Method
from openemma.prompts import (
    MAX_FILE_CHARS,
    PLACEHOLDER_HELP,
    PLACEHOLDERS,
    PROMPT_KEYS,
    STAGE1_KEYS,
    PromptError,
    PromptSet,
)

from ..uploads import refuse_uploads_over
from .confirm import ask

TITLES = {"system": "System", "scene_description": "Stage 1 · scene description",
          "critical_objects": "Stage 1 · critical objects", "driving_intent": "Stage 1 · driving intent",
          "driving_intent_update": "Stage 1 · intent (with previous intent)", "trajectory": "Stage 2 · trajectory",
          "zero_shot": "Zero-shot", "lightemma_scene": "LightEMMA · 1 scene",
          "lightemma_intent": "LightEMMA · 2 intent", "lightemma_waypoints": "LightEMMA · 3 waypoints"}
def prompt_file_name(name: str) -> str:
    """`name` as a .yaml file name inside the prompts folder (a plain name as typed; ValueError otherwise)."""
    try:
        return plain_file_name(name, (".yaml", ".yml"), strict=True)
    except ValueError as exc:
        raise ValueError(f"{exc} (e.g. my_prompts.yaml)") from None


class PromptPanel:
    """Keeps the last valid PromptSet in `prompts`; calls on_change() when it or its validity changes.

    While an editor holds an invalid text, `problem` says which and why: the set sent to a model is
    then not the one on screen, so the session refuses to run until it is fixed."""

    def __init__(self, gui: viser.GuiApi, on_change: Callable[[], None], notify: Callable[[str, str, bool], None],
                 save_dir: Path):
        self.gui = gui
        self.prompts = PromptSet.default()
        self._on_change, self.notify, self.save_dir = on_change, notify, save_dir
        self._listeners: list[Callable[[], None]] = []  # told of every edit, valid or not (the prompt lab)
        self._suspend = False
        self.method = gui.add_dropdown("Method", list(METHODS), initial_value="openemma")
        self.method.on_update(lambda _: self._method_changed())
        self.mark = gui.add_html("")
        self.editors: dict[str, viser.GuiTextHandle] = {}
        self.errors: dict[str, viser.GuiHtmlHandle] = {}
        self._problems: dict[str, str] = {}  # prompt key -> why its editor's text is not valid
        self.folders: dict[str, viser.GuiFolderHandle] = {}
        for key in PROMPT_KEYS:
            with gui.add_folder(TITLES[key], expand_by_default=False) as folder:
                self.folders[key] = folder
                allowed = ", ".join(f"<code>{{{n}}}</code> {html.escape(PLACEHOLDER_HELP[n])}" for n in PLACEHOLDERS[key])
                gui.add_html(f"<small>Placeholders: {allowed}</small>")
                editor = gui.add_text(key, self.prompts.prompts[key], multiline=True)
                editor.on_update(lambda _, key=key: self._edited(key))
                self.editors[key] = editor
                self.errors[key] = gui.add_html("")
        with gui.add_folder("Prompt-set file", expand_by_default=False):
            gui.add_markdown(f"<small>Saved sets go to <code>{html.escape(str(save_dir))}</code> on the server "
                             "and download to this browser.</small>")
            self.file_name = gui.add_text("File name", "my_prompts.yaml")
            self.save = gui.add_button("Save", icon=viser.Icon.DEVICE_FLOPPY)
            self.upload = gui.add_upload_button("Load YAML file", icon=viser.Icon.UPLOAD, mime_type=".yaml,.yml")
            self.reset = gui.add_button("Reset to default", icon=viser.Icon.RESTORE, color="gray")
        self.save.on_click(lambda e: self._save(e.client))
        # a prompt file has at most MAX_FILE_CHARS characters, so at most 4 bytes each: refused before it is kept
        refuse_uploads_over(gui, self.upload, 4 * MAX_FILE_CHARS, lambda name, size: self.notify(
            "Could not load prompts", f"{name} is {size_text(size)}; a prompt file may have at most "
            f"{MAX_FILE_CHARS:,} characters.", True))
        self.upload.on_upload(lambda e: self._load(e.target.value.name, e.target.value.content))
        self.reset.on_click(lambda _: self.set_prompts(PromptSet.default()))
        self._update_mark()
        self._show_method_editors()

    def _show_method_editors(self) -> None:
        """Only the prompts the chosen method sends (and the system prompt) are shown."""
        used = {"system"} | {k for st in METHOD_SPECS[self.method_name].stages for k in (st.key, st.carried_key) if k}
        for key, folder in self.folders.items():
            folder.visible = key in used

    def _method_changed(self) -> None:
        self._show_method_editors()
        self._on_change()

    @property
    def method_name(self) -> Method:
        return self.method.value

    def add_listener(self, listener: Callable[[], None]) -> None:
        self._listeners.append(listener)

    def _changed(self) -> None:
        self._on_change()
        for listener in self._listeners:
            listener()

    def problem_of(self, key: str) -> str | None:
        """Why the editor of `key` holds a text that cannot be sent, or None."""
        return self._problems.get(key)

    @property
    def problem(self) -> str | None:
        """Why the prompts on screen cannot be sent (the first invalid editor), or None."""
        key = next(iter(self._problems), None)
        return None if key is None else f"{TITLES[key]}: {self._problems[key]}"

    def _edited(self, key: str) -> None:
        if self._suspend:
            return
        try:
            new = self.prompts.replace(**{key: self.editors[key].value})
        except PromptError as exc:
            self.errors[key].content = f"<small style='color:#c62828'>⚠ {html.escape(str(exc))}</small>"
            self._problems[key] = str(exc)
            self._changed()
            return
        self.errors[key].content = ""
        self._problems.pop(key, None)
        self.prompts = new
        self._update_mark()
        self._changed()

    def set_prompts(self, prompts: PromptSet) -> None:
        self._suspend = True
        try:
            for key, editor in self.editors.items():
                editor.value = prompts.prompts[key]
                self.errors[key].content = ""
            self._problems.clear()
        finally:
            self._suspend = False
        self.prompts = prompts
        self._update_mark()
        self._changed()

    def _update_mark(self) -> None:
        changed = self.prompts.changed_from_default()
        if changed:
            names = ", ".join(TITLES[k] for k in changed)
            self.mark.content = (f"<div style='font-size:0.85em'><b style='color:#b35900'>● modified</b> "
                                 f"({html.escape(names)}) · hash <code>{self.prompts.hash}</code></div>")
        else:
            self.mark.content = (f"<div style='font-size:0.85em'><span style='color:#1a7f37'>✓ default prompts</span>"
                                 f" · hash <code>{self.prompts.hash}</code></div>")

    def _save(self, client) -> None:
        try:
            name = prompt_file_name(self.file_name.value)
        except ValueError as exc:
            self.notify("Could not save prompts", str(exc), True)
            return
        if (self.save_dir / name).exists():
            confirm_replace(self.gui, name, "A prompt set", lambda: self._write(name, client))
        else:
            self._write(name, client)

    def _write(self, name: str, client) -> None:
        path = self.save_dir / name
        try:
            self.prompts.save(path)
        except OSError as exc:
            self.notify("Could not save prompts", f"{name}: {exc.strerror or exc}", True)
            return
        self.notify("Prompts saved", f"{name} in the prompts folder (hash {self.prompts.hash})", False)
        if client is not None:
            client.send_file_download(name, self.prompts.dumps().encode("utf-8"))

    def _load(self, name: str, content: bytes) -> None:
        try:
            prompts = PromptSet.loads(content.decode("utf-8"), name)
        except (PromptError, UnicodeDecodeError) as exc:
            self.notify("Could not load prompts", str(exc), True)
            return
        self.set_prompts(prompts)
        self.notify("Prompts loaded", f"{name} (hash {prompts.hash})", False)


def confirm_replace(gui: viser.GuiApi, name: str, what: str, replace_it: Callable[[], None]) -> None:
    """Ask before a save replaces the saved file `name` ("`what` named <name> is saved already")."""
    ask(gui, f"Replace {name}?", f"{what} named <code>{html.escape(name)}</code> is saved already.",
        "Replace it", "Keep the saved one", replace_it)


class Stage1Editor:
    """Stage-1 texts the user may edit by hand before 'Run stage 2 only'."""

    def __init__(self, gui: viser.GuiApi):
        gui.add_markdown("<small>Filled from the shown run; edit, then press **Run stage 2 only**.</small>")
        self.texts = {k: gui.add_text(TITLES[k].split("· ")[-1], "", multiline=True) for k in STAGE1_KEYS}

    def fill(self, record: RunRecord | None) -> None:
        stages = record.stages if record is not None else {}
        for key, text in self.texts.items():
            text.value = stages[key].output if key in stages else ""

    def values(self) -> dict[str, str]:
        return {k: t.value for k, t in self.texts.items()}
