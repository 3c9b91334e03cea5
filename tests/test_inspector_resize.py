"""The layout follows the window (issue 25 item 3): the camera column's sizing decisions as pure functions,
and a page loaded at 1920x1080 and resized to 1280x800 in Chromium."""
from __future__ import annotations

import pytest

from inspector.camera_column import (
    CAMERA_PANEL_MAX_PX,
    GUTTER_PX,
    ColumnFit,
    camera_panel_px,
    fit_column,
    window_px,
)
from inspector.layers import CAMERA_FOV_RAD, LABEL_CANVAS_H_PX
from inspector.panels.image_panel import trajectories_html
from inspector.panels.layers_panel import boxes_legend
from openemma.render.drawing import DETECTION_RGB

from .browser import open_folder, open_page, serve_inspector, wait_until

PANELS_PX = GUTTER_PX + 24 * 16  # the splitter and the control panel beside the canvas


def canvas_beside(window_w_px: int, column_px: int) -> int:
    return window_w_px - column_px - PANELS_PX


def settle(fit: ColumnFit, window_w: int, window_h: int, loading: bool = False, steps: int = 4) -> ColumnFit:
    """The canvas messages a page sends as the column takes each width set (one per width)."""
    for _ in range(steps):
        fit = fit_column(fit, canvas_beside(window_w, fit.width_px), window_h, loading)
    return fit


def test_loading_converges_after_messages_that_carry_the_whole_window():
    fit = fit_column(ColumnFit(), 1920, 1080, loading=True)  # sent before the column was on screen
    assert fit.width_px == CAMERA_PANEL_MAX_PX and not fit.following  # the widest: not yet confirmed
    fit = settle(fit, 1920, 1080, loading=True)
    assert fit.width_px == CAMERA_PANEL_MAX_PX and not fit.following
    fit = settle(ColumnFit(), 1280, 800, loading=True)
    assert abs(fit.width_px - camera_panel_px(1280)) < 8 and fit.following  # narrower: confirmed at once


def test_a_window_resized_after_loading_is_followed_both_ways():
    fit = settle(fit_column(ColumnFit(), 1920, 1080, loading=True), 1920, 1080, loading=False)
    assert fit.following and fit.width_px == CAMERA_PANEL_MAX_PX
    # 1920x1080 -> 1280x800: the canvas is left 188 px; the column shrinks so that 3D keeps a third
    fit = settle(fit, 1280, 800)
    assert fit.following and abs(fit.width_px - camera_panel_px(1280)) < 8
    assert canvas_beside(1280, fit.width_px) >= 1280 / 3
    fit = settle(fit, 1920, 1080)  # and back
    assert fit.following and fit.width_px == CAMERA_PANEL_MAX_PX


def test_a_users_drag_of_the_column_wins():
    fit = settle(ColumnFit(), 1280, 800, loading=True)
    w0, h0 = fit.canvas_px
    dragged = fit_column(fit, w0 - 150, h0, loading=False)  # the column dragged 150 px wider
    assert dragged.user_sized and dragged.width_px == fit.width_px  # nothing set against the drag
    assert settle(dragged, 1920, 1080) == dragged  # the user's width stays, even through a resize


def test_camera_moves_and_height_only_changes_change_nothing():
    fit = settle(ColumnFit(), 1280, 800, loading=True)
    w0, h0 = fit.canvas_px
    assert fit_column(fit, w0, h0, loading=False) == fit
    taller = fit_column(fit, w0 + 3, h0 + 200, loading=False)  # the window taller, a scrollbar's width
    assert taller.width_px == fit.width_px and taller.following and not taller.user_sized


def test_window_px_is_the_canvas_and_the_panels_beside_it():
    assert window_px(canvas_beside(1280, 435), 435) == 1280


def test_compared_runs_are_named_whole_in_the_image_legend():
    name = "qwen2-vl-7b · openemma · prompts 3f9a21 · temperature 0.2 · detections yolo"
    html = trajectories_html([(None, (235, 60, 200), "B", name)])
    assert "B</span> " + name in html and "…" not in html
    assert "(no run here)" in html


def test_the_image_legend_lists_the_2d_detection_rectangles():
    image, layers = boxes_legend(image=True), boxes_legend()
    assert "2D detection" in image and "2D detection" not in layers  # the 3D view draws none
    assert f"1px solid rgb{DETECTION_RGB}" in image  # thin and solid in the detections' cyan, as drawn


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"))


CANVAS_JS = "Math.max(...[...document.querySelectorAll('canvas')].map(c => c.getBoundingClientRect().width))"
# whether the Overlays folder's last checkbox lies inside its panel's visible (scrolled) area
OVERLAYS_SHOWN_JS = """() => {
  const label = [...document.querySelectorAll('label')].find(l => l.textContent.trim() === 'Map');
  let box = label; while (box && getComputedStyle(box).overflowY !== 'auto' && getComputedStyle(box).overflowY !== 'scroll') box = box.parentElement;
  const r = label.getBoundingClientRect(), p = box.getBoundingClientRect();
  return r.height > 0 && r.top >= p.top && r.bottom <= p.bottom;
}"""


def test_the_layout_follows_a_window_resized_to_a_laptops(app, browser):
    page, s = open_page(app, browser, 1920, 1080)
    try:
        wait_until(lambda: s.camera_column.width_px == CAMERA_PANEL_MAX_PX and page.evaluate(CANVAS_JS) > 700,
                   timeout_s=45, what="the full camera column beside the 3D view")
        page.set_viewport_size({"width": 1280, "height": 800})
        wait_until(lambda: page.evaluate(CANVAS_JS) >= 1280 / 3 and s.camera_column.width_px < CAMERA_PANEL_MAX_PX,
                   timeout_s=45, what="the 3D view to keep a third of the window, the column to shrink")
        wait_until(lambda: s.camera_column.following, timeout_s=30, what="the width confirmed on screen")
        # the 3D labels are thinned for this camera (inspector.layers): viser's field of view, a canvas this tall
        camera = s.client.camera
        assert camera.fov == pytest.approx(CAMERA_FOV_RAD, abs=1e-3) and camera.image_height >= LABEL_CANVAS_H_PX
        open_folder(page, "Overlays")  # opens under the image, in view, not in a strip at the panel's edge
        wait_until(lambda: page.evaluate(OVERLAYS_SHOWN_JS), timeout_s=10, what="the Overlays toggles in view")
        page.set_viewport_size({"width": 1920, "height": 1080})  # and back: followed once confirmed
        wait_until(lambda: s.camera_column.width_px == CAMERA_PANEL_MAX_PX and page.evaluate(CANVAS_JS) > 700,
                   timeout_s=45, what="the column to widen again")
    finally:
        page.close()
