"""Keyframes prepared for display, cached and prefetched so that scrubbing stays fast.

A `FrameView` holds what every client draws for one keyframe: the Frame, its ego motion, the
image downscaled once for the browser (with matching intrinsics), and LiDAR colours per mode.
The cache is shared by all browser sessions; a FrameView is never mutated after it is built.
"""
from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import cached_property

import cv2
import matplotlib
import numpy as np
from cachetools import LRUCache

from openemma.data import Dataset, EgoMotion, Frame
from openemma.render.drawing import scale_intrinsics

IMAGE_WIDTH_PX = 1280  # the image panel and overlays; K is scaled to match
COLOR_MODES = ("height", "intensity", "distance")


def _lut(name: str) -> np.ndarray:
    return (matplotlib.colormaps[name](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)


_TURBO = _lut("turbo")


def colorize(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(N,) values -> (N, 3) uint8 turbo colours, clipped to [lo, hi]."""
    idx = np.clip((values - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
    return _TURBO[idx]


@dataclass(eq=False)
class FrameView:
    frame: Frame
    motion: EgoMotion
    image_rgb: np.ndarray  # downscaled to IMAGE_WIDTH_PX wide
    K_image: np.ndarray  # intrinsics of `image_rgb`
    error: str | None = None  # why the image or LiDAR could not be read (the frame still shows)
    _colors: dict = field(default_factory=dict)

    @cached_property
    def points_xyz(self) -> np.ndarray:
        try:
            return np.ascontiguousarray(self.frame.points_ego[:, :3])
        except Exception:  # noqa: BLE001 - a damaged sweep leaves the rest of the frame usable
            return np.zeros((0, 3), np.float32)

    def point_colors(self, mode: str) -> np.ndarray:
        """LiDAR colours for a mode of COLOR_MODES (computed once per frame and mode)."""
        if mode not in self._colors:
            pts = self.points_xyz
            if mode == "height":
                c = colorize(pts[:, 2], -2.0, 4.0)
            elif mode == "intensity":
                c = colorize(np.sqrt(self.frame.points_ego[:, 3]) if len(pts) else pts[:, 0], 0.0, 16.0)
            elif mode == "distance":
                c = colorize(np.hypot(pts[:, 0], pts[:, 1]), 0.0, 60.0)
            else:
                raise ValueError(f"unknown colour mode {mode!r}; choose one of {COLOR_MODES}")
            self._colors[mode] = c
        return self._colors[mode]


def build_view(ds: Dataset, token: str, n_sweeps: int = 1) -> FrameView:
    """Load a keyframe and prepare its display arrays; a damaged file becomes `error`, not an exception."""
    frame = ds.frame(token, n_sweeps=n_sweeps)
    motion = ds.ego_motion(token)
    w, h = frame.image_size_wh
    scale = IMAGE_WIDTH_PX / w
    size = (IMAGE_WIDTH_PX, int(round(h * scale)))
    errors = []
    try:
        image = cv2.resize(frame.image_rgb, size, interpolation=cv2.INTER_AREA)
    except Exception as exc:  # noqa: BLE001
        errors.append(str(exc))
        image = np.full((size[1], size[0], 3), 40, np.uint8)
    view = FrameView(frame, motion, image, scale_intrinsics(frame.K, scale))
    try:
        frame.points_ego
    except Exception as exc:  # noqa: BLE001
        errors.append(str(exc))
    view.error = "; ".join(errors) or None
    view.point_colors("height")
    return view


class FrameCache:
    """LRU of FrameViews shared by all sessions, with background prefetch of neighbours."""

    def __init__(self, ds: Dataset, capacity: int = 24, n_sweeps: int = 1):
        self.ds, self.n_sweeps = ds, n_sweeps
        self._views: LRUCache[str, FrameView] = LRUCache(maxsize=capacity)
        self._pending: dict[str, Future] = {}
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="prefetch")

    def get(self, token: str) -> FrameView:
        with self._lock:
            view = self._views.get(token)  # a hit counts as a use
            if view is not None:
                return view
            pending = self._pending.get(token)
        if pending is not None:
            return pending.result()
        view = build_view(self.ds, token, self.n_sweeps)
        self._store(token, view)
        return view

    def prefetch(self, tokens: list[str]) -> None:
        for token in tokens:
            with self._lock:
                if token in self._views or token in self._pending:
                    continue
                self._pending[token] = self._pool.submit(self._build_and_store, token)

    def _build_and_store(self, token: str) -> FrameView:
        try:
            view = build_view(self.ds, token, self.n_sweeps)
            self._store(token, view)
            return view
        finally:
            with self._lock:
                self._pending.pop(token, None)

    def _store(self, token: str, view: FrameView) -> None:
        with self._lock:
            self._views[token] = view  # evicts the least recently used beyond capacity
