"""Box heading: the camera's local angle (alpha) <-> yaw in the ego frame, and a LiDAR fallback fit.

A crop shows an object's orientation relative to the viewing ray, not its heading: a car driving
straight ahead looks the same in the left and the right of the image only after the ray angle is
added back (Mousavian et al. 2017, fig. 3). We keep the KITTI conventions that MultiBin models are
trained in, so that YOLO3D checkpoints decode correctly:

- `rotation_y` (KITTI ry): rotation of the box's length axis about the camera's y (down) axis,
  0 when the box points along camera +x; the length axis is (cos ry, 0, -sin ry) in the camera frame.
- `ray_angle` = atan2(u - cx, fx) for the 2D box centre column u, positive right of the optical axis.
- `alpha` = rotation_y - ray_angle, wrapped to [-pi, pi).

Yaw is about +z of the ego frame (DESIGN.md); the conversions go through R_ego_cam, so a camera
mounted with some pitch or roll is handled without assuming it is level.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openemma.geometry import invert, project_points, rot_z, transform_points


def wrap_angle(angle_rad):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(angle_rad) + np.pi) % (2 * np.pi) - np.pi


def ray_angle(box_xyxy, K) -> np.ndarray:
    """Horizontal angle (rad) of the ray through the 2D box centre, KITTI sign (positive right); (N,) or scalar."""
    box = np.asarray(box_xyxy, dtype=float)
    u = 0.5 * (box[..., 0] + box[..., 2])
    return np.arctan2(u - K[0][2], K[0][0])


def rotation_y_from_yaw(yaw_ego, R_cam_ego) -> np.ndarray:
    """KITTI rotation_y of boxes with heading `yaw_ego` (rad, about ego +z)."""
    yaw = np.asarray(yaw_ego, dtype=float)
    heading_ego = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], axis=-1)
    heading_cam = heading_ego @ np.asarray(R_cam_ego).T
    return np.arctan2(-heading_cam[..., 2], heading_cam[..., 0])


def yaw_from_rotation_y(rotation_y, R_ego_cam) -> np.ndarray:
    """Heading about ego +z of boxes with KITTI rotation_y (the inverse of rotation_y_from_yaw)."""
    ry = np.asarray(rotation_y, dtype=float)
    heading_cam = np.stack([np.cos(ry), np.zeros_like(ry), -np.sin(ry)], axis=-1)
    heading_ego = heading_cam @ np.asarray(R_ego_cam).T
    return np.arctan2(heading_ego[..., 1], heading_ego[..., 0])


def alpha_from_yaw(yaw_ego, box_xyxy, K, R_cam_ego) -> np.ndarray:
    """Local angle the regressor learns: rotation_y minus the ray angle of the 2D box."""
    return wrap_angle(rotation_y_from_yaw(yaw_ego, R_cam_ego) - ray_angle(box_xyxy, K))


def yaw_from_alpha(alpha, box_xyxy, K, R_ego_cam) -> np.ndarray:
    """Global heading from the local angle: rotation_y = alpha + ray angle, then into the ego frame."""
    return yaw_from_rotation_y(np.asarray(alpha) + ray_angle(box_xyxy, K), R_ego_cam)


def R_cam_box_from_yaw(yaw_ego: float, R_cam_ego) -> np.ndarray:
    """Rotation of an upright box (z along ego +z) with heading yaw_ego, in the camera frame."""
    return np.asarray(R_cam_ego) @ rot_z(yaw_ego)


@dataclass
class LidarYawFit:
    """Heading fitted to the LiDAR points of one object, with what the fit saw."""
    yaw: float  # rad about ego +z, the representative nearest reference_yaw (the 180-degree ambiguity)
    other_axis_yaw: float  # the rectangle's other axis as a heading: what a partial view cannot rule out
    n_points: int
    extent_m: tuple[float, float]  # visible footprint along and across the chosen heading
    near_depth_m: float  # camera z of the nearest visible surface (10th percentile of the points)
    points_ego: np.ndarray  # (n, 3) the object's points


@dataclass
class LidarInCamera:
    """LiDAR points in front of a camera, projected once per frame and shared by every box's fit."""
    points_ego: np.ndarray  # (N, 3)
    uv: np.ndarray  # (N, 2) pixels
    depth_m: np.ndarray  # (N,) camera z
    T_ego_cam: np.ndarray

    @classmethod
    def project(cls, points_ego, K, T_ego_cam, min_depth_m: float = 0.5) -> "LidarInCamera":
        points_ego = np.asarray(points_ego)[:, :3].astype(float)
        uv, depth = project_points(transform_points(invert(T_ego_cam), points_ego), K)
        front = depth > min_depth_m
        return cls(points_ego[front], uv[front], depth[front], np.asarray(T_ego_cam, float))

    def in_box(self, box_xyxy, shrink: float = 0.1) -> np.ndarray:
        """(N,) bool: points whose projection falls in the 2D box shrunk by `shrink` of its size per side
        (the margins are where background shows past the object's silhouette)."""
        x0, y0, x1, y1 = np.asarray(box_xyxy, float)
        dx, dy = shrink * (x1 - x0), shrink * (y1 - y0)
        u, v = self.uv[:, 0], self.uv[:, 1]
        return (u >= x0 + dx) & (u <= x1 - dx) & (v >= y0 + dy) & (v <= y1 - dy)


def _rectangle_fit(xy: np.ndarray, step_rad: float = np.deg2rad(1.0)) -> tuple[float, float, float]:
    """Orientation (rad, mod pi/2) and extents of the rectangle that best hugs ground-plane points.

    The closeness criterion of L-shape fitting (Zhang et al. 2017, "Efficient L-Shape Fitting for
    Vehicle Detection Using Laser Scanners"): every candidate frame scores each point by the inverse
    distance to its nearest rectangle side, so a car seen as a long side and a short stub of its
    rear still locks onto both faces, where the minimum-area rectangle of the same points is nearly
    indifferent to the angle.
    """
    theta = np.arange(0.0, np.pi / 2, step_rad)
    c, s = np.cos(theta), np.sin(theta)
    along = xy @ np.stack([c, s])  # (points, candidates)
    across = xy @ np.stack([-s, c])
    d_along = np.minimum(along - along.min(0), along.max(0) - along)
    d_across = np.minimum(across - across.min(0), across.max(0) - across)
    score = (1.0 / np.maximum(np.minimum(d_along, d_across), 0.01)).sum(axis=0)
    best = int(np.argmax(score))
    return (float(theta[best]), float(np.ptp(along[:, best])), float(np.ptp(across[:, best])))


def _facing(heading: float, reference_yaw: float) -> float:
    """Of heading and heading + pi, the one nearer reference_yaw."""
    return float(wrap_angle(heading + (np.pi if np.cos(heading - reference_yaw) < 0 else 0.0)))


def fit_yaw_lidar(lidar: LidarInCamera, box_xyxy, wlh, ground_z_m: float = 0.0, min_points: int = 8,
                  reference_yaw: float = 0.0) -> LidarYawFit | None:
    """Heading of one object from the LiDAR points in its 2D box's frustum, or None with too few points.

    Points near the ground (`ground_z_m` is the ground height in the ego frame; nuScenes' ego frame
    sits on the road) are dropped, the frustum is split into range clusters at 1 m gaps and the
    largest is the object. The rectangle that hugs its ground-plane footprint (`_rectangle_fit`)
    gives two candidate axes; the one whose extents better fit the expected length and width is
    `yaw` (a one-face view, e.g. only the rear, is a line as long as the width or the length), the
    other `other_axis_yaw`, since a partial view can mislead (`lift_boxes` places the box both ways
    and keeps the one that holds the points). A rectangle cannot tell front from back: of the two
    headings of an axis, the one nearer `reference_yaw` (default: the ego car's own heading, the
    commonest case ahead) is returned.
    """
    sel = lidar.in_box(box_xyxy)
    sel[sel] = lidar.points_ego[sel, 2] > ground_z_m + 0.25
    pts, depth = lidar.points_ego[sel], lidar.depth_m[sel]
    if len(pts) < min_points:
        return None
    rng = np.linalg.norm(pts[:, :2] - lidar.T_ego_cam[:2, 3], axis=1)
    order = np.argsort(rng)
    splits = np.flatnonzero(np.diff(rng[order]) > 1.0) + 1
    cluster = max(np.split(order, splits), key=len)
    if len(cluster) < min_points:
        return None
    obj = pts[cluster]
    theta, ext_a, ext_b = _rectangle_fit(obj[:, :2] - obj[:, :2].mean(axis=0))
    width, length = float(wlh[0]), float(wlh[1])
    long_ext, short_ext = max(ext_a, ext_b), min(ext_a, ext_b)
    long_axis = theta if ext_a >= ext_b else theta + np.pi / 2
    if short_ext < max(0.3, 0.25 * long_ext):  # one face seen: compare its length only
        long_is_length = abs(long_ext - length) <= abs(long_ext - width)
    else:
        as_length = abs(long_ext - length) + abs(short_ext - width)
        long_is_length = as_length <= abs(long_ext - width) + abs(short_ext - length)
    heading = long_axis if long_is_length else long_axis + np.pi / 2
    along, across = (long_ext, short_ext) if long_is_length else (short_ext, long_ext)
    return LidarYawFit(yaw=_facing(heading, reference_yaw), other_axis_yaw=_facing(heading + np.pi / 2, reference_yaw),
                       n_points=len(obj), extent_m=(along, across),
                       near_depth_m=float(np.percentile(depth[cluster], 10)), points_ego=obj)
