"""Drawing driving data onto the front camera image: trajectory corridors, boxes and the map.

Shared by the inspector's image panel and the recorder. Everything is drawn from ego-frame
geometry through `T_cam_ego` and `K`, so a downscaled image only needs a scaled `K`
(`scale_intrinsics`). Geometry behind the camera is clipped at a near plane, never wrapped.
Ground-truth boxes are solid in the devkit's category colours; detected boxes are dashed in a cyan
that no category uses, so the two never read as one. The map (a `data.maps.FrameMap`) is drawn first,
translucent, so that boxes and corridors read on top of it. The grounding marks (`BoxMarks`: the boxes a
record's reasoning names, numbered, those it should have named, dashed, and a selected box) go over all.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from typing import NamedTuple

import cv2
import numpy as np
import shapely

from openemma.data import Box3D
from openemma.evaluation.grounding import MentionMark, grounding_of, mention_marks
from openemma.geometry import transform_points

RGB = tuple[int, int, int]
PAST_RGB: RGB = (190, 190, 190)
GT_RGB: RGB = (40, 200, 90)
PRED_RGB: RGB = (30, 140, 255)
COMPARE_RGB: RGB = (235, 60, 200)
# Runs compared with the shown one (PRED_RGB), in this order: none near the ground truth's green, the
# past's grey, the detections' cyan or the collision red, and each lettered B, C, ... where drawn.
COMPARE_PALETTE: tuple[RGB, ...] = (COMPARE_RGB, (245, 130, 20), (140, 80, 230), (205, 175, 0), (150, 90, 50))
COMPARE_LETTERS = "BCDEF"
DETECTION_RGB: RGB = (0, 210, 240)  # far from every category colour (vehicles are orange-red, people blue)
COLLISION_RGB: RGB = (230, 20, 20)  # the object a run first collides with
# The map, the same on the 3D view's light ground, the bird's-eye panel's dark one and the image: filled
# areas at MAP_FILL_ALPHA, crossings lighter than the road under them, lane dividers white (dashed),
# road dividers yellow, as painted on US roads.
MAP_DRIVABLE_RGB: RGB = (110, 115, 125)
MAP_CROSSING_RGB: RGB = (225, 225, 225)
MAP_LANE_DIVIDER_RGB: RGB = (250, 250, 250)
MAP_ROAD_DIVIDER_RGB: RGB = (250, 200, 40)
MAP_FILL_ALPHA = {"drivable": 0.55, "crossing": 0.7}
MAP_NEAR_M = 2.0  # map geometry nearer the camera than this is cut off (under the image's bottom edge anyway)
DASH_PX = (9, 6)  # dash and gap of detected boxes in the image
DETECTION_2D_PX = 1  # line width of the detector's 2D rectangles (solid, DETECTION_RGB)
EGO_WIDTH_M = 1.73  # nuScenes' Renault Zoe
NEAR_M = 0.5
# Box edges as corner index pairs, in the devkit's Box.corners() order.
BOX_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                      [0, 4], [1, 5], [2, 6], [3, 7]])


@cache
def category_rgb(category: str) -> RGB:
    """The devkit's colour for a nuScenes category (falls back on the parent class, then grey)."""
    from nuscenes.utils.color_map import get_colormap  # the devkit's package is slow to import
    cmap = get_colormap()
    while category and category not in cmap:
        category = category.rpartition(".")[0]
    return tuple(int(c) for c in cmap.get(category, (200, 200, 200)))


def shown_boxes(boxes, min_visibility_pct: int = 0, max_distance_m: float = np.inf) -> list:
    """The boxes at least `min_visibility_pct` % visible (unknown passes) within `max_distance_m` of the ego."""
    return [b for b in boxes if b.visible_at_least(min_visibility_pct)
            and np.hypot(b.center[0], b.center[1]) <= max_distance_m]


def scale_intrinsics(K: np.ndarray, sx: float, sy: float | None = None) -> np.ndarray:
    """Intrinsics of the same camera with its image resized by (sx, sy)."""
    S = np.diag([sx, sx if sy is None else sy, 1.0])
    return S @ np.asarray(K, float)


def path_with_origin(xy: np.ndarray) -> np.ndarray:
    """A future path (t = 0.5 s ...) with the ego origin prepended, so corridors start at the car."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    return np.vstack([[0.0, 0.0], xy]) if len(xy) else xy


def corridor_edges(path_xy: np.ndarray, width_m: float = EGO_WIDTH_M) -> tuple[np.ndarray, np.ndarray]:
    """Left and right (N, 2) edges of a corridor `width_m` wide along an (N >= 2, 2) path."""
    path = np.asarray(path_xy, float).reshape(-1, 2)
    d = np.gradient(path, axis=0)
    n = np.stack([-d[:, 1], d[:, 0]], axis=1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    return path + n * width_m / 2, path - n * width_m / 2


def corridor_polygons_ego(path_xy: np.ndarray, width_m: float = EGO_WIDTH_M) -> np.ndarray:
    """(S, 4, 3) ground quads of a corridor `width_m` wide along an ego-frame path (z = 0)."""
    if len(path_xy) < 2:
        return np.zeros((0, 4, 3))
    left, right = corridor_edges(path_xy, width_m)
    quads = np.stack([left[:-1], left[1:], right[1:], right[:-1]], axis=1)
    return np.concatenate([quads, np.zeros(quads.shape[:2] + (1,))], axis=2)


def _clip_polygon_near(poly_cam: np.ndarray, near: float = NEAR_M) -> np.ndarray:
    """Sutherland-Hodgman clip of one camera-frame polygon against the plane z = near."""
    out = []
    n = len(poly_cam)
    for i in range(n):
        a, b = poly_cam[i], poly_cam[(i + 1) % n]
        a_in, b_in = a[2] >= near, b[2] >= near
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (near - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out).reshape(-1, 3)


def _clip_segments_near(a: np.ndarray, b: np.ndarray, near: float = NEAR_M):
    """Clip (N, 3) camera-frame segments a->b to z >= near; returns the kept, clipped ends."""
    keep = (a[:, 2] >= near) | (b[:, 2] >= near)
    a, b = a[keep].copy(), b[keep].copy()
    for p, q in ((a, b), (b, a)):
        behind = p[:, 2] < near
        t = (near - p[behind, 2]) / (q[behind, 2] - p[behind, 2])
        p[behind] = p[behind] + t[:, None] * (q[behind] - p[behind])
    return a, b


def _to_px(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    uvw = points_cam @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


def _pixel_int(uv: np.ndarray) -> np.ndarray:
    """Pixel coordinates for OpenCV drawing, limited so far-away points do not overflow int32."""
    return np.clip(np.round(uv), -1e5, 1e5).astype(np.int32)


LABEL_GAP_PX = 3  # kept between two labels' outlines on the image, so neighbours never read as one word


class PlacedLabel(NamedTuple):
    text: str
    org: tuple[int, int]  # the baseline origin put_label was given
    scale: float
    rect: tuple[int, int, int, int]  # label_rect of it


def label_rect(text: str, org: tuple[int, int], scale: float = 0.55) -> tuple[int, int, int, int]:
    """The pixels (x0, y0, x1, y1) that put_label's outlined text covers, from its baseline origin `org`."""
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 4)
    x, y = org
    return x - 2, y - h - 2, x + w + 2, y + base + 2


@dataclass
class LabelSet:
    """Labels collected while drawing and put on last, rank 0 first, skipping any that would overlap
    (or come within LABEL_GAP_PX of) one already placed: two boxes side by side would otherwise print
    "barrierbarrier". A label wholly off the image takes no room."""
    items: list = field(default_factory=list)
    placed: list[PlacedLabel] = field(default_factory=list)  # the labels drawn, after `draw`

    def add(self, text: str, org: tuple[int, int], rgb: RGB, scale: float = 0.55, rank: int = 1) -> None:
        self.items.append((rank, len(self.items), text, org, rgb, scale))

    def draw(self, image: np.ndarray) -> list[str]:
        """Put the labels on `image`; returns the texts placed."""
        h_px, w_px = image.shape[:2]
        g = LABEL_GAP_PX
        self.placed = []
        for _, _, text, org, rgb, scale in sorted(self.items, key=lambda item: item[:2]):
            rect = label_rect(text, org, scale)
            if rect[2] <= 0 or rect[3] <= 0 or rect[0] >= w_px or rect[1] >= h_px:
                continue
            if any(rect[0] < r[2] + g and r[0] < rect[2] + g and rect[1] < r[3] + g and r[1] < rect[3] + g
                   for *_, r in self.placed):
                continue
            put_label(image, text, org, rgb, scale)
            self.placed.append(PlacedLabel(text, org, scale, rect))
        return [p.text for p in self.placed]


def _put(image: np.ndarray, label_set: LabelSet | None, text: str, org: tuple[int, int], rgb: RGB,
         scale: float = 0.55, rank: int = 1) -> None:
    if label_set is None:
        put_label(image, text, org, rgb, scale)
    else:
        label_set.add(text, org, rgb, scale, rank)


def draw_lines_px(image: np.ndarray, a_px: np.ndarray, b_px: np.ndarray, rgb: RGB, thickness: int,
                dash_px: tuple[int, int] | None = None) -> None:
    """Pixel segments a -> b, solid or dashed (`dash_px`: dash and gap lengths)."""
    if dash_px is None:
        lines = [np.array([p, q]) for p, q in zip(_pixel_int(a_px), _pixel_int(b_px))]
    else:
        dash, gap = dash_px
        lines = []
        for p, q in zip(np.asarray(a_px, float), np.asarray(b_px, float)):
            length = min(float(np.hypot(*(q - p))), 1e4)  # an edge far off-image needs no more dashes
            starts = np.arange(0.0, length, dash + gap) / max(length, 1e-9)
            ends = np.minimum(starts + dash / max(length, 1e-9), 1.0)
            lines += list(_pixel_int(p + np.stack([starts, ends], 1)[..., None] * (q - p)))
    if lines:
        cv2.polylines(image, lines, False, rgb, thickness, cv2.LINE_AA)


def draw_corridor(image: np.ndarray, future_xy_ego: np.ndarray, T_cam_ego: np.ndarray, K: np.ndarray,
                  rgb: RGB, width_m: float = EGO_WIDTH_M, alpha: float = 0.35, label: str | None = None,
                  dot_every: int = 1, thickness: int = 2, label_set: LabelSet | None = None) -> np.ndarray:
    """Draw a path as a translucent ground corridor with its centre line and a dot per step (in place).

    `future_xy_ego` are the positions at t = 0.5, 1.0, ... s; the corridor starts at the ego origin.
    With `alpha` 0 the corridor is not filled (the caller may have filled it, see blend_polygons).
    """
    path = path_with_origin(future_xy_ego)
    if len(path) < 2:
        return image
    K = np.asarray(K, float)
    if alpha > 0:
        blend_polygons(image, [(p, rgb) for p in corridor_polygons_px(future_xy_ego, T_cam_ego, K, width_m)], alpha)
    centre = transform_points(T_cam_ego, np.column_stack([path, np.zeros(len(path))]))
    a, b = _clip_segments_near(centre[:-1], centre[1:])
    for p, q in zip(_pixel_int(_to_px(a, K)), _pixel_int(_to_px(b, K))):
        cv2.line(image, tuple(p), tuple(q), rgb, thickness, cv2.LINE_AA)
    steps = centre[1:]
    visible = steps[:, 2] >= NEAR_M
    for i, uv in enumerate(_pixel_int(_to_px(steps[visible], K)) if visible.any() else []):
        if i % dot_every == 0:
            cv2.circle(image, tuple(uv), thickness + 2, rgb, -1, cv2.LINE_AA)
    if label and visible.any():
        last = _pixel_int(_to_px(steps[visible][-1:], K))[0]
        _put(image, label_set, label, (int(last[0]) + 8, int(last[1])), rgb, rank=0)
    return image


def corridor_polygons_px(future_xy_ego: np.ndarray, T_cam_ego: np.ndarray, K: np.ndarray,
                         width_m: float = EGO_WIDTH_M) -> list[np.ndarray]:
    """The pixel polygons of a path's vehicle-width ground corridor, clipped at the near plane."""
    path = path_with_origin(future_xy_ego)
    K = np.asarray(K, float)
    polygons = []
    for quad in corridor_polygons_ego(path, width_m) if len(path) >= 2 else ():
        poly = _clip_polygon_near(transform_points(T_cam_ego, quad))
        if len(poly) >= 3:
            polygons.append(_pixel_int(_to_px(poly, K)))
    return polygons


def blend_polygons(image: np.ndarray, polygons_rgb: list[tuple[np.ndarray, RGB]], alpha: float) -> np.ndarray:
    """Fill pixel polygons, each in its colour, at opacity `alpha` (in place). Only the rectangle they
    cover is copied and blended: a corridor covers a part of the image, and a full-image blend per
    corridor was most of an image redraw."""
    if not polygons_rgb:
        return image
    h, w = image.shape[:2]
    pts = np.concatenate([p.reshape(-1, 2) for p, _ in polygons_rgb])
    x0, y0 = np.clip(pts.min(axis=0) - 2, 0, [w, h])
    x1, y1 = np.clip(pts.max(axis=0) + 3, 0, [w, h])
    if x1 <= x0 or y1 <= y0:
        return image
    roi = image[y0:y1, x0:x1]
    overlay = roi.copy()
    for poly, rgb in polygons_rgb:
        cv2.fillPoly(overlay, [poly.reshape(-1, 2) - [x0, y0]], rgb, lineType=cv2.LINE_AA)
    image[y0:y1, x0:x1] = cv2.addWeighted(overlay, alpha, roi, 1 - alpha, 0)
    return image


def put_label(image: np.ndarray, text: str, org: tuple[int, int], rgb: RGB, scale: float = 0.55) -> None:
    """Text with a dark outline, readable on sky and road alike."""
    cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, rgb, 1, cv2.LINE_AA)


def draw_boxes_3d(image: np.ndarray, boxes, T_cam_ego: np.ndarray, K: np.ndarray, rgb: RGB | None = None,
                  thickness: int = 2, max_distance_m: float = 80.0, labels: bool = False, dashed: bool = False,
                  label_set: LabelSet | None = None, dash_px: tuple[int, int] = DASH_PX) -> np.ndarray:
    """Draw ego-frame Box3D wireframes (category colours unless `rgb`), clipped at the near plane; `dashed`
    in `dash_px` (dash, gap) pieces."""
    K = np.asarray(K, float)
    for box in boxes:
        if np.hypot(box.center[0], box.center[1]) > max_distance_m:
            continue
        corners_cam = transform_points(T_cam_ego, box.corners())
        if (corners_cam[:, 2] < NEAR_M).all():
            continue
        a, b = _clip_segments_near(corners_cam[BOX_EDGES[:, 0]], corners_cam[BOX_EDGES[:, 1]])
        color = rgb or category_rgb(box.category)
        draw_lines_px(image, _to_px(a, K), _to_px(b, K), color, thickness, dash_px if dashed else None)
        if labels:
            _put(image, label_set, box.category.split(".")[-1], _label_org(corners_cam, K), color, 0.45)
    return image


def _label_org(corners_cam: np.ndarray, K: np.ndarray) -> tuple[int, int]:
    """Where a box's label goes: just above the top-left of its corners in front of the camera, in pixels."""
    top = _pixel_int(_to_px(corners_cam[corners_cam[:, 2] >= NEAR_M], K)).min(axis=0)
    return int(top[0]), int(top[1]) - 4


def draw_boxes_2d(image: np.ndarray, boxes_xyxy: np.ndarray, rgbs: list[RGB], labels: list[str] | None = None,
                  thickness: int = 2, label_set: LabelSet | None = None) -> np.ndarray:
    """Draw image-space boxes (x_min, y_min, x_max, y_max in pixels of `image`), one colour each."""
    for i, (x0, y0, x1, y1) in enumerate(np.asarray(boxes_xyxy, float).reshape(-1, 4)):
        rgb = rgbs[i]
        cv2.rectangle(image, (int(x0), int(y0)), (int(x1), int(y1)), rgb, thickness, cv2.LINE_AA)
        if labels is not None:
            _put(image, label_set, labels[i], (int(x0), max(12, int(y0) - 4)), rgb, 0.45)
    return image


def _ground_px(coords_xy: np.ndarray, T_cam_ego: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) ego ground points (z = 0) -> (N, 2) int pixels."""
    xyz = np.column_stack([coords_xy, np.zeros(len(coords_xy))])
    return _pixel_int(_to_px(transform_points(T_cam_ego, xyz), K))


def draw_map(image: np.ndarray, frame_map, T_cam_ego: np.ndarray, K: np.ndarray, thickness: int = 2) -> np.ndarray:
    """Project a FrameMap's drivable area, crossings and dividers onto the ground of the image (in place).

    The geometry is cut to the half-plane MAP_NEAR_M ahead of the camera before projection, so that
    nothing behind it wraps around, and filled areas keep their holes (OpenCV fills contours together)."""
    K = np.asarray(K, float)
    T_ego_cam = np.linalg.inv(T_cam_ego)
    cam_xy, forward = T_ego_cam[:2, 3], T_ego_cam[:2, 2]  # the camera's ground position and heading
    forward = forward / max(np.hypot(*forward), 1e-9)
    reach = frame_map.radius_m * 2
    side = np.array([-forward[1], forward[0]])
    near = cam_xy + forward * MAP_NEAR_M
    ahead = shapely.Polygon([near + side * reach, near - side * reach,
                             near - side * reach + forward * reach, near + side * reach + forward * reach])
    crossings = shapely.union_all([shapely.Polygon(r) for r in frame_map.ped_crossings if len(r) >= 4])
    for geom, rgb, alpha in ((frame_map.drivable_area_ego, MAP_DRIVABLE_RGB, MAP_FILL_ALPHA["drivable"]),
                             (crossings, MAP_CROSSING_RGB, MAP_FILL_ALPHA["crossing"])):
        contours = [_ground_px(np.asarray(ring.coords)[:, :2], T_cam_ego, K)
                    for poly in shapely.get_parts(shapely.intersection(geom, ahead)) if poly.geom_type == "Polygon"
                    for ring in (poly.exterior, *poly.interiors)]
        if contours:
            overlay = image.copy()
            cv2.fillPoly(overlay, contours, rgb, lineType=cv2.LINE_AA)
            cv2.addWeighted(overlay, alpha, image, 1 - alpha, 0, dst=image)
    for lines, rgb in ((frame_map.lane_dividers, MAP_LANE_DIVIDER_RGB), (frame_map.road_dividers, MAP_ROAD_DIVIDER_RGB)):
        clipped = shapely.intersection([shapely.LineString(xy) for xy in lines if len(xy) >= 2], ahead)
        pieces = [_ground_px(np.asarray(g.coords)[:, :2], T_cam_ego, K)
                  for g in shapely.get_parts(clipped) if g.geom_type == "LineString" and not g.is_empty]
        if pieces:
            cv2.polylines(image, pieces, False, rgb, thickness, cv2.LINE_AA)
    return image


def draw_front_overlays(image: np.ndarray, K: np.ndarray, T_cam_ego: np.ndarray, *,
                        gt_future_xy=None, pred_xy=None, compare_xy=None, compared=(), samples_xy=(),
                        gt_boxes=(), detections=(), detections_xyxy=None, detection_labels=None,
                        min_visibility_pct: int = 0, max_box_distance_m: float = 80.0, frame_map=None,
                        collision_box=None, box_marks: BoxMarks | None = None,
                        label_set: LabelSet | None = None) -> list[str]:
    """The paper-figure view: GT and predicted corridors, optional comparisons, boxes (in place).

    `compared` are other runs' (xy, rgb, label) drawn under the prediction, `compare_xy` one of them in
    COMPARE_RGB labelled "B"; with more than one, their corridors are filled together, fainter, in one
    blend (each blend of the whole image costs as much as the rest of a corridor).

    `samples_xy` are extra predictions (e.g. self-consistency samples) drawn faintly; boxes are
    ego-frame Box3D, ground truth kept when at least `min_visibility_pct` % visible; both kinds within
    `max_box_distance_m`; `detections_xyxy` are 2D detector boxes in pixels of `image`; `frame_map`
    (a FrameMap) goes under everything; `collision_box`, the object a run first hits at that step, in
    thick red; `box_marks` (the grounding marks and the selected box, `BoxMarks`) over the corridors.
    Corridors go over the boxes and labels over everything, none over another. Returns the
    labels placed (`label_set`, when given, collects them and keeps where each went).
    """
    labels = LabelSet() if label_set is None else label_set
    if frame_map is not None:
        draw_map(image, frame_map, T_cam_ego, K)
    gt_boxes = shown_boxes(gt_boxes, min_visibility_pct)
    if len(gt_boxes):
        draw_boxes_3d(image, gt_boxes, T_cam_ego, K, thickness=1, max_distance_m=max_box_distance_m)
    if len(detections):
        draw_boxes_3d(image, detections, T_cam_ego, K, rgb=DETECTION_RGB, thickness=2,
                      max_distance_m=max_box_distance_m, dashed=True)
    if collision_box is not None:
        draw_boxes_3d(image, [collision_box], T_cam_ego, K, rgb=COLLISION_RGB, thickness=3)
    if detections_xyxy is not None and len(detections_xyxy):
        draw_boxes_2d(image, detections_xyxy, [DETECTION_RGB] * len(detections_xyxy), detection_labels,
                      thickness=DETECTION_2D_PX, label_set=labels)
    if gt_future_xy is not None:
        draw_corridor(image, gt_future_xy, T_cam_ego, K, GT_RGB, label="GT", label_set=labels)
    for xy in samples_xy:
        draw_corridor(image, xy, T_cam_ego, K, PRED_RGB, alpha=0.0, thickness=1, dot_every=100)
    runs = [(xy, rgb, label) for xy, rgb, label in
            (*compared, *([(compare_xy, COMPARE_RGB, "B")] if compare_xy is not None else [])) if xy is not None]
    if len(runs) > 1:
        blend_polygons(image, [(p, rgb) for xy, rgb, _ in runs for p in corridor_polygons_px(xy, T_cam_ego, K)], 0.2)
    for xy, rgb, label in runs:
        draw_corridor(image, xy, T_cam_ego, K, rgb, alpha=0.35 if len(runs) == 1 else 0.0, label=label,
                      label_set=labels)
    if pred_xy is not None:
        draw_corridor(image, pred_xy, T_cam_ego, K, PRED_RGB, label="pred", label_set=labels)
    if box_marks is not None:
        draw_box_marks(image, K, T_cam_ego, box_marks, labels)
    return labels.draw(image)


# --- grounding marks: the boxes the reasoning names, misses, and the one selected --------------------
MATCHED_RGB: RGB = (90, 235, 60)  # a box a mention of the reasoning names: lime, the text marks' green, not GT_RGB
MISSED_RGB: RGB = (255, 140, 0)  # dashed: a box the text should have named (the inspector's missed-boxes layer)
SELECTED_RGB: RGB = (15, 15, 15)  # the selected box, near black as in the 3D view ...
HALO_RGB: RGB = (255, 255, 255)  # ... on a white halo, so that it reads on the road and on the sky
MISSED_DASH_PX = (14, 7)  # longer than the detections' DASH_PX, so the two dashings never read as one
MARK_LABEL_SCALE = 0.8  # a matched box's number, larger than the category labels: the text refers to it


@dataclass(frozen=True)
class BoxMarks:
    """What is drawn over a keyframe's boxes: each box a mention matched with its label (the mentions'
    numbers, "1" or "1,3"), the boxes the text should have named (missed), and the selected box."""
    matched: tuple[tuple[Box3D, str], ...] = ()
    missed: tuple[Box3D, ...] = ()
    selected: Box3D | None = None


def box_marks(marks: Mapping[str, Sequence[MentionMark]], missed_tokens: Sequence[str], boxes: Sequence[Box3D],
              selected: Box3D | None = None) -> BoxMarks:
    """The BoxMarks of `mention_marks` and a grounding's missed tokens over the keyframe's boxes (a token of
    no box there, e.g. a record of another dataset, is left out)."""
    by_token = {b.token: b for b in boxes}
    numbers: dict[str, list[int]] = {}
    for stage_marks in marks.values():
        for mk in stage_marks:
            for token in mk.box_tokens if mk.number is not None else ():
                numbers.setdefault(token, []).append(mk.number)
    matched = tuple((by_token[t], ",".join(map(str, ns))) for t, ns in numbers.items() if t in by_token)
    return BoxMarks(matched, tuple(by_token[t] for t in dict.fromkeys(missed_tokens) if t in by_token), selected)


def record_box_marks(record, boxes: Sequence[Box3D], missed: bool = True,
                     selected: Box3D | None = None) -> tuple[dict[str, list[MentionMark]], BoxMarks]:
    """A record's mention marks and its BoxMarks (`missed`: with the boxes it should have named); none where
    its grounding is not computable (or the record is None)."""
    g = grounding_of(record) if record is not None else {}
    if not g.get("computable"):
        return {}, BoxMarks(selected=selected)
    marks = mention_marks(g, {k: st.output for k, st in record.stages.items()})
    missed_tokens = [m["token"] for m in g["missed"] if isinstance(m, dict) and isinstance(m.get("token"), str)]
    return marks, box_marks(marks, missed_tokens if missed else (), boxes, selected)


def draw_box_marks(image: np.ndarray, K: np.ndarray, T_cam_ego: np.ndarray, marks: BoxMarks,
                   label_set: LabelSet | None = None, thickness: int = 2) -> np.ndarray:
    """Missed boxes dashed in MISSED_RGB, matched ones solid in MATCHED_RGB with their numbers, the selected
    one near black on a white halo, over whatever is drawn (in place); at any distance, since the text named
    them or should have."""
    K = np.asarray(K, float)
    if marks.missed:
        draw_boxes_3d(image, marks.missed, T_cam_ego, K, MISSED_RGB, thickness + 1, np.inf, dashed=True,
                      dash_px=MISSED_DASH_PX)
    for box, label in marks.matched:
        draw_boxes_3d(image, [box], T_cam_ego, K, MATCHED_RGB, thickness, np.inf)
        corners_cam = transform_points(T_cam_ego, box.corners())
        if (corners_cam[:, 2] >= NEAR_M).any():
            _put(image, label_set, label, _label_org(corners_cam, K), MATCHED_RGB, MARK_LABEL_SCALE, rank=0)
    if marks.selected is not None:
        draw_boxes_3d(image, [marks.selected], T_cam_ego, K, HALO_RGB, thickness + 6, np.inf)
        draw_boxes_3d(image, [marks.selected], T_cam_ego, K, SELECTED_RGB, thickness + 1, np.inf)
    return image
