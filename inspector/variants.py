"""Named variants: a prompt set, a backbone with its options, the method and the planner inputs.

A researcher tries one edit after another; a run's experiment (backbone label, method, prompt hash,
settings) says exactly what ran but not which edit that was. A variant gives an experiment a name,
by default one that says what changed against the default set ('stage 2 edited +2 lines'), and
the Runs tab labels each run by its variant. Variants save as JSON in <cache>/variants: file names
are plain (the prompt folder's rule), so a name typed in a page cannot write anywhere else.
"""
from __future__ import annotations

import difflib
import json
from dataclasses import dataclass, field
from pathlib import Path

from openemma.evaluation.records import Experiment
from openemma.paths import plain_file_name, write_text_new, write_text_whole
from openemma.planner import METHODS
from openemma.planner.settings import MAX_NEW_TOKENS_RANGE, RunSettings, check_whole_number
from openemma.prompts import PROMPT_KEYS, PromptError, PromptSet

# Short names of the prompts, as a variant's default name says them.
SHORT = {"system": "system", "scene_description": "stage 1 scene", "critical_objects": "stage 1 objects",
         "driving_intent": "stage 1 intent", "driving_intent_update": "stage 1 intent update",
         "trajectory": "stage 2", "zero_shot": "zero-shot", "lightemma_scene": "lightemma scene",
         "lightemma_intent": "lightemma intent", "lightemma_waypoints": "lightemma waypoints"}
MAX_NAME_CHARS = 80
MAX_OPTION_CHARS = 500  # a backbone option's text (a model folder, a served model name)


class VariantError(ValueError):
    """A variant name or file that cannot be used; the message is for the page's user."""


def line_changes(old: str, new: str) -> tuple[int, int]:
    """(lines added, lines removed) from `old` to `new`."""
    added = removed = 0
    for line in difflib.ndiff(old.splitlines(), new.splitlines()):
        added += line.startswith("+ ")
        removed += line.startswith("- ")
    return added, removed


def describe_prompts(prompts: PromptSet, base: PromptSet) -> str:
    """What changed from `base`, e.g. 'stage 2 edited +2 lines' ('default prompts' when nothing did)."""
    parts = []
    for key in prompts.differs_from(base):
        added, removed = line_changes(base.prompts[key], prompts.prompts[key])
        counts = " ".join(c for c in (f"+{added}" if added else "", f"−{removed}" if removed else "") if c)
        parts.append(f"{SHORT[key]} edited {counts or '±0'} line{'' if added + removed == 1 else 's'}")
    return ", ".join(parts) if parts else "default prompts"


def describe(experiment: Experiment, prompts: PromptSet | None) -> str:
    """A variant's default name: the prompt changes (or the hash when the texts are unknown), then
    the method, planner inputs and backbone where they are not the defaults."""
    parts = [describe_prompts(prompts, PromptSet.default()) if prompts is not None
             else f"prompts {experiment.prompt_hash[:6]}"]
    if experiment.method != "openemma":
        parts.append(experiment.method)
    settings = {k: v for k, v in experiment.settings.items() if k != "carry_intent"}
    if settings:
        parts.append(", ".join(f"{k.replace('_', ' ')} {v}" for k, v in sorted(settings.items())))
    if experiment.settings.get("carry_intent"):
        parts.append("intent carried")
    parts.append(experiment.backbone)
    return " · ".join(parts)


def clean_name(name: str) -> str:
    """A variant name as typed: one line, at most MAX_NAME_CHARS; VariantError otherwise."""
    name = " ".join(str(name).split())
    if not name:
        raise VariantError("Give the variant a name.")
    if len(name) > MAX_NAME_CHARS or any(not ch.isprintable() for ch in name):
        raise VariantError(f"A variant name is one line of at most {MAX_NAME_CHARS} printable characters.")
    return name


def variant_file_name(name: str) -> str:
    """The plain .json file name a variant is saved under (no folders, no leading dot)."""
    name = clean_name(name)
    try:
        return plain_file_name(name, (".json",))
    except ValueError:
        raise VariantError("Use a name with at least one letter or digit.") from None


@dataclass
class Variant:
    """A named experiment, with the prompt texts and backbone options needed to set it up again."""
    name: str
    prompts: PromptSet
    backbone: str  # the backbone's label, as runs record it
    method: str
    settings: dict = field(default_factory=dict)  # RunSettings.identity()
    backbone_key: str = ""  # registry key and load options (for the user to reload it in the Model tab)
    backbone_options: dict = field(default_factory=dict)

    @property
    def experiment(self) -> Experiment:
        return Experiment.of(self.backbone, self.method, self.prompts.hash, self.settings)

    def dumps(self) -> str:
        return json.dumps({"name": self.name, "prompt_hash": self.prompts.hash, "prompts": dict(self.prompts.prompts),
                           "backbone": self.backbone, "backbone_key": self.backbone_key,
                           "backbone_options": self.backbone_options, "method": self.method,
                           "settings": self.settings}, indent=2, ensure_ascii=False)

    @classmethod
    def loads(cls, text: str, source: str) -> Variant:
        """A variant from its JSON; VariantError says what is wrong with the file."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise VariantError(f"{source} is not JSON: {exc.msg} (line {exc.lineno}).") from None
        if not isinstance(data, dict):
            raise VariantError(f"{source} is not a saved variant.")
        try:
            prompts = PromptSet({k: data["prompts"][k] for k in PROMPT_KEYS}, name=clean_name(data["name"]))
            settings = dict(data.get("settings") or {})
            RunSettings.from_identity(settings)  # unknown switches or values fail here
            method, backbone = data["method"], data["backbone"]
            options = data.get("backbone_options") or {}
            if method not in METHODS or not isinstance(backbone, str) or not isinstance(options, dict) \
                    or any(not isinstance(v, (str, int, float, bool, type(None))) or len(str(v)) > MAX_OPTION_CHARS
                           for v in options.values()):
                raise VariantError(f"{source}: its method, backbone or backbone options are not valid.")
            if "max_new_tokens" in options:
                check_whole_number("max_new_tokens", options["max_new_tokens"], MAX_NEW_TOKENS_RANGE)
        except (KeyError, TypeError, AttributeError) as exc:
            raise VariantError(f"{source} is not a saved variant ({exc}).") from None
        except (PromptError, ValueError) as exc:
            raise VariantError(f"{source}: {exc}") from None
        return cls(prompts.name, prompts, backbone, method, settings, str(data.get("backbone_key", "")), options)


class VariantBook:
    """One browser tab's variants: names given to experiments, and the prompt texts seen, by hash."""

    def __init__(self, folder: Path):
        self.folder = folder
        self._named: dict[Experiment, Variant] = {}
        self._prompts: dict[str, PromptSet] = {PromptSet.default().hash: PromptSet.default()}
        self._written: dict[Path, str] = {}  # the files this tab saved, with the text it wrote

    def remember(self, prompts: PromptSet) -> None:
        """Keep these texts, so that runs made with them get a name that says what changed."""
        self._prompts.setdefault(prompts.hash, prompts)

    def prompts_of(self, prompt_hash: str) -> PromptSet | None:
        return self._prompts.get(prompt_hash)

    def name_of(self, experiment: Experiment) -> str:
        """The name given to `experiment`, or the default name of what it changed."""
        named = self._named.get(experiment)
        return named.name if named is not None else describe(experiment, self._prompts.get(experiment.prompt_hash))

    def is_named(self, experiment: Experiment) -> bool:
        return experiment in self._named

    def name(self, variant: Variant) -> None:
        """Name `variant`'s experiment (a later name replaces an earlier one)."""
        self.remember(variant.prompts)
        self._named[variant.experiment] = variant

    # --- files ----------------------------------------------------------------------------------
    def path_of(self, name: str) -> Path:
        return self.folder / variant_file_name(name)

    def save(self, variant: Variant) -> Path:
        text = variant.dumps()
        path = write_text_whole(self.path_of(variant.name), text)
        self._written[path] = text
        return path

    def move_saved(self, old_name: str, variant: Variant) -> Path | None:
        """Save renamed `variant` under its new name in place of the file this tab saved under `old_name`.

        Only a file this tab wrote, still as it wrote it, moves; None when there is none (another tab's
        file of that name stays). VariantError when the new name's file exists: it is never replaced."""
        try:
            old_path, new_path = self.path_of(old_name), self.path_of(variant.name)
        except VariantError:
            return None
        try:
            ours = old_path.read_text(encoding="utf-8") == self._written.get(old_path)
        except (OSError, UnicodeDecodeError):
            ours = False
        if not ours or old_path == new_path:
            return None
        text = variant.dumps()
        try:
            write_text_new(new_path, text)
        except FileExistsError:
            raise VariantError(f"A variant file {new_path.name} is saved already (perhaps from another tab): your "
                               f"saved file stays {old_path.name}. Save variant replaces that one after asking.") from None
        self._written[new_path] = text
        old_path.unlink(missing_ok=True)
        self._written.pop(old_path, None)
        return new_path

    def saved(self) -> dict[str, Path]:
        """Saved variants by name (files that are not variants are left out)."""
        out = {}
        for path in sorted(self.folder.glob("*.json")) if self.folder.is_dir() else []:
            try:
                out[self.read(path).name] = path
            except VariantError:
                continue
        return out

    @staticmethod
    def read(path: Path) -> Variant:
        """A saved variant, without naming its experiment (listing files must not rename runs)."""
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise VariantError(f"{path.name} could not be read: {exc}.") from None
        return Variant.loads(text, path.name)

    def load(self, path: Path) -> Variant:
        """A saved variant, its name now given to its experiment."""
        variant = self.read(path)
        self.name(variant)
        return variant
