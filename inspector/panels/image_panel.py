"""The front camera with trajectories and boxes drawn on the road, as in the paper's figures, and the
map projected under them when asked (off by default: the 3D view shows it)."""
from __future__ import annotations

import html
from collections.abc import Callable

import numpy as np
import viser

from openemma.render.drawing import (
    COLLISION_RGB,
    GT_RGB,
    PRED_RGB,
    BoxMarks,
    draw_front_overlays,
    shown_boxes,
)
from openemma.render.lidar_overlay import DEPTH_RANGE_M, lidar_dots
from openemma.render.violations import draw_violations_front

from ..frames import CameraStep, FrameView, colormap_css
from .layers_panel import boxes_legend, map_legend, swatch


class ImagePanel:
    """An image element plus its overlay toggles; `render()` redraws from the latest inputs."""

    def __init__(self, gui: viser.GuiApi, on_change: Callable[[], None]):
        self.enabled = {"GT": True, "Prediction": True, "GT boxes": False, "Detections": True, "Map": False}
        self.toggles = {}
        # above the image, at the top of its panel: the Results panel below takes half the column's height,
        # and under the image (or the caption) the folder opened in a strip at the panel's edge at 1280x800
        with gui.add_folder("Overlays", expand_by_default=False):
            for name, on in self.enabled.items():
                box = gui.add_checkbox(name, on)
                box.on_update(lambda e, name=name: (self.enabled.__setitem__(name, e.target.value), on_change()))
                self.toggles[name] = box
        self.image = gui.add_image(np.zeros((720, 1280, 3), np.uint8), format="jpeg", jpeg_quality=85)
        self.caption = gui.add_html("")

    def render(self, view: FrameView, pred_xy=None, compared=(), samples_xy=(), detections=(),
               detections_xyxy=None, detection_labels=None, min_visibility_pct: int = 0,
               max_box_distance_m: float = 80.0, collision_box=None, violations=(),
               lidar_on_image: bool = False, held_note: str = "", box_marks: BoxMarks | None = None,
               camera: CameraStep | None = None, lidar_key_xyz: np.ndarray | None = None) -> None:
        """Redraw; `compared` holds the compared runs as (xy or None, rgb, letter, name), each drawn in its
        colour under its letter and named in the legend; ground-truth boxes less than `min_visibility_pct` % visible, and boxes farther than
        `max_box_distance_m`, stay off the image (the Layers panel's box filters); `collision_box`, the
        object the shown run first hits, in red where it is then; `violations`, the shown run's failed PDM
        terms (openemma.render.violations), drawn where they happen; `lidar_on_image`, the keyframe's LiDAR
        points coloured by depth under everything else (the Layers panel's switch); `held_note`, what is held from
        the keyframe while a LiDAR sweep between keyframes is on screen; `box_marks`, the selected box and the
        boxes the reasoning missed (the Grounding tab's layer), over everything. `camera`, a CAM_FRONT frame
        between keyframes drawn instead of the keyframe's image: every layer (all of the keyframe's) is projected
        with that frame's camera pose, the LiDAR dots are `lidar_key_xyz` (the shown sweep in the keyframe's ego
        frame) and the detector's 2D boxes, found on the keyframe's image, are left off."""
        on = self.enabled
        f = view.frame
        T_cam_key, read_error = f.T_cam_ego, None
        if camera is not None:
            try:
                image, T_cam_key = camera.image(view.image_rgb.shape[1::-1]).copy(), camera.T_cam_key
            except Exception as exc:  # noqa: BLE001 - a damaged file: the keyframe's image, said under it
                read_error, camera = f"the camera frame between keyframes could not be read: {exc}", None
        if camera is None:
            image = view.image_rgb.copy()
        n_on_image = None
        if lidar_on_image:
            h, w = image.shape[:2]
            dots = view.lidar_on_image if camera is None or lidar_key_xyz is None else \
                lidar_dots(lidar_key_xyz, T_cam_key, view.K_image, (w, h))  # the keyframe's: made once
            dots.paint(image)
            n_on_image = dots.n_points
        gt_boxes = shown_boxes(f.gt_boxes, min_visibility_pct, max_box_distance_m)
        if on["Prediction"] and violations:  # under the overlays: the object hit stays drawn in its own red
            draw_violations_front(image, view.K_image, T_cam_key, list(violations), f.gt_boxes)
        draw_front_overlays(
            image, view.K_image, T_cam_key,
            gt_future_xy=view.motion.future_xy if on["GT"] else None,
            pred_xy=pred_xy if on["Prediction"] else None,
            compared=[(xy, rgb, letter) for xy, rgb, letter, _ in compared] if on["Prediction"] else (),
            samples_xy=samples_xy if on["Prediction"] else (),
            gt_boxes=gt_boxes if on["GT boxes"] else (),
            detections=detections if on["Detections"] else (),
            detections_xyxy=detections_xyxy if on["Detections"] and camera is None else None,
            detection_labels=detection_labels, max_box_distance_m=max_box_distance_m,
            frame_map=view.map if on["Map"] else None,
            collision_box=collision_box if on["Prediction"] else None, box_marks=box_marks)
        on_screen = self.image.image
        if on_screen.shape != image.shape or not np.array_equal(on_screen, image):  # a sweep's step: not sent again
            self.image.image = image
        errors = "; ".join(e for e in (view.error, read_error) if e)
        note = f"<br><b style='color:#d33'>⚠ {html.escape(errors)}</b>" if errors else ""
        held = f"<br><b style='color:#b26a00'>{html.escape(held_note)}</b>" if held_note else ""
        shown = (f"{len(gt_boxes)} of {len(f.gt_boxes)} ground-truth boxes at least {min_visibility_pct} % "
                 f"visible within {max_box_distance_m:.0f} m" + ("" if on["GT boxes"] else " (off under Overlays)"))
        caption = (
            f"<div style='font-size:0.8em;line-height:1.5'>CAM_FRONT · {html.escape(f.scene_name)} · keyframe "
            f"{f.index_in_scene} · {shown}.<br>{trajectories_html(compared)}<br>{boxes_legend(image=True)}"
            f"{'<br>' + map_legend() if on['Map'] and view.map is not None else ''}"
            f"{'<br>' + depth_legend(n_on_image) if n_on_image is not None else ''}"
            f"{held}{note}</div>")
        if caption != self.caption.content:
            self.caption.content = caption


def depth_legend(n_points: int) -> str:
    """The LiDAR-on-image colour scale: depth along the camera's axis, and how many points fell on the image."""
    lo, hi = DEPTH_RANGE_M
    return (f"<span style='white-space:nowrap'>LiDAR depth: {lo:.0f} m <span style='display:inline-block;width:90px;"
            f"height:8px;vertical-align:middle;background:{colormap_css()}'></span> {hi:.0f} m · {n_points} points "
            "on the image</span>")


def trajectories_html(compared) -> str:
    """The legend of the corridors on the image: ground truth, the shown run, each compared run by letter
    and whole name (one without a run on this keyframe says so), and the object hit. An entry keeps its
    swatch and first word together; a long run name wraps rather than being cut."""
    entries = [(GT_RGB, "ground truth", ""), (PRED_RGB, "prediction", "")]
    for xy, rgb, letter, name in compared:
        entries.append((rgb, letter, f" {name}" + ("" if xy is not None else " (no run here)")))
    entries.append((COLLISION_RGB, "object hit", ""))
    return "".join(f"<span style='overflow-wrap:anywhere'><span style='white-space:nowrap'>{swatch(rgb)}"
                   f"{html.escape(lead)}</span>{html.escape(rest)}</span> " for rgb, lead, rest in entries)
