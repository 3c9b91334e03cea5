"""The sensor rig: nuScenes' own CAM_FRONT and LIDAR_TOP calibration and their timing.

The numbers are the calibrated_sensor records of log n015-2018-07-24-11-22-45+0800 (scene-0061),
so that synthetic frames project exactly as real ones do. The timing follows nuScenes too: the
LiDAR spins at 20 Hz, a keyframe every 10th sweep (2 Hz), and CAM_FRONT exposes about 35 ms
before the keyframe sweep's timestamp (when the spinning LiDAR passes the camera's view), and records
at 12 Hz in between.
"""
from __future__ import annotations

import numpy as np

from openemma.geometry import T_from_pose

CAM_FRONT_TRANSLATION = (1.70079118954, 0.0159456324149, 1.51095763913)
CAM_FRONT_ROTATION_WXYZ = (0.4998015430569128, -0.5030316162024876, 0.4997798114386805, -0.49737083824542755)
CAM_FRONT_K = ((1266.417203046554, 0.0, 816.2670197447984),
               (0.0, 1266.417203046554, 491.50706579294757),
               (0.0, 0.0, 1.0))
IMAGE_WH = (1600, 900)

LIDAR_TOP_TRANSLATION = (0.943713, 0.0, 1.84023)
LIDAR_TOP_ROTATION_WXYZ = (0.7077955119163518, -0.006492242056004365, 0.010646214713995808, -0.7063073142877817)

SWEEP_PERIOD_US = 50_000  # 20 Hz
SWEEPS_PER_KEYFRAME = 10  # keyframes at 2 Hz
CAMERA_LEAD_US = 35_000  # CAM_FRONT exposes this long before the keyframe sweep ...
CAMERA_JITTER_US = 4_000  # ... give or take this much
CAMERA_FRAMES_BETWEEN = 5  # CAM_FRONT runs at 12 Hz: 5 frames between two keyframe images, evenly spaced

# the ego car's footprint around the ego origin (the rear axle): a small hatchback like nuScenes' Zoe
EGO_FRONT_M, EGO_REAR_M, EGO_HALF_WIDTH_M = 3.2, 1.1, 0.9


def T_ego_cam() -> np.ndarray:
    return T_from_pose(CAM_FRONT_TRANSLATION, CAM_FRONT_ROTATION_WXYZ)


def T_ego_lidar() -> np.ndarray:
    return T_from_pose(LIDAR_TOP_TRANSLATION, LIDAR_TOP_ROTATION_WXYZ)


def K() -> np.ndarray:
    return np.array(CAM_FRONT_K)
