"""Images sent with a request: how many, how large, and the note that tells the model what they are."""
from __future__ import annotations

import numpy as np

MAX_IMAGES = 10  # 5 s of keyframes
MULTI_IMAGE_LONG_SIDE_PX = 640  # ten 640x360 frames fit the context of a 7B model with room to spare
MULTI_IMAGE_NOTE = ("The {n} images are the front camera at the last {n} keyframes, {dt_s} s apart, oldest first; "
                    "the last image is now.")


def cap_long_side(image, long_side_px: int):
    """The image shrunk so that its longer side is at most `long_side_px` (never enlarged)."""
    import cv2
    arr = np.asarray(image)
    scale = long_side_px / max(arr.shape[:2])
    if scale >= 1.0:
        return arr
    return cv2.resize(arr, (round(arr.shape[1] * scale), round(arr.shape[0] * scale)), interpolation=cv2.INTER_AREA)
