"""A dataroot to plan on: known ego motion (tests/dataroots.py) plus a real JPEG per keyframe."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from .dataroots import write_motion_dataroot

# straight at 6 m/s, then a gentle left turn, so history and future differ between keyframes
SPEEDS = np.array([6.0] * 8 + [6.0, 6.5, 7.0, 7.5, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0, 8.0])
CURVS = np.array([0.0] * 10 + [0.01, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02, 0.01, 0.0, 0.0])


def road_image(seed: int, size_wh=(1600, 900)) -> np.ndarray:
    """Sky, a grey road narrowing to the horizon, lane lines and a car-coloured block ahead."""
    w, h = size_wh
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2] = (135, 180, 230)
    img[h // 2:] = (70, 110, 60)
    rows = np.arange(h // 2, h)[:, None]
    half = (rows - h // 2) / (h / 2) * (w * 0.45) + 20
    cols = np.arange(w)[None, :]
    road = np.abs(cols - w / 2) < half
    img[h // 2:][road] = (90, 90, 95)
    for offset in (-0.33, 0.33):
        line = np.abs(cols - (w / 2 + offset * half)) < 4 + (rows - h // 2) / 60
        img[h // 2:][line & road] = (240, 240, 240)
    rng = np.random.default_rng(seed)
    x0 = int(w / 2 + rng.integers(-150, 150))
    img[int(h * 0.55):int(h * 0.62), x0 - 60:x0 + 60] = (180, 30, 30)
    return img


def write_planning_dataroot(root) -> Path:
    root = Path(root)
    write_motion_dataroot(root, SPEEDS, CURVS)
    cam = root / "samples" / "CAM_FRONT"
    cam.mkdir(parents=True, exist_ok=True)
    for i in range(len(SPEEDS) + 1):
        Image.fromarray(road_image(i)).save(cam / f"{i:03d}.jpg", quality=85)
    return root


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    """The planning dataroot, opened once per test module."""
    from openemma.data import open_dataset
    return open_dataset(write_planning_dataroot(tmp_path_factory.mktemp("planning")))


def at_keyframe(ds, i: int):
    """(Frame, EgoMotion) of keyframe i of the planning scene."""
    token = ds.sample_tokens("scene-test")[i]
    return ds.frame(token), ds.ego_motion(token)
