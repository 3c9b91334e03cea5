"""The six cameras of a keyframe (off by default): a strip of thumbnails, one of them enlarged, with the
ground-truth boxes projected into each.

Only CAM_FRONT is in the dataset index; the other five are read through the devkit (`Dataset.nusc`),
loaded when the strip is first switched on. Boxes are in the keyframe's ego frame (CAM_FRONT's ego pose);
each camera has its own timestamp and ego pose, so a camera's T_cam_ego goes through the world:
cam <- its ego <- world <- the keyframe's ego, as the devkit's `get_sample_data` does.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import cv2
import numpy as np
import viser

from openemma.data import Dataset
from openemma.data.files import read_image_rgb
from openemma.geometry import T_from_pose, invert
from openemma.render.drawing import draw_boxes_3d, shown_boxes

from ..frames import FrameView
from ..untrusted import as_html

CAMERAS = ("CAM_FRONT_LEFT", "CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_BACK_LEFT", "CAM_BACK", "CAM_BACK_RIGHT")
THUMB_W_PX = 320
ENLARGED_W_PX = 1280


@dataclass
class CameraImage:
    channel: str
    image_rgb: np.ndarray  # with the boxes drawn, ENLARGED_W_PX wide
    T_cam_ego: np.ndarray  # the keyframe's ego frame -> this camera


def camera_images(dataset: Dataset, view: FrameView, min_visibility_pct: int, range_m: float) -> list[CameraImage]:
    """The keyframe's cameras that the dataset holds, in CAMERAS order, with its boxes drawn."""
    nusc, f = dataset.nusc, view.frame
    data = nusc.get("sample", f.sample_token)["data"]
    boxes = shown_boxes(f.gt_boxes, min_visibility_pct, range_m)
    found = []
    for channel in CAMERAS:
        if channel not in data:
            continue
        sd = nusc.get("sample_data", data[channel])
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        pose = nusc.get("ego_pose", sd["ego_pose_token"])
        T_world_cam_ego = T_from_pose(pose["translation"], pose["rotation"])
        T_cam_ego = invert(T_from_pose(cs["translation"], cs["rotation"])) @ invert(T_world_cam_ego) @ f.T_world_ego
        image = read_image_rgb(f"{dataset.dataroot}/{sd['filename']}").copy()  # PIL's pixels are read-only
        draw_boxes_3d(image, boxes, T_cam_ego, np.asarray(cs["camera_intrinsic"], float), thickness=3)
        h, w = image.shape[:2]
        found.append(CameraImage(channel, cv2.resize(image, (ENLARGED_W_PX, round(h * ENLARGED_W_PX / w)),
                                                     interpolation=cv2.INTER_AREA), T_cam_ego))
    return found


def strip_image(images: list[CameraImage], selected: str) -> np.ndarray:
    """The thumbnails side by side in two rows of three (front row, back row), the selected one framed."""
    thumbs = []
    for cam in images:
        h, w = cam.image_rgb.shape[:2]
        t = cv2.resize(cam.image_rgb, (THUMB_W_PX, round(h * THUMB_W_PX / w)), interpolation=cv2.INTER_AREA)
        for rgb, width in (((0, 0, 0), 4), ((255, 255, 255), 2)):  # outlined: readable on sky and on road
            cv2.putText(t, cam.channel.removeprefix("CAM_"), (6, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, rgb, width,
                        cv2.LINE_AA)
        if cam.channel == selected:
            cv2.rectangle(t, (1, 1), (t.shape[1] - 2, t.shape[0] - 2), (30, 140, 255), 4)
        thumbs.append(t)
    blank = np.zeros_like(thumbs[0])
    rows = [thumbs[i:i + 3] + [blank] * (3 - len(thumbs[i:i + 3])) for i in range(0, len(thumbs), 3)]
    return np.vstack([np.hstack(r) for r in rows])


class CamerasPanel:
    """A tab of the camera column: off until switched on, then redrawn on every keyframe."""

    def __init__(self, gui: viser.GuiApi, dataset: Dataset, box_filter):
        self.dataset, self.box_filter = dataset, box_filter  # box_filter() -> (min visibility %, range m)
        self.on = gui.add_checkbox("Show the six cameras", False,
                                   hint="every camera of the keyframe, boxes projected (read on demand)")
        self.selected = gui.add_button_group("Enlarge", ["FRONT_LEFT", "FRONT", "FRONT_RIGHT",
                                                         "BACK_LEFT", "BACK", "BACK_RIGHT"], visible=False)
        self.note = gui.add_html("")
        self.strip = gui.add_image(np.zeros((2, 2, 3), np.uint8), format="jpeg", jpeg_quality=80, visible=False)
        self.enlarged = gui.add_image(np.zeros((2, 2, 3), np.uint8), format="jpeg", jpeg_quality=85, visible=False)
        self.channel = "CAM_FRONT"
        self.images: list[CameraImage] = []
        self._view: FrameView | None = None
        self._lock = threading.Lock()
        self.on.on_update(lambda _: self.show(self._view))
        self.selected.on_click(lambda e: self.select("CAM_" + e.target.value))

    def show(self, view: FrameView | None) -> None:
        """Draw the keyframe's cameras (nothing is read while the strip is off)."""
        self._view = view
        on = self.on.value and view is not None
        self.selected.visible = self.strip.visible = self.enlarged.visible = on
        if not on:
            self.note.content = ""
            return
        with self._lock:
            try:
                self.images = camera_images(self.dataset, view, *self.box_filter())
            except Exception as exc:  # noqa: BLE001 - a missing file must not end the keyframe's drawing
                self.images = []
                self.note.content = f"<small style='color:#c62828'>Could not read the cameras: {as_html(exc)}.</small>"
                self.strip.visible = self.enlarged.visible = self.selected.visible = False
                return
            channels = [c.channel for c in self.images]
            self.note.content = "" if len(channels) == len(CAMERAS) else (
                f"<small>This dataset holds {', '.join(channels) or 'no camera'} for this keyframe, not the six "
                "cameras of nuScenes.</small>")
            if self.channel not in channels:
                self.channel = channels[0]
            self._draw()

    def select(self, channel: str) -> None:
        with self._lock:
            if channel in [c.channel for c in self.images]:
                self.channel = channel
                self._draw()

    def _draw(self) -> None:
        if not self.images:
            return
        self.strip.image = strip_image(self.images, self.channel)
        self.enlarged.image = next(c.image_rgb for c in self.images if c.channel == self.channel)
