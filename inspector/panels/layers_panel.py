"""Toggles for every 3D layer (the map's among them, off with a note where a keyframe has no map),
LiDAR colouring and point size, box filters, the camera presets and a legend of what the 3D view draws."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace

import viser

from openemma.render.drawing import (
    COLLISION_RGB,
    COMPARE_RGB,
    DETECTION_2D_PX,
    DETECTION_RGB,
    GT_RGB,
    MAP_CROSSING_RGB,
    MAP_DRIVABLE_RGB,
    MAP_LANE_DIVIDER_RGB,
    MAP_ROAD_DIVIDER_RGB,
    PAST_RGB,
    PRED_RGB,
    category_rgb,
)

from ..frames import COLOR_MODES, COLOR_SCALES, colormap_css
from ..layers import MAP_OPACITY
from ..tab_types import REFERENCE_FRAMES, LayerSettings

LABELS = {
    "lidar": "LiDAR", "lidar_on_image": "LiDAR on the image (by depth)", "gt_boxes": "Ground-truth boxes", "box_labels": "Box labels",
    "detections": "Detected boxes", "map_drivable": "Map: drivable area", "map_crossings": "Map: pedestrian crossings",
    "map_dividers": "Map: lane and road dividers", "ego_car": "Ego car", "frustum": "Camera frustum + image",
    "past": "Past trajectory", "gt_future": "Ground-truth future", "prediction": "Prediction",
    "corridor": "Vehicle-width corridor", "time_labels": "Time labels",
}
VISIBILITY_CHOICES = {"any": 0, "40 %": 40, "60 %": 60, "80 %": 80}  # nuScenes' visibility bins
MAP_TOGGLES = ("map_drivable", "map_crossings", "map_dividers")
NO_MAP_NOTE = ("<div style='font-size:0.8em;color:#777'>No map here: the dataset has no map expansion for this "
               "keyframe's location (maps/expansion).</div>")
LEGEND_CATEGORIES = ("vehicle.car", "vehicle.truck", "vehicle.bus.rigid", "human.pedestrian.adult",
                     "vehicle.bicycle", "movable_object.barrier", "movable_object.trafficcone")


def swatch(rgb, dashed: bool = False, margin: str = "0 4px 0 8px") -> str:
    """A short line in `rgb`, solid or dashed, for a legend entry."""
    style = "dashed" if dashed else "solid"
    return (f"<span style='display:inline-block;width:22px;margin:{margin};vertical-align:middle;"
            f"border-top:3px {style} rgb{tuple(rgb)}'></span>")


def rect_swatch(rgb, thickness_px: int = 1) -> str:
    """A small outlined rectangle in `rgb`, as the image draws a 2D detection."""
    return (f"<span style='display:inline-block;width:16px;height:10px;margin:0 4px 0 8px;vertical-align:middle;"
            f"border:{thickness_px}px solid rgb{tuple(rgb)}'></span>")


def boxes_legend(image: bool = False) -> str:
    """Boxes: ground truth solid in category colours, detections dashed; on the image (`image`) also the
    detector's 2D rectangles, thin and solid in the detections' cyan."""
    cats = "".join(f"<span style='color:rgb{category_rgb(c)}'>■</span>" for c in LEGEND_CATEGORIES)
    entries = [f"{swatch((90, 90, 90))}ground-truth box (colour by category {cats})",
               f"{swatch(DETECTION_RGB, dashed=True)}detected box"]
    if image:
        entries.append(f"{rect_swatch(DETECTION_RGB, DETECTION_2D_PX)}2D detection")
    return "".join(f"<span style='white-space:nowrap'>{e}</span>" for e in entries)


def fill_swatch(rgb, alpha: float) -> str:
    """A small filled square in `rgb` at `alpha` over the panel, outlined so a light fill still shows."""
    return (f"<span style='display:inline-block;width:14px;height:10px;margin:0 4px 0 8px;vertical-align:middle;"
            f"background:rgba{(*rgb, alpha)};border:1px solid #999'></span>")


def map_legend() -> str:
    """The map layers as the 3D view draws them."""
    road = MAP_DRIVABLE_RGB
    return (f"{fill_swatch(road, MAP_OPACITY['drivable'])}drivable area"
            f"{fill_swatch(MAP_CROSSING_RGB, MAP_OPACITY['crossing'])}crossing"
            f"<span style='display:inline-block;vertical-align:middle;line-height:0;background:rgb{road};"
            f"padding:4px 3px;margin:0 4px 0 8px'>{swatch(MAP_LANE_DIVIDER_RGB, dashed=True, margin='0')}</span>"
            f"lane divider{swatch(MAP_ROAD_DIVIDER_RGB)}road divider")


def trajectories_legend(past: bool) -> str:
    entries = [(PAST_RGB, "past")] if past else []
    entries += [(GT_RGB, "ground truth"), (PRED_RGB, "prediction"), (COMPARE_RGB, "comparison"),
                (COLLISION_RGB, "object hit")]
    return "".join(f"{swatch(rgb)}{name}" for rgb, name in entries)


def lidar_legend(mode: str) -> str:
    lo, hi = COLOR_SCALES[mode].ends
    return (f"LiDAR {mode}: {lo} <span style='display:inline-block;width:90px;height:8px;vertical-align:middle;"
            f"background:{colormap_css()}'></span> {hi}")


class LayersPanel:
    """The Layers folder: each edit makes new LayerSettings, given to `on_change(settings)`."""

    def __init__(self, gui: viser.GuiApi, settings: LayerSettings, on_change: Callable[[LayerSettings], None],
                 on_view: Callable[[str], None]):
        self.settings = settings
        self.map_available: bool | None = None  # of the keyframe shown; None before the first
        self.views = gui.add_button_group("View", ["Chase", "Bird's-eye", "Front"])
        self.views.on_click(lambda e: on_view(e.target.value))
        self.reference_frame = gui.add_dropdown(
            "Reference frame", list(REFERENCE_FRAMES), initial_value=settings.reference_frame,
            hint="ego: the car stays at the origin and the world moves; world: the scene's first keyframe stays "
                 "put and the car drives through it.")
        self.reference_frame.on_update(lambda _: self._set("reference_frame", self.reference_frame.value, on_change))
        self.legend = gui.add_html(self._legend_html())
        self.color_mode = gui.add_dropdown("LiDAR colour", list(COLOR_MODES), initial_value=settings.color_mode)
        self.point_size = gui.add_slider("Point size (m)", 0.02, 0.3, 0.01, settings.point_size_m)
        self.color_mode.on_update(lambda _: self._set("color_mode", self.color_mode.value, on_change))
        self.point_size.on_update(lambda _: self._set("point_size_m", float(self.point_size.value), on_change))
        initial = next(k for k, v in VISIBILITY_CHOICES.items() if v == settings.box_min_visibility_pct)
        self.min_visibility = gui.add_dropdown(
            "Boxes visible at least", list(VISIBILITY_CHOICES), initial_value=initial,
            hint="Ground-truth boxes by nuScenes visibility: how much of the object the six cameras see.")
        self.min_visibility.on_update(lambda _: self._set(
            "box_min_visibility_pct", VISIBILITY_CHOICES[self.min_visibility.value], on_change))
        self.box_range = gui.add_slider("Box range (m)", 10.0, 100.0, 5.0, settings.box_range_m,
                                        hint="Boxes farther from the ego car than this are hidden.")
        self.box_range.on_update(lambda _: self._set("box_range_m", float(self.box_range.value), on_change))
        self.toggles = {}
        for f in fields(LayerSettings):
            if isinstance(f.default, bool):
                box = gui.add_checkbox(LABELS[f.name], getattr(settings, f.name))
                box.on_update(lambda e, name=f.name: self._set(name, e.target.value, on_change))
                self.toggles[f.name] = box
        self.map_note = gui.add_html("")

    def show_map_available(self, available: bool) -> None:
        """Map toggles on, or off with a note, for the keyframe shown (sent only when that changes)."""
        if available == self.map_available:
            return
        self.map_available = available
        for name in MAP_TOGGLES:
            self.toggles[name].disabled = not available
        self.map_note.content = "" if available else NO_MAP_NOTE
        self.legend.content = self._legend_html()

    def _legend_html(self) -> str:
        s = self.settings
        map_line = f"{map_legend()}<br>" if self.map_available else ""
        return (f"<div style='font-size:0.8em;line-height:1.6'>{boxes_legend()}<br>"
                f"{trajectories_legend(past=True)}<br>{map_line}{lidar_legend(s.color_mode)}</div>")

    def _set(self, name: str, value, on_change: Callable[[LayerSettings], None]) -> None:
        if getattr(self.settings, name) == value:  # a value `show` set: already the settings
            return
        self.settings = replace(self.settings, **{name: value})
        self.legend.content = self._legend_html()
        on_change(self.settings)

    def show(self, settings: LayerSettings) -> None:
        """Put the controls to `settings` (a layout opened) without an edit of their own."""
        self.settings = settings
        for name, box in self.toggles.items():
            box.value = getattr(settings, name)
        self.color_mode.value = settings.color_mode
        if settings.reference_frame in REFERENCE_FRAMES:  # a layout's file may name another (drawn as ego)
            self.reference_frame.value = settings.reference_frame
        self.point_size.value = settings.point_size_m
        self.min_visibility.value = next((k for k, v in VISIBILITY_CHOICES.items()
                                          if v == settings.box_min_visibility_pct), self.min_visibility.value)
        self.box_range.value = settings.box_range_m
        self.legend.content = self._legend_html()
