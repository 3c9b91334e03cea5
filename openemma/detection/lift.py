"""2D detections -> 3D boxes in the camera and ego frames (the YOLO3D way).

Per detection: a size (MultiBin regressor, else the class average), a heading (regressor's local
angle plus the ray angle, else a fit to the LiDAR points in the box's frustum, taking the rectangle
axis whose placement holds the points, else `prior_yaw`: the long side along the ego car's
heading), then the centre from the 2D-3D box constraint (`solver.fit_translation`). Boxes cut by
the image border leave the constraint underdetermined; their depth prior comes from the LiDAR
points, else from where the bottom edge meets the ground, else from the class height.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from nuscenes.utils.data_classes import Box
from nuscenes.utils.geometry_utils import points_in_box
from pyquaternion import Quaternion

from openemma.data.frame import Box3D, Frame
from openemma.geometry import box_corners, transform_points
from openemma.detection.detector2d import Detection2D
from openemma.detection.dimensions import ClassDimensions
from openemma.detection.orientation import (LidarInCamera, R_cam_box_from_yaw, alpha_from_yaw, fit_yaw_lidar, wrap_angle,
                          yaw_from_alpha)
from openemma.detection.solver import TranslationFit, border_edges, fit_translation

if TYPE_CHECKING:  # torch loads only when a regressor is used
    from openemma.detection.multibin import MultiBin

log = logging.getLogger(__name__)


@dataclass
class LiftedBox:
    """One detection lifted to 3D: the ego-frame Box3D plus what the camera-frame solve produced."""
    box: Box3D  # ego frame, with category and score
    center_cam: np.ndarray  # (3,) metres, camera frame
    R_cam_box: np.ndarray  # (3, 3)
    corners_cam: np.ndarray  # (8, 3) devkit corner order
    box_xyxy: np.ndarray  # (4,) the 2D box it was lifted from
    alpha: float  # local angle (rad, KITTI convention; see orientation.py)
    size_source: str  # "regressor", "class average" or "given"
    yaw_source: str  # "regressor", "lidar", "prior" (see prior_yaw) or "given"
    fit: TranslationFit


def points_inside(box: Box3D, points_ego: np.ndarray, margin_m: float = 0.3) -> int:
    """How many points lie inside the box grown by margin_m on every side (LiDAR hits lie on its faces).

    The devkit's `points_in_box` on a devkit Box of the grown size: its `wlh_factor` scales the size,
    where a margin must be the same on every side whatever the box's size. Building the Box makes a call on
    an object's few dozen points twice as slow as a hand-written test (0.06 vs 0.03 ms): 1% of `lift_boxes`."""
    grown = Box(box.center, np.asarray(box.wlh, float) + 2 * margin_m, Quaternion(axis=(0.0, 0.0, 1.0), angle=box.yaw))
    return int(points_in_box(grown, np.asarray(points_ego)[:, :3].T).sum())


def prior_yaw(wlh) -> float:
    """Heading with no other evidence: the long side along the ego car's heading, as traffic, parked cars
    and the barriers lining a road mostly are (nuScenes barriers are wider than long: yaw pi/2)."""
    return float(np.pi / 2) if wlh[0] > wlh[1] else 0.0


def _footprint_half_depth(wlh, R_cam_box) -> float:
    """Half the extent of the box along the camera's optical axis: centre depth minus nearest-face depth."""
    return 0.5 * float(np.abs(R_cam_box[2, :2] * np.asarray(wlh)[[1, 0]]).sum())


def ground_depth_prior(box_xyxy, wlh, R_cam_box, K, T_ego_cam, image_size_wh, ground_z_m: float = 0.0,
                       border_px: float = 2.0) -> float:
    """Camera z of the box centre from the 2D box alone: its bottom edge on the ground, else the class height."""
    x0, y0, x1, y1 = np.asarray(box_xyxy, float)
    at_border = border_edges(box_xyxy, image_size_wh, border_px)
    if not at_border[3]:
        ray_ego = T_ego_cam[:3, :3] @ np.linalg.solve(K, [0.5 * (x0 + x1), y1, 1.0])  # camera z of the ray = 1
        if ray_ego[2] < -1e-6:
            return float((ground_z_m - T_ego_cam[2, 3]) / ray_ego[2]) + _footprint_half_depth(wlh, R_cam_box)
    return float(K[1][1] * wlh[2] / max(y1 - y0, 1.0))


def lift_box(box_xyxy, wlh, yaw_ego: float, K, T_ego_cam, image_size_wh=None, depth_prior_m: float | None = None,
             border_px: float = 2.0, ground_z_m: float = 0.0, category: str = "", score: float = 1.0,
             size_source: str = "given", yaw_source: str = "given") -> LiftedBox:
    """Lift one 2D box with a known size (wlh, m) and heading (rad about ego +z)."""
    K, T_ego_cam = np.asarray(K, float), np.asarray(T_ego_cam, float)
    wlh = np.asarray(wlh, float)
    R_cam_ego = T_ego_cam[:3, :3].T
    R_cam_box = R_cam_box_from_yaw(yaw_ego, R_cam_ego)
    if (depth_prior_m is None and image_size_wh is not None
            and border_edges(box_xyxy, image_size_wh, border_px).sum() >= 2):
        depth_prior_m = ground_depth_prior(box_xyxy, wlh, R_cam_box, K, T_ego_cam, image_size_wh, ground_z_m,
                                           border_px)
    fit = fit_translation(box_xyxy, wlh, R_cam_box, K, image_size_wh, border_px, depth_prior_m)
    center_ego = transform_points(T_ego_cam, fit.center_cam[None])[0]
    box = Box3D(center=center_ego, wlh=wlh, yaw=float(wrap_angle(yaw_ego)), category=category, score=float(score))
    return LiftedBox(box=box, center_cam=fit.center_cam, R_cam_box=R_cam_box,
                     corners_cam=box_corners(fit.center_cam, wlh, R_cam_box), box_xyxy=np.asarray(box_xyxy, float),
                     alpha=float(alpha_from_yaw(yaw_ego, box_xyxy, K, R_cam_ego)), size_source=size_source,
                     yaw_source=yaw_source, fit=fit)


def lift_boxes(frame: Frame, detections: list[Detection2D], regressor: MultiBin | None = None,
               dimensions: ClassDimensions | None = None, use_lidar: bool = True, ground_z_m: float = 0.0,
               border_px: float = 2.0) -> list[LiftedBox]:
    """3D boxes of a frame's CAM_FRONT detections (see the module docstring for the sources of each part).

    `dimensions` gives the class averages (e.g. `ClassDimensions.from_nusc(ds.nusc)` for the
    dataset's own means); by default the built-in nuScenes table.
    """
    if not detections:
        return []
    dimensions = dimensions or ClassDimensions()
    K, T_ego_cam = frame.K, frame.T_ego_cam
    boxes = np.stack([d.box_xyxy for d in detections])
    categories = [d.category for d in detections]
    if regressor is not None:
        wlh_all, alpha_all = regressor.predict(frame.image_rgb, boxes, categories, dimensions)
        yaw_all = yaw_from_alpha(alpha_all, boxes, K, T_ego_cam[:3, :3])
    lidar_view = (LidarInCamera.project(frame.points_ego, K, T_ego_cam)
                  if use_lidar and regressor is None and frame.sweeps else None)

    lifted = []
    for i, det in enumerate(detections):
        try:
            if regressor is not None:
                lifted.append(lift_box(det.box_xyxy, wlh_all[i], float(yaw_all[i]), K, T_ego_cam, frame.image_size_wh,
                                       None, border_px, ground_z_m, det.category, det.score, "regressor", "regressor"))
                continue
            wlh = dimensions.wlh(det.category)
            lidar = fit_yaw_lidar(lidar_view, det.box_xyxy, wlh, ground_z_m) if lidar_view is not None else None
            if lidar is None:
                lifted.append(lift_box(det.box_xyxy, wlh, prior_yaw(wlh), K, T_ego_cam, frame.image_size_wh, None,
                                       border_px, ground_z_m, det.category, det.score, "class average", "prior"))
                continue
            # the rectangle's axes are sure, which of them is the heading is not: place the box both
            # ways and keep the placement that holds the object's points (then: the better reprojection)
            candidates = []
            for yaw in (lidar.yaw, lidar.other_axis_yaw):
                R_cam_box = R_cam_box_from_yaw(yaw, T_ego_cam[:3, :3].T)
                depth_prior = lidar.near_depth_m + _footprint_half_depth(wlh, R_cam_box)
                lb = lift_box(det.box_xyxy, wlh, yaw, K, T_ego_cam, frame.image_size_wh, depth_prior, border_px,
                              ground_z_m, det.category, det.score, "class average", "lidar")
                candidates.append((points_inside(lb.box, lidar.points_ego), -lb.fit.error_px, lb))
            lifted.append(max(candidates, key=lambda c: c[:2])[2])
        except ValueError as exc:  # no placement of this size in front of the camera explains the 2D box
            log.info("detection %d (%s, %s) not lifted: %s", i, det.category, det.box_xyxy.round(1).tolist(), exc)
    return lifted
