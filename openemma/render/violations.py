"""NAVSIM's PDM violations of a record drawn where they happen, on the bird's-eye view and the front image.

A record's `pdm` (`openemma.pdm.PdmScores.to_json()`) says, for each failing term, where it failed: DAC
the step and footprint that left the drivable area, NC and TTC the agent (its instance token and its box at
that step) and the ego footprint then (TTC's projected ahead), LK and DDC the stretch of the footprint's
centre that broke them, HC and EC the comfort quantity and its time (in `detail`). `violations` reads that
into `Violation`s (a record from a file is checked, never trusted: a malformed place is left undrawn);
`draw_violations_bev` and `draw_violations_front` draw them; `violation_text` and `box_reasons` say them
in words. Places are in the keyframe's ego frame (x forward, y left, metres), the footprint on the ground.
A term the human filter set to 1, or one at 1, is no violation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from openemma.data import Box3D
from openemma.metrics import finite
from openemma.render.drawing import draw_boxes_3d, put_label

DRAWN_TERMS = ("NC", "TTC", "DAC", "DDC", "LK", "HC", "EC")  # EP below 1 is less progress, not a violation
TERM_RGB = {"NC": (235, 40, 40), "TTC": (255, 140, 0), "DAC": (235, 50, 190), "DDC": (160, 80, 255),
            "LK": (255, 215, 0), "HC": (0, 200, 210), "EC": (0, 200, 210)}
TERM_NAMES = {"NC": "no at-fault collision", "TTC": "time to collision", "DAC": "drivable area compliance",
              "DDC": "driving direction compliance", "LK": "lane keeping", "HC": "history comfort",
              "EC": "extended comfort", "EP": "ego progress"}
AGENT_HEIGHT_M = 1.6  # an agent's height where the keyframe has no box of its instance
FOOTPRINT_HEIGHT_M = 1.5  # the ego's failing footprint, drawn as a box this tall in 3D and on the image
NEAR_M = 0.5  # ground points nearer the camera than this are cut off on the image


@dataclass(frozen=True)
class Violation:
    """One failing term and where it failed (None where the record does not say)."""
    term: str
    value: float
    step: int | None
    t_s: float | None
    detail: str
    agent_token: str | None
    ego_box: tuple[float, float, float, float, float] | None  # x, y, yaw, length, width
    agent_box: tuple[float, float, float, float, float] | None
    path_xy: np.ndarray | None  # (k, 2) the footprint centre over the stretch that failed

    @property
    def rgb(self) -> tuple[int, int, int]:
        return TERM_RGB.get(self.term, (235, 40, 40))

    @property
    def short(self) -> str:
        """'NC 0 at 1.7 s': the mark's label."""
        when = f" at {self.t_s:.1f} s" if self.t_s is not None else ""
        return f"{self.term} {self.value:g}{when}"


def _numbers(value, n: int) -> tuple[float, ...] | None:
    """A list of n finite numbers from a record, or None."""
    if not isinstance(value, (list, tuple)) or len(value) != n:
        return None
    out = tuple(finite(v) for v in value)
    return None if any(v is None for v in out) else out


def _path(value) -> np.ndarray | None:
    if not isinstance(value, (list, tuple)) or not value:
        return None
    points = [_numbers(p, 2) for p in value]
    return None if any(p is None for p in points) else np.asarray(points, float)


def violations(pdm: dict | None) -> list[Violation]:
    """The failing terms of a record's `pdm` field in DRAWN_TERMS order ([] for none, or for a record
    without PDM terms)."""
    terms = (pdm or {}).get("terms") if isinstance(pdm, dict) else None
    if not isinstance(terms, dict):
        return []
    out = []
    for name in DRAWN_TERMS:
        t = terms.get(name)
        if not isinstance(t, dict) or t.get("filtered") is True:
            continue
        value = finite(t.get("value"))
        if value is None or value >= 1.0:
            continue
        step = t.get("step") if isinstance(t.get("step"), int) and not isinstance(t.get("step"), bool) else None
        token = t.get("agent_token") if isinstance(t.get("agent_token"), str) else None
        detail = t.get("detail") if isinstance(t.get("detail"), str) else ""
        out.append(Violation(name, value, step, finite(t.get("t_s")), detail, token or None,
                             _numbers(t.get("ego_box"), 5), _numbers(t.get("agent_box"), 5), _path(t.get("path_xy"))))
    return out


def violation_text(v: Violation) -> str:
    """'NC 0 at 1.7 s: stopped track collision'; the comfort terms name their quantity and time in `detail`."""
    if v.term in ("HC", "EC"):
        return f"{v.term} {v.value:g}: {v.detail or TERM_NAMES[v.term]}"
    return f"{v.short}: {v.detail or TERM_NAMES.get(v.term, v.term)}"


def box_reasons(pdm: dict | None, instance_token: str) -> list[str]:
    """Sentences for each term a box (by its instance token) set, e.g. 'NC 0: at-fault collision (stopped
    track) at 1.7 s with this box'; [] when it set none."""
    out = []
    for v in violations(pdm):
        if not instance_token or v.agent_token != instance_token:
            continue
        when = f" at {v.t_s:.1f} s" if v.t_s is not None else ""
        if v.term == "NC":
            kind = v.detail.removesuffix(" collision")
            out.append(f"NC {v.value:g}: at-fault collision{f' ({kind})' if kind else ''}{when} with this box")
        elif v.term == "TTC":
            out.append(f"TTC {v.value:g}: the ego{when} meets this box {v.detail or 'ahead'}")
        else:
            out.append(f"{v.term} {v.value:g}{when}: {v.detail} (this box)")
    return out


def pdm_line(pdm: dict | None) -> str:
    """One line for a figure or video: 'PDMS 0.43 · EPDMS 0.40 · NC 0 at 1.7 s: ...', or '' without terms."""
    if not isinstance(pdm, dict) or not pdm:
        return ""
    pdms, epdms = finite(pdm.get("pdms")), finite(pdm.get("epdms"))
    head = f"PDMS {'–' if pdms is None else f'{pdms:.2f}'} · EPDMS {'–' if epdms is None else f'{epdms:.2f}'}"
    found = violations(pdm)
    return head + (" · " + " · ".join(violation_text(v) for v in found) if found else " · no violation")


def rectangle_corners(box) -> np.ndarray:
    """(4, 2) ground corners of (x, y, yaw, length, width): front left, front right, rear right, rear left."""
    x, y, yaw, length, width = box
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[length, width], [length, -width], [-length, -width], [-length, width]]) / 2
    return local @ np.array([[c, s], [-s, c]]) + [x, y]


def as_box3d(box, height_m: float, z_m: float | None = None, category: str = "violation") -> Box3D:
    """A ground rectangle (x, y, yaw, length, width) as a Box3D standing on the ground (or centred at z_m)."""
    x, y, yaw, length, width = box
    return Box3D(np.array([x, y, height_m / 2 if z_m is None else z_m]), np.array([width, length, height_m]),
                 float(yaw), category)


def agent_box3d(v: Violation, boxes=()) -> Box3D | None:
    """The agent of a violation at its step, as tall as (and at the height of) the keyframe's box of the
    same instance where there is one, with that box's category and tokens."""
    if v.agent_box is None:
        return None
    same = next((b for b in boxes if v.agent_token and getattr(b, "instance_token", "") == v.agent_token), None)
    if same is not None:
        return replace(as_box3d(v.agent_box, float(same.wlh[2]), float(same.center[2]), same.category),
                       token=same.token, instance_token=same.instance_token, visibility=same.visibility,
                       num_lidar_pts=same.num_lidar_pts)
    return replace(as_box3d(v.agent_box, AGENT_HEIGHT_M), instance_token=v.agent_token or "")


# --------------------------------------------------------------------------- bird's-eye
def draw_violations_bev(image: np.ndarray, found: list[Violation], window) -> None:
    """The violations on a bird's-eye image (`window`: a `bev.BevWindow`, its `to_px` and `mark_scale`):
    the failing footprint outlined, the agent filled, the stretch as a thick line, each labelled."""
    m = getattr(window, "mark_scale", 1.0)

    def px(xy):
        return np.round(window.to_px(np.asarray(xy, float).reshape(-1, 2))).astype(np.int32)

    for v in found:
        rgb, spot = v.rgb, None
        if v.path_xy is not None and len(v.path_xy) >= 2:
            cv2.polylines(image, [px(v.path_xy)], False, rgb, max(2, round(5 * m)), cv2.LINE_AA)
            spot = v.path_xy[len(v.path_xy) // 2]
        if v.agent_box is not None:
            corners = px(rectangle_corners(v.agent_box))
            overlay = image.copy()
            cv2.fillPoly(overlay, [corners], rgb, cv2.LINE_AA)
            cv2.addWeighted(overlay, 0.45, image, 0.55, 0, dst=image)
            cv2.polylines(image, [corners], True, rgb, max(1, round(2 * m)), cv2.LINE_AA)
        if v.ego_box is not None:
            cv2.polylines(image, [px(rectangle_corners(v.ego_box))], True, rgb, max(2, round(3 * m)), cv2.LINE_AA)
            spot = v.ego_box[:2]
        if spot is not None:
            u, w = px(spot)[0]
            put_label(image, v.short, (int(u) + round(8 * m), int(w)), rgb, 0.5 * m)


# --------------------------------------------------------------------------- front image
def _clip_near(points_cam: np.ndarray, near: float = NEAR_M) -> np.ndarray:
    """A closed polygon in camera coordinates cut at z = near (Sutherland-Hodgman against one plane)."""
    out = []
    n = len(points_cam)
    for i in range(n):
        a, b = points_cam[i], points_cam[(i + 1) % n]
        if a[2] >= near:
            out.append(a)
        if (a[2] >= near) != (b[2] >= near):
            out.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
    return np.asarray(out).reshape(-1, 3)


def _ground_px(xy: np.ndarray, T_cam_ego: np.ndarray, K: np.ndarray, closed: bool) -> np.ndarray | None:
    """Ground points (z = 0) of the ego frame as image pixels, the part behind the camera cut off."""
    p = np.column_stack([xy, np.zeros(len(xy)), np.ones(len(xy))]) @ T_cam_ego.T
    cam = p[:, :3]
    if closed:
        cam = _clip_near(cam)
    else:
        cam = cam[cam[:, 2] >= NEAR_M]
    if len(cam) < 2:
        return None
    uv = cam @ K.T
    return np.round(uv[:, :2] / uv[:, 2:]).astype(np.int32)


def draw_violations_front(image: np.ndarray, K: np.ndarray, T_cam_ego: np.ndarray, found: list[Violation],
                          boxes=(), scale: float = 1.0) -> None:
    """The violations on the front camera image: the failing footprint on the ground and as a box, the
    agent's box where it is then (the keyframe's `boxes` give its height), the stretch on the ground; the
    label at the footprint (or the stretch's middle) where it is in view."""
    h, w = image.shape[:2]
    for v in found:
        rgb, spot = v.rgb, None
        if v.path_xy is not None and len(v.path_xy) >= 2:
            line = _ground_px(v.path_xy, T_cam_ego, K, closed=False)
            if line is not None:
                cv2.polylines(image, [line], False, rgb, max(2, round(5 * scale)), cv2.LINE_AA)
                spot = line[len(line) // 2]
        agent = agent_box3d(v, boxes)
        if agent is not None:
            draw_boxes_3d(image, [agent], T_cam_ego, K, rgb=rgb, thickness=max(2, round(3 * scale)))
        if v.ego_box is not None:
            ground = _ground_px(rectangle_corners(v.ego_box), T_cam_ego, K, closed=True)
            if ground is not None:
                overlay = image.copy()
                cv2.fillPoly(overlay, [ground], rgb, cv2.LINE_AA)
                cv2.addWeighted(overlay, 0.35, image, 0.65, 0, dst=image)
                cv2.polylines(image, [ground], True, rgb, max(2, round(2 * scale)), cv2.LINE_AA)
                spot = ground.mean(axis=0).astype(int)
        if spot is not None and 0 <= spot[0] < w and 0 <= spot[1] < h:
            put_label(image, v.short, (int(spot[0]) + 6, int(spot[1]) - 6), rgb, 0.55 * scale)
