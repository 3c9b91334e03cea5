"""2D detection (ultralytics YOLO) and 3D lifting (YOLO3D: MultiBin + the 2D-3D box constraint).

`MultiBin` / `MultiBinRegressor` import torch on first use, so the geometry here stays light.
"""
from openemma.detection.boxes2d import Boxes2D, box_iou, gt_in_image, occluded_fraction, project_boxes, project_boxes_ego
from openemma.detection.classes import to_nuscenes_category
from openemma.detection.detector2d import DEMO_WEIGHTS, Detection2D, Detector2D, resolve_weights
from openemma.detection.dimensions import ClassDimensions, builtin_wlh
from openemma.detection.lift import LiftedBox, lift_box, lift_boxes
from openemma.detection.pipeline import detect_frame, load_detector
from openemma.detection.orientation import LidarInCamera, LidarYawFit, alpha_from_yaw, fit_yaw_lidar, yaw_from_alpha
from openemma.detection.quality import DetectionQuality, Match, frame_quality, gt_in_camera, match_detections
from openemma.detection.solver import TranslationFit, fit_translation, solve_translation

__all__ = ["DEMO_WEIGHTS", "Boxes2D", "ClassDimensions", "Detection2D", "DetectionQuality", "Detector2D",
           "LidarInCamera", "LidarYawFit", "LiftedBox", "Match", "MultiBin", "MultiBinRegressor", "TranslationFit",
           "alpha_from_yaw", "box_iou", "builtin_wlh", "detect_frame", "fit_translation", "fit_yaw_lidar", "frame_quality",
           "gt_in_camera", "gt_in_image", "lift_box", "lift_boxes", "load_detector", "match_detections", "occluded_fraction",
           "project_boxes", "project_boxes_ego", "resolve_weights", "solve_translation", "to_nuscenes_category",
           "yaw_from_alpha"]


def __getattr__(name: str):
    if name in ("MultiBin", "MultiBinRegressor"):
        from openemma.detection import multibin
        return getattr(multibin, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
