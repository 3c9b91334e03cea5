"""Small nuScenes dataroots with known ego motion, written by the tests themselves."""
from __future__ import annotations

import numpy as np
from pyquaternion import Quaternion

from openemma.demo.writer import NuScenesWriter
from openemma.kinematics import integrate

CAM_K = [[1266.4, 0.0, 816.3], [0.0, 1266.4, 491.5], [0.0, 0.0, 1.0]]


def write_motion_dataroot(root, speeds_mps, curvatures_per_m, dt_s=0.5, jitter_us=None,
                          start_heading_rad=0.3, start_xy=(400.0, 1100.0)) -> tuple[list[dict], np.ndarray]:
    """One scene whose keyframe i is where the paper's integration of the first i steps puts the car.

    Returns the pose list (world x, y, heading, timestamp) for checking.
    """
    w = NuScenesWriter(str(root), "v1.0-mini")
    w.add_sensor("CAM_FRONT", "camera")
    w.add_sensor("LIDAR_TOP", "lidar")
    cam_cs = w.add_calibrated_sensor("CAM_FRONT", [1.7, 0.0, 1.5], [0.5, -0.5, 0.5, -0.5], CAM_K)
    lidar_cs = w.add_calibrated_sensor("LIDAR_TOP", [0.94, 0.0, 1.84], [0.7071, 0.0, 0.0, -0.7071])
    log = w.add_log("test-log", "boston-seaport")
    scene = w.add_scene("scene-test", "known motion", log)
    n = len(speeds_mps) + 1
    xy = np.vstack([[0.0, 0.0], integrate(speeds_mps, curvatures_per_m, dt_s, heading0_rad=0.0)])
    heading = np.concatenate([[0.0], np.cumsum(np.asarray(curvatures_per_m) * np.asarray(speeds_mps) * dt_s)])
    c, s = np.cos(start_heading_rad), np.sin(start_heading_rad)
    world_xy = xy @ np.array([[c, s], [-s, c]]) + start_xy
    world_heading = heading + start_heading_rad
    jitter = np.zeros(n, dtype=np.int64) if jitter_us is None else np.asarray(jitter_us, dtype=np.int64)
    t0 = 1_600_000_000_000_000
    poses = []
    for i in range(n):
        ts = t0 + int(round(i * dt_s * 1e6)) + int(jitter[i])
        sample = w.add_sample(scene, ts)
        q = Quaternion(axis=[0, 0, 1], angle=world_heading[i])
        trans = [world_xy[i, 0], world_xy[i, 1], 0.0]
        w.add_sample_data(scene, sample, "CAM_FRONT", cam_cs, ts, trans, q.elements,
                          f"samples/CAM_FRONT/{i:03d}.jpg", True, 1600, 900)
        w.add_sample_data(scene, sample, "LIDAR_TOP", lidar_cs, ts, trans, q.elements,
                          f"samples/LIDAR_TOP/{i:03d}.pcd.bin", True)
        poses.append({"x": world_xy[i, 0], "y": world_xy[i, 1], "heading": world_heading[i], "timestamp_us": ts})
    w.write()
    return poses, xy
