"""The paper's perception for one frame: YOLO 2D boxes on CAM_FRONT, lifted to 3D, scored
against the frame's ground truth. The inspector and the evaluation both call this."""
from __future__ import annotations

import os

from openemma.data import Frame
from openemma.detection.detector2d import DEMO_WEIGHTS, Detector2D
from openemma.detection.lift import LiftedBox, lift_boxes
from openemma.detection.quality import DetectionQuality, frame_quality


def load_detector(weights: str | os.PathLike | None = None) -> Detector2D:
    """A detector for `weights`; the demo weights (the default) run at the confidence chosen for them."""
    if weights is None or os.path.realpath(weights) == os.path.realpath(DEMO_WEIGHTS):
        return Detector2D.demo()
    return Detector2D(weights)


def detect_frame(detector: Detector2D, frame: Frame) -> tuple[list[LiftedBox], DetectionQuality]:
    """3D boxes of a frame's detections and their quality against the ground truth the camera sees."""
    lifted = lift_boxes(frame, detector.detect(frame.image_rgb))
    quality = frame_quality([lb.box for lb in lifted], frame.gt_boxes, frame.K, frame.T_ego_cam, frame.image_size_wh)
    return lifted, quality
