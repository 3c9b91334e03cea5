"""One keyframe as the planner and the inspector see it, in the frame's ego frame.

The reference pose is the CAM_FRONT keyframe's ego pose. Sensor files load lazily on first
access, so listing or scoring frames never decodes an image.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from openemma.data.files import read_image_rgb, read_lidar_bin
from openemma.geometry import box_corners, invert, transform_points

# The least visible percentage of each nuScenes visibility token (bins 0-40, 40-60, 60-80, 80-100 %
# of the object seen across the six cameras).
VISIBILITY_MIN_PCT = {"1": 0, "2": 40, "3": 60, "4": 80}


@dataclass
class Box3D:
    """An annotated (or detected) 3D box: centre (m), size as nuScenes wlh (m), yaw about +z (rad)."""
    center: np.ndarray
    wlh: np.ndarray
    yaw: float
    category: str
    token: str = ""
    instance_token: str = ""
    velocity_xy_mps: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    num_lidar_pts: int = -1
    score: float = 1.0
    visibility: str = ""  # nuScenes visibility token "1".."4"; "" when unknown (detections, unlabelled)

    def visible_at_least(self, min_pct: int) -> bool:
        """Whether the annotation is at least `min_pct` % visible (an unknown visibility passes)."""
        return VISIBILITY_MIN_PCT.get(self.visibility, 100) >= min_pct

    def corners(self) -> np.ndarray:
        """(8, 3) corners in the box's frame, in the devkit's `Box.corners()` order."""
        return box_corners(self.center, self.wlh, self.yaw)


@dataclass
class LidarSweep:
    """A LIDAR_TOP sweep file and the transform that motion-compensates it into the frame's ego frame."""
    path: str
    T_ego_lidar: np.ndarray  # lidar (at its own time) -> ego at the camera's time
    time_lag_s: float  # camera time minus sweep time


@dataclass(frozen=True)
class CameraFrame:
    """A CAM_FRONT image at its own time (nuScenes records 12 Hz; keyframes are 2 Hz), with the ego pose
    then: what a frame between two keyframes needs to be drawn (`Dataset.camera_frames_between`)."""
    timestamp_us: int
    image_path: str
    image_size_wh: tuple[int, int]
    K: np.ndarray  # 3x3 intrinsics
    T_ego_cam: np.ndarray  # the camera's calibration
    T_world_ego: np.ndarray  # the ego pose at the image's time

    def image_rgb(self) -> np.ndarray:
        """HxWx3 uint8 (read on each call)."""
        return read_image_rgb(self.image_path)


@dataclass
class Frame:
    sample_token: str
    scene_name: str
    index_in_scene: int
    timestamp_us: int  # the CAM_FRONT image's timestamp
    image_path: str
    image_size_wh: tuple[int, int]
    K: np.ndarray  # 3x3 CAM_FRONT intrinsics
    T_ego_cam: np.ndarray
    T_world_ego: np.ndarray
    gt_boxes: list[Box3D]
    sweeps: list[LidarSweep]  # newest (the keyframe's sweep) first

    @cached_property
    def image_rgb(self) -> np.ndarray:
        """HxWx3 uint8 CAM_FRONT image (read on first access)."""
        return read_image_rgb(self.image_path)

    @property
    def points_ego(self) -> np.ndarray:
        """(N, 4) float32 x, y, z, intensity of every sweep, motion-compensated into the ego frame."""
        return self._lidar[0]

    @property
    def points_time_lag_s(self) -> np.ndarray:
        """(N,) camera time minus each point's sweep time (s), aligned with `points_ego`."""
        return self._lidar[1]

    @cached_property
    def _lidar(self) -> tuple[np.ndarray, np.ndarray]:
        points, lags = [], []
        for sweep in self.sweeps:
            raw = read_lidar_bin(sweep.path)
            points.append(transform_points(sweep.T_ego_lidar.astype(np.float32), raw[:, :4]))
            lags.append(np.full(len(raw), sweep.time_lag_s, np.float32))
        return np.concatenate(points), np.concatenate(lags)

    @property
    def T_cam_ego(self) -> np.ndarray:
        return invert(self.T_ego_cam)
