"""A bird's-eye view of one keyframe in its ego frame: the map, LiDAR, boxes, trajectories and a run's PDM
violations (`openemma.render.violations`: the footprint, agent or stretch that failed) and the grounding
marks (`drawing.BoxMarks`), as an image.

The car points up the image; +y (left) is to the left. Used by the recorder and figures, where
no browser is at hand.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import shapely
from shapely.ops import substring

from openemma.render.drawing import (
    COMPARE_RGB,
    DETECTION_RGB,
    GT_RGB,
    HALO_RGB,
    MAP_CROSSING_RGB,
    MAP_DRIVABLE_RGB,
    MAP_FILL_ALPHA,
    MAP_LANE_DIVIDER_RGB,
    MAP_ROAD_DIVIDER_RGB,
    MATCHED_RGB,
    MISSED_DASH_PX,
    MISSED_RGB,
    PAST_RGB,
    PRED_RGB,
    SELECTED_RGB,
    BoxMarks,
    LabelSet,
    category_rgb,
    draw_lines_px,
    path_with_origin,
    put_label,
)
from openemma.render.violations import draw_violations_bev

AXIS_LABEL_RGB = (230, 230, 230)  # the distance marks: light text on put_label's black outline, readable on any ground


@dataclass(frozen=True)
class BevWindow:
    """The ground rectangle shown, in ego metres, the pixel size of the image, and how big text, lines
    and dots are drawn (1 = sized for a 1080-row video frame; a 4K frame passes 2)."""
    x_min_m: float = -12.0
    x_max_m: float = 52.0
    half_width_m: float = 24.0
    width_px: int = 640
    height_px: int = 720
    mark_scale: float = 1.0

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
    cv2.polylines(image, [pts], closed, rgb, max(1, round(thickness * w.mark_scale)), cv2.LINE_AA)


def _fill(image, polygons, rgb, alpha: float, w: BevWindow) -> None:
    """Shapely polygons filled translucently, holes kept (OpenCV fills the contours together)."""
    contours = [np.round(w.to_px(np.asarray(ring.coords)[:, :2])).astype(np.int32)
                for poly in shapely.get_parts(np.asarray(polygons, dtype=object).ravel())
                if poly.geom_type == "Polygon" and not poly.is_empty for ring in (poly.exterior, *poly.interiors)]
    if contours:
        overlay = image.copy()
        cv2.fillPoly(overlay, contours, rgb, cv2.LINE_AA)
        cv2.addWeighted(overlay, alpha, image, 1 - alpha, 0, dst=image)


def draw_map(image, frame_map, w: BevWindow) -> None:
    """A FrameMap under everything: drivable area, crossings, lane dividers (dashed), road dividers."""
    _fill(image, [frame_map.drivable_area_ego], MAP_DRIVABLE_RGB, MAP_FILL_ALPHA["drivable"], w)
    _fill(image, [shapely.Polygon(r) for r in frame_map.ped_crossings if len(r) >= 4], MAP_CROSSING_RGB,
          MAP_FILL_ALPHA["crossing"], w)
    dash_m = 3.0  # painted dash and gap
    for xy in frame_map.lane_dividers:
        line = shapely.LineString(xy)
        for start in np.arange(0.0, line.length, 2 * dash_m):
            piece = substring(line, start, start + dash_m)
            if piece.geom_type == "LineString":
                _poly(image, np.asarray(piece.coords), MAP_LANE_DIVIDER_RGB, w, 1)
    for xy in frame_map.road_dividers:
        _poly(image, xy, MAP_ROAD_DIVIDER_RGB, w, 2)


def render_bev(points_ego: np.ndarray | None, boxes=(), past_xy=None, gt_future_xy=None, pred_xy=None,
               compare_xy=None, detections=(), window: BevWindow = BevWindow(), dark: bool = True,
               frame_map=None, violations=(), box_marks: BoxMarks | None = None) -> np.ndarray:
    """HxWx3 uint8 RGB bird's-eye image (see module docstring); `frame_map` a `data.maps.FrameMap`;
    `violations` (`render.violations.violations(record.pdm)`) drawn over the trajectories, and `box_marks`
    (the grounding marks and the selected box) over them."""
    w = window
    img = np.full((w.height_px, w.width_px, 3), 18 if dark else 245, np.uint8)
    if frame_map is not None:
        draw_map(img, frame_map, w)
    grid = (45, 45, 45) if dark else (215, 215, 215)
    m = w.mark_scale
    ticks_m = np.arange(np.ceil(w.x_min_m / 10) * 10, w.x_max_m, 10.0)
    for x in ticks_m:
        _poly(img, [[x, -w.half_width_m], [x, w.half_width_m]], grid, w, 1)
    if points_ego is not None and len(points_ego):
        _draw_points(img, points_ego, w, dark)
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
            cv2.circle(img, tuple(uv), max(1, round(4 * m)), rgb, -1, cv2.LINE_AA)
    if violations:
        draw_violations_bev(img, list(violations), w)
    if box_marks is not None:
        draw_box_marks_bev(img, box_marks, w)
    ego = np.array([[3.23, 0.87], [3.23, -0.87], [-0.85, -0.87], [-0.85, 0.87]])  # the ego car's footprint
    cv2.fillPoly(img, [np.round(w.to_px(ego)).astype(np.int32)], (235, 238, 242), cv2.LINE_AA)
    for x in ticks_m:  # last, so that no box or sweep covers them; light on the dark outline put_label draws
        org = np.round(w.to_px([[x, w.half_width_m - 0.5]])[0] + np.array([2, -4]) * m).astype(int)
        put_label(img, f"{x:.0f} m", tuple(org), AXIS_LABEL_RGB, 0.55 * m)
    return img


MARK_MARGIN_M = 0.5  # a mark's outline stands this far outside the box's own, so both stay seen


def _outline_px(box, w: BevWindow) -> np.ndarray:
    """(4, 2) pixel corners of a box's footprint grown by MARK_MARGIN_M on every side, in drawing order."""
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    half_l, half_w = box.wlh[1] / 2 + MARK_MARGIN_M, box.wlh[0] / 2 + MARK_MARGIN_M
    local = np.array([[half_l, half_w], [half_l, -half_w], [-half_l, -half_w], [-half_l, half_w]])
    return w.to_px(local @ np.array([[c, s], [-s, c]]) + np.asarray(box.center[:2], float))


def _draw_outline(img: np.ndarray, box, w: BevWindow, rgb, thickness: float, dash_px=None) -> None:
    corners = _outline_px(box, w)
    dash = None if dash_px is None else tuple(max(1, round(d * w.mark_scale)) for d in dash_px)
    draw_lines_px(img, corners, np.roll(corners, -1, axis=0), rgb, max(1, round(thickness * w.mark_scale)), dash)


def draw_box_marks_bev(img: np.ndarray, marks: BoxMarks, w: BevWindow) -> np.ndarray:
    """The grounding marks on the bird's-eye view (in place), each a footprint outline just outside its box:
    missed boxes dashed in MISSED_RGB, matched ones solid in MATCHED_RGB with their numbers, the selected one
    near black on a white halo."""
    m = w.mark_scale
    labels = LabelSet()  # two walkers side by side, both named "2", get one label
    for box in marks.missed:
        _draw_outline(img, box, w, MISSED_RGB, 3, MISSED_DASH_PX)
    for box, label in marks.matched:
        _draw_outline(img, box, w, MATCHED_RGB, 3)
        corners = _outline_px(box, w)
        org = np.round([corners[:, 0].max() + 3 * m, corners[:, 1].min() + 6 * m]).astype(int)
        labels.add(label, (int(org[0]), int(org[1])), MATCHED_RGB, 0.6 * m)
    if marks.selected is not None:
        _draw_outline(img, marks.selected, w, HALO_RGB, 7)
        _draw_outline(img, marks.selected, w, SELECTED_RGB, 3)
    labels.draw(img)
    return img


def _draw_points(img: np.ndarray, points_ego: np.ndarray, w: BevWindow, dark: bool) -> None:
    """LiDAR returns as dots about 2 px across at 1080p: the road surface (z near 0) dim, anything above
    it bright and brighter with height, so walls, cars and poles stand out of the sweep."""
    p = points_ego[points_ego[:, 2] < 4.0]
    uv = np.round(w.to_px(p[:, :2])).astype(np.int32)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < w.width_px) & (uv[:, 1] >= 0) & (uv[:, 1] < w.height_px)
    order = np.argsort(p[ok, 2])  # higher returns drawn last, over the road's
    uv, z = uv[ok][order], p[ok, 2][order]
    shade = np.where(z > 0.3, np.clip(150 + 35 * z, 150, 255), 85).astype(np.uint8)
    rgb = np.stack([shade, shade, np.minimum(255, shade.astype(int) + 20).astype(np.uint8)], axis=1)
    if not dark:
        rgb = 255 - rgb
    size = max(1, round(2 * w.mark_scale))
    for dv in range(size):  # a size x size square per return, clipped at the image's edges
        for du in range(size):
            u, v = uv[:, 0] + du, uv[:, 1] + dv
            inside = (u >= 0) & (u < w.width_px) & (v >= 0) & (v < w.height_px)
            img[v[inside], u[inside]] = rgb[inside]
