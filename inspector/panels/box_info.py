"""The Selected box section: what a clicked box is (class, distance, speed, visibility, tokens), whether it
is the reason the shown run failed a PDM term (NC, TTC: the agent that set it), and, for a detection, its
score and the ground-truth box it matches.

A detection's match is the detection quality's own (`openemma.detection.quality`): greedy by score
against the ground truth the front camera can see, within 2 m, so the box named here is the one the
Results panel's precision and recall count.
"""
from __future__ import annotations

import numpy as np
import viser

from openemma.data import Box3D, Frame
from openemma.detection.quality import gt_in_camera, match_detections
from openemma.render.violations import box_reasons

from ..untrusted import as_markdown

VISIBILITY_TEXT = {"1": "0-40 %", "2": "40-60 %", "3": "60-80 %", "4": "80-100 %"}
HINT = "Click a box in the 3D view for its class, distance, speed, visibility and tokens."


def matched_gt(detections: list[Box3D], index: int, frame: Frame) -> tuple[Box3D, float] | None:
    """The ground-truth box detection `index` is matched to, and the centre distance (m), or None."""
    visible = gt_in_camera(frame.gt_boxes, frame.K, frame.T_ego_cam, frame.image_size_wh)
    quality = match_detections(detections, [frame.gt_boxes[i] for i in visible])
    m = next((m for m in quality.matches if m.pred_index == index), None)
    return (frame.gt_boxes[visible[m.gt_index]], m.translation_error_m) if m is not None else None


def _speed_text(box: Box3D) -> str:
    v = np.asarray(box.velocity_xy_mps, float)
    return f"{np.hypot(*v):.1f} m/s" if np.all(np.isfinite(v)) else "unknown"


def box_lines(box: Box3D) -> list[str]:
    """Markdown list lines of one box's facts (tokens and category escaped: they come from files)."""
    lines = [f"- **{as_markdown(box.category)}**",
             f"- distance: {np.hypot(*box.center[:2]):.1f} m from the ego car",
             f"- speed: {_speed_text(box)}"]
    if box.visibility:
        lines.append(f"- visibility: {VISIBILITY_TEXT.get(box.visibility, 'unknown')} seen")
    if box.num_lidar_pts >= 0:
        lines.append(f"- LiDAR points: {box.num_lidar_pts:,}")
    if box.token:
        lines.append(f"- annotation: <code>{as_markdown(box.token)}</code>")
    if box.instance_token:
        lines.append(f"- instance: <code>{as_markdown(box.instance_token)}</code>")
    return lines


def reason_lines(box: Box3D, pdm: dict | None) -> list[str]:
    """Markdown lines saying which PDM terms of the shown run (its record's `pdm`) this box set, by its
    instance: e.g. '- ⚠ **NC 0: at-fault collision (stopped track) at 1.7 s with this box**'."""
    reasons = box_reasons(pdm, box.instance_token)
    return ["", "The shown run's PDM score:", *(f"- ⚠ **{as_markdown(r)}**" for r in reasons)] if reasons else []


def box_text(box: Box3D, detected: bool, match: tuple[Box3D, float] | None = None, pdm: dict | None = None) -> str:
    """The section's markdown for a ground-truth box or a detection (with its match); `pdm`, the shown run's
    record's PDM terms, adds the terms the box (or the ground truth a detection matches) set."""
    if not detected:
        return "\n".join(["Ground-truth box:", *box_lines(box), *reason_lines(box, pdm)])
    lines = ["Detected box:", f"- **{as_markdown(box.category)}**, score {box.score:.2f}",
             f"- distance: {np.hypot(*box.center[:2]):.1f} m from the ego car"]
    if match is None:
        lines.append("\nMatches no ground-truth box (none of its class within 2 m that the camera sees).")
    else:
        gt, dist_m = match
        lines += [f"\nMatched ground truth, {dist_m:.2f} m from it:", *box_lines(gt), *reason_lines(gt, pdm)]
    return "\n".join(lines)


class BoxInfoPanel:
    def __init__(self, gui: viser.GuiApi):
        self.markdown = gui.add_markdown(HINT)
        self.text = HINT

    def show(self, text: str) -> None:
        self.text = self.markdown.content = text
