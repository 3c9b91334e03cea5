"""Class-average box sizes (nuScenes wlh, metres) for lifting when no regressor predicts them.

Preferred source: the means of the loaded dataset's own annotations, per category. Fallback: the
per-class means of the nuScenes train split for the ten detection classes, as published in the
anchor sizes of mmdetection3d's nuScenes SSN / PointPillars configs (`hv_ssn_secfpn_sbn-all_2x16_2x_nus-3d.py`,
computed there from the train annotations), rounded to the centimetre. Categories outside the
detection classes use the class the devkit's `category_to_detection_name` would suggest, or the
entries below marked as our own estimates.
"""
from __future__ import annotations

from collections import defaultdict
from typing import Iterable

import numpy as np
from nuscenes.eval.detection.utils import category_to_detection_name

# nuScenes detection class -> mean wlh over nuScenes train (see module docstring)
NUSCENES_MEAN_WLH = {
    "car": (1.95, 4.61, 1.72),
    "truck": (2.46, 6.74, 2.73),
    "bus": (2.94, 11.19, 3.47),
    "trailer": (2.87, 12.01, 3.82),
    "construction_vehicle": (2.73, 6.38, 3.13),
    "pedestrian": (0.66, 0.73, 1.76),
    "motorcycle": (0.76, 2.10, 1.44),
    "bicycle": (0.60, 1.68, 1.27),
    "traffic_cone": (0.40, 0.40, 1.06),
    "barrier": (2.49, 0.49, 0.98),
}
# categories without a detection class: our own estimates (no published nuScenes statistic)
_EXTRA_WLH = {
    "human.pedestrian.personal_mobility": "pedestrian",
    "human.pedestrian.stroller": "pedestrian",
    "human.pedestrian.wheelchair": "pedestrian",
    "vehicle.emergency.ambulance": "truck",
    "vehicle.emergency.police": "car",
    "animal": (0.40, 0.90, 0.70),
    "movable_object.pushable_pullable": (0.60, 0.70, 1.00),
    "movable_object.debris": (0.50, 0.50, 0.30),
    "static_object.bicycle_rack": (1.50, 2.50, 1.20),
}


def builtin_wlh(category: str) -> np.ndarray:
    """Built-in mean wlh of a nuScenes category name (or detection class name)."""
    name = category if category in NUSCENES_MEAN_WLH else category_to_detection_name(category)
    if name is None:
        extra = _EXTRA_WLH.get(category)
        if extra is None:
            raise KeyError(f"no size statistic for category {category!r}; expected a nuScenes category name "
                           f"such as 'vehicle.car' or a detection class such as 'car'")
        if isinstance(extra, str):
            name = extra
        else:
            return np.array(extra, dtype=float)
    return np.array(NUSCENES_MEAN_WLH[name], dtype=float)


class ClassDimensions:
    """Mean wlh per category: the dataset's own means where it has annotations, else the built-in table."""

    def __init__(self, means_wlh: dict[str, np.ndarray] | None = None, counts: dict[str, int] | None = None):
        self.means_wlh = dict(means_wlh or {})
        self.counts = dict(counts or {})

    @classmethod
    def from_annotations(cls, categories: Iterable[str], sizes_wlh: Iterable) -> "ClassDimensions":
        sums: dict[str, np.ndarray] = defaultdict(lambda: np.zeros(3))
        counts: dict[str, int] = defaultdict(int)
        for cat, wlh in zip(categories, sizes_wlh):
            sums[cat] += np.asarray(wlh, dtype=float)
            counts[cat] += 1
        return cls({c: sums[c] / counts[c] for c in sums}, dict(counts))

    @classmethod
    def from_nusc(cls, nusc) -> "ClassDimensions":
        """Means over every `sample_annotation` of a devkit `NuScenes` object (empty -> built-in table only)."""
        return cls.from_annotations((a["category_name"] for a in nusc.sample_annotation),
                                    (a["size"] for a in nusc.sample_annotation))

    def wlh(self, category: str) -> np.ndarray:
        """(3,) mean width, length, height (m) of a category."""
        if category in self.means_wlh:
            return np.array(self.means_wlh[category], dtype=float)
        return builtin_wlh(category)

    def source(self, category: str) -> str:
        return (f"dataset mean of {self.counts.get(category, 0)} annotations" if category in self.means_wlh
                else "built-in nuScenes mean")
