"""Sizing the docked camera column to the browser window, on load and whenever the window is resized.

viser sizes docked panels in pixels and never reports the window's width, nor a panel's width after a
user drags it, but every camera message carries the 3D canvas size, and the canvas is what the docked
panels leave of the window. So the window width is the canvas plus the panels, and the camera column
takes a share of it that leaves the 3D view at least `MIN_3D_SHARE` of the window (at 1280 px: 430 px
for 3D instead of 190).

`fit_column` decides, from one canvas size at a time (a pure function, tested without a browser):
- While the page loads it re-estimates the window on every canvas size: messages sent before the column
  is mounted overestimate the window (they carry the whole window), which only keeps the widest column,
  so the width converges once the column is on screen. A width is confirmed when a canvas message
  agrees with it; at the widest width that may be a message sent before the column was mounted, so
  there confirmation waits for a narrower width or for `SETTLE_S` after the page opens.
- Once confirmed, it follows the window: a canvas that changes both its width and its height (by
  `RESIZE_MIN_PX` or more) is a window resized, and the column is fitted again. A canvas whose width
  alone changes is a user's drag of the column (a side panel's drag leaves the canvas height alone):
  from then on the user's width wins and nothing is fitted, since the column's width is no longer
  known. A window resized in width only reads the same way and keeps the column as it is.
Only a size that holds for QUIET_S counts: panel widths animate, and the messages sent meanwhile carry
passing canvas sizes.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass, replace

import viser

from .viser_compat import MANTINE_NOTIFICATIONS

CONTROL_PANEL_PX = 24 * 16  # viser's "large" control_width: 24 em at 16 px
GUTTER_PX = 8  # the splitter between the camera column and the 3D view
CAMERA_PANEL_MAX_PX = 700
CAMERA_PANEL_MIN_PX = 340
MIN_3D_SHARE = 0.36
SETTLE_S = 60.0  # while loading, the widest width is taken as confirmed only this long after the page opens
QUIET_S = 0.4  # act on a canvas size once no newer one has come for this long
RESIZE_MIN_PX = 16  # a canvas change smaller than this (a scrollbar, rounding) is no resize
CONFIRM_PX = 8  # a fitted width this close to the one set agrees with it
COVER_MARGIN_PX, RAIL_PX = 16, 48  # a window over the main area: its margin; a minimized docked column
# viser puts toasts at the top left, right of a docked panel: over a covering window's tab bar and header.
TOASTS_AT_BOTTOM = f"<style>{MANTINE_NOTIFICATIONS}{{top:auto !important;bottom:1em !important}}</style>"


def camera_panel_px(window_px: float) -> int:
    """Width of the camera column for a window `window_px` wide (CSS pixels)."""
    free = window_px - CONTROL_PANEL_PX - MIN_3D_SHARE * window_px
    return int(max(CAMERA_PANEL_MIN_PX, min(CAMERA_PANEL_MAX_PX, free)))


def window_px(canvas_px: float, column_px: float) -> float:
    """The window width that a canvas `canvas_px` wide beside a column `column_px` wide implies."""
    return canvas_px + column_px + GUTTER_PX + CONTROL_PANEL_PX


@dataclass(frozen=True)
class ColumnFit:
    """Where the column's sizing stands: the width set, the canvas (width, height) last acted on, whether
    the width is confirmed on screen (then window resizes are followed), and whether the user sized it."""
    width_px: int = CAMERA_PANEL_MAX_PX
    canvas_px: tuple[int, int] | None = None
    following: bool = False
    user_sized: bool = False


def fit_column(fit: ColumnFit, canvas_w_px: int, canvas_h_px: int, loading: bool) -> ColumnFit:
    """The sizing after a canvas of `canvas_w_px` x `canvas_h_px` has held for QUIET_S (see the module's
    docstring); `loading`: the page opened less than SETTLE_S ago. The caller sets the column to the
    returned width where it differs from `fit.width_px`."""
    if fit.user_sized or canvas_w_px <= 0:
        return fit
    if fit.following and fit.canvas_px is not None:
        w0, h0 = fit.canvas_px
        if abs(canvas_w_px - w0) < RESIZE_MIN_PX:
            return replace(fit, canvas_px=(w0, canvas_h_px))  # a camera move, or the height alone
        if abs(canvas_h_px - h0) < RESIZE_MIN_PX:
            return replace(fit, canvas_px=(canvas_w_px, canvas_h_px), following=False, user_sized=True)
        fit = replace(fit, following=False)  # the window was resized: fit again, as while loading
        loading = False  # the column is on screen: any width it agrees with is confirmed
    elif fit.canvas_px == (canvas_w_px, canvas_h_px):
        return fit  # a camera move repeats the canvas size
    width = camera_panel_px(window_px(canvas_w_px, fit.width_px))
    if abs(width - fit.width_px) < CONFIRM_PX:
        confirmed = not loading or fit.width_px != CAMERA_PANEL_MAX_PX
        return replace(fit, canvas_px=(canvas_w_px, canvas_h_px), following=confirmed)
    return replace(fit, width_px=width, canvas_px=(canvas_w_px, canvas_h_px))


class AdaptiveCameraColumn:
    """Keeps `panel` (docked left, with the panels docked below it) sized to the window of `client`.
    Every panel of the column gets the width: one left at its own would take the column back to it when
    the page lays it out."""

    def __init__(self, client: viser.ClientHandle, panel: viser.PanelHandle, *below: viser.PanelHandle):
        self.panel, self._column = panel, (panel, *below)
        self._fit = ColumnFit()
        self._opened = time.monotonic()
        self._latest_px = (0, 0)  # the canvas size of the newest message, not yet acted on
        self._timer: threading.Timer | None = None
        self._lock = threading.Lock()
        self._covered_by: set[int] = set()  # ids of the windows over the main area (the column folded)
        self._camera, self._gui = client.camera, client.gui
        self._toasts_below: viser.GuiHtmlHandle | None = None  # made on the first cover
        self._set_width(self._fit.width_px)
        client.camera.on_update(self._canvas_changed)

    def cover(self, window: viser.PanelHandle) -> None:
        """Float `window` over the camera column and the 3D view (a float cannot cover docked panels, so the
        column folds to its rail meanwhile; the control panel on the right stays)."""
        cam = self._camera
        full_px = cam.image_width + self.width_px + CONTROL_PANEL_PX
        with self._lock:
            self._covered_by.add(id(window))
            if self._toasts_below is None:
                self._toasts_below = self._gui.add_html("")
        self._toasts_below.content = TOASTS_AT_BOTTOM
        self.panel.minimize()
        window.float(x=COVER_MARGIN_PX, y=COVER_MARGIN_PX,
                     width=max(480, full_px - CONTROL_PANEL_PX - RAIL_PX - 2 * COVER_MARGIN_PX),
                     height=max(400, cam.image_height - 2 * COVER_MARGIN_PX))

    def uncover(self, window: viser.PanelHandle) -> None:
        """`window` is closed: the column comes back once no window covers it."""
        with self._lock:
            self._covered_by.discard(id(window))
            back = not self._covered_by
        if back:
            self._toasts_below.content = ""
            self.panel.expand()

    @property
    def width_px(self) -> int:
        """The width the column was last set to (CSS px)."""
        return self._fit.width_px

    @property
    def following(self) -> bool:
        """Whether the width is confirmed on screen, so that a window resize fits the column again."""
        return self._fit.following

    @property
    def user_sized(self) -> bool:
        """Whether the user dragged the column (then their width stays)."""
        return self._fit.user_sized

    def _set_width(self, width: int) -> None:
        for p in self._column:
            p.set_width(width)

    def _canvas_changed(self, camera: viser.CameraHandle) -> None:
        """Act on the canvas size once messages pause for QUIET_S: while a panel's width animates, or
        the page still lays out, messages carry passing sizes that would mislead the estimate."""
        with self._lock:
            if self._fit.user_sized or camera.image_width <= 0 or self._covered_by:
                return  # a folded column is no drag of the user's: its canvas sizes are not the layout's
            self._latest_px = (camera.image_width, camera.image_height)
            if self._timer is not None:
                self._timer.cancel()
            self._timer = threading.Timer(QUIET_S, self._adapt)
            self._timer.daemon = True
            self._timer.start()

    def _adapt(self) -> None:
        with self._lock:
            self._timer = None
            before = self._fit
            self._fit = fit_column(before, *self._latest_px, loading=time.monotonic() - self._opened < SETTLE_S)
            if self._fit.width_px != before.width_px:
                self._set_width(self._fit.width_px)
