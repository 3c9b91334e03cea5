"""Box centre from a 2D box, a 3D size and a rotation: the 2D-3D box constraint.

Mousavian et al. 2017 ("3D Bounding Box Estimation Using Deep Learning and Geometry", sec. 3.1):
the projection of a 3D box that fits its 2D detection tightly touches each of the four 2D edges
with one of its eight corners. For edge u = xmin the touching corner X lies on the plane through
the camera centre and that image line, (K[0] - xmin K[2]) . X = 0, which is linear in the
translation T once the corner offset R c_i is known. Each corner-to-edge assignment gives a small
linear system; the assignment whose solved box reprojects onto the 2D box best wins.

Every assignment shares the same plane normals, so the least-squares solution is one pseudo-inverse
applied to all right-hand sides at once: the 8^4 = 4096 solutions and their reprojections are a few
array operations, not a loop.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openemma.geometry import box_corners

EDGE_NAMES = ("xmin", "ymin", "xmax", "ymax")
_EDGE_ROW = (0, 1, 0, 1)  # row of K giving the edge's image coordinate (u for x edges, v for y edges)
_MIN_DEPTH_M = 0.1  # solutions with a corner nearer than this to the image plane are discarded


@dataclass
class TranslationFit:
    """The winning assignment of the 2D-3D constraint."""
    center_cam: np.ndarray  # (3,) box centre in the camera frame, metres
    error_px: float  # RMS distance of the constrained edges of the reprojected box from the 2D box
    corner_of_edge: np.ndarray  # (4,) corner index (devkit order) touching xmin, ymin, xmax, ymax; -1 if unused
    edges_used: tuple[str, ...]  # edges that were constraints (edges at the image border are not)
    used_depth_prior: bool


def border_edges(box_xyxy, image_size_wh, border_px: float = 2.0) -> np.ndarray:
    """(4,) bool: which of xmin, ymin, xmax, ymax lie on the image border (the object may continue past them)."""
    x0, y0, x1, y1 = np.asarray(box_xyxy, float)
    w, h = image_size_wh
    return np.array([x0 <= border_px, y0 <= border_px, x1 >= w - border_px, y1 >= h - border_px])


def fit_translation(box_xyxy, wlh, R_cam_box, K, image_size_wh=None, border_px: float = 2.0,
                    depth_prior_m: float | None = None) -> TranslationFit:
    """Solve the 2D-3D constraint for the box centre in the camera frame (see the module docstring).

    `image_size_wh` turns on truncation handling: edges within `border_px` of the border are dropped
    as constraints and only required to be reached by the reprojected box. With fewer than three
    edges left the system is underdetermined and `depth_prior_m` (camera z of the centre) closes it;
    with fewer than two the centre goes on the ray through the box centre at that depth.
    """
    box = np.asarray(box_xyxy, dtype=float)
    if box.shape != (4,) or not np.isfinite(box).all() or box[2] <= box[0] or box[3] <= box[1]:
        raise ValueError(f"not a 2D box (xmin, ymin, xmax, ymax with max > min): {box_xyxy!r}")
    K = np.asarray(K, dtype=float)
    offsets_cam = box_corners(np.zeros(3), wlh, np.asarray(R_cam_box, dtype=float))  # (8, 3) R c_i
    at_border = border_edges(box, image_size_wh, border_px) if image_size_wh is not None else np.zeros(4, bool)
    used = np.flatnonzero(~at_border)
    use_prior = len(used) < 3
    if use_prior and depth_prior_m is None:
        raise ValueError(f"only {len(used)} of the edges of the 2D box {box.round(1).tolist()} are inside the "
                         f"image (the others touch its border): three are needed, or fewer and depth_prior_m")
    if len(used) < 2:  # nothing left to solve: the centre on the ray through the visible box's centre
        ray = np.linalg.solve(K, [0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]), 1.0])
        center = ray / ray[2] * depth_prior_m
        error = _reprojection_error(center[None], offsets_cam, K, box, at_border)[0]
        return TranslationFit(center_cam=center, error_px=float(error), corner_of_edge=np.full(4, -1),
                              edges_used=tuple(EDGE_NAMES[e] for e in used), used_depth_prior=True)

    # plane normals n_e (unit, so residuals are metres from the plane) and right-hand sides -n_e . R c_i
    normals = np.stack([K[_EDGE_ROW[e]] - box[e] * K[2] for e in used])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    rhs = -normals @ offsets_cam.T  # (m, 8)
    rows = np.vstack([normals, [0.0, 0.0, 1.0]]) if use_prior else normals
    pinv = np.linalg.pinv(rows)  # (3, m [+1])

    # T(assignment) = sum_e pinv[:, e] * rhs[e, corner_e] (+ prior term): broadcast one axis per edge
    m = len(used)
    centers = np.zeros((8,) * m + (3,))
    for k in range(m):
        shape = [1] * m + [3]
        shape[k] = 8
        centers = centers + (rhs[k][:, None] * pinv[:, k][None, :]).reshape(shape)
    if use_prior:
        centers = centers + pinv[:, m] * depth_prior_m
    centers = centers.reshape(-1, 3)  # assignment index = sum_k corner_k * 8^(m-1-k)

    error = _reprojection_error(centers, offsets_cam, K, box, at_border)
    best = int(np.argmin(error))
    if not np.isfinite(error[best]):
        raise ValueError(f"no corner assignment puts the box {np.round(wlh, 2).tolist()} in front of the camera "
                         f"for the 2D box {box.round(1).tolist()}")
    corner_of_edge = np.full(4, -1)
    corner_of_edge[used] = np.unravel_index(best, (8,) * m)
    return TranslationFit(center_cam=centers[best], error_px=float(error[best]), corner_of_edge=corner_of_edge,
                          edges_used=tuple(EDGE_NAMES[e] for e in used), used_depth_prior=use_prior)


def _reprojection_error(centers_cam, offsets_cam, K, box, at_border) -> np.ndarray:
    """(A,) RMS pixel error of each candidate: constrained edges must match, border edges must be reached."""
    # K (R c_i + T) = K R c_i + K T, laid out (8 corners, A candidates) so the reductions run along rows
    Kc, KT = offsets_cam @ K.T, centers_cam @ K.T
    w = Kc[:, 2:3] + KT[:, 2]  # (8, A) homogeneous scale (camera z for an intrinsic K)
    depth = offsets_cam[:, 2:3] + centers_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_w = 1.0 / w
        u, v = (Kc[:, 0:1] + KT[:, 0]) * inv_w, (Kc[:, 1:2] + KT[:, 1]) * inv_w
    projected = np.stack([u.min(axis=0), v.min(axis=0), u.max(axis=0), v.max(axis=0)], axis=1)  # (A, 4)
    diff = projected - box
    # a border edge only says the object reaches at least that far: penalise falling short of it
    reach = np.concatenate([np.maximum(diff[:, :2], 0.0), np.minimum(diff[:, 2:], 0.0)], axis=1)
    diff = np.where(at_border, reach, diff)
    error = np.sqrt(np.mean(diff ** 2, axis=1))
    return np.where(depth.min(axis=0) > _MIN_DEPTH_M, error, np.inf)


def solve_translation(box_xyxy, wlh, R_cam_box, K, image_size_wh=None, border_px: float = 2.0,
                      depth_prior_m: float | None = None) -> np.ndarray:
    """(3,) box centre in the camera frame from the 2D box (pixels), wlh (m) and R_cam_box; see fit_translation."""
    return fit_translation(box_xyxy, wlh, R_cam_box, K, image_size_wh, border_px, depth_prior_m).center_cam
