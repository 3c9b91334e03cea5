"""The detector's boxes for the keyframe on screen, at most one job per tab in the shared pool.

Scrubbing through keyframes replaces the wanted keyframe instead of queueing one job (holding a
whole keyframe) per step, so memory stays flat and the boxes that arrive are the ones on screen.
"""
from __future__ import annotations

import threading

from ..messages import describe_failure


class LatestDetection:
    def __init__(self, session):
        self.s = session
        self._lock = threading.Lock()
        self.wanted = None  # the FrameView whose boxes are wanted next
        self.busy = False  # this tab has a job in the pool

    def request(self, view) -> None:
        s = self.s
        if not (s.settings.detections and s.app.detector.available):
            return
        with self._lock:
            self.wanted = view
            if self.busy:
                return
            self.busy = True
        s.app.detection_pool.submit(self._work)

    def _work(self) -> None:
        s = self.s
        while True:
            with self._lock:
                view, self.wanted = self.wanted, None
                if view is None or s.closed:
                    self.busy = False
                    return
            try:
                found = s.app.detector.get(view.frame)
            except Exception as exc:  # noqa: BLE001 - no boxes for this frame; the rest stays
                s.notify("Detector failed", describe_failure(exc), True)
                continue
            if s.view is view and not s.closed:
                s.detected = found
                s.redraw()
