"""Roads as ground polygons (asphalt, kerbs, sidewalks, US-style markings) and what lines them.

A `Road` is a centreline `Path` with lanes on each side (right-hand traffic: the lanes on the
right of the centreline travel along it). Markings, kerbs and sidewalks stop at `breaks`, the
stretches where another road crosses. Dimensions follow US urban streets: 3.5 m lanes, 3 m dashes
every 12 m, 0.5 m crosswalk bars.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openemma.demo import shapes
from openemma.demo.profiles import Path
from openemma.demo.world import GroundPolygon, Prop

LINE_M = 0.15  # width of painted lines
DASH_M, DASH_PERIOD_M = 3.0, 12.0


@dataclass
class Road:
    path: Path  # centreline
    lanes_right: int = 1
    lanes_left: int = 1
    lane_width_m: float = 3.5
    shoulder_m: float = 0.5  # asphalt outside the edge line (gutter, or parking when wide)
    sidewalk_m: float = 3.0
    breaks: tuple[tuple[float, float], ...] = ()  # (s0, s1) spans without kerbs and sidewalks (junctions)
    marking_breaks: tuple[tuple[float, float], ...] | None = None  # without markings (default: breaks)

    @property
    def right_edge_m(self) -> float:
        return -self.lanes_right * self.lane_width_m - self.shoulder_m

    @property
    def left_edge_m(self) -> float:
        return self.lanes_left * self.lane_width_m + self.shoulder_m

    def kerb_offset(self, side: int) -> float:
        """Lateral offset of the kerb on the left (side +1) or right (side -1)."""
        return self.left_edge_m if side > 0 else self.right_edge_m

    def spans(self, s0: float = 0.0, s1: float | None = None, markings: bool = False) -> list[tuple[float, float]]:
        """Sub-intervals of [s0, s1] outside the breaks (the marking breaks when `markings`)."""
        s1 = self.path.length_m if s1 is None else s1
        breaks = self.marking_breaks if markings and self.marking_breaks is not None else self.breaks
        out, cur = [], s0
        for b0, b1 in sorted(breaks):
            if b1 <= cur or b0 >= s1:
                continue
            if b0 > cur:
                out.append((cur, b0))
            cur = max(cur, b1)
        if cur < s1:
            out.append((cur, s1))
        return out


def knots(path: Path, s0: float, s1: float, max_turn_rad: float = 0.05, max_step_m: float = 40.0) -> np.ndarray:
    """Arc lengths from s0 to s1 (both included, on a 0.5 m grid), a new one each time the heading
    has turned max_turn_rad or max_step_m have passed: few on straights, enough on curves."""
    fine = np.append(np.arange(s0, s1, 0.5), s1)
    yaw_fine = path.at(fine)[2]
    keep, last_s, last_yaw = [0], fine[0], yaw_fine[0]
    for i in range(1, len(fine) - 1):
        if abs(yaw_fine[i] - last_yaw) > max_turn_rad or fine[i] - last_s > max_step_m:
            keep.append(i)
            last_s, last_yaw = fine[i], yaw_fine[i]
    keep.append(len(fine) - 1)
    return fine[keep]


def strip(path: Path, left0_m: float, left1_m: float, s0: float, s1: float) -> list[np.ndarray]:
    """Quads covering lateral offsets left0..left1 along s0..s1: a new quad at each of `knots`,
    so straight stretches cost one polygon and curves stay smooth."""
    s = knots(path, s0, s1)
    x, y, yaw = path.at(s)
    p = np.stack([x, y], 1)
    n = np.stack([-np.sin(yaw), np.cos(yaw)], 1)
    a, b = p + left0_m * n, p + left1_m * n
    return [np.array([a[i], a[i + 1], b[i + 1], b[i]]) for i in range(len(s) - 1)]


def patches(road: Road, rng: np.random.Generator, per_100m: float = 2.0) -> list[GroundPolygon]:
    """Darker repaired rectangles of asphalt scattered over the lanes."""
    out = []
    for _ in range(rng.poisson(per_100m * road.path.length_m / 100.0)):
        s0 = rng.uniform(0.0, road.path.length_m - 6.0)
        lateral = rng.uniform(road.right_edge_m + 0.5, road.left_edge_m - 2.0)
        out += _polys(strip(road.path, lateral, lateral + rng.uniform(0.8, 2.5), s0, s0 + rng.uniform(1.0, 6.0)),
                      "asphalt_patch")
    return out


def _polys(quads, material: str) -> list[GroundPolygon]:
    return [GroundPolygon(q, material) for q in quads]


def asphalt(road: Road) -> list[GroundPolygon]:
    return _polys(strip(road.path, road.right_edge_m, road.left_edge_m, 0.0, road.path.length_m), "asphalt")


def sidewalks(road: Road) -> list[GroundPolygon]:
    """Kerb stones and a sidewalk on both sides, interrupted at the breaks."""
    out = []
    for s0, s1 in road.spans():
        for side in (-1, 1):
            edge = road.kerb_offset(side)
            out += _polys(strip(road.path, edge + side * 0.25, edge + side * road.sidewalk_m, s0, s1), "concrete")
            out += _polys(strip(road.path, edge, edge + side * 0.25, s0, s1), "kerb")
    return out


def _line(road: Road, offset: float, s0: float, s1: float, material: str, width: float = LINE_M):
    return _polys(strip(road.path, offset - width / 2, offset + width / 2, s0, s1), material)


def _dashes(road: Road, offset: float, s0: float, s1: float, phase_m: float = 0.0):
    out = []
    start = s0 + (phase_m % DASH_PERIOD_M)
    for d0 in np.arange(start, s1 - DASH_M, DASH_PERIOD_M):
        out += _line(road, offset, d0, d0 + DASH_M, "paint_white")
    return out


def markings(road: Road, phase_m: float = 0.0) -> list[GroundPolygon]:
    """Double yellow centre line, dashed lane dividers and edge lines, outside the marking breaks."""
    out = []
    lw = road.lane_width_m
    for s0, s1 in road.spans(markings=True):
        out += _line(road, -0.11, s0, s1, "paint_yellow", 0.12) + _line(road, 0.11, s0, s1, "paint_yellow", 0.12)
        for i in range(1, road.lanes_right):
            out += _dashes(road, -i * lw, s0, s1, phase_m)
        for i in range(1, road.lanes_left):
            out += _dashes(road, i * lw, s0, s1, phase_m)
        out += _line(road, -road.lanes_right * lw, s0, s1, "paint_white")
        out += _line(road, road.lanes_left * lw, s0, s1, "paint_white")
    return out


def crosswalk(road: Road, s_m: float, depth_m: float = 3.0) -> list[GroundPolygon]:
    """Continental crosswalk: 0.5 m bars along the road across its whole width, centred at s_m."""
    offsets = np.arange(road.right_edge_m + 0.4, road.left_edge_m - 0.4, 1.1)
    return [GroundPolygon(q, "paint_white") for o in offsets
            for q in strip(road.path, o, o + 0.5, s_m - depth_m / 2, s_m + depth_m / 2)]


def stop_line(road: Road, s_m: float, right_side: bool = True) -> list[GroundPolygon]:
    """A 0.45 m bar across the lanes of one direction, its near edge at s_m."""
    lo, hi = (-road.lanes_right * road.lane_width_m, 0.0) if right_side else (0.0, road.lanes_left * road.lane_width_m)
    return _polys(strip(road.path, lo, hi, s_m, s_m + 0.45), "paint_white")


def corner_fillet(corner_xy, dir_a, dir_b, radius_m: float) -> GroundPolygon:
    """Asphalt rounding the kerb corner where two roads' edges meet.

    `corner_xy` is where the edges cross; `dir_a`, `dir_b` point along each edge away from the
    junction. The region is the corner square minus the quarter disc of the kerb's radius.
    """
    c, a, b = (np.asarray(v, float) for v in (corner_xy, dir_a, dir_b))
    centre = c + radius_m * (a + b)
    phi = np.linspace(0.0, np.pi / 2, 12)
    arc = centre - radius_m * (np.outer(np.cos(phi), a) + np.outer(np.sin(phi), b))
    return GroundPolygon(np.vstack([c + radius_m * a, c, c + radius_m * b, arc[1:-1]]), "asphalt")


BUILDING_RGB = [(0.55, 0.35, 0.28), (0.70, 0.66, 0.58), (0.50, 0.52, 0.55), (0.78, 0.74, 0.66),
                (0.42, 0.47, 0.55), (0.62, 0.50, 0.40), (0.85, 0.83, 0.78)]


# ranges (m) of length, depth, height and gap, and the window width (None: bands of windows)
CITY_BLOCKS = ((10.0, 24.0), (10.0, 16.0), (7.0, 22.0), (1.5, 6.0), None)
HOUSES = ((7.0, 13.0), (7.0, 11.0), (4.0, 7.5), (5.0, 14.0), 1.2)


def buildings(road: Road, side: int, s0: float, s1: float, rng: np.random.Generator,
              lit_fraction: float = 0.0, setback_m: float = 1.0, sizes=CITY_BLOCKS) -> list[Prop]:
    """A row of blocks beside the sidewalk on one side (+1 left, -1 right), skipping the breaks."""
    out = []
    front = road.kerb_offset(side) + side * (road.sidewalk_m + setback_m)
    (l0, l1), (d0, d1), (h0, h1), (g0, g1), window_m = sizes
    for a, b in road.spans(s0, s1):
        s = a + 3.0 + rng.uniform(0, 4)
        while True:
            length = rng.uniform(l0, l1)
            if s + length > b - 3.0:
                break
            depth, height = rng.uniform(d0, d1), rng.uniform(h0, h1)
            x, y, yaw = (float(v) for v in road.path.at(s + length / 2))
            lateral = front + side * depth / 2
            xy = (x - np.sin(yaw) * lateral, y + np.cos(yaw) * lateral)
            shape = shapes.building((length, depth, height), BUILDING_RGB[rng.integers(len(BUILDING_RGB))],
                                    ("-y" if side > 0 else "+y", "+x", "-x"), lit_fraction, rng, window_m)
            out.append(Prop(shape, xy, yaw))
            s += length + rng.uniform(g0, g1)
    return out


def street_lamps(road: Road, side: int, s0: float, s1: float, spacing_m: float, lamp_on: bool,
                 height_m: float = 7.5, arm_m: float = 1.8) -> tuple[list[Prop], np.ndarray]:
    """Lamps on the sidewalk of one side with arms over the road; returns them and the lamp positions."""
    props, lamps = [], []
    offset = road.kerb_offset(side) + side * 0.6
    shape = shapes.street_lamp(height_m, arm_m, lamp_on)
    for a, b in road.spans(s0, s1):
        for s in np.arange(a + spacing_m / 2, b, spacing_m):
            x, y, yaw = (float(v) for v in road.path.at(s))
            base = np.array([x - np.sin(yaw) * offset, y + np.cos(yaw) * offset])
            lamp_yaw = yaw if side < 0 else yaw + np.pi  # the arm (+y of the lamp) reaches over the road
            props.append(Prop(shape, (float(base[0]), float(base[1])), lamp_yaw))
            arm_dir = np.array([-np.sin(lamp_yaw), np.cos(lamp_yaw)])
            lamps.append([*(base + arm_dir * (arm_m - 0.3)), height_m - 0.3])
    return props, np.array(lamps).reshape(-1, 3)
