"""One keyframe as a paper figure or video frame: front camera with corridors and boxes, a
bird's-eye panel with the map when there is one, and a strip with the intent, the L2s, collision and
off-road in words, PDMS, EPDMS and the PDM terms the run failed, and an excerpt of the reasoning. The failed
terms are also drawn where they happen, on the image and the bird's-eye panel (`render.violations`). With
`Layout.grounding`, the record's grounding marks too: the boxes its reasoning names outlined with their
mention numbers, the boxes it should have named dashed, and in the strip the matched mentions numbered and
the hallucinated ones struck and followed by "[not in view]".

Drawn from a Frame, its EgoMotion and an optional results record, with no browser. Text uses
matplotlib's bundled DejaVu Sans through PIL, so figures look the same on every machine. Everything
drawn (text, lines, dots) is sized for a 1080-row frame and scaled with the output's height, so a 4K
figure looks like the 1080p one, only sharper. The camera fills the top panel edge to edge (the
bird's-eye panel takes the width left over) and the strip is as tall as its text.
"""
from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from matplotlib import font_manager
from PIL import Image, ImageDraw, ImageFont

from openemma.evaluation.grounding import grounding_of
from openemma.evaluation.records import RunRecord
from openemma.evaluation.summary import sample_score
from openemma.metrics import ALL_CONVENTIONS, CONVENTIONS, finite, format_m
from openemma.evaluation.grounding import MentionMark
from openemma.render.bev import BevWindow, render_bev
from openemma.render.drawing import (
    COMPARE_RGB,
    GT_RGB,
    MATCHED_RGB,
    MISSED_RGB,
    PAST_RGB,
    PRED_RGB,
    draw_front_overlays,
    record_box_marks,
    scale_intrinsics,
    shown_boxes,
)
from openemma.render.violations import draw_violations_front, pdm_line, violations

BACKGROUND = (16, 18, 22)
TEXT = (235, 235, 235)
MUTED = (160, 165, 175)


REFERENCE_HEIGHT_PX = 1080  # the output height that overlays and text are designed at
BEV_WIDTH_RANGE = (0.45, 0.85)  # the bird's-eye panel's width, as shares of the top panel's height


@dataclass(frozen=True)
class Layout:
    """Output size and the largest share of the height the text strip may take."""
    width_px: int = 1920
    height_px: int = 1080
    strip_frac: float = 0.30
    bev: bool = True
    gt_boxes: bool = False  # all annotated boxes on the image (busy on real data)
    bev_range_m: float = 52.0
    min_visibility_pct: int = 40  # ground-truth boxes less visible stay off, as in the inspector
    map_on_image: bool = False  # the map projected onto the camera image too (it is always on the bird's-eye)
    grounding: bool = False  # the reasoning's marks: named boxes numbered, missed ones dashed, the text marked


@lru_cache(maxsize=8)
def font(size: int, bold: bool = False) -> ImageFont.FreeTypeFont:
    return ImageFont.truetype(font_manager.findfont(f"DejaVu Sans{':bold' if bold else ''}"), size)


def _cover(image: np.ndarray, K: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """The image scaled to fill width x height, the overflow cut evenly from both sides, and its K."""
    scale = max(width / image.shape[1], height / image.shape[0])
    size = (max(width, round(image.shape[1] * scale)), max(height, round(image.shape[0] * scale)))
    resized = cv2.resize(image, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    x0, y0 = (size[0] - width) // 2, (size[1] - height) // 2
    K_crop = scale_intrinsics(K, size[0] / image.shape[1], size[1] / image.shape[0])
    K_crop[0, 2] -= x0
    K_crop[1, 2] -= y0
    return np.ascontiguousarray(resized[y0:y0 + height, x0:x0 + width]), K_crop


NOT_IN_VIEW = "[not in view]"  # follows a hallucinated mention in the strip


def _marked_pieces(text: str, marks: Sequence[MentionMark]) -> list[tuple[str, str | None]]:
    """A stage text as (text, style) pieces: each mark's words styled by its status, a matched one followed
    by its number ("[1]", style "number"), a hallucinated one by NOT_IN_VIEW."""
    pieces, pos = [], 0
    for mk in marks:
        pieces.append((text[pos:mk.start], None))
        pieces.append((text[mk.start:mk.end], mk.status))
        if mk.number is not None:
            pieces.append((f"[{mk.number}]", "number"))
        elif mk.status == "hallucinated":
            pieces.append((" " + NOT_IN_VIEW, "not in view"))
        pos = mk.end
    pieces.append((text[pos:], None))
    return pieces


def _squeeze(pieces: list[tuple[str, str | None]]) -> list[tuple[str, str | None]]:
    """Whitespace runs made one space across pieces, none at either end, empty pieces dropped."""
    out: list[tuple[str, str | None]] = []
    for text, style in pieces:
        text = re.sub(r"\s+", " ", text)
        if (not out or out[-1][0].endswith(" ")) and text.startswith(" "):
            text = text[1:]
        if text:
            out.append((text, style))
    if out and out[-1][0].endswith(" "):
        out[-1] = (out[-1][0].rstrip(), out[-1][1])
    return [p for p in out if p[0]]


def _excerpt_pieces(record: RunRecord | None, marks: Mapping[str, Sequence[MentionMark]] | None = None
                    ) -> list[tuple[str, str | None]]:
    """The reasoning as (text, style) pieces: the scene, then the critical objects (stage 1), then stage 2's
    own words, each stage's mentions styled by `marks` (`grounding.mention_marks`); a stage that says what an
    earlier one said (the kinematic baseline's) is left out."""
    if not record:
        return [("No stored run for this keyframe.", None)]
    out, seen = [], set()
    for key, label in (("scene_description", "Scene"), ("critical_objects", "Critical objects"),
                       ("trajectory", "Reasoning")):
        text = record.stages[key].output if key in record.stages else ""
        if key == "trajectory":
            text = text.split("Final answer")[0]
        plain = " ".join(text.split())
        if plain and plain not in seen:
            seen.add(plain)
            out += [("  ", None)] * bool(out) + _squeeze([(f"{label}: ", None),
                                                          *_marked_pieces(text, (marks or {}).get(key, ()))])
    return out or [("(no reasoning text)", None)]


def _excerpt(record: RunRecord | None, max_chars: int) -> str:
    """The reasoning as plain text (`_excerpt_pieces` without marks), cut at a word to `max_chars`."""
    text = "".join(t for t, _ in _excerpt_pieces(record))
    return text if len(text) <= max_chars else text[: max_chars - 1].rsplit(" ", 1)[0] + " …"


CONVENTION_NAMES = {"stp3": "ST-P3", "uniad": "UniAD", "lightemma": "LightEMMA",
                    "openemma-reference": "OpenEMMA code"}  # as captions and tables name them


def record_scores(record: RunRecord, convention: str | None = None) -> dict:
    """A record's scores in `convention` (default: its method's own, `record.convention`): stp3 and uniad
    as stored from its trajectory (as Table 1 scores them), the others as stored or from its pairs
    (`sample_score`); {} for a name that is no convention."""
    conv = record.convention if convention is None else convention
    if conv in CONVENTIONS and record.l2_in(conv):
        return record.l2_in(conv)
    return sample_score(record, conv) if conv in ALL_CONVENTIONS else {}


def l2_text(record: RunRecord | None) -> str:
    """The L2s of a record in its method's convention, in one line; a horizon the prediction or the ground
    truth does not reach is '–'."""
    l2 = record_scores(record) if record is not None else {}
    if finite(l2.get("1s")) is None:
        return f"L2: – ({record.status if record is not None else 'no run'})"

    def m(key: str) -> str:
        return "–" if finite(l2.get(key)) is None else f"{format_m(l2[key])} m"

    fail = "  FAILED (>10 m at 1 s)" if l2.get("failed") else ""
    name = CONVENTION_NAMES.get(record.convention, record.convention)
    return f"L2 ({name})  1 s {m('1s')}   2 s {m('2s')}   3 s {m('3s')}   avg {m('avg')}{fail}"


def _when(fields: dict, prefix: str) -> str:
    """'at 1.5 s (step 3)' of a safety field's first unsafe step, 'none within 5.0 s', or '– (no future to
    check)' where it has no step (a keyframe at a scene's end)."""
    step = fields.get(f"{prefix}first_step")
    n_steps = len(fields.get(f"{prefix}steps") or ())
    if step is None:
        return f"none within {n_steps * 0.5:.1f} s" if n_steps else "– (no future to check)"
    t_s = fields.get(f"{prefix}first_t_s")
    return f"at {t_s if t_s is not None else step * 0.5:.1f} s (step {step})"


def safety_text(record: RunRecord | None, object_distance_m: float | None = None) -> str:
    """Collision and off-road of a record in words, the plan's then the ground truth's; '–' where not
    checked. `object_distance_m`: how far from the ego now the object hit is at that step."""
    if record is None:
        return "Collision: –. Off-road: –."
    col, off = record.collision or {}, record.off_road or {}
    if col:
        what = _when(col, "")
        if col.get("first_step") is not None:
            what += f" with {col.get('object_category') or 'an object'}"
            if object_distance_m is not None:
                what += f", {object_distance_m:.1f} m from the ego now"
        collision = f"Collision: {what}; ground truth {_when(col, 'gt_')}."
    else:
        collision = "Collision: – (not checked)."
    off_road = f"Off-road: {_when(off, '')}; ground truth {_when(off, 'gt_')}." if off else "Off-road: – (no map)."
    if col and not _has_steps(col):
        collision = "Collision: – (this keyframe has no future keyframe to check against)."
    if off and not _has_steps(off):
        off_road = "Off-road: – (no future keyframe to check)."
    return f"{collision} {off_road}"


def _has_steps(fields: dict) -> bool:
    """Whether a safety field checked any step, of the plan or of the ground truth."""
    return bool(fields.get("steps") or fields.get("gt_steps"))


def compose(frame, motion, record: RunRecord | None = None, compare: RunRecord | None = None, detections=(),
            layout: Layout = Layout(), title: str | None = None, frame_map=None) -> np.ndarray:
    """HxWx3 uint8 RGB: camera (left), bird's-eye (right), text strip (bottom); `frame_map` (a
    `data.maps.FrameMap` of the frame) under the bird's-eye panel."""
    W, H = layout.width_px, layout.height_px
    ui = H / REFERENCE_HEIGHT_PX
    canvas = np.zeros((H, W, 3), np.uint8)
    canvas[:] = BACKGROUND
    pred = np.asarray(record.trajectory_xy, float).reshape(-1, 2) if record else None
    cmp = np.asarray(compare.trajectory_xy, float).reshape(-1, 2) if compare else None
    marks = violations(record.pdm) if record else []
    mentions, boxes_marked = record_box_marks(record, frame.gt_boxes) if layout.grounding else ({}, None)

    head = title or f"{frame.scene_name} · keyframe {frame.index_in_scene}"
    if record:
        head += f" · {record.backbone} · {record.method}"
    strip = _strip(head, record, compare, W, int(H * layout.strip_frac), ui, mentions if layout.grounding else None)
    top_h = H - strip.shape[0]
    canvas[top_h:] = strip

    try:
        image = frame.image_rgb
    except Exception:  # noqa: BLE001 - a damaged image still gives a frame with the rest
        w0, h0 = frame.image_size_wh
        image = np.full((h0, w0, 3), 40, np.uint8)
    lo, hi = BEV_WIDTH_RANGE
    bev_w = int(np.clip(W - top_h * image.shape[1] / image.shape[0], lo * top_h, hi * top_h)) if layout.bev else 0
    cam_w = W - bev_w
    # overlays are drawn at the size this panel has in a 1080-row frame, then scaled with the frame
    ref_w, ref_h = max(1, round(cam_w / ui)), max(1, round(top_h / ui))
    cam, K_cam = _cover(image, frame.K, ref_w, ref_h)
    draw_front_overlays(cam, K_cam, frame.T_cam_ego, gt_future_xy=motion.future_xy,
                        pred_xy=pred, compare_xy=cmp, gt_boxes=frame.gt_boxes if layout.gt_boxes else (),
                        detections=detections, min_visibility_pct=layout.min_visibility_pct,
                        frame_map=frame_map if layout.map_on_image else None, box_marks=boxes_marked)
    draw_violations_front(cam, K_cam, frame.T_cam_ego, marks, frame.gt_boxes)
    canvas[:top_h, :cam_w] = cv2.resize(cam, (cam_w, top_h), interpolation=cv2.INTER_AREA if ui < 1 else
                                        cv2.INTER_CUBIC)

    if layout.bev:
        try:
            points = frame.points_ego
        except Exception:  # noqa: BLE001
            points = None
        bev = render_bev(points, shown_boxes(frame.gt_boxes, layout.min_visibility_pct), motion.past_xy,
                         motion.future_xy, pred, cmp, detections,
                         BevWindow(x_max_m=layout.bev_range_m, half_width_m=(layout.bev_range_m + 12) * bev_w / top_h / 2,
                                   width_px=bev_w, height_px=top_h, mark_scale=ui), frame_map=frame_map,
                         violations=marks, box_marks=boxes_marked)
        canvas[:top_h, cam_w:] = bev
    return canvas


def chars_per_line_of(width_px: int, pad_px: int, font_px: int) -> int:
    """About how many characters of DejaVu Sans at `font_px` fit on a line of the strip."""
    return int((width_px - 2 * pad_px) / (font_px * 0.55))


STYLE_RGB = {None: MUTED, "unverifiable": MUTED, "matched": MATCHED_RGB, "number": MATCHED_RGB,
             "hallucinated": (255, 110, 110), "not in view": (255, 110, 110)}
STRUCK_STYLES = ("hallucinated",)


def grounding_text(record: RunRecord | None) -> str:
    """The strip's grounding line: the record's mentions matched, hallucinated and unverifiable and the boxes
    it missed, or why grounding is not computable."""
    g = grounding_of(record) if record is not None else {"computable": False, "why": "no run"}
    if not g["computable"]:
        return f"Grounding: not computable ({g['why']})."
    return (f"Grounding: {g['n_matched']} named [n] · {g['n_hallucinated']} not in view (struck) · "
            f"{g['n_unverifiable']} unverifiable · {g['n_missed']} of {g['n_must_name']} boxes to name missed (dashed).")


def _layout_words(d: ImageDraw.ImageDraw, pieces, fnt, width_px: float, max_lines: int) -> list[list]:
    """(text, style) pieces wrapped at spaces into at most `max_lines` lines `width_px` wide, each line a list of
    (x, text, style); text cut short ends with " …"."""
    words: list[list[tuple[str, str | None]]] = [[]]  # each word: its pieces with no space between them
    for text, style in pieces:
        for part in re.split(r"( )", text):
            if part == " ":
                words.append([])
            elif part:
                words[-1].append((part, style))
    space = d.textlength(" ", font=fnt)
    lines: list[list] = [[]]
    x = 0.0
    for word in (w for w in words if w):
        width = sum(d.textlength(t, font=fnt) for t, _ in word)
        if lines[-1] and x + space + width > width_px:
            lines.append([])
            x = 0.0
        x += space if lines[-1] else 0.0
        for t, style in word:
            lines[-1].append((x, t, style))
            x += d.textlength(t, font=fnt)
    if len(lines) > max_lines:
        lines = lines[:max_lines]
        ellipsis = d.textlength(" …", font=fnt)
        last = lines[-1]
        while last and last[-1][0] + d.textlength(last[-1][1], font=fnt) + ellipsis > width_px:
            last.pop()
        end = last[-1][0] + d.textlength(last[-1][1], font=fnt) if last else 0.0
        last.append((end, " …", None))
    return lines


def _strip(head: str, record: RunRecord | None, compare: RunRecord | None, W: int, max_h: int,
           ui: float, mentions: Mapping[str, Sequence[MentionMark]] | None = None) -> np.ndarray:
    """The text strip W wide: title and legend, intent, L2s, then as much reasoning as fits in max_h,
    and no taller than its text. With `mentions` (the grounding marks), a grounding line and the reasoning's
    matched mentions in green with their number, the hallucinated ones struck in red and NOT_IN_VIEW."""
    pil = Image.new("RGB", (W, max_h), BACKGROUND)
    d = ImageDraw.Draw(pil)
    pad = int(W * 0.012)
    big, mid = max(8, round(30 * ui)), max(7, round(22 * ui))
    y = pad // 2
    d.text((pad, y), head, font=font(big, True), fill=TEXT)
    x = W - pad
    for label, rgb in (("prediction", PRED_RGB), ("ground truth", GT_RGB), ("past", PAST_RGB)) + \
            ((("comparison", COMPARE_RGB),) if compare else ()) + \
            ((("named box", MATCHED_RGB), ("missed box", MISSED_RGB)) if mentions is not None else ()):
        width = d.textlength(label, font=font(mid))
        x -= width
        d.text((x, y + mid // 5), label, font=font(mid), fill=rgb)
        x -= int(mid * 1.5)
        d.rectangle([x, y + mid // 4, x + mid - 4, y + mid // 4 + mid - 4], fill=rgb)
        x -= pad
    y += int(big * 1.5)
    intent = ((record.intent if record is not None else None) or "").strip()
    if intent:
        d.text((pad, y), "Intent: " + " ".join(intent.split())[:160], font=font(mid, True), fill=(255, 210, 120))
        y += int(mid * 1.5)
    failed = record is not None and bool(record_scores(record).get("failed"))
    d.text((pad, y), l2_text(record), font=font(mid), fill=(255, 120, 120) if failed else TEXT)
    y += int(mid * 1.6)
    if record is not None:
        unsafe = (record.collision or {}).get("first_step") or (record.off_road or {}).get("first_step")
        d.text((pad, y), safety_text(record), font=font(mid), fill=(255, 120, 120) if unsafe else TEXT)
        y += int(mid * 1.6)
        line = pdm_line(record.pdm)
        if line:
            failed_terms = bool(violations(record.pdm))
            d.text((pad, y), line[:chars_per_line_of(W, pad, mid)], font=font(mid),
                   fill=(255, 120, 120) if failed_terms else TEXT)
            y += int(mid * 1.6)
    if mentions is not None:
        d.text((pad, y), grounding_text(record)[:chars_per_line_of(W, pad, mid)], font=font(mid), fill=TEXT)
        y += int(mid * 1.6)
    line_h = int(mid * 1.35)
    lines_left = max(1, (max_h - y - pad // 2) // line_h)
    fnt = font(mid)
    for line in _layout_words(d, _excerpt_pieces(record, mentions), fnt, W - 2 * pad, lines_left):
        for x, text, style in line:
            d.text((pad + x, y), text, font=fnt, fill=STYLE_RGB.get(style, MUTED))
            if style in STRUCK_STYLES:
                y_mid = y + round(mid * 0.6)
                d.line([(pad + x, y_mid), (pad + x + d.textlength(text, font=fnt), y_mid)],
                       fill=STYLE_RGB[style], width=max(1, round(2 * ui)))
        y += line_h
    return np.asarray(pil)[:min(max_h, y + pad // 2)]
