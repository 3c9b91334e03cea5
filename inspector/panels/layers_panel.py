"""Toggles for every 3D layer, LiDAR colouring and point size, and the camera presets."""
from __future__ import annotations

from dataclasses import fields
from typing import Callable

import viser

from ..frames import COLOR_MODES
from ..layers import LayerSettings

LABELS = {
    "lidar": "LiDAR", "gt_boxes": "Ground-truth boxes", "box_labels": "Box labels",
    "detections": "Detected boxes", "ego_car": "Ego car", "frustum": "Camera frustum + image",
    "past": "Past trajectory", "gt_future": "Ground-truth future", "prediction": "Prediction",
    "corridor": "Vehicle-width corridor", "time_labels": "Time labels",
}


class LayersPanel:
    """Edits a LayerSettings in place and calls `on_change()` after each edit."""

    def __init__(self, gui: viser.GuiApi, settings: LayerSettings, on_change: Callable[[], None],
                 on_view: Callable[[str], None]):
        self.settings = settings
        self.views = gui.add_button_group("View", ["Chase", "Bird's-eye", "Front"])
        self.views.on_click(lambda e: on_view(e.target.value))
        self.color_mode = gui.add_dropdown("LiDAR colour", list(COLOR_MODES), initial_value=settings.color_mode)
        self.point_size = gui.add_slider("Point size (m)", 0.02, 0.3, 0.01, settings.point_size_m)
        self.color_mode.on_update(lambda _: self._set("color_mode", self.color_mode.value, on_change))
        self.point_size.on_update(lambda _: self._set("point_size_m", float(self.point_size.value), on_change))
        self.toggles = {}
        for f in fields(LayerSettings):
            if isinstance(f.default, bool):
                box = gui.add_checkbox(LABELS[f.name], getattr(settings, f.name))
                box.on_update(lambda e, name=f.name: self._set(name, e.target.value, on_change))
                self.toggles[f.name] = box

    def _set(self, name: str, value, on_change: Callable[[], None]) -> None:
        setattr(self.settings, name, value)
        on_change()
