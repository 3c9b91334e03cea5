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


# --- input ablations: what the image becomes when a run asks the planner to do without it -------------
ABLATION_GREY = 128  # the blank frame's value in every channel: mid-grey, no edges, no colour


def ablation_seed(sample_token: str, position: int = 0) -> int:
    """A 64-bit seed from a keyframe's token and an image's place in the request (0: the current frame, k: the
    k-th history image back), so that an ablated run sends the same images every time it is planned."""
    import hashlib
    return int.from_bytes(hashlib.sha256(f"{sample_token}:{position}".encode()).digest()[:8], "little")


def blank_image(height_px: int, width_px: int) -> np.ndarray:
    """A mid-grey HxWx3 uint8 frame: the image ablation `blank`."""
    return np.full((int(height_px), int(width_px), 3), ABLATION_GREY, np.uint8)


def noise_image(height_px: int, width_px: int, seed: int) -> np.ndarray:
    """Uniform HxWx3 uint8 noise from `seed`: the image ablation `noise` (the statistics of no scene at all)."""
    return np.random.default_rng(seed).integers(0, 256, (int(height_px), int(width_px), 3), dtype=np.uint8)


def other_scene_keyframe(ds, sample_token: str, n_images: int = 1) -> str:
    """The keyframe whose front camera stands in for this one's under the image ablation `other-scene`.

    A scene other than this keyframe's (scenes in name order, picked by the token's hash), and in it a
    keyframe (again by the hash) with at least n_images - 1 keyframes before it where the scene has them, so
    the history images come from the same other scene. The same token always gives the same keyframe;
    ValueError on a dataset of one scene."""
    own = ds.scene_of(sample_token)
    others = [s.name for s in ds.scenes() if s.name != own]
    if not others:
        raise ValueError("the image ablation other-scene needs a dataset of two scenes or more")
    seed = ablation_seed(sample_token)
    tokens = ds.sample_tokens(others[seed % len(others)])
    first = min(max(0, int(n_images) - 1), len(tokens) - 1)
    return tokens[first + (seed >> 32) % (len(tokens) - first)]
