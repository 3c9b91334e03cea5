"""Detector class names -> nuScenes category names (as the devkit writes them).

Detectors come with different vocabularies: COCO (ultralytics' stock weights), nuImages (the same
names as nuScenes' categories), nuScenes' ten detection classes, and the short names of OpenEMMA's
released nuImages YOLO11n (including its spelling 'motocycle'). Names that are no object class
of nuScenes (COCO's 'chair', nuImages' 'vehicle.ego' or 'flat.driveable_surface') map to None.
"""
from __future__ import annotations

from openemma.categories import CATEGORIES

COCO_TO_NUSCENES = {
    "person": "human.pedestrian.adult",
    "bicycle": "vehicle.bicycle",
    "car": "vehicle.car",
    "motorcycle": "vehicle.motorcycle",
    "bus": "vehicle.bus.rigid",
    "truck": "vehicle.truck",
}
SHORT_TO_NUSCENES = {  # nuScenes detection classes and OpenEMMA's nuImages labels
    "car": "vehicle.car",
    "truck": "vehicle.truck",
    "bus": "vehicle.bus.rigid",
    "trailer": "vehicle.trailer",
    "construction_vehicle": "vehicle.construction",
    "pedestrian": "human.pedestrian.adult",
    "motorcycle": "vehicle.motorcycle",
    "motocycle": "vehicle.motorcycle",
    "bicycle": "vehicle.bicycle",
    "traffic_cone": "movable_object.trafficcone",
    "trafficcone": "movable_object.trafficcone",
    "barrier": "movable_object.barrier",
}


def to_nuscenes_category(name: str) -> str | None:
    """nuScenes category of a detector's class name, or None when it is not a nuScenes object class."""
    key = name.strip()
    if key in CATEGORIES:
        return key
    key = key.lower().replace(" ", "_").replace("-", "_")
    return COCO_TO_NUSCENES.get(key) or SHORT_TO_NUSCENES.get(key)
