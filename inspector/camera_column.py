"""Sizing the docked camera column to the browser window.

viser sizes docked panels in pixels and never reports the window's width, but every camera message
carries the 3D canvas size, and the canvas is what the docked panels leave of the window. So the
window width is the canvas plus the panels, and the camera column takes a share of it that leaves
the 3D view at least `MIN_3D_SHARE` of the window (at 1280 px: 430 px for 3D instead of 190).
Messages sent before the column is mounted overestimate the window, which only keeps the widest
column, so the width converges once the column is on screen. Adapting stops once a canvas message
confirms the width set (or `SETTLE_S` after the page opens): after that a user's own drag of the
column wins, as it should. Only a width that holds for QUIET_S counts: panel widths animate, and
the messages sent meanwhile carry passing canvas widths.
"""
from __future__ import annotations

import threading
import time

import viser

CONTROL_PANEL_PX = 24 * 16  # viser's "large" control_width: 24 em at 16 px
GUTTER_PX = 8  # the splitter between the camera column and the 3D view
CAMERA_PANEL_MAX_PX = 700
CAMERA_PANEL_MIN_PX = 340
MIN_3D_SHARE = 0.36
SETTLE_S = 60.0  # adapt at most this long after the page opens
QUIET_S = 0.4  # act on a canvas width once no newer one has come for this long


def camera_panel_px(window_px: float) -> int:
    """Width of the camera column for a window `window_px` wide (CSS pixels)."""
    free = window_px - CONTROL_PANEL_PX - MIN_3D_SHARE * window_px
    return int(max(CAMERA_PANEL_MIN_PX, min(CAMERA_PANEL_MAX_PX, free)))


class AdaptiveCameraColumn:
    """Keeps `panel` (docked left, with the panels docked below it) sized to the window of `client` until
    the layout settles. Every panel of the column gets the width: one left at its own would take the
    column back to it when the page lays it out."""

    def __init__(self, client: viser.ClientHandle, panel: viser.PanelHandle, *below: viser.PanelHandle):
        self.panel, self._column, self.width_px = panel, (panel, *below), CAMERA_PANEL_MAX_PX
        self._opened = time.monotonic()
        self._settled = False
        self._canvas_px = 0  # the canvas width of the last message: camera moves repeat it
        self._latest_px = 0  # the canvas width of the newest message, not yet acted on
        self._timer: threading.Timer | None = None
        self._lock = threading.Lock()
        self._set_width(self.width_px)
        client.camera.on_update(self._canvas_changed)

    def _set_width(self, width: int) -> None:
        for p in self._column:
            p.set_width(width)

    def _canvas_changed(self, camera: viser.CameraHandle) -> None:
        """Act on the canvas width once messages pause for QUIET_S: while a panel's width animates, or
        the page still lays out, messages carry passing widths that would mislead the estimate."""
        with self._lock:
            if self._settled or time.monotonic() - self._opened > SETTLE_S or camera.image_width <= 0:
                return
            self._latest_px = camera.image_width
            if self._timer is not None:
                self._timer.cancel()
            self._timer = threading.Timer(QUIET_S, self._adapt)
            self._timer.daemon = True
            self._timer.start()

    def _adapt(self) -> None:
        with self._lock:
            canvas_px, self._timer = self._latest_px, None
            if self._settled or canvas_px == self._canvas_px:
                return
            self._canvas_px = canvas_px
            width = camera_panel_px(canvas_px + self.width_px + GUTTER_PX + CONTROL_PANEL_PX)
            if abs(width - self.width_px) < 8:
                self._settled = self.width_px != CAMERA_PANEL_MAX_PX  # our own change, now on screen
                return
            self.width_px = width
            self._set_width(width)
