"""Per-frame detection quality against ground truth, the nuScenes way (simplified to one frame).

Detections are matched to ground-truth boxes of the same detection class (the devkit's
`category_to_detection_name`, so 'vehicle.bus.rigid' meets 'vehicle.bus.bendy') greedily in
order of score, each to the nearest unmatched box whose centre lies within 2 m on the ground
plane (nuScenes' centre-distance rule). True positives give the error means nuScenes reports:
translation (ground-plane centre distance, m), scale (1 - IoU of the sizes aligned at a common
centre and heading) and orientation (smallest yaw difference, rad; period pi for barriers,
traffic cones skipped, as nuScenes does).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np
from nuscenes.eval.common.utils import angle_diff, scale_iou
from nuscenes.eval.detection.utils import category_to_detection_name

from openemma.data.frame import Box3D
from openemma.detection.boxes2d import gt_in_image


@dataclass
class Match:
    pred_index: int
    gt_index: int
    translation_error_m: float
    scale_error: float
    orientation_error_rad: float  # NaN for traffic cones


@dataclass
class DetectionQuality:
    n_pred: int
    n_gt: int
    matches: list[Match] = field(default_factory=list)

    @property
    def n_tp(self) -> int:
        return len(self.matches)

    @property
    def precision(self) -> float:
        return self.n_tp / self.n_pred if self.n_pred else float("nan")

    @property
    def recall(self) -> float:
        return self.n_tp / self.n_gt if self.n_gt else float("nan")

    def _mean(self, attr: str) -> float:
        values = [getattr(m, attr) for m in self.matches if np.isfinite(getattr(m, attr))]
        return float(np.mean(values)) if values else float("nan")

    @property
    def mean_translation_error_m(self) -> float:
        return self._mean("translation_error_m")

    @property
    def mean_scale_error(self) -> float:
        return self._mean("scale_error")

    @property
    def mean_orientation_error_rad(self) -> float:
        return self._mean("orientation_error_rad")

    def summary(self) -> dict:
        """Plain numbers for display and for the evaluation's records."""
        return {"n_pred": self.n_pred, "n_gt": self.n_gt, "n_tp": self.n_tp, "precision": self.precision,
                "recall": self.recall, "mean_translation_error_m": self.mean_translation_error_m,
                "mean_scale_error": self.mean_scale_error,
                "mean_orientation_error_rad": self.mean_orientation_error_rad}


def _detection_class(category: str) -> str | None:
    return category_to_detection_name(category) or category


def scale_error(wlh_a, wlh_b) -> float:
    """1 - IoU of two sizes placed at the same centre with the same heading (nuScenes' ASE): the devkit's
    `scale_iou`, which reads only the boxes' `.size` (so plain sizes need no EvalBox around them)."""
    return float(1.0 - scale_iou(SimpleNamespace(size=wlh_a), SimpleNamespace(size=wlh_b)))


def orientation_error(yaw_a: float, yaw_b: float, period: float = 2 * np.pi) -> float:
    """Smallest absolute difference of two headings (rad) modulo `period`: the devkit's `yaw_diff` on yaws we
    already have (it takes quaternions only to get them)."""
    return float(abs(angle_diff(yaw_a, yaw_b, period)))


def match_detections(pred: list[Box3D], gt: list[Box3D], max_distance_m: float = 2.0) -> DetectionQuality:
    """Greedy score-ordered matching of predicted to ground-truth boxes, both in the same (ego) frame."""
    quality = DetectionQuality(n_pred=len(pred), n_gt=len(gt))
    if not pred or not gt:
        return quality
    gt_xy = np.stack([g.center[:2] for g in gt])
    gt_class = [_detection_class(g.category) for g in gt]
    taken = np.zeros(len(gt), bool)
    for i in sorted(range(len(pred)), key=lambda k: -pred[k].score):
        p = pred[i]
        dist = np.linalg.norm(gt_xy - p.center[:2], axis=1)  # the devkit's center_distance, to every box at once
        pc = _detection_class(p.category)
        dist[taken | np.array([c != pc for c in gt_class])] = np.inf
        j = int(np.argmin(dist))
        if dist[j] >= max_distance_m:
            continue
        taken[j] = True
        g = gt[j]
        if pc == "traffic_cone":
            aoe = float("nan")
        else:
            aoe = orientation_error(p.yaw, g.yaw, np.pi if pc == "barrier" else 2 * np.pi)
        quality.matches.append(Match(i, j, float(dist[j]), scale_error(p.wlh, g.wlh), aoe))
    return quality


def gt_in_camera(gt: list[Box3D], K, T_ego_cam, image_size_wh, max_range_m: float = 50.0) -> list[int]:
    """Indices of the ground-truth boxes a camera's detector can be asked for: nuScenes detection
    classes, in view, within range, with LiDAR points where the count is known."""
    idx, _ = gt_in_image(gt, K, T_ego_cam, image_size_wh, max_range_m=max_range_m)
    return [int(i) for i in idx if category_to_detection_name(gt[i].category) is not None]


def frame_quality(pred: list[Box3D], gt: list[Box3D], K, T_ego_cam, image_size_wh, max_range_m: float = 50.0,
                  max_distance_m: float = 2.0) -> DetectionQuality:
    """Quality of one camera's ego-frame detections against the ground truth that camera can see."""
    visible = [gt[i] for i in gt_in_camera(gt, K, T_ego_cam, image_size_wh, max_range_m)]
    return match_detections(pred, visible, max_distance_m)
