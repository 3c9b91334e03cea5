"""LiDAR points projected onto a camera image and coloured by depth, as the devkit's
`render_pointcloud_in_image` shows them, drawn into the image itself (no matplotlib figure).

The points are the frame's `points_ego` (the keyframe's sweeps, already motion-compensated into the
camera keyframe's ego frame), so `T_cam_ego` and `K` place them as the devkit's `map_pointcloud_to_image`
does. Everything is vectorised: one matrix product projects, a depth image keeps the nearest point of each
pixel, OpenCV's minimum filter (erode) grows the points into dots with the nearer dot on top, as a depth
buffer would, and one masked write paints them.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import matplotlib
import numpy as np

MIN_DEPTH_M = 1.0  # the devkit's `min_dist`: nearer points are the car itself or lens flare
DEPTH_RANGE_M = (0.0, 60.0)  # the colour scale's ends, as the 3D view's distance colours
DOT_RADIUS_PX = 2  # on the inspector's 1280-px-wide image, about the devkit's dot_size 5 at 1600 px
EDGE_MARGIN_PX = 1  # the devkit keeps points more than a pixel inside the image

_TURBO = (matplotlib.colormaps["turbo"](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)


@dataclass(frozen=True)
class ProjectedPoints:
    """Points that fall on the image: pixel coordinates (u right, v down) and depth along the camera's z."""
    uv_px: np.ndarray  # (M, 2) float
    depth_m: np.ndarray  # (M,) float
    index: np.ndarray  # (M,) rows of the input points they came from


def project_to_image(points_ego: np.ndarray, T_cam_ego: np.ndarray, K: np.ndarray, size_wh: tuple[int, int],
                     min_depth_m: float = MIN_DEPTH_M) -> ProjectedPoints:
    """(N, 3+) ego-frame points -> those in front of the camera (depth > `min_depth_m`) and inside the
    `size_wh` image by more than EDGE_MARGIN_PX, with their pixels and depths (the devkit's filter)."""
    T = np.asarray(T_cam_ego, dtype=float)
    cam = np.asarray(points_ego, dtype=float)[:, :3] @ T[:3, :3].T + T[:3, 3]
    depth = cam[:, 2]
    front = depth > min_depth_m
    uvw = cam[front] @ np.asarray(K, dtype=float).T
    uv = uvw[:, :2] / uvw[:, 2:3]
    w, h = size_wh
    m = EDGE_MARGIN_PX
    inside = (uv[:, 0] > m) & (uv[:, 0] < w - m) & (uv[:, 1] > m) & (uv[:, 1] < h - m)
    index = np.flatnonzero(front)[inside]
    return ProjectedPoints(uv[inside], depth[index], index)


def depth_colors(depth_m: np.ndarray, lo_m: float = DEPTH_RANGE_M[0], hi_m: float = DEPTH_RANGE_M[1]) -> np.ndarray:
    """(M,) depths -> (M, 3) uint8 RGB on the turbo map, near blue to far red, clipped to [lo_m, hi_m]."""
    idx = np.clip((np.asarray(depth_m, float) - lo_m) * (255.0 / (hi_m - lo_m)), 0, 255).astype(np.uint8)
    return _TURBO[idx]


def depth_image(uv_px: np.ndarray, depth_m: np.ndarray, size_wh: tuple[int, int],
                radius_px: int = DOT_RADIUS_PX) -> np.ndarray:
    """(H, W) float32 depth of the nearest dot covering each pixel (inf where none): each point's depth in
    the pixel it falls in (the nearest of those sharing one), then a minimum filter over a disc of
    `radius_px`, so overlapping dots are resolved as a depth buffer would, whatever the points' order."""
    w, h = size_wh
    depth = np.full((h, w), np.inf, np.float32)
    u, v = np.floor(uv_px).astype(np.int64).T if len(uv_px) else (np.zeros(0, int), np.zeros(0, int))
    np.minimum.at(depth, (v, u), np.asarray(depth_m, np.float32))
    if radius_px > 0:
        disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius_px + 1, 2 * radius_px + 1))
        depth = cv2.erode(depth, disc, borderType=cv2.BORDER_CONSTANT, borderValue=np.inf)
    return depth


@dataclass(frozen=True)
class LidarDots:
    """The dots of the points on an image: which pixels they paint and with what colour."""
    painted: np.ndarray  # (H, W) bool
    rgb: np.ndarray  # (P, 3) uint8, the painted pixels' colours in row-major order
    n_points: int  # points that fell on the image

    def paint(self, image_rgb: np.ndarray) -> None:
        """Paint the dots into an (H, W, 3) image of the size they were made for (in place)."""
        image_rgb[self.painted, :3] = self.rgb


def lidar_dots(points_ego: np.ndarray, T_cam_ego: np.ndarray, K: np.ndarray, size_wh: tuple[int, int],
               radius_px: int = DOT_RADIUS_PX, depth_range_m: tuple[float, float] = DEPTH_RANGE_M,
               min_depth_m: float = MIN_DEPTH_M) -> LidarDots:
    """The points as dots coloured by depth on a `size_wh` image with intrinsics `K`, the nearer dot on top
    where dots overlap."""
    proj = project_to_image(points_ego, T_cam_ego, K, size_wh, min_depth_m)
    depth = depth_image(proj.uv_px, proj.depth_m, size_wh, radius_px)
    painted = np.isfinite(depth)
    return LidarDots(painted, depth_colors(depth[painted], *depth_range_m), len(proj.depth_m))


def draw_lidar_on_image(image_rgb: np.ndarray, points_ego: np.ndarray, T_cam_ego: np.ndarray, K: np.ndarray,
                        radius_px: int = DOT_RADIUS_PX, depth_range_m: tuple[float, float] = DEPTH_RANGE_M,
                        min_depth_m: float = MIN_DEPTH_M) -> int:
    """Paint the points that fall on `image_rgb` (H, W, 3 uint8, changed in place; `K` its intrinsics) as
    dots coloured by depth (lidar_dots). Returns how many points fell on the image."""
    h, w = image_rgb.shape[:2]
    dots = lidar_dots(points_ego, T_cam_ego, K, (w, h), radius_px, depth_range_m, min_depth_m)
    dots.paint(image_rgb)
    return dots.n_points
