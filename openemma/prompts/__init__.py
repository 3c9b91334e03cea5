"""Prompt sets as data files: the planner's texts with named placeholders, safely filled.

A set is a YAML file with `name`, `description` and `prompts` (one text per key in PROMPT_KEYS:
the texts of every planning method, so one set and one hash cover a run of any method).
Placeholders are `{name}` with a plain name from the prompt's list in PLACEHOLDERS; `{{` and `}}`
are literal braces. The formatter only substitutes names (no attribute access, indexing, format
specs or eval), so a prompt file cannot reach into Python objects.
"""
from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

import yaml

from openemma.paths import write_text_whole

STAGE1_KEYS = ("scene_description", "critical_objects", "driving_intent")
LIGHTEMMA_KEYS = ("lightemma_scene", "lightemma_intent", "lightemma_waypoints")  # its three chained calls
PROMPT_KEYS = ("system", *STAGE1_KEYS, "driving_intent_update", "trajectory", "zero_shot", *LIGHTEMMA_KEYS)
MAX_FILE_CHARS = 1_000_000  # a prompt file; the default set is about 10 kB

PLACEHOLDER_HELP = {
    "history": "past [speed m/s, curvature 1/m] pairs, oldest first (5 s; lightemma: 3 s)",
    "detections": "3D objects found in the frame, in the ego frame",
    "n_future": "number of pairs to predict (10; lightemma: 6)",
    "dt_s": "seconds between pairs (0.5)",
    "horizon_s": "seconds predicted (5; lightemma: 3)",
    "previous_intent": "the intent stated at the previous keyframe",
    "scene_description": "the scene description answered before this prompt",
    "critical_objects": "stage 1's critical objects",
    "driving_intent": "the driving intent answered before this prompt",
}
_COMMON = ("history", "detections", "n_future", "dt_s", "horizon_s")
PLACEHOLDERS: dict[str, tuple[str, ...]] = {
    "system": ("n_future", "dt_s", "horizon_s"),
    "scene_description": _COMMON,
    "critical_objects": _COMMON,
    "driving_intent": _COMMON,
    "driving_intent_update": _COMMON + ("previous_intent",),
    "trajectory": _COMMON + ("previous_intent",) + STAGE1_KEYS,
    "zero_shot": _COMMON + ("previous_intent",),
    "lightemma_scene": _COMMON,
    "lightemma_intent": _COMMON + ("previous_intent", "scene_description"),
    "lightemma_waypoints": _COMMON + ("previous_intent", "scene_description", "driving_intent"),
}

_TOKEN = re.compile(r"\{\{|\}\}|\{([^{}]*)\}|[{}]")
_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


class PromptError(ValueError):
    """A prompt file or text that cannot be used: says which prompt and what is allowed."""


def _allowed_text(key: str) -> str:
    return ", ".join(f"{{{n}}} ({PLACEHOLDER_HELP[n]})" for n in PLACEHOLDERS[key])


def _scan(key: str, text: str) -> list[tuple[int, int, str | None]]:
    """(start, end, placeholder name or None for a literal brace pair) of every brace token."""
    out = []
    for m in _TOKEN.finditer(text):
        tok = m.group(0)
        if tok in ("{{", "}}"):
            out.append((m.start(), m.end(), None))
            continue
        name = m.group(1)
        if name is None:
            raise PromptError(f"prompt {key!r}: lone {tok!r} at character {m.start()}; "
                              "write {{ or }} for a literal brace")
        if not _NAME.fullmatch(name):
            raise PromptError(f"prompt {key!r}: {tok!r} is not a placeholder; placeholders are plain names. "
                              f"Allowed here: {_allowed_text(key)}; write {{{{ and }}}} for literal braces")
        if name not in PLACEHOLDERS[key]:
            raise PromptError(f"prompt {key!r}: unknown placeholder {{{name}}}. Allowed here: {_allowed_text(key)}")
        out.append((m.start(), m.end(), name))
    return out


def fill(key: str, text: str, values: Mapping[str, object]) -> str:
    """`text` with each `{name}` replaced by str(values[name]) and `{{`/`}}` by single braces."""
    tokens = _scan(key, text)
    missing = list(dict.fromkeys(n for _, _, n in tokens if n is not None and n not in values))
    if missing:
        raise PromptError(f"prompt {key!r}: no value given for " + ", ".join("{" + n + "}" for n in missing))
    parts, pos = [], 0
    for start, end, name in tokens:
        parts.append(text[pos:start])
        parts.append(text[start] if name is None else str(values[name]))
        pos = end
    parts.append(text[pos:])
    return "".join(parts)


class _LiteralDumper(yaml.SafeDumper):
    """Writes multi-line strings as YAML literal blocks, so saved prompt files stay readable."""


_LiteralDumper.add_representer(
    str, lambda d, s: d.represent_scalar("tag:yaml.org,2002:str", s, style="|" if "\n" in s else None))


@dataclass(frozen=True)
class PromptSet:
    """One text per key of PROMPT_KEYS. Equality and `hash` look at the texts only."""
    prompts: Mapping[str, str]
    name: str = field(default="custom", compare=False)
    description: str = field(default="", compare=False)

    def __post_init__(self):
        if not isinstance(self.prompts, Mapping):
            raise PromptError(f"prompts must be a mapping of {PROMPT_KEYS}, got {type(self.prompts).__name__}")
        unknown = sorted(set(self.prompts) - set(PROMPT_KEYS))
        missing = [k for k in PROMPT_KEYS if k not in self.prompts]
        if unknown:
            raise PromptError(f"unknown prompt keys {unknown}; the keys are {list(PROMPT_KEYS)}")
        if missing:
            raise PromptError(f"missing prompts {missing}; start from a complete set with PromptSet.default().save(path)")
        for key in PROMPT_KEYS:
            if not isinstance(self.prompts[key], str):
                raise PromptError(f"prompt {key!r} must be text, got {type(self.prompts[key]).__name__}")
            _scan(key, self.prompts[key])
        object.__setattr__(self, "prompts", MappingProxyType({k: self.prompts[k] for k in PROMPT_KEYS}))

    # --- files ------------------------------------------------------------------------------
    @classmethod
    def default(cls) -> "PromptSet":
        return _default()

    @classmethod
    def loads(cls, text: str, source: str = "<text>") -> "PromptSet":
        """A prompt set from YAML text; PromptError (naming `source`) for anything that is not one."""
        if len(text) > MAX_FILE_CHARS:
            raise PromptError(f"{source} is longer than {MAX_FILE_CHARS:,} characters, the most a prompt file may have")
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise PromptError(f"{source} is not valid YAML: {exc}") from None
        except RecursionError:
            raise PromptError(f"{source} nests lists or mappings too deep to read; a prompt set is a mapping "
                              "of texts") from None
        if not isinstance(data, dict) or not isinstance(data.get("prompts"), dict):
            raise PromptError(f"{source} must be a YAML mapping with a 'prompts' mapping of {list(PROMPT_KEYS)}")
        extra = sorted(set(data) - {"name", "description", "prompts"})
        if extra:
            raise PromptError(f"{source}: unknown top-level keys {extra}; allowed: name, description, prompts")
        for key in ("name", "description"):  # text (a list of aliases could print as gigabytes)
            if not isinstance(data.get(key, ""), (str, int, float)):
                raise PromptError(f"{source}: {key} must be text")
        prompts = data["prompts"]
        if not any(k in prompts for k in LIGHTEMMA_KEYS):  # a set saved before the lightemma method existed
            prompts = {**prompts, **{k: _default().prompts[k] for k in LIGHTEMMA_KEYS}}
        try:
            return cls(prompts, name=str(data.get("name", Path(source).stem)),
                       description=str(data.get("description", "")))
        except PromptError as exc:
            raise PromptError(f"{source}: {exc}") from None

    @classmethod
    def load(cls, path) -> "PromptSet":
        path = Path(path)
        try:
            with open(path, encoding="utf-8") as fh:
                text = fh.read(MAX_FILE_CHARS + 1)  # longer: refused by loads, unread past the cap
        except FileNotFoundError:
            raise PromptError(f"prompt file not found: {path}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise PromptError(f"prompt file unreadable: {path}: {exc}") from None
        return cls.loads(text, str(path))

    def dumps(self) -> str:
        data = {"name": self.name, "description": self.description, "prompts": dict(self.prompts)}
        return yaml.dump(data, Dumper=_LiteralDumper, sort_keys=False, allow_unicode=True, width=1000)

    def save(self, path) -> Path:
        return write_text_whole(Path(path), self.dumps())

    # --- identity ---------------------------------------------------------------------------
    @cached_property
    def hash(self) -> str:
        """Short sha256 of the texts (canonical JSON), stable across YAML formatting, names and runs (the
        set is immutable: computed once, as the inspector asks it for every keyframe of a strip)."""
        canonical = json.dumps(dict(self.prompts), sort_keys=True, ensure_ascii=False, separators=(",", ":"))
        return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:12]

    def __hash__(self) -> int:
        return hash(self.hash)

    def differs_from(self, other: "PromptSet") -> list[str]:
        """Keys whose text differs from `other`'s, in PROMPT_KEYS order."""
        return [k for k in PROMPT_KEYS if self.prompts[k] != other.prompts[k]]

    def changed_from_default(self) -> list[str]:
        return self.differs_from(PromptSet.default())

    # --- use ------------------------------------------------------------------------------------
    def replace(self, name: str | None = None, **texts: str) -> "PromptSet":
        """A new set with some texts replaced (validated like a loaded file)."""
        return PromptSet({**self.prompts, **texts}, name=self.name if name is None else name,
                         description=self.description)

    def placeholders(self, key: str) -> list[str]:
        """Placeholder names the prompt `key` uses, in order of first use."""
        self._check_key(key)
        return list(dict.fromkeys(n for _, _, n in _scan(key, self.prompts[key]) if n))

    def render(self, key: str, **values) -> str:
        self._check_key(key)
        return fill(key, self.prompts[key], values)

    @staticmethod
    def _check_key(key: str) -> None:
        if key not in PLACEHOLDERS:
            raise PromptError(f"no prompt {key!r}; the keys are {list(PROMPT_KEYS)}")


@lru_cache(maxsize=1)
def _default() -> PromptSet:
    text = resources.files(__name__).joinpath("default.yaml").read_text(encoding="utf-8")
    return PromptSet.loads(text, "openemma/prompts/default.yaml")


__all__ = ["LIGHTEMMA_KEYS", "PLACEHOLDERS", "PLACEHOLDER_HELP", "PROMPT_KEYS", "STAGE1_KEYS", "PromptError",
           "PromptSet", "fill"]
