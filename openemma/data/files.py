"""Readers for nuScenes sensor files that fail with the file's name instead of a numpy error."""
from __future__ import annotations

import os

import numpy as np
from PIL import Image

from .errors import DataFileError

LIDAR_FIELDS = 5  # x, y, z, intensity, ring index (float32 each), as in nuScenes .pcd.bin


def read_lidar_bin(path: str) -> np.ndarray:
    """(N, 5) float32 points of a nuScenes `.pcd.bin` file."""
    try:
        raw = np.fromfile(path, dtype=np.float32)
    except FileNotFoundError:
        raise DataFileError(f"LiDAR file not found: {path}") from None
    except OSError as exc:
        raise DataFileError(f"LiDAR file unreadable: {path}: {exc}") from None
    if raw.size == 0 or raw.size % LIDAR_FIELDS:
        size = os.path.getsize(path)
        raise DataFileError(f"LiDAR file truncated or not a nuScenes .pcd.bin: {path} "
                            f"({size} bytes is not a multiple of {4 * LIDAR_FIELDS} bytes per point)")
    return raw.reshape(-1, LIDAR_FIELDS)


def read_image_rgb(path: str) -> np.ndarray:
    """HxWx3 uint8 RGB pixels of an image file; a truncated file is an error, not grey pixels."""
    try:
        with Image.open(path) as im:
            im.load()
            return np.asarray(im.convert("RGB"))
    except FileNotFoundError:
        raise DataFileError(f"image not found: {path}") from None
    except (OSError, SyntaxError, ValueError) as exc:
        raise DataFileError(f"image damaged or truncated: {path}: {exc}") from None
