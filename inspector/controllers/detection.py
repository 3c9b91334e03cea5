"""The detector's boxes for the keyframe on screen, at most one job per tab in the shared pool.

Scrubbing through keyframes replaces the wanted keyframe instead of queueing one job (holding a
whole keyframe) per step, so memory stays flat and the boxes that arrive are the ones on screen; and
a job starts only once the keyframe has stayed on screen SETTLE_S, so that a user stepping quickly
(an arrow key held) has the CPU for drawing instead of the detector's work on keyframes already left.
"""
from __future__ import annotations

import logging
import threading
import time

from ..messages import describe_failure
from ..tab_model import TabModel
from .services import TabServices

log = logging.getLogger(__name__)

SETTLE_S = 0.15


class LatestDetection:
    def __init__(self, model: TabModel, services: TabServices):
        self.model, self.services = model, services
        self._lock = threading.Lock()
        self.wanted = None  # the FrameView whose boxes are wanted next
        self.wanted_at = 0.0  # when it was asked for (time.monotonic)
        self.busy = False  # this tab has a job in the pool

    def request(self, view) -> None:
        if not (self.model.state.layers.detections and self.services.app.detector.available):
            return
        with self._lock:
            self.wanted, self.wanted_at = view, time.monotonic()
            if self.busy:
                return
            self.busy = True
        self.services.app.detection_pool.submit(self._work)

    def _work(self) -> None:
        services = self.services
        while True:
            while (wait := self.wanted_at + SETTLE_S - time.monotonic()) > 0:
                time.sleep(wait)
            with self._lock:
                if time.monotonic() < self.wanted_at + SETTLE_S:  # asked again meanwhile: settle again
                    continue
                view, self.wanted = self.wanted, None
                if view is None or services.is_closed():
                    self.busy = False
                    return
            try:
                found = services.app.detector.get(view.frame)
            except Exception as exc:  # noqa: BLE001 - no boxes for this frame; the rest stays
                log.exception("detection failed")
                services.notify("Detector failed", describe_failure(exc), True)
                continue
            if not services.is_closed():
                self.model.set_detected(view, found)  # kept only if the keyframe is still on screen
