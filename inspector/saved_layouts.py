"""Saved layouts: a tab's scene, keyframe, camera, layers and shown and compared variants, under a name.

A layout is <cache>/layouts/NAME.json. The name follows the prompt sets' rule (a plain file name, no
folders), so a name typed in a page writes nowhere else. viser gives the server no access to the page's
URL, so a link cannot carry this state: a layout name (and `openemma-inspector --layout NAME`) does.
Experiments are kept as results lines name them (backbone, method, prompt hash, settings); reopened,
each shows the run of that experiment on the keyframe where this server has one.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from openemma.evaluation.records import Experiment, RecordError
from openemma.paths import plain_file_name, write_text_new, write_text_whole

from .tab_types import REFERENCE_FRAMES, LayerSettings


class LayoutError(ValueError):
    """A layout name or file that cannot be used; the message is for the page's user."""


class LayoutExists(LayoutError):
    """A layout of that name is saved already: saving replaces it only when the user says so."""


def layout_file_name(name: str) -> str:
    """`name` as a .json file name inside the layouts folder (a plain name as typed; LayoutError otherwise)."""
    try:
        return plain_file_name(name, (".json",), strict=True)
    except ValueError:
        raise LayoutError("Use a plain layout name: letters, digits, spaces, '.', '_' or '-', no folders.") from None


@dataclass
class Layout:
    scene_name: str
    index_in_scene: int
    camera: dict  # position, look_at, up: scene coordinates (the keyframe's ego frame), metres
    layers: dict  # LayerSettings fields
    shown: dict | None = None  # the shown run's experiment, as Experiment.fields() gives it
    compared: list[dict] = field(default_factory=list)  # the compared variants' experiments, in slot order

    def layer_settings(self) -> LayerSettings:
        """The saved layer settings over the defaults (a field this version lacks is ignored)."""
        known = {f.name for f in fields(LayerSettings)}
        base = LayerSettings()
        saved = {name: value for name, value in self.layers.items()
                 if name in known and isinstance(value, type(getattr(base, name)))}
        if saved.get("reference_frame", "ego") not in REFERENCE_FRAMES:  # a hand-edited file: the default
            saved.pop("reference_frame")
        return replace(base, **saved)


class LayoutFolder:
    def __init__(self, folder: Path):
        self.folder = folder

    def names(self) -> list[str]:
        return sorted(p.stem for p in self.folder.glob("*.json")) if self.folder.is_dir() else []

    def save(self, name: str, layout: Layout, replace: bool = False) -> Path:
        """Write the layout; LayoutExists when one of that name is saved (also by another tab right now),
        unless `replace`."""
        path, text = self.folder / layout_file_name(name), json.dumps(asdict(layout), indent=1)
        if replace:
            return write_text_whole(path, text)
        try:
            return write_text_new(path, text)
        except FileExistsError:
            raise LayoutExists(f"A layout named {path.stem} is saved already.") from None

    def load(self, name: str) -> Layout:
        path = self.folder / layout_file_name(name)
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            layout = Layout(**data)
            for exp in ([layout.shown] if layout.shown else []) + list(layout.compared):
                Experiment.of_json(exp)  # each names an experiment, or the file is not a layout
        except FileNotFoundError:
            raise LayoutError(f"No layout named {path.stem}.") from None
        except (OSError, json.JSONDecodeError, TypeError, RecordError) as exc:
            raise LayoutError(f"Layout {path.stem} cannot be read ({exc}).") from None
        return layout
