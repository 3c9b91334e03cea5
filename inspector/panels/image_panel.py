"""The front camera with trajectories and boxes drawn on the road, as in the paper's figures."""
from __future__ import annotations

import html
from typing import Callable

import numpy as np
import viser

from openemma.render.drawing import draw_front_overlays

from ..frames import FrameView


class ImagePanel:
    """An image element plus its overlay toggles; `render()` redraws from the latest inputs."""

    def __init__(self, gui: viser.GuiApi, on_change: Callable[[], None]):
        self.image = gui.add_image(np.zeros((720, 1280, 3), np.uint8), format="jpeg", jpeg_quality=85)
        self.caption = gui.add_html("")
        self.enabled = {"GT": True, "Prediction": True, "GT boxes": False, "Detections": True}
        self.toggles = {}
        with gui.add_folder("Overlays", expand_by_default=False):
            for name, on in self.enabled.items():
                box = gui.add_checkbox(name, on)
                box.on_update(lambda e, name=name: (self.enabled.__setitem__(name, e.target.value), on_change()))
                self.toggles[name] = box

    def render(self, view: FrameView, pred_xy=None, compare_xy=None, samples_xy=(), detections=(),
               detections_xyxy=None, detection_labels=None) -> None:
        on = self.enabled
        image = view.image_rgb.copy()
        draw_front_overlays(
            image, view.K_image, view.frame.T_cam_ego,
            gt_future_xy=view.motion.future_xy if on["GT"] else None,
            pred_xy=pred_xy if on["Prediction"] else None,
            compare_xy=compare_xy if on["Prediction"] else None,
            samples_xy=samples_xy if on["Prediction"] else (),
            gt_boxes=view.frame.gt_boxes if on["GT boxes"] else (),
            detections=detections if on["Detections"] else (),
            detections_xyxy=detections_xyxy if on["Detections"] else None,
            detection_labels=detection_labels)
        self.image.image = image
        f = view.frame
        note = f"<br><b style='color:#d33'>⚠ {html.escape(view.error)}</b>" if view.error else ""
        self.caption.content = (
            f"<div style='font-size:0.85em'>CAM_FRONT · {html.escape(f.scene_name)} · keyframe "
            f"{f.index_in_scene} &nbsp; <span style='color:#28c85a'>■ ground truth</span> "
            f"<span style='color:#1e8cff'>■ prediction</span> <span style='color:#eb3cc8'>■ comparison</span>"
            f"{note}</div>")
