"""Rigid transforms, pinhole projection and box corners in the nuScenes conventions.

The devkit's maths (`transform_matrix`, `Box.corners`, `view_points`: tests compare them), vectorised over
many points or boxes so that a frame is built in milliseconds, and without importing the devkit here: its
package loads matplotlib and the NuScenes class (about 2 s), which every command and tool would pay at start.
Transforms are named `T_<to>_<from>` and are 4x4 homogeneous matrices.
"""
from __future__ import annotations

import numpy as np
from pyquaternion import Quaternion
from scipy.spatial.transform import Rotation


def T_from_pose(translation, rotation_wxyz) -> np.ndarray:
    """4x4 transform of a nuScenes pose record (translation, quaternion w x y z): the devkit's
    `transform_matrix`, through the same pyquaternion rotation matrix."""
    T = np.eye(4)
    T[:3, :3] = Quaternion(rotation_wxyz).rotation_matrix
    T[:3, 3] = np.asarray(translation, dtype=float)
    return T


def rotation_matrices(rotations_wxyz) -> np.ndarray:
    """(N, 3, 3) rotation matrices of (N, 4) quaternions w, x, y, z, normalised first (as pyquaternion,
    the devkit's, does; the two agree to 1e-15). Vectorised: 25x faster than a Quaternion each."""
    q = np.asarray(rotations_wxyz, dtype=float).reshape(-1, 4)
    return Rotation.from_quat(q, scalar_first=True).as_matrix().reshape(-1, 3, 3) if len(q) else np.zeros((0, 3, 3))


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (w, x, y, z) of a 3x3 rotation matrix."""
    return Quaternion(matrix=np.asarray(R, dtype=float), atol=1e-6).normalised.elements


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform without a general matrix inverse."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (N, 3) points; extra columns (intensity, ...) pass through."""
    points = np.asarray(points)
    xyz = points[:, :3] @ T[:3, :3].T.astype(points.dtype) + T[:3, 3].astype(points.dtype)
    if points.shape[1] == 3:
        return xyz
    return np.concatenate([xyz, points[:, 3:]], axis=1)


def yaw_of(R: np.ndarray):
    """Heading (rad) of the x axis of (..., 3, 3) rotations projected on the ground plane.

    The devkit's `quaternion_yaw`; pyquaternion's `yaw_pitch_roll[0]` differs under pitch and roll.
    """
    R = np.asarray(R)
    return np.arctan2(R[..., 1, 0], R[..., 0, 0])


def rot_z(yaw) -> np.ndarray:
    """Rotation about +z: (3, 3) for a scalar yaw, (..., 3, 3) for an array of yaws."""
    yaw = np.asarray(yaw, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    zero, one = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([c, -s, zero], -1), np.stack([s, c, zero], -1),
                     np.stack([zero, zero, one], -1)], -2)


def project_points(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection of (N, 3) camera-frame points -> ((N, 2) pixels, (N,) depth in metres)."""
    depth = points_cam[:, 2]
    uvw = points_cam[:, :3] @ np.asarray(K, dtype=float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = uvw[:, :2] / uvw[:, 2:3]
    return uv, depth


# Corner template of nuScenes' Box.corners(): x along the length, y along the width, z up.
_CORNER_SIGNS = np.array([
    [1, 1, 1, 1, -1, -1, -1, -1],
    [1, -1, -1, 1, 1, -1, -1, 1],
    [1, 1, -1, -1, 1, 1, -1, -1],
], dtype=float).T  # (8, 3)


def box_corners(center, wlh, rotation) -> np.ndarray:
    """Box corners in the boxes' frame: (8, 3) for one box, (B, 8, 3) for B boxes.

    `rotation` is a yaw about +z (scalar or (B,)) or rotation matrices ((3, 3) or (B, 3, 3)).
    The order is the devkit's `Box.corners()` (first four face forward, +x of the box).
    """
    center, wlh, rotation = np.asarray(center, float), np.asarray(wlh, float), np.asarray(rotation, float)
    R = rotation if rotation.ndim >= 2 and rotation.shape[-2:] == (3, 3) else rot_z(rotation)
    local = _CORNER_SIGNS * (wlh[..., None, [1, 0, 2]] / 2.0)  # (..., 8, 3)
    return np.einsum("...ij,...kj->...ki", R, local) + center[..., None, :]
