"""Readers for nuScenes sensor files that fail with the file's name instead of a numpy error."""
from __future__ import annotations

import os

import numpy as np
from PIL import Image

from openemma.data.errors import DataFileError

LIDAR_FIELDS = 5  # x, y, z, intensity, ring index (float32 each), as in nuScenes .pcd.bin
POINT_BYTES = 4 * LIDAR_FIELDS


def read_lidar_bin(path: str) -> np.ndarray:
    """(N, 5) float32 points of a nuScenes `.pcd.bin` file.

    The size is checked in bytes: numpy reads whole floats only, so a file cut 1-3 bytes into a float
    would pass a check that counts the floats read.
    """
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            if size == 0:
                raise DataFileError(f"LiDAR file truncated or damaged: {path} (0 bytes)")
            if size % POINT_BYTES:
                raise DataFileError(f"LiDAR file truncated or damaged: {path} ({size:,} bytes: not a whole number of "
                                    f"{POINT_BYTES}-byte points, {POINT_BYTES - size % POINT_BYTES} bytes missing "
                                    f"from the last point)")
            raw = np.fromfile(fh, dtype=np.float32)
    except FileNotFoundError:
        raise DataFileError(f"LiDAR file not found: {path}") from None
    except OSError as exc:
        raise DataFileError(f"LiDAR file unreadable: {path}: {exc}") from None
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
