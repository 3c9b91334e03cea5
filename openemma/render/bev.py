"""A bird's-eye view of one keyframe in its ego frame: LiDAR, boxes and trajectories, as an image.

The car points up the image; +y (left) is to the left. Used by the recorder and figures, where
no browser is at hand.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from openemma.render.drawing import COMPARE_RGB, GT_RGB, PAST_RGB, PRED_RGB, DETECTION_RGB, category_rgb, path_with_origin, put_label


@dataclass(frozen=True)
class BevWindow:
    """The ground rectangle shown, in ego metres, and the pixel size of the image."""
    x_min_m: float = -12.0
    x_max_m: float = 52.0
    half_width_m: float = 24.0
    width_px: int = 640
    height_px: int = 720

    @property
    def px_per_m(self) -> float:
        return min(self.height_px / (self.x_max_m - self.x_min_m), self.width_px / (2 * self.half_width_m))

    def to_px(self, xy_ego: np.ndarray) -> np.ndarray:
        """(N, 2) ego x, y in metres -> (N, 2) pixel u (right), v (down)."""
        xy = np.asarray(xy_ego, float).reshape(-1, 2)
        u = self.width_px / 2 - xy[:, 1] * self.px_per_m
        v = self.height_px - (xy[:, 0] - self.x_min_m) * self.px_per_m
        return np.stack([u, v], axis=1)


def _poly(image, xy, rgb, w: BevWindow, thickness=2, closed=False):
    pts = np.round(w.to_px(xy)).astype(np.int32)
    cv2.polylines(image, [pts], closed, rgb, thickness, cv2.LINE_AA)


def render_bev(points_ego: np.ndarray | None, boxes=(), past_xy=None, gt_future_xy=None, pred_xy=None,
               compare_xy=None, detections=(), window: BevWindow = BevWindow(), dark: bool = True) -> np.ndarray:
    """HxWx3 uint8 RGB bird's-eye image (see module docstring)."""
    w = window
    img = np.full((w.height_px, w.width_px, 3), 18 if dark else 245, np.uint8)
    grid = (45, 45, 45) if dark else (215, 215, 215)
    for x in np.arange(np.ceil(w.x_min_m / 10) * 10, w.x_max_m, 10.0):
        _poly(img, [[x, -w.half_width_m], [x, w.half_width_m]], grid, w, 1)
        put_label(img, f"{x:.0f} m", tuple(np.round(w.to_px([[x, w.half_width_m - 0.5]])[0]).astype(int) + [2, -3]),
                  (150, 150, 150), 0.4)
    if points_ego is not None and len(points_ego):
        p = points_ego[(points_ego[:, 2] > 0.3) & (points_ego[:, 2] < 4.0)]  # drop the road surface (z = 0)
        uv = np.round(w.to_px(p[:, :2])).astype(np.int32)
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < w.width_px) & (uv[:, 1] >= 0) & (uv[:, 1] < w.height_px)
        shade = np.clip(90 + 40 * p[ok, 2], 60, 255).astype(np.uint8)
        img[uv[ok, 1], uv[ok, 0]] = np.stack([shade] * 3, axis=1) if dark else 255 - np.stack([shade] * 3, axis=1)
    for box, rgb in [(b, category_rgb(b.category)) for b in boxes] + [(b, DETECTION_RGB) for b in detections]:
        corners = box.corners()[:, :2]
        _poly(img, corners[[0, 1, 5, 4]], rgb, w, 2, closed=True)  # the top face (devkit corner order)
        _poly(img, [box.center[:2], corners[[0, 1]].mean(axis=0)], rgb, w, 2)  # heading
    for xy, rgb, origin in ((past_xy, PAST_RGB, False), (gt_future_xy, GT_RGB, True), (compare_xy, COMPARE_RGB, True),
                            (pred_xy, PRED_RGB, True)):
        if xy is None or len(xy) == 0:
            continue
        path = path_with_origin(xy) if origin else np.asarray(xy, float).reshape(-1, 2)
        _poly(img, path, rgb, w, 3)
        for uv in np.round(w.to_px(np.asarray(xy, float).reshape(-1, 2))).astype(int):
            cv2.circle(img, tuple(uv), 4, rgb, -1, cv2.LINE_AA)
    ego = np.array([[3.23, 0.87], [3.23, -0.87], [-0.85, -0.87], [-0.85, 0.87]])  # the ego car's footprint
    cv2.fillPoly(img, [np.round(w.to_px(ego)).astype(np.int32)], (235, 238, 242), cv2.LINE_AA)
    return img
