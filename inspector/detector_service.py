"""The YOLO detector and 3D lifting for the inspector, loaded on first use and cached per keyframe.

Detection runs on the full-resolution CAM_FRONT image; the 3D boxes (YOLO3D-style lifting) and
their quality against the ground truth are kept per sample token, so scrubbing back is free.
ultralytics (and torch, 2 s) are imported on the first detection, not at start, so the first keyframe
is on the page sooner. Importing ultralytics calls cv2.setNumThreads(0), which crashes the process
(SIGFPE) if another thread is inside an OpenCV call at that moment, as the drawing threads of open
sessions may be: the service makes that setting itself when it is made (in the main thread, before
any session), and skips the call during the import. The demo weights run at the confidence chosen
for them (DEMO_CONF).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
from cachetools import LRUCache

from openemma.data import Box3D, Frame
from openemma.detection.detector2d import DEMO_WEIGHTS


@dataclass
class FrameDetections:
    lifted: list  # openemma.detection.LiftedBox
    quality: dict  # DetectionQuality.summary()

    @property
    def boxes(self) -> list[Box3D]:
        return [lb.box for lb in self.lifted]


class DetectionService:
    def __init__(self, weights: Path | None = None, capacity: int = 64):
        self.weights = Path(weights) if weights else (DEMO_WEIGHTS if DEMO_WEIGHTS.is_file() else None)
        self._detector = None  # openemma.detection.Detector2D, made on first use
        self._lock = threading.Lock()
        self._cache: LRUCache[str, FrameDetections] = LRUCache(maxsize=capacity)
        if self.weights is not None:
            cv2.setNumThreads(0)  # what importing ultralytics sets: now, while no other thread draws

    @property
    def available(self) -> bool:
        return self.weights is not None

    @property
    def is_demo(self) -> bool:
        """The weights are the synthetic-only demo ones (few matches are to be expected on real images)."""
        return self.weights is not None and self.weights.resolve() == DEMO_WEIGHTS.resolve()

    @property
    def note(self) -> str:
        if self.weights is None:
            return ("No detector weights: start with --detector-weights PATH (e.g. OpenEMMA's yolo11n "
                    "fine-tuned on nuImages) to see detected boxes.")
        if self.is_demo:
            return "Detected boxes: YOLO11n demo weights trained on synthetic frames only (openemma/assets/detector)."
        return f"Detected boxes: YOLO weights {self.weights.name}."

    def get(self, frame: Frame) -> FrameDetections | None:
        """Detections of a keyframe (None without weights); raises what the detector raises."""
        if self.weights is None:
            return None
        token = frame.sample_token
        with self._lock:
            if token in self._cache:
                return self._cache[token]  # a hit counts as a use
            if self._detector is None:
                _import_ultralytics_beside_drawing()
                from openemma.detection import load_detector
                self._detector = load_detector(self.weights)
            from openemma.detection import detect_frame
            lifted, quality = detect_frame(self._detector, frame)
            result = FrameDetections(lifted, quality.summary())
            self._cache[token] = result  # evicts the least recently used beyond capacity
            return result


def _import_ultralytics_beside_drawing() -> None:
    """Import ultralytics (offline) while other threads may be in OpenCV: its cv2.setNumThreads(0) is
    skipped, the service having made that setting at start."""
    from openemma.detection.detector2d import ultralytics_offline
    set_threads = cv2.setNumThreads
    cv2.setNumThreads = lambda n: None
    try:
        ultralytics_offline()
    finally:
        cv2.setNumThreads = set_threads
