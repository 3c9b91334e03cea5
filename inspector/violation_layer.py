"""The shown run's PDM violations in the 3D view, where they happen (the keyframe's ego frame, as every layer).

From the record's `pdm` (`openemma.render.violations.violations`): the ego footprint that failed DAC (or
NC's, TTC's projected one) as a box in the term's colour, the agent that set NC or TTC as a thick box where
it is at that step, the stretch that failed LK or DDC as a thick line on the ground, and one label per
violation naming the term and its time (HC and EC, which have no place, are named at the ego). The nodes
are made once and updated in place; a record with nothing failed, or the prediction layer off, hides them.
"""
from __future__ import annotations

import numpy as np
import viser

from openemma.data import Box3D
from openemma.render.drawing import BOX_EDGES
from openemma.render.violations import (
    FOOTPRINT_HEIGHT_M,
    Violation,
    agent_box3d,
    as_box3d,
    violation_text,
    violations,
)

MAX_LABELS = 8  # one per drawn term (DRAWN_TERMS has 7)
STRETCH_Z_M = 0.12  # just above the trajectories (layers.TRAJECTORY_Z_M)
LABEL_Z_M = 2.2
LABEL_STACK_M = 0.7  # between labels that stand on one spot
COMFORT_LABEL_XY = (0.0, 0.0)  # HC and EC are labelled above the ego car


def wireframe(boxes) -> np.ndarray:
    """(12 B, 2, 3) float32 edges of Box3D boxes."""
    if not boxes:
        return np.zeros((0, 2, 3), np.float32)
    return np.stack([b.corners() for b in boxes])[:, BOX_EDGES].reshape(-1, 2, 3).astype(np.float32)


def _colours(rgbs: list, per: int) -> np.ndarray:
    """(len(rgbs) * per, 2, 3) uint8: each item's colour on its `per` segments."""
    if not rgbs:
        return np.zeros((0, 2, 3), np.uint8)
    return np.ascontiguousarray(np.repeat(np.asarray(rgbs, np.uint8), per, axis=0)[:, None].repeat(2, axis=1))


def stretch_segments(found: list[Violation]) -> tuple[np.ndarray, np.ndarray]:
    """(S, 2, 3) ground segments of the LK and DDC stretches and their colours."""
    segs, cols = [], []
    for v in found:
        if v.path_xy is None or len(v.path_xy) < 2:
            continue
        p = np.column_stack([v.path_xy, np.full(len(v.path_xy), STRETCH_Z_M)])
        segs.append(np.stack([p[:-1], p[1:]], axis=1))
        cols += [v.rgb] * (len(p) - 1)
    if not segs:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.concatenate(segs).astype(np.float32), _colours(cols, 1)


def label_spot(v: Violation) -> tuple[float, float, float]:
    """Where a violation's label stands: over its agent, its footprint, or the middle of its stretch."""
    if v.agent_box is not None:
        xy = v.agent_box[:2]
    elif v.ego_box is not None:
        xy = v.ego_box[:2]
    elif v.path_xy is not None and len(v.path_xy):
        xy = v.path_xy[len(v.path_xy) // 2]
    else:
        xy = COMFORT_LABEL_XY
    return float(xy[0]), float(xy[1]), LABEL_Z_M


class ViolationLayer:
    """The violation nodes of one tab's 3D scene; `show` draws a record's, `hide` hides them."""

    def __init__(self, scene: viser.SceneApi):
        empty_s, empty_c = np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
        # per-segment colours from the start (a node made with one colour keeps it: see layers.SceneLayers)
        self.footprints = scene.add_line_segments("/violations/footprints", empty_s, empty_c, thickness=4.0,
                                                  thickness_units="screen", visible=False)
        self.agents = scene.add_line_segments("/violations/agents", empty_s, empty_c, thickness=7.0,
                                              thickness_units="screen", visible=False)
        self.stretches = scene.add_line_segments("/violations/stretches", empty_s, empty_c, thickness=0.35,
                                                 visible=False)
        self.labels = [scene.add_label(f"/violations/labels/{i}", "", visible=False, font_screen_scale=0.8,
                                       anchor="bottom-center") for i in range(MAX_LABELS)]
        self.shown: list[Violation] = []  # what is drawn now ([] when hidden)
        # the agents as drawn (at the step they set NC or TTC), with their keyframe box's category and tokens:
        # pickable where the Layers panel's filters hide the keyframe's box (a parked car seen under 40 %)
        self.agent_boxes: list[Box3D] = []
        self._drawn: tuple | None = None

    def show(self, pdm: dict | None, boxes=(), visible: bool = True) -> None:
        """Draw the violations of a record's `pdm` field (`boxes`: the keyframe's ground-truth boxes, whose
        heights the agents take); nothing is sent when the same is already drawn."""
        found = violations(pdm) if visible else []
        key = (repr(found), tuple(getattr(b, "instance_token", "") for b in boxes))
        if key == self._drawn:
            return
        self._drawn = key
        self.shown = found
        footprints = [(as_box3d(v.ego_box, FOOTPRINT_HEIGHT_M), v.rgb) for v in found if v.ego_box is not None]
        agents = [(agent_box3d(v, boxes), v.rgb) for v in found if v.agent_box is not None]
        self.agent_boxes = [b for b, _ in agents]
        for node, items in ((self.footprints, footprints), (self.agents, agents)):
            if items:
                node.points = wireframe([b for b, _ in items])
                node.colors = _colours([rgb for _, rgb in items], len(BOX_EDGES))
            node.visible = bool(items)
        segs, cols = stretch_segments(found)
        if len(segs):
            self.stretches.points, self.stretches.colors = segs, cols
        self.stretches.visible = len(segs) > 0
        spots: list[tuple[float, float, float]] = []
        for v in found[:len(self.labels)]:  # labels on one spot (NC and TTC on one agent) stacked
            x, y, z = label_spot(v)
            spots.append((x, y, z + LABEL_STACK_M * sum(1 for s in spots if abs(s[0] - x) + abs(s[1] - y) < 1.0)))
        for i, label in enumerate(self.labels):
            if i < len(spots):
                label.text = violation_text(found[i])
                label.position = spots[i]
                label.visible = True
            else:
                label.visible = False

    def hide(self) -> None:
        self.show(None)
