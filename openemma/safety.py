"""Collision and off-road checks of a planned trajectory: exact rectangle geometry, vectorised (a leaf).

The ego footprint is nuScenes' ego car, 4.084 m x 1.85 m (ST-P3's and UniAD's numbers), placed at
each trajectory point with the heading of the motion there and its centre `center_ahead_m` ahead
of the point along that heading (docs/evaluation.md, "Definitions": which offset, and how this differs from
ST-P3's and UniAD's occupancy grid). A step collides when the footprint overlaps (or touches) an
obstacle's rectangle, and is off-road when the footprint is not wholly inside the drivable area.
Steps are numbered from 1 (t = 0.5 s); rates follow a window of `metrics` ("up-to": ST-P3's mean of
the per-step rates up to t, "at": UniAD's rate at t).

An evaluation checks two trajectories against ~50 boxes at each of 10 steps per sample, so the
overlap test is one array test of distance (which boxes could touch the footprint at all) and the
separating-axis test on the few that could, not a polygon per box: the checks must cost far less
than planning with the cheapest planner.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import shapely

EGO_LENGTH_M = 4.084
EGO_WIDTH_M = 1.85
CENTER_AHEAD_OF_LIDAR_M = 0.5  # ST-P3 / UniAD: the footprint's centre is 0.5 m ahead of the LiDAR (their origin)
STATIONARY_M = 0.05  # a displacement shorter than this gives no direction: the heading is held
HORIZON_STEPS = {"1s": 2, "2s": 4, "3s": 6}  # steps of 0.5 s up to each horizon
_TOUCH_M = 1e-9  # rectangles closer than this touch (and so collide)
_EGO_LW = np.array([EGO_LENGTH_M, EGO_WIDTH_M])
_UNIT_CORNERS = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float) / 2


@dataclass(frozen=True)
class Rectangles:
    """Ground rectangles as arrays: centre (n, 2), heading (n,) rad, length along it and width (n, 2) m."""
    center_xy: np.ndarray
    yaw: np.ndarray
    length_width: np.ndarray

    def corners(self) -> np.ndarray:
        """(n, 4, 2) corners, counter-clockwise from front left."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        local = _UNIT_CORNERS[None] * self.length_width[:, None, :]
        return np.stack([c[:, None] * local[..., 0] - s[:, None] * local[..., 1],
                         s[:, None] * local[..., 0] + c[:, None] * local[..., 1]], axis=-1) + self.center_xy[:, None]

    def polygons(self) -> np.ndarray:
        """The rectangles as shapely Polygons (an object array)."""
        return shapely.polygons(self.corners()) if len(self.yaw) else np.zeros(0, dtype=object)

    def take(self, which) -> Rectangles:
        return Rectangles(self.center_xy[which], self.yaw[which], self.length_width[which])

    @staticmethod
    def empty() -> Rectangles:
        return Rectangles(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))

    @staticmethod
    def concatenate(parts: list[Rectangles]) -> Rectangles:
        return Rectangles(np.concatenate([p.center_xy for p in parts]).reshape(-1, 2),
                          np.concatenate([p.yaw for p in parts]), np.concatenate([p.length_width for p in parts]))


@dataclass(frozen=True)
class Obstacles:
    """What a plan must not hit at each of its steps: rectangles, each tagged with its step (from 1)."""
    n_steps: int  # how many steps the obstacles are known for (a step may have none)
    step: np.ndarray  # (n,) 1-based, ascending
    rectangles: Rectangles

    @cached_property
    def reach_m(self) -> np.ndarray:
        """(n,) how near an ego footprint's centre must come to each centre for the two to touch at all
        (the sum of their circumradii)."""
        return np.hypot(*self.rectangles.length_width.T) / 2 + math.hypot(EGO_LENGTH_M, EGO_WIDTH_M) / 2 + _TOUCH_M

    @classmethod
    def of_boxes(cls, boxes_by_step) -> Obstacles:
        """From per-step lists of boxes with Box3D's fields (wlh as nuScenes writes it, yaw about +z)."""
        flat = [(i + 1, b) for i, boxes in enumerate(boxes_by_step) for b in boxes]
        return cls(len(boxes_by_step), np.array([i for i, _ in flat], dtype=int), Rectangles(
            np.array([b.center[:2] for _, b in flat], dtype=float).reshape(-1, 2),
            np.array([b.yaw for _, b in flat], dtype=float),
            np.array([(b.wlh[1], b.wlh[0]) for _, b in flat], dtype=float).reshape(-1, 2)))


def headings_from_motion(xy) -> np.ndarray:
    """(n,) heading (rad) at each point of an (n, 2) trajectory that starts after the origin, heading +x.

    Central differences (the chord from the point before to the point after, parallel to the
    tangent on a circular arc), the last point a backward one; a chord shorter than STATIONARY_M
    holds the heading before it, so a car standing still keeps the way it faced.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    return _headings(xy, [len(xy)])


def _headings(xy: np.ndarray, lengths: list[int]) -> np.ndarray:
    """`headings_from_motion` of several trajectories laid end to end in `xy`, in one pass."""
    n = len(xy)
    if n == 0:
        return np.zeros(0)
    ends = np.cumsum(lengths)
    first = np.zeros(n, bool)
    first[ends[:-1][ends[:-1] < n]] = True
    first[0] = True
    last = np.zeros(n, bool)
    last[ends[np.asarray(lengths) > 0] - 1] = True
    before = np.where(first[:, None], 0.0, np.roll(xy, 1, axis=0))  # each trajectory starts at the origin
    after = np.where(last[:, None], xy, np.roll(xy, -1, axis=0))  # its last point: the backward chord
    chord = after - before
    moving = np.hypot(chord[:, 0], chord[:, 1]) >= STATIONARY_M
    held = np.maximum.accumulate(np.where(moving | first, np.arange(n), -1))  # the last point that moved
    return np.where(moving[held], np.arctan2(chord[held, 1], chord[held, 0]), 0.0)


@dataclass(frozen=True)
class Footprints:
    """The ego footprints of one or more trajectories (a plan and its ground truth) as one set of arrays,
    so that each check runs once for all of them."""
    rectangles: Rectangles
    lengths: list[int]  # steps of each trajectory, in order

    @classmethod
    def of(cls, trajectories_xy, center_ahead_m) -> Footprints:
        """The footprint at each point of each (n, 2) trajectory, heading from the motion, its centre
        `center_ahead_m` (one for all, or one per trajectory) ahead of the point."""
        parts = [np.asarray(t, dtype=float).reshape(-1, 2) for t in trajectories_xy]
        lengths = [len(p) for p in parts]
        xy = np.concatenate(parts) if parts else np.zeros((0, 2))
        yaw = _headings(xy, lengths)
        ahead = np.repeat(np.broadcast_to(np.asarray(center_ahead_m, dtype=float), (len(parts),)), lengths)
        center = xy + ahead[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
        return cls(Rectangles(center, yaw, np.broadcast_to(_EGO_LW, (len(yaw), 2))), lengths)

    def split(self, values: list) -> list[list]:
        """Per-footprint values cut into one list per trajectory."""
        ends = np.cumsum(self.lengths).tolist()
        return [values[lo:hi] for lo, hi in zip([0, *ends[:-1]], ends)]

    def select(self, trajectories: list[int]) -> Footprints:
        """The footprints of some of the trajectories, in the order given."""
        starts = np.cumsum([0, *self.lengths]).tolist()
        rows = [r for i in trajectories for r in range(starts[i], starts[i + 1])]
        return Footprints(self.rectangles.take(rows), [self.lengths[i] for i in trajectories])


def overlap(a: tuple, b: tuple) -> bool:
    """Whether two rectangles (x, y, yaw, length, width) overlap or touch: no separating axis among
    their four edge normals. Plain floats: a plan meets a handful of candidate boxes."""
    (ax, ay, ayaw, al, aw), (bx, by, byaw, bl, bw) = a, b
    ca, sa, cb, sb = math.cos(ayaw), math.sin(ayaw), math.cos(byaw), math.sin(byaw)
    dx, dy = bx - ax, by - ay
    for ux, uy in ((ca, sa), (-sa, ca), (cb, sb), (-sb, cb)):
        ra = al / 2 * abs(ca * ux + sa * uy) + aw / 2 * abs(ca * uy - sa * ux)
        rb = bl / 2 * abs(cb * ux + sb * uy) + bw / 2 * abs(cb * uy - sb * ux)
        if abs(dx * ux + dy * uy) > ra + rb + _TOUCH_M:
            return False
    return True


@dataclass(frozen=True)
class Hit:
    """The first step at which a trajectory collides, and with which obstacle (its index in `Obstacles`)."""
    step: int  # 1-based, t = 0.5 * step s
    obstacle: int


def collision_steps(ego: Footprints, obstacles: list[Obstacles]) -> list[tuple[list[bool], Hit | None]]:
    """For each trajectory of `ego`, against its own `obstacles[i]` (a plan and its ground truth share one):
    per step (as far as both reach), whether the footprint overlaps an obstacle of that step; and its
    first collision (with the obstacle it overlaps most). All trajectories in one array test of distance,
    then the separating-axis test on the few pairs near enough to touch."""
    sets = list({id(o): o for o in obstacles}.values())
    start = dict(zip(map(id, sets), np.cumsum([0, *(len(o.step) for o in sets)]).tolist()))
    step = np.concatenate([o.step for o in sets] or [np.zeros(0, int)])
    r = Rectangles.concatenate([o.rectangles for o in sets]) if sets else Rectangles.empty()
    reach = np.concatenate([o.reach_m for o in sets] or [np.zeros(0)])
    lengths = [min(n, o.n_steps) for n, o in zip(ego.lengths, obstacles)]
    offsets = np.cumsum([0, *ego.lengths[:-1]]).tolist()
    firsts = [start[id(o)] for o in obstacles]
    # a set is in step order: the obstacles of a trajectory's steps are a prefix of its own set
    counts = [int(np.searchsorted(o.step, n, side="right")) for o, n in zip(obstacles, lengths)]
    k = np.concatenate([np.arange(lo, lo + c) for lo, c in zip(firsts, counts)] or [np.zeros(0, int)])
    e = np.concatenate([step[lo:lo + c] - 1 + off for lo, c, off in zip(firsts, counts, offsets)]
                       or [np.zeros(0, int)])  # the footprint obstacle k meets
    fp = ego.rectangles
    d = r.center_xy[k] - fp.center_xy[e]
    near = np.flatnonzero(np.einsum("ij,ij->i", d, d) <= reach[k] ** 2)
    k, e = k[near], e[near]
    touching = sorted((ee, kk) for kk, ee, a, b in zip(k.tolist(), e.tolist(), _rows(fp.take(e)), _rows(r.take(k)))
                      if overlap(a, b))
    out = []
    for n, off, lo in zip(lengths, offsets, firsts):
        mine = [(ee - off, kk) for ee, kk in touching if off <= ee < off + n]
        steps = [False] * n
        for s, _ in mine:
            steps[s] = True
        first = mine[0][0] if mine else None
        out.append((steps, None if first is None else _first_hit(
            fp.take([off + first]), r, [kk for s, kk in mine if s == first], first, lo)))
    return out


def _rows(r: Rectangles) -> list[tuple]:
    """(x, y, yaw, length, width) of each rectangle, as plain floats."""
    return [(x, y, h, length, width) for (x, y), h, (length, width)
            in zip(r.center_xy.tolist(), r.yaw.tolist(), r.length_width.tolist())]


def _first_hit(ego: Rectangles, r: Rectangles, candidates: list[int], step: int, first_of_set: int) -> Hit:
    """Of the obstacles a footprint touches, the one it overlaps most (numbered within its own set)."""
    if len(candidates) > 1:
        areas = shapely.area(shapely.intersection(ego.polygons()[0], r.take(candidates).polygons()))
        candidates = [candidates[int(np.argmax(areas))]]
    return Hit(step + 1, candidates[0] - first_of_set)


# Two discs cover the footprint: centred a quarter of its length ahead of and behind its centre, each
# reaching its corners. Where both centres are in the drivable area's interior (at least the discs'
# radius from its edge) the whole footprint is inside, shown by two point tests.
DISC_OFFSET_M = EGO_LENGTH_M / 4
DISC_RADIUS_M = math.hypot(EGO_LENGTH_M / 4, EGO_WIDTH_M / 2)


@dataclass(frozen=True)
class DrivableArea:
    """A drivable area prepared for many footprint tests: the area, and its interior, the part of it at
    least DISC_RADIUS_M from its edge (most steps of most plans need two point tests, not a polygon test)."""
    area: shapely.Geometry  # (Multi)Polygon
    interior: shapely.Geometry

    @classmethod
    def of(cls, area) -> DrivableArea:
        # GEOS draws the eroded area's arcs as chords, up to 1 cm inside the true arc (8 per quarter)
        # at this radius: the margin keeps the interior within the true one
        return cls.prepared(area, shapely.buffer(area, -(DISC_RADIUS_M + 0.05)))

    @classmethod
    def prepared(cls, area, interior) -> DrivableArea:
        shapely.prepare(area)
        shapely.prepare(interior)
        return cls(area, interior)


def off_road_steps(ego: Footprints, drivable: DrivableArea, maps_from_plan: list | None = None) -> list[list[bool]]:
    """For each trajectory of `ego`, per step, whether the footprint leaves the drivable area;
    `maps_from_plan` (one 3x3 2-D homogeneous transform per trajectory) places each plan's frame in the
    map's. A footprint whose two disc centres are in the interior is inside; the others are tested
    whole, all in one `covers` call."""
    fp = ego.rectangles
    if not len(fp.yaw):
        return ego.split([])
    if maps_from_plan is None:
        R, t = np.broadcast_to(np.eye(2), (len(fp.yaw), 2, 2)), np.zeros((len(fp.yaw), 2))
    else:  # each footprint's own trajectory's transform
        T = np.repeat(np.asarray(maps_from_plan, dtype=float).reshape(-1, 3, 3), ego.lengths, axis=0)
        R, t = T[:, :2, :2], T[:, :2, 2]
    along = DISC_OFFSET_M * np.stack([np.cos(fp.yaw), np.sin(fp.yaw)], axis=1)
    discs = np.concatenate([np.einsum("nij,nj->ni", R, fp.center_xy + s * along) + t for s in (1, -1)])
    inside = shapely.contains_xy(drivable.interior, discs[:, 0], discs[:, 1]).reshape(2, -1).all(axis=0)
    edge = np.flatnonzero(~inside)
    out = np.zeros(len(fp.yaw), bool)
    if len(edge):
        corners = np.einsum("nij,nkj->nki", R[edge], fp.take(edge).corners()) + t[edge, None]
        out[edge] = ~shapely.covers(drivable.area, shapely.polygons(corners))
    return ego.split(out.tolist())


def first_step(steps) -> int | None:
    """The 1-based number of the first True step, None when there is none."""
    return next((i + 1 for i, s in enumerate(steps) if s), None)


def rates(samples: list[tuple[list, list]], window: str) -> dict:
    """{"1s", "2s", "3s"}: the rate of steps where the plan is unsafe and the ground truth is not.

    `samples` are (plan steps, ground-truth steps) of the samples scored (both reaching 3 s). As
    UniAD and ST-P3 count, a step where the ground truth itself is unsafe is not counted against the
    plan, but the sample stays in the denominator. "at": the rate at the horizon's step; "up-to":
    the mean of the per-step rates up to it. NaN without samples.
    """
    if not samples:
        return {k: math.nan for k in HORIZON_STEPS}
    n = max(HORIZON_STEPS.values())
    per_step = np.mean([[bool(p[i]) and not bool(g[i]) for i in range(n)] for p, g in samples], axis=0)
    if window == "at":
        return {k: float(per_step[s - 1]) for k, s in HORIZON_STEPS.items()}
    if window == "up-to":
        return {k: float(per_step[:s].mean()) for k, s in HORIZON_STEPS.items()}
    raise ValueError(f"no safety rates in window {window!r}; they are 'at' (UniAD) or 'up-to' (ST-P3)")
