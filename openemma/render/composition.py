"""One keyframe as a paper figure or video frame: front camera with corridors and boxes, a
bird's-eye panel, and a strip with the intent, an excerpt of the reasoning and the L2s.

Drawn from a Frame, its EgoMotion and an optional results record, with no browser. Text uses
matplotlib's bundled DejaVu Sans through PIL, so figures look the same on every machine.
"""
from __future__ import annotations

import textwrap
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from matplotlib import font_manager
from PIL import Image, ImageDraw, ImageFont

from openemma.evaluation.records import RunRecord
from openemma.metrics import finite, format_m
from openemma.render.bev import BevWindow, render_bev
from openemma.render.drawing import COMPARE_RGB, GT_RGB, PAST_RGB, PRED_RGB, draw_front_overlays, scale_intrinsics

BACKGROUND = (16, 18, 22)
TEXT = (235, 235, 235)
MUTED = (160, 165, 175)


@dataclass(frozen=True)
class Layout:
    """Output size and the share of the height given to the text strip."""
    width_px: int = 1920
    height_px: int = 1080
    strip_frac: float = 0.30
    bev: bool = True
    gt_boxes: bool = False  # all annotated boxes on the image (busy on real data)
    bev_range_m: float = 52.0


@lru_cache(maxsize=8)
def font(size: int, bold: bool = False) -> ImageFont.FreeTypeFont:
    return ImageFont.truetype(font_manager.findfont(f"DejaVu Sans{':bold' if bold else ''}"), size)


def _fit(image: np.ndarray, width: int, height: int) -> tuple[np.ndarray, float]:
    scale = min(width / image.shape[1], height / image.shape[0])
    size = (max(1, int(image.shape[1] * scale)), max(1, int(image.shape[0] * scale)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA), scale


def _excerpt(record: RunRecord | None, max_chars: int) -> str:
    """The start of the reasoning: the scene and critical objects (stage 1) or stage 2's own words."""
    if not record:
        return "No stored run for this keyframe."
    parts = []
    for key, label in (("critical_objects", "Critical objects"), ("scene_description", "Scene"),
                       ("trajectory", "Reasoning")):
        text = record.stages[key].output.strip() if key in record.stages else ""
        if key == "trajectory":
            text = text.split("Final answer")[0].strip()
        if text:
            parts.append(f"{label}: " + " ".join(text.split()))
    text = "  ".join(parts) or "(no reasoning text)"
    return text if len(text) <= max_chars else text[: max_chars - 1].rsplit(" ", 1)[0] + " …"


def l2_text(record: RunRecord | None) -> str:
    """The L2s of a record in one line; a horizon the prediction or the ground truth does not reach is '–'."""
    l2 = record.l2 if record is not None else {}
    if finite(l2.get("1s")) is None:
        return f"L2: – ({record.status if record is not None else 'no run'})"

    def m(key: str) -> str:
        return "–" if finite(l2.get(key)) is None else f"{format_m(l2[key])} m"

    fail = "  FAILED (>10 m at 1 s)" if l2.get("failed") else ""
    return f"L2 (ST-P3)  1 s {m('1s')}   2 s {m('2s')}   3 s {m('3s')}   avg {m('avg')}{fail}"


def compose(frame, motion, record: RunRecord | None = None, compare: RunRecord | None = None, detections=(),
            layout: Layout = Layout(), title: str | None = None) -> np.ndarray:
    """HxWx3 uint8 RGB: camera (left), bird's-eye (right), text strip (bottom)."""
    W, H = layout.width_px, layout.height_px
    canvas = np.zeros((H, W, 3), np.uint8)
    canvas[:] = BACKGROUND
    strip_h = int(H * layout.strip_frac)
    top_h = H - strip_h
    bev_w = int(top_h * 0.85) if layout.bev else 0
    cam_w = W - bev_w
    pred = np.asarray(record.trajectory_xy, float).reshape(-1, 2) if record else None
    cmp = np.asarray(compare.trajectory_xy, float).reshape(-1, 2) if compare else None

    try:
        image = frame.image_rgb
    except Exception:  # noqa: BLE001 - a damaged image still gives a frame with the rest
        w0, h0 = frame.image_size_wh
        image = np.full((h0, w0, 3), 40, np.uint8)
    small, scale = _fit(image, cam_w, top_h)
    small = np.ascontiguousarray(small)
    draw_front_overlays(small, scale_intrinsics(frame.K, scale), frame.T_cam_ego, gt_future_xy=motion.future_xy,
                        pred_xy=pred, compare_xy=cmp, gt_boxes=frame.gt_boxes if layout.gt_boxes else (),
                        detections=detections)
    y0 = (top_h - small.shape[0]) // 2
    canvas[y0:y0 + small.shape[0], :small.shape[1]] = small

    if layout.bev:
        try:
            points = frame.points_ego
        except Exception:  # noqa: BLE001
            points = None
        bev = render_bev(points, frame.gt_boxes, motion.past_xy, motion.future_xy, pred, cmp, detections,
                         BevWindow(x_max_m=layout.bev_range_m, half_width_m=(layout.bev_range_m + 12) * bev_w / top_h / 2,
                                   width_px=bev_w, height_px=top_h))
        canvas[:top_h, cam_w:] = bev

    pil = Image.fromarray(canvas)
    d = ImageDraw.Draw(pil)
    pad = int(W * 0.012)
    big, mid = max(14, H // 36), max(12, H // 48)
    y = top_h + pad // 2
    head = title or f"{frame.scene_name} · keyframe {frame.index_in_scene}"
    if record:
        head += f" · {record.backbone} · {record.method}"
    d.text((pad, y), head, font=font(big, True), fill=TEXT)
    x = W - pad
    for label, rgb in (("prediction", PRED_RGB), ("ground truth", GT_RGB), ("past", PAST_RGB)) + \
            ((("comparison", COMPARE_RGB),) if compare else ()):
        width = d.textlength(label, font=font(mid))
        x -= width
        d.text((x, y + 4), label, font=font(mid), fill=rgb)
        x -= int(mid * 1.5)
        d.rectangle([x, y + 6, x + mid - 4, y + 6 + mid - 4], fill=rgb)
        x -= pad
    y += int(big * 1.5)
    intent = ((record.intent if record is not None else None) or "").strip()
    if intent:
        d.text((pad, y), "Intent: " + " ".join(intent.split())[:160], font=font(mid, True), fill=(255, 210, 120))
        y += int(mid * 1.5)
    failed = record is not None and record.l2.get("failed")
    d.text((pad, y), l2_text(record), font=font(mid), fill=(255, 120, 120) if failed else TEXT)
    y += int(mid * 1.6)
    chars_per_line = int((W - 2 * pad) / (mid * 0.55))
    lines_left = max(1, (H - y - pad // 2) // int(mid * 1.35))
    for line in textwrap.wrap(_excerpt(record, chars_per_line * lines_left), chars_per_line)[:lines_left]:
        d.text((pad, y), line, font=font(mid), fill=MUTED)
        y += int(mid * 1.35)
    return np.asarray(pil)
