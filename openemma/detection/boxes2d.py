"""Ground-truth 3D boxes as the camera sees them: tight 2D boxes, truncation, occlusion.

The tight 2D box of a 3D box is the extent of its projected edges. Edges that cross the camera's
near plane are cut there first, so that boxes partly beside or behind the camera still get the
2D box of their visible part (projecting the corners alone would fold them across the image).
Used to make detector labels, regressor crops, and the ground truth that detections are scored on.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openemma.data.frame import Box3D
from openemma.geometry import box_corners, invert, transform_points

# the 12 edges of a box as corner index pairs (devkit corner order)
_EDGES = np.array([[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4],
                   [0, 4], [1, 5], [2, 6], [3, 7]])
NEAR_M = 0.1


@dataclass
class Boxes2D:
    """Image boxes of 3D boxes, aligned with the input list (rows of boxes not in view are NaN)."""
    box_xyxy: np.ndarray  # (N, 4) clipped to the image, pixels
    unclipped_xyxy: np.ndarray  # (N, 4) before clipping to the image
    in_view: np.ndarray  # (N,) bool: some part in front of the camera and inside the image
    visible_fraction: np.ndarray  # (N,) area inside the image / area of the whole projection (1 - truncation)
    depth_m: np.ndarray  # (N,) camera z of the box centre


def project_boxes(corners_cam: np.ndarray, K, image_size_wh) -> Boxes2D:
    """2D boxes of (N, 8, 3) camera-frame corners, with near-plane clipping of the box edges."""
    corners_cam = np.asarray(corners_cam, dtype=float).reshape(-1, 8, 3)
    K = np.asarray(K, dtype=float)
    p, q = corners_cam[:, _EDGES[:, 0]], corners_cam[:, _EDGES[:, 1]]  # (N, 12, 3)
    zp, zq = p[..., 2:3], q[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip((NEAR_M - zp) / (zq - zp), 0.0, 1.0)
    cut = p + t * (q - p)  # the point of the edge on the near plane (meaningful where the edge crosses it)
    p_vis = np.where(zp >= NEAR_M, p, np.where(zq >= NEAR_M, cut, np.nan))
    q_vis = np.where(zq >= NEAR_M, q, np.where(zp >= NEAR_M, cut, np.nan))
    pts = np.concatenate([p_vis, q_vis], axis=1)  # (N, 24, 3), NaN where the edge is wholly behind
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = pts @ K.T
        uv = uvw[..., :2] / uvw[..., 2:3]
    any_front = np.isfinite(uv[..., 0]).any(axis=1)
    unclipped = np.full((len(uv), 4), np.nan)
    if any_front.any():
        good = uv[any_front]
        unclipped[any_front] = np.concatenate([np.nanmin(good, axis=1), np.nanmax(good, axis=1)], axis=1)
    w, h = image_size_wh
    clipped = np.stack([np.clip(unclipped[:, 0], 0, w), np.clip(unclipped[:, 1], 0, h),
                        np.clip(unclipped[:, 2], 0, w), np.clip(unclipped[:, 3], 0, h)], axis=1)
    area = lambda b: np.maximum(b[:, 2] - b[:, 0], 0) * np.maximum(b[:, 3] - b[:, 1], 0)  # noqa: E731
    with np.errstate(divide="ignore", invalid="ignore"):
        visible = np.where(any_front, area(clipped) / area(unclipped), 0.0)
    in_view = any_front & (area(clipped) > 0)
    clipped[~in_view] = np.nan
    return Boxes2D(box_xyxy=clipped, unclipped_xyxy=unclipped, in_view=in_view,
                   visible_fraction=np.nan_to_num(visible), depth_m=corners_cam.mean(axis=1)[:, 2])


def project_boxes_ego(boxes: list[Box3D], K, T_ego_cam, image_size_wh) -> Boxes2D:
    """2D boxes of ego-frame Box3D boxes in a camera (K, T_ego_cam)."""
    if not boxes:
        empty = np.zeros((0, 4))
        return Boxes2D(empty, empty, np.zeros(0, bool), np.zeros(0), np.zeros(0))
    corners_ego = box_corners(np.stack([b.center for b in boxes]), np.stack([b.wlh for b in boxes]),
                              np.array([b.yaw for b in boxes]))
    corners_cam = transform_points(invert(T_ego_cam), corners_ego.reshape(-1, 3)).reshape(-1, 8, 3)
    return project_boxes(corners_cam, K, image_size_wh)


def occluded_fraction(box_xyxy: np.ndarray, depth_m: np.ndarray, samples: int = 16) -> np.ndarray:
    """(N,) share of each 2D box covered by the 2D boxes of nearer objects (a box-level occlusion estimate)."""
    box = np.asarray(box_xyxy, dtype=float)
    n = len(box)
    if n == 0:
        return np.zeros(0)
    s = (np.arange(samples) + 0.5) / samples
    gx = box[:, 0:1] + s[None] * (box[:, 2:3] - box[:, 0:1])  # (N, S)
    gy = box[:, 1:2] + s[None] * (box[:, 3:4] - box[:, 1:2])
    px = np.repeat(gx, samples, axis=1)[:, :, None]  # (N, S*S, 1) sample points of each box
    py = np.tile(gy, (1, samples))[:, :, None]
    inside = ((px >= box[None, None, :, 0]) & (px <= box[None, None, :, 2])
              & (py >= box[None, None, :, 1]) & (py <= box[None, None, :, 3]))  # (N, S*S, N)
    nearer = np.asarray(depth_m)[None, :] < np.asarray(depth_m)[:, None]  # (N, N): j nearer than i
    covered = (inside & nearer[:, None, :]).any(axis=2)
    return covered.mean(axis=1)


def gt_in_image(gt: list[Box3D], K, T_ego_cam, image_size_wh, max_range_m: float | None = None,
                min_visible_fraction: float = 0.0, max_occluded_fraction: float = 1.0, min_size_px: float = 1.0,
                require_lidar: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth boxes a camera shows: (M,) indices into `gt` and their (M, 4) clipped 2D boxes.

    Filters: centre in front and within `max_range_m` of the camera on the ground plane; at least
    `min_visible_fraction` inside the image; at most `max_occluded_fraction` of the 2D box behind
    nearer boxes; both sides at least `min_size_px`; and, with `require_lidar`, not annotated with
    zero LiDAR points (nuScenes' own rule for boxes nothing could see; -1, unknown, passes).
    """
    view = project_boxes_ego(gt, K, T_ego_cam, image_size_wh)
    if not len(gt):
        return np.zeros(0, int), np.zeros((0, 4))
    cam_xy = np.asarray(T_ego_cam)[:2, 3]
    centers = np.stack([g.center for g in gt])
    keep = view.in_view & (view.depth_m > 0) & (view.visible_fraction >= min_visible_fraction)
    if max_range_m is not None:
        keep &= np.linalg.norm(centers[:, :2] - cam_xy, axis=1) <= max_range_m
    if require_lidar:
        keep &= np.array([g.num_lidar_pts != 0 for g in gt])
    sides = view.box_xyxy[:, 2:] - view.box_xyxy[:, :2]
    size = np.nan_to_num(sides.min(axis=1))
    keep &= size >= min_size_px
    idx = np.flatnonzero(keep)
    if max_occluded_fraction < 1.0 and len(idx):
        occluded = occluded_fraction(view.box_xyxy[idx], view.depth_m[idx])
        idx = idx[occluded <= max_occluded_fraction]
    return idx, view.box_xyxy[idx]


def box_iou(a_xyxy: np.ndarray, b_xyxy: np.ndarray) -> np.ndarray:
    """(N, M) intersection over union of two sets of 2D boxes."""
    a, b = np.asarray(a_xyxy, float).reshape(-1, 4), np.asarray(b_xyxy, float).reshape(-1, 4)
    lo = np.maximum(a[:, None, :2], b[None, :, :2])
    hi = np.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = np.prod(np.clip(hi - lo, 0, None), axis=2)
    area = lambda x: np.prod(np.clip(x[:, 2:] - x[:, :2], 0, None), axis=1)  # noqa: E731
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)
