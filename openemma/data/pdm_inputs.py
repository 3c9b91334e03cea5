"""What `openemma.pdm` needs of a nuScenes keyframe: boxes at 10 Hz, the route's lanes, the ego's states.

- `interpolated_boxes`: the annotated boxes (every category) of the keyframe and the keyframes of the
  next 4 s, in the keyframe's ego frame, interpolated at 10 Hz along each instance (centre and yaw
  linear in time between two keyframes that both annotate it, its speed that motion's; a box annotated
  in one of them only stands at that keyframe's step, with the devkit's velocity). Never
  extrapolated: the steps end at the last keyframe.
- `lane_map`: the map expansion's lanes and lane connectors (their polygons; their arc-line paths,
  discretised every 0.5 m, as centrelines), intersections (road segments marked `is_intersection`,
  and lane connectors) and road blocks, decoded once per location through the devkit's
  `NuScenesMap` and kept in the cache as JSON and WKB (`_lanes_data`, by the map file's size and
  mtime, as `MapLayer` keeps the drivable area), so that later processes read that instead of the
  whole map expansion. nuScenes has no route, so the route is what the logged ego drove: the lanes its
  positions from 1 s before to 8 s after the keyframe lie in (of overlapping lanes, the one whose
  centreline is nearest), in the order it reached them, then the first lane out of the last; the
  route's centreline chains their arc-line paths. On-route (for DDC) are those lanes, the lanes
  within 1 m of them that run the same way (start-to-end directions less than 90 degrees apart), the
  other lanes out of the last, and the road blocks the positions lie in (the demo's map has none).
- `pdm_scores`: the entry point, one keyframe's plan scored against its logged trajectory;
  `pdm_scores_many`: a planning group's plans in one pass (the same values, for less).

The inputs are the same for every plan on a keyframe, and much of them is per scene: the keyframes a
group asks for that are not kept yet are read together, scene by scene (`_read_keyframes`: the boxes
of all of them in one pass over the scene's annotations, the logged trajectories and histories as one
batch of splines), and each logged trajectory is judged in the same pass as the group's plans
(`pdm.score_many_judged`) and kept with them, so that every later plan on a keyframe, the baseline's
among them, is judged alone; a stored plan's states, EC's previous, start from the kept values of its
keyframe). Each keyframe read on its own
(`cached=False`, `_read_inputs`) gives the same scores, bit for bit (tests/test_pdm_scene_inputs.py).
"""
from __future__ import annotations

import base64
import functools
import json
import logging
import threading
import weakref
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import shapely

from openemma.data.dataset import LIDAR, Dataset
from openemma.data.maps import MapLayer, ground_pose
from openemma.geometry import invert
from openemma.paths import write_bytes_whole
from openemma.pdm import (DT_S, HORIZON_S, Agents, EgoStates, Judged, Keyframe, LaneMap, PdmScores, absent_scores,
                          points_in_polygons, run_starts, score_many_judged, time_grid)
from openemma.safety import CENTER_AHEAD_OF_LIDAR_M, Rectangles

log = logging.getLogger(__name__)

AGENT_CATEGORIES = ("vehicle.", "human.", "animal")  # NAVSIM's agents (vehicle, pedestrian, bicycle); the rest static
ROUTE_BEFORE_KEYFRAMES, ROUTE_AFTER_KEYFRAMES = 2, 16  # 1 s before, 8 s after
ROUTE_SPACING_M = 1.0  # logged positions densified to this spacing, so that no short lane is skipped
NEIGHBOUR_M = 1.0
ROUTE_CACHE = 256  # routes assembled, per location
CENTRELINE_STEP_M = 0.5
CENTRELINE_REACH_M = 150.0  # of the route's centreline, the part this near the keyframe's ego is kept
_SAME_STEP_S = DT_S / 2  # a keyframe's boxes stand at the 10 Hz step nearest its time


def _next_rows(key: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For keys numbered so that a box's next keyframe is key + 1: each row's row there (-1: none), and
    whether a row is some row's next."""
    order = np.argsort(key)
    at = np.searchsorted(key[order], key + 1)
    found = at < len(key)
    nxt = np.where(found, order[np.minimum(at, len(key) - 1)], -1)
    nxt = np.where(found & (key[np.maximum(nxt, 0)] == key + 1), nxt, -1)
    has_prev = np.zeros(len(key), bool)
    has_prev[nxt[nxt >= 0]] = True
    return nxt, has_prev


def interpolated_boxes(ds: Dataset, sample_token: str, horizon_s: float = HORIZON_S) -> Agents:
    """The annotated boxes of the next `horizon_s` at 10 Hz in this keyframe's ego frame (step 0 = it)."""
    scene = ds.scene_of(sample_token)
    index = ds.sample_tokens(scene).index(sample_token)
    T_world_ego, stamps = ds.scene_poses(scene)
    t_kf = (stamps - stamps[index]) * 1e-6
    later = np.flatnonzero(t_kf[index:] >= horizon_s - _SAME_STEP_S)  # keyframes are 0.5 s apart, give or take ms
    stop = index + (int(later[0]) + 1 if len(later) else len(t_kf) - index)
    ann = ds.annotations(scene, range(index, stop), invert(T_world_ego[index]))
    ix = ds.index
    kf = ann.keyframe - index  # 0 .. stop - index - 1
    t_step = time_grid(0.0, min(horizon_s, float(t_kf[stop - 1]) + _SAME_STEP_S))
    kf_t = t_kf[index:stop]
    n_kf = len(kf_t)
    instance = np.asarray(ix.ann_instance[ann.rows], dtype=np.int64).reshape(-1)
    # each box's row in the next keyframe, by (instance, keyframe) keys
    key = instance * (n_kf + 1) + kf
    nxt, has_prev = _next_rows(key)
    # the steps of each keyframe's interval (the last keyframe's steps belong to the interval before it)
    seg_of_step = np.clip(np.searchsorted(kf_t, t_step + _SAME_STEP_S, side="right") - 1, 0, max(n_kf - 2, 0))
    first = np.searchsorted(seg_of_step, np.arange(n_kf + 1))
    seg = np.minimum(kf, max(n_kf - 2, 0))
    late = (kf == n_kf - 1) & (n_kf > 1)  # boxes of the last keyframe: its nearest step only, if new there
    counts = np.where(late & has_prev, 0, first[seg + 1] - first[seg])
    row = np.repeat(np.arange(len(key)), counts)
    step = np.repeat(first[seg], counts) + np.arange(counts.sum()) - np.repeat(run_starts(counts), counts)
    near_own = np.abs(t_step[step] - kf_t[kf[row]]) < _SAME_STEP_S
    moving = (nxt[row] >= 0) & ~late[row]
    keep = moving | near_own
    row, step, moving = row[keep], step[keep], moving[keep]
    b = np.where(moving, nxt[row], row)
    ta, tb = kf_t[kf[row]], kf_t[np.minimum(kf[row] + 1, n_kf - 1)]
    alpha = np.where(moving, np.clip((t_step[step] - ta) / np.where(moving, tb - ta, 1.0), 0.0, 1.0), 0.0)
    ca, cb = ann.center[row, :2], ann.center[b, :2]
    dyaw = np.angle(np.exp(1j * (ann.yaw[b] - ann.yaw[row])))
    devkit_speed = np.linalg.norm(np.nan_to_num(np.asarray(ix.ann_velocity[ann.rows[row]], dtype=float)), axis=1) \
        if len(row) else np.zeros(0)
    speed = np.where(moving, np.linalg.norm(cb - ca, axis=1) / np.where(moving, tb - ta, 1.0), devkit_speed)
    center, yaw = ca + alpha[:, None] * (cb - ca), ann.yaw[row] + alpha * dyaw
    order = np.argsort(step, kind="stable")
    row = row[order]
    tracks, track = np.unique(instance[row], return_inverse=True)
    agent_category = np.array([c.startswith(AGENT_CATEGORIES) for c in ix.categories], dtype=bool)
    return Agents(step[order], Rectangles(center[order], yaw[order], ann.wlh[row][:, [1, 0]]), track.reshape(-1),
                  speed[order], agent_category[ann.category[row]],
                  ix.instance_token[tracks], len(t_step))


def interpolated_boxes_many(ds: Dataset, scene: str, indices: list[int], horizon_s: float = HORIZON_S
                            ) -> list[Agents]:
    """`interpolated_boxes` of the keyframes of one scene at positions `indices`, in one vectorised pass
    over their annotations (each keyframe's read in its own ego frame, as `interpolated_boxes` reads
    them; every later operation elementwise, or a lookup or stable sort within one keyframe's rows)."""
    if not indices:
        return []
    T_world_ego, stamps = ds.scene_poses(scene)
    ix = ds.index
    parts = []  # per keyframe: (annotations, keyframe times, steps' times, `first` of each interval)
    for index in indices:
        t_kf = (stamps - stamps[index]) * 1e-6
        later = np.flatnonzero(t_kf[index:] >= horizon_s - _SAME_STEP_S)
        stop = index + (int(later[0]) + 1 if len(later) else len(t_kf) - index)
        ann = ds.annotations(scene, range(index, stop), invert(T_world_ego[index]))
        t_step = time_grid(0.0, min(horizon_s, float(t_kf[stop - 1]) + _SAME_STEP_S))
        kf_t = t_kf[index:stop]
        n_kf = len(kf_t)
        seg_of_step = np.clip(np.searchsorted(kf_t, t_step + _SAME_STEP_S, side="right") - 1, 0, max(n_kf - 2, 0))
        parts.append((ann, index, kf_t, t_step, np.searchsorted(seg_of_step, np.arange(n_kf + 1))))
    sizes = np.array([len(p[0].rows) for p in parts])
    batch = np.repeat(np.arange(len(parts)), sizes)
    rows_ix = np.concatenate([p[0].rows for p in parts])
    kf = np.concatenate([p[0].keyframe - p[1] for p in parts])
    center_all = np.concatenate([p[0].center for p in parts])
    yaw_all = np.concatenate([p[0].yaw for p in parts])
    wlh_all = np.concatenate([p[0].wlh for p in parts])
    category = np.concatenate([p[0].category for p in parts])
    n_kf_of = np.array([len(p[2]) for p in parts])
    kf_off = run_starts(n_kf_of)  # each keyframe's first row in the laid-out times
    first_off = kf_off + np.arange(len(parts))  # `first` has n_kf + 1 entries
    steps_of = np.array([len(p[3]) for p in parts])
    step_off = run_starts(steps_of)
    kf_t_all, t_step_all = np.concatenate([p[2] for p in parts]), np.concatenate([p[3] for p in parts])
    first_all = np.concatenate([p[4] for p in parts])
    n_kf = n_kf_of[batch]
    instance = np.asarray(ix.ann_instance[rows_ix], dtype=np.int64).reshape(-1)
    # each box's row in its keyframe's next keyframe, by (keyframe asked, instance, keyframe) keys
    width = int(n_kf_of.max()) + 1
    key = (batch * (int(instance.max(initial=0)) + 1) + instance) * width + kf
    nxt, has_prev = _next_rows(key)
    seg = np.minimum(kf, np.maximum(n_kf - 2, 0))
    late = (kf == n_kf - 1) & (n_kf > 1)  # boxes of the last keyframe: its nearest step only, if new there
    at_seg = first_all[first_off[batch] + seg]
    counts = np.where(late & has_prev, 0, first_all[first_off[batch] + seg + 1] - at_seg)
    row = np.repeat(np.arange(len(key)), counts)
    step = np.repeat(at_seg, counts) + np.arange(counts.sum()) - np.repeat(run_starts(counts), counts)
    b_row = batch[row]
    near_own = np.abs(t_step_all[step_off[b_row] + step] - kf_t_all[kf_off[b_row] + kf[row]]) < _SAME_STEP_S
    moving = (nxt[row] >= 0) & ~late[row]
    keep = moving | near_own
    row, step, moving, b_row = row[keep], step[keep], moving[keep], b_row[keep]
    b = np.where(moving, nxt[row], row)
    ta = kf_t_all[kf_off[b_row] + kf[row]]
    tb = kf_t_all[kf_off[b_row] + np.minimum(kf[row] + 1, n_kf[row] - 1)]
    t_here = t_step_all[step_off[b_row] + step]
    alpha = np.where(moving, np.clip((t_here - ta) / np.where(moving, tb - ta, 1.0), 0.0, 1.0), 0.0)
    ca, cb = center_all[row, :2], center_all[b, :2]
    dyaw = np.angle(np.exp(1j * (yaw_all[b] - yaw_all[row])))
    devkit_speed = np.linalg.norm(np.nan_to_num(np.asarray(ix.ann_velocity[rows_ix[row]], dtype=float)), axis=1) \
        if len(row) else np.zeros(0)
    speed = np.where(moving, np.linalg.norm(cb - ca, axis=1) / np.where(moving, tb - ta, 1.0), devkit_speed)
    center, yaw = ca + alpha[:, None] * (cb - ca), yaw_all[row] + alpha * dyaw
    order = np.argsort(b_row * (int(steps_of.max()) + 1) + step, kind="stable")  # by step within each keyframe
    row, step, b_row, center, yaw, speed = row[order], step[order], b_row[order], center[order], yaw[order], speed[order]
    tracks, track = np.unique(b_row * (int(instance.max(initial=0)) + 1) + instance[row], return_inverse=True)
    track = track.reshape(-1)
    track_batch = tracks // (int(instance.max(initial=0)) + 1)
    tracks = tracks % (int(instance.max(initial=0)) + 1)
    track_first = np.searchsorted(track_batch, np.arange(len(parts) + 1))
    agent_category = np.array([c.startswith(AGENT_CATEGORIES) for c in ix.categories], dtype=bool)
    is_agent = agent_category[category[row]]
    lw = wlh_all[row][:, [1, 0]]
    cut = np.searchsorted(b_row, np.arange(len(parts) + 1))
    out = []
    for q in range(len(parts)):
        lo, hi = cut[q], cut[q + 1]
        out.append(Agents(step[lo:hi], Rectangles(center[lo:hi], yaw[lo:hi], lw[lo:hi]),
                          track[lo:hi] - track_first[q], speed[lo:hi], is_agent[lo:hi],
                          ix.instance_token[tracks[track_first[q]:track_first[q + 1]]], int(steps_of[q])))
    return out


# --------------------------------------------------------------------------- the map's lanes
LANES_CACHE_VERSION = 3  # bump it when what `_lanes_data` keeps changes (its fields, CENTRELINE_STEP_M)
MAX_LANES_CACHE_BYTES = 512 << 20  # Boston's lanes are a few MB; a file beyond this is not one we wrote


def _lanes_data(nusc_map) -> dict:
    """What `_LaneIndex` needs of a location's map expansion, as JSON (geometries as hex WKB, exact): the
    lanes' and lane connectors' tokens and polygons, their intersection area, the road blocks, the lanes'
    centrelines (`_discretised`: their arc-line paths every 0.5 m, as float64 bytes in base64) and their
    outgoing lanes. Kept in the cache (`_lanes_cache`), so that an evaluation reads it instead of decoding
    the whole map expansion and discretising the lanes it meets with the devkit (seconds for a real city)."""
    records = [r for r in nusc_map.lane] + [r for r in nusc_map.lane_connector]
    polygons = [nusc_map.extract_polygon(r["polygon_token"]) for r in records]
    keep = [i for i, g in enumerate(polygons) if not g.is_empty and g.is_valid]
    tokens = [records[i]["token"] for i in keep]
    n_lanes = len(nusc_map.lane)
    connectors = [polygons[i] for i in keep if i >= n_lanes]
    crossings = [nusc_map.extract_polygon(r["polygon_token"]) for r in nusc_map.road_segment
                 if r.get("is_intersection")]
    intersections = shapely.union_all([*connectors, *crossings]) if connectors or crossings \
        else shapely.GeometryCollection()
    blocks = [g for g in (nusc_map.extract_polygon(r["polygon_token"]) for r in nusc_map.road_block)
              if not g.is_empty]
    wkb = functools.partial(shapely.to_wkb, hex=True)
    lines = [_discretised(nusc_map.arcline_path_3.get(t, [])) for t in tokens]
    centrelines = {"xy": base64.b64encode(np.concatenate([np.zeros((0, 2)), *lines]).tobytes()).decode(),
                   "start": [0, *np.cumsum([len(q) for q in lines]).tolist()]}
    return {"version": LANES_CACHE_VERSION, "tokens": tokens, "polygons": [wkb(polygons[i]) for i in keep],
            "centrelines": centrelines, "intersections": wkb(intersections), "blocks": [wkb(g) for g in blocks],
            "outgoing": {t: nusc_map.connectivity[t]["outgoing"] for t in tokens if t in nusc_map.connectivity}}


def _lanes_cache(maps: MapLayer, location: str) -> Path | None:
    """Where `_lanes_data` of the location's map file is kept."""
    return maps.cache_path(location, "lanes", f"v{LANES_CACHE_VERSION}.json")


def _read_lanes_cache(path: Path | None) -> dict | None:
    """The kept `_lanes_data`, or None where there is none of this version or it cannot be read (made again)."""
    if path is None or not path.is_file():
        return None
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_LANES_CACHE_BYTES + 1)
        data = json.loads(raw) if len(raw) <= MAX_LANES_CACHE_BYTES else None
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("version") == LANES_CACHE_VERSION else None


def _discretised(paths: list) -> np.ndarray:
    """(k, 2) points of a lane's arc-line paths every 0.5 m, as the devkit's `NuScenesMap.discretize_lanes`
    gives them (empty for a lane without a path)."""
    from nuscenes.map_expansion.arcline_path_utils import discretize_lane  # the devkit loads lazily

    try:
        poses = discretize_lane(paths, CENTRELINE_STEP_M)
    except (KeyError, ValueError, AssertionError):  # a lane without an arc-line path
        poses = []
    return np.array([p[:2] for p in poses], dtype=float).reshape(-1, 2)


class _LaneIndex:
    """One location's lanes and lane connectors, intersections and road blocks (`_lanes_data`), decoded once."""

    def __init__(self, data: dict):
        self.tokens = list(data["tokens"])
        self.row_of = {t: i for i, t in enumerate(self.tokens)}
        self.polygons = np.asarray(shapely.from_wkb(data["polygons"]), dtype=object).reshape(-1)
        shapely.prepare(self.polygons)
        self.tree = shapely.STRtree(self.polygons)
        self.intersections = shapely.from_wkb(data["intersections"])
        shapely.prepare(self.intersections)
        self.blocks = np.asarray(shapely.from_wkb(data["blocks"]), dtype=object).reshape(-1)
        self.block_tree = shapely.STRtree(self.blocks)
        self._outgoing: dict[str, list] = data["outgoing"]
        xy = np.frombuffer(base64.b64decode(data["centrelines"]["xy"]), dtype=float).reshape(-1, 2)
        start = data["centrelines"]["start"]
        self._centrelines: dict[int, np.ndarray] = {r: xy[start[r]:start[r + 1]] for r in range(len(self.tokens))}
        self._routes: dict[tuple, tuple] = {}
        self._lock = threading.RLock()

    def centreline(self, row: int) -> np.ndarray:
        """(k, 2) points of a lane's arc-line path every 0.5 m (empty where the map has none)."""
        return self._centrelines[row]

    def ends(self, row: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The first and last point of `centreline(row)` (None where it has fewer than two): a lane's
        direction, all that is wanted of most neighbours."""
        line = self._centrelines[row]
        return (line[0], line[-1]) if len(line) > 1 else None

    def route_parts(self, route: tuple[int, ...], blocks: tuple[int, ...]):
        """(on-route mask, chained centreline or None, road-block area) of a route: consecutive keyframes
        of a scene mostly drive one route, so each is assembled once."""
        key = (route, blocks)
        with self._lock:
            if key in self._routes:
                return self._routes[key]
        on_route = np.zeros(len(self.tokens), dtype=bool)
        line = None
        if route:
            after = self.outgoing(route[-1])
            chain = list(route) + after[:1]
            on_route[chain + after] = True
            pieces = [q for q in (self.centreline(r) for r in chain) if len(q)]
            line = _drop_repeats(np.vstack(pieces)) if pieces else None
            _same_way_neighbours(self, list(route), on_route)
        area = shapely.union_all(self.blocks[list(blocks)]) if blocks else shapely.GeometryCollection()
        if not area.is_empty:
            shapely.prepare(area)
        with self._lock:
            if len(self._routes) >= ROUTE_CACHE:
                self._routes.pop(next(iter(self._routes)))
            self._routes[key] = (on_route, line, area)
        return on_route, line, area

    def outgoing(self, row: int) -> list[int]:
        token = self.tokens[row]
        if token not in self._outgoing:  # as the devkit's `get_outgoing_lane_ids` says of a lane it lacks
            raise ValueError(f"{token} is not a valid lane.")
        return [self.row_of[t] for t in self._outgoing[token] if t in self.row_of]


_INDEXES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # MapLayer -> {location: _LaneIndex | None}
_INDEX_LOCK = threading.Lock()


def _lane_index(maps: MapLayer, location: str) -> _LaneIndex | str:
    """The location's lanes, decoded on first use, or why there are none."""
    with _INDEX_LOCK:
        per_location = _INDEXES.setdefault(maps, {})
        if location not in per_location:
            per_location[location] = _load_lane_index(maps, location)
        return per_location[location]


def _load_lane_index(maps: MapLayer, location: str) -> _LaneIndex | str:
    """The location's lanes from the cache, else from the devkit's map (and kept in the cache)."""
    cache = _lanes_cache(maps, location)
    data = _read_lanes_cache(cache)
    if data is not None:
        try:
            return _LaneIndex(data)
        except Exception as exc:  # noqa: BLE001 - a damaged cache (a truncated write, an edit): made again
            log.info("the kept lanes of %s are damaged (%s: %s); reading the map again", location,
                     type(exc).__name__, exc)
    try:
        nusc_map = maps.devkit_map(location)
        if nusc_map is None:
            return f"no map expansion for {location} in the dataroot"
        data = _lanes_data(nusc_map)
        if cache is not None:
            try:
                write_bytes_whole(cache, json.dumps(data).encode())
            except OSError as exc:  # a cache that cannot be written: decoded again next time
                log.warning("lanes of %s not kept in %s: %s", location, cache, exc)
        return _LaneIndex(data)
    except Exception as exc:  # noqa: BLE001 - a damaged map file: its terms are absent, and say so
        log.warning("lanes of the %s map expansion not read: %s: %s", location, type(exc).__name__, exc)
        return f"the map expansion of {location} has lanes that cannot be read"


def lane_map(ds: Dataset, maps: MapLayer | None, sample_token: str) -> tuple[LaneMap | None, str]:
    """The keyframe's `LaneMap` (the route from its logged positions), or None and why."""
    if maps is None:
        return None, "no map layer"
    location = ds.location_of(sample_token)
    index, drivable = _lane_index(maps, location), maps.drivable_area_world(location)
    if isinstance(index, str):
        return None, index
    if drivable is None:
        return None, f"no map expansion for {location} in the dataroot"
    scene = ds.scene_of(sample_token)
    i = ds.sample_tokens(scene).index(sample_token)
    T_world_ego, _ = ds.scene_poses(scene)
    logged = T_world_ego[max(0, i - ROUTE_BEFORE_KEYFRAMES):i + ROUTE_AFTER_KEYFRAMES + 1, :2, 3]
    points = _densify(logged, ROUTE_SPACING_M)
    route = tuple(_route(index, points))
    blocks = tuple(np.unique(index.block_tree.query(shapely.points(points), predicate="intersects")[1]).tolist()) \
        if len(index.blocks) else ()
    on_route, line, route_area = index.route_parts(route, blocks)
    centreline = None
    if line is not None:
        near = np.flatnonzero(np.linalg.norm(line - T_world_ego[i, :2, 3], axis=1) <= CENTRELINE_REACH_M)
        if len(near) > 1:  # the stretch a 4 s plan can reach
            centreline = line[near[0]:near[-1] + 1]
    return LaneMap(ground_pose(T_world_ego[i]), drivable, index.tree, on_route, route_area, index.intersections,
                   centreline), ""


def _route(index: _LaneIndex, points: np.ndarray) -> list[int]:
    """The lanes the logged positions lie in, in the order reached; where lanes overlap at a point, the
    one with the nearest centreline point."""
    candidates, inside = points_in_polygons(index.tree, points)
    p, column = np.nonzero(inside)
    if not len(p):
        return []
    lane = candidates[column]
    several = np.flatnonzero(np.bincount(p, minlength=len(points)) > 1)
    chosen = dict(zip(p.tolist(), lane.tolist()))  # the last of each point's lanes, unless it has several
    if len(several):
        # each (point, lane) pair of those points: the gap to the lane's nearest centreline point, found
        # lane by lane for all its points at once; the point takes its first lane of the least gap
        lo, hi = np.searchsorted(p, several), np.searchsorted(p, several, side="right")  # p ascends
        rows = np.concatenate([np.arange(a, b) for a, b in zip(lo.tolist(), hi.tolist())])
        gap = np.full(len(rows), np.inf)
        for r in np.unique(lane[rows]).tolist():
            mine = np.flatnonzero(lane[rows] == r)
            if len(c := index.centreline(r)):
                gap[mine] = np.min(np.linalg.norm(c[None] - points[p[rows[mine]]][:, None], axis=2), axis=1)
        at = 0
        for q, n in zip(several.tolist(), (hi - lo).tolist()):
            chosen[q] = int(lane[rows[at + int(np.argmin(gap[at:at + n]))]])
            at += n
    route: list[int] = []
    for q in sorted(chosen):
        if chosen[q] not in route:
            route.append(chosen[q])
    return route


def _same_way_neighbours(index: _LaneIndex, route: list[int], on_route: np.ndarray) -> None:
    """Mark the lanes within NEIGHBOUR_M of a route lane that run its way (a parallel lane of one road)."""
    r, c = index.tree.query(index.polygons[route], predicate="dwithin", distance=NEIGHBOUR_M)
    for rr, cc in zip(np.asarray(route)[r].tolist(), c.tolist()):
        if on_route[cc]:
            continue
        a, b = index.ends(rr), index.ends(cc)
        if a is not None and b is not None and float(np.dot(a[1] - a[0], b[1] - b[0])) > 0:
            on_route[cc] = True


def _drop_repeats(xy: np.ndarray) -> np.ndarray:
    keep = np.concatenate(([True], np.any(np.abs(np.diff(xy, axis=0)) > 1e-6, axis=1)))
    return xy[keep]


def _densify(xy: np.ndarray, spacing_m: float) -> np.ndarray:
    """A polyline's points every `spacing_m` along it (its vertices kept), so a query misses no lane."""
    if len(xy) < 2:
        return xy.reshape(-1, 2)
    s = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))))
    at = np.union1d(s, np.arange(0.0, s[-1], spacing_m))
    return np.stack([np.interp(at, s, xy[:, 0]), np.interp(at, s, xy[:, 1])], 1)


# --------------------------------------------------------------------------- the entry point
KEYFRAME_CACHE = 512  # keyframes whose inputs are kept, per dataset (a planning group, its baseline, EC's previous)


@dataclass(frozen=True)
class _Inputs:
    """What scoring any plan on one keyframe needs besides the plan, the same for every plan: read once."""
    stamp_us: int
    speed0_mps: float | None
    curvature0_per_m: float | None
    ahead_m: float
    future_xy: np.ndarray
    future_t_s: np.ndarray
    logged: EgoStates | None  # of the dataset's own future
    history: EgoStates | None
    agents: Agents | None
    why_agents: str
    lanes: LaneMap | None
    why_map: str
    logged_judged: Judged | None = None  # the logged trajectory's own terms (`pdm.score_many_judged`'s), where found

    def keyframe(self, logged: EgoStates | None = None, why_no_logged: str = "") -> Keyframe:
        return Keyframe(logged, self.agents, self.lanes, self.history, why_no_agents=self.why_agents,
                        why_no_map=self.why_map, why_no_logged=why_no_logged)


class _Cache:
    """One dataset's keyframe inputs (by token and map layer, least recently used dropped), its keyframes'
    starting values (`_start` but the motion, by token: what integrating a stored plan needs) and its
    scenes' annotation counts."""

    def __init__(self):
        self.keyframes: OrderedDict = OrderedDict()
        self.starts: OrderedDict = OrderedDict()
        self.annotation_counts: dict[str, int] = {}
        self.lock = threading.Lock()

    def keep_start(self, token: str, values: tuple) -> None:
        with self.lock:
            self.starts[token] = values
            self.starts.move_to_end(token)
            while len(self.starts) > KEYFRAME_CACHE:
                self.starts.popitem(last=False)


_CACHES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # Dataset -> _Cache
_CACHES_LOCK = threading.Lock()


def _cache(ds: Dataset) -> _Cache:
    with _CACHES_LOCK:
        if ds not in _CACHES:
            _CACHES[ds] = _Cache()
        return _CACHES[ds]


def clear_cache(ds: Dataset | None = None) -> None:
    """Forget the keyframe inputs kept for `ds` (None: for every dataset); the next scores read them again."""
    with _CACHES_LOCK:
        if ds is None:
            _CACHES.clear()
        else:
            _CACHES.pop(ds, None)


def _scene_annotation_count(ds: Dataset, scene_name: str) -> int:
    s = next(s for s in ds.index.scenes if s["name"] == scene_name)
    starts = ds.index.sample_ann_start
    return int(starts[s["first"] + s["count"]]) - int(starts[s["first"]])


def _start(ds: Dataset, token: str, scene: str, i: int):
    """(the keyframe's ego motion, time (us), t = 0's speed and curvature, the footprint's centre ahead of
    the ego origin): what integrating a plan on it needs."""
    _, stamps = ds.scene_poses(scene)
    motion = ds.ego_motion(token)
    ahead_m = float(ds.T_ego_sensor(token, LIDAR)[0, 3]) + CENTER_AHEAD_OF_LIDAR_M
    # t = 0's speed and curvature: the last step's, unknown at a scene's first keyframe
    v0, k0 = (motion.speed_mps, motion.curvature_per_m) if motion.n_past else (None, None)
    return motion, int(stamps[i]), v0, k0, ahead_m


def _why_no_agents(n_scene_annotations: int, motion) -> str:
    """Why a keyframe has no boxes at 10 Hz ("": it has them)."""
    if n_scene_annotations == 0:
        return "the scene has no annotations (a test split)"
    return "no annotated keyframe after this one" if motion.n_future == 0 else ""


def _read_inputs(ds: Dataset, token: str, scene: str, i: int, maps: MapLayer | None, counts: dict) -> _Inputs:
    """One keyframe's inputs, read on their own (the path `cached=False` takes, and the reference the
    per-scene reading `_read_scene` must equal)."""
    motion, stamp, v0, k0, ahead_m = _start(ds, token, scene, i)
    gt = np.asarray(motion.future_xy, dtype=float).reshape(-1, 2)
    logged = EgoStates.from_xy(gt, motion.future_t_s[:len(gt)], v0, ahead_m, timestamp_us=stamp) if len(gt) else None
    history = EgoStates.history(motion.past_xy, motion.past_t_s, v0, ahead_m) if motion.n_past else None
    if scene not in counts:
        counts[scene] = _scene_annotation_count(ds, scene)
    why_agents = _why_no_agents(counts[scene], motion)
    agents = None if why_agents else interpolated_boxes(ds, token)
    lanes, why_map = lane_map(ds, maps, token)
    return _Inputs(stamp, v0, k0, ahead_m, gt, np.asarray(motion.future_t_s, dtype=float), logged, history, agents,
                   why_agents, lanes, why_map)


def _read_keyframes(ds: Dataset, scene: str, indices: list[int], maps: MapLayer | None, counts: dict
                    ) -> list[_Inputs]:
    """The inputs of some keyframes of one scene (positions `indices`), read together: equal to each one's
    `_read_inputs` (the logged trajectories are judged with the group's plans, `pdm_scores_many`)."""
    tokens = ds.sample_tokens(scene)
    starts = [_start(ds, tokens[i], scene, i) for i in indices]
    cache = _cache(ds)
    for i, (_, *values) in zip(indices, starts):
        cache.keep_start(tokens[i], tuple(values))
    gts = [np.asarray(motion.future_xy, dtype=float).reshape(-1, 2) for motion, *_ in starts]
    splined = [r for r, gt in enumerate(gts) if len(gt)]
    logged = dict(zip(splined, EgoStates.from_xy_many([
        (gts[r], starts[r][0].future_t_s[:len(gts[r])], starts[r][2], starts[r][4], starts[r][1]) for r in splined])))
    past = [r for r, (motion, *_) in enumerate(starts) if motion.n_past]
    history = dict(zip(past, EgoStates.history_many([
        (starts[r][0].past_xy, starts[r][0].past_t_s, starts[r][2], starts[r][4]) for r in past])))
    if scene not in counts:
        counts[scene] = _scene_annotation_count(ds, scene)
    inputs, boxed = [], []  # boxed: the keyframes whose boxes are interpolated, below
    for r, (i, (motion, stamp, v0, k0, ahead_m)) in enumerate(zip(indices, starts)):
        agents, why_agents = None, _why_no_agents(counts[scene], motion)
        if not why_agents:
            boxed.append(r)
        lanes, why_map = lane_map(ds, maps, tokens[i])
        inputs.append(_Inputs(stamp, v0, k0, ahead_m, gts[r], np.asarray(motion.future_t_s, dtype=float),
                              logged.get(r), history.get(r), agents, why_agents, lanes, why_map))
    for r, agents in zip(boxed, interpolated_boxes_many(ds, scene, [indices[r] for r in boxed])):
        inputs[r] = replace(inputs[r], agents=agents)
    return inputs


def _inputs_many(ds: Dataset, wanted: list[tuple[str, str, int]], maps: MapLayer | None, cached: bool = True
                 ) -> list[_Inputs]:
    """The inputs of each (token, scene, position) keyframe: kept ones from the cache, the others read
    together scene by scene and kept (`cached=False`: each read afresh on its own, kept nowhere; the
    scores are the same)."""
    if not cached:
        return [_read_inputs(ds, token, scene, i, maps, {}) for token, scene, i in wanted]
    cache = _cache(ds)
    found: dict[str, _Inputs] = {}
    with cache.lock:
        for token, _, _ in wanted:
            key = (token, id(maps), maps)  # the layer itself kept in the key: its id is not reused while cached
            hit = cache.keyframes.get(key)
            if hit is not None:
                cache.keyframes.move_to_end(key)
                found[token] = hit
    missing: dict[str, dict[int, str]] = {}
    for token, scene, i in wanted:
        if token not in found:
            missing.setdefault(scene, {})[i] = token
    for scene, by_index in missing.items():
        indices = sorted(by_index)
        values = _read_keyframes(ds, scene, indices, maps, cache.annotation_counts)
        with cache.lock:
            for i, value in zip(indices, values):
                found[by_index[i]] = value
                cache.keyframes[(by_index[i], id(maps), maps)] = value
            while len(cache.keyframes) > KEYFRAME_CACHE:
                cache.keyframes.popitem(last=False)
    return [found[token] for token, _, _ in wanted]


def _inputs(ds: Dataset, token: str, scene: str, i: int, maps: MapLayer | None, cached: bool = True) -> _Inputs:
    """One keyframe's `_inputs_many`."""
    return _inputs_many(ds, [(token, scene, i)], maps, cached)[0]


def pdm_scores(ds: Dataset, frame_or_token, plan, gt_future_xy=None, maps: MapLayer | None = None, *,
               plan_kind: Literal["pairs", "xy"] = "pairs", previous: EgoStates | None = None) -> PdmScores:
    """NAVSIM's sub-scores, PDMS and EPDMS of one keyframe's plan: (speed, curvature) pairs one per 0.5 s
    (`plan_kind="pairs"`), or points at t = 0.5, 1.0, ... s in the keyframe's ego frame (`"xy"`), against
    the logged trajectory (`gt_future_xy`, default the dataset's), the annotations and `maps`' map.
    `previous`: the `states` of the same run's PdmScores at the keyframe before, for EC."""
    return pdm_scores_many(ds, [(frame_or_token, plan, gt_future_xy)], maps, plan_kind=plan_kind,
                           previous=[previous])[0]


def pdm_scores_many(ds: Dataset, requests, maps: MapLayer | None = None, *,
                    plan_kind: Literal["pairs", "xy"] = "pairs", previous=None, cached: bool = True
                    ) -> list[PdmScores]:
    """`pdm_scores` of a group of (frame or token, plan, gt_future_xy or None) requests of one run, scored
    in one pass (`openemma.pdm.score_many`). EC: a request whose keyframe directly follows the request
    before it in the group (same scene) takes that plan as its previous; else `previous[i]` (None: no EC).
    Each keyframe's inputs (boxes at 10 Hz, its route's lanes, the logged trajectory and history, and that
    trajectory's own terms) are read once per dataset, with the group's other keyframes of its scene, and
    kept for the next plans on it (`cached=False`: each read afresh on its own; the scores are the same)."""
    previous = list(previous) if previous is not None else [None] * len(requests)
    plans, keyframes, prior, out, where = [], [], [], [None] * len(requests), []
    wanted = []  # (token, scene, position in it) of each request
    for frame_or_token, _, _ in requests:
        token = getattr(frame_or_token, "sample_token", frame_or_token)
        scene = ds.scene_of(token)
        wanted.append((token, scene, ds.sample_tokens(scene).index(token)))
    before = None  # (scene, keyframe index, states) of the request before
    inputs_of = _inputs_many(ds, wanted, maps, cached)
    for r, ((_, plan, gt_future_xy), (token, scene, i), inputs) in enumerate(zip(requests, wanted, inputs_of)):
        states, keyframe = _plan_on(inputs, plan, gt_future_xy, plan_kind)
        if states is None:
            out[r], before = keyframe, None
            continue
        follows = before is not None and before[0] == scene and before[1] + 1 == i
        prior.append(before[2] if follows else previous[r])
        plans.append(states)
        keyframes.append(keyframe)
        where.append(r)
        before = (scene, i, states)
    scores, humans = score_many_judged(plans, keyframes, prior)
    for r, s, keyframe, human in zip(where, scores, keyframes, humans):
        out[r] = s
        if cached and human is not None and inputs_of[r].logged_judged is None \
                and keyframe.logged is inputs_of[r].logged:
            _keep_judged(ds, wanted[r][0], maps, inputs_of[r], human)  # the dataset's own logged trajectory
    return out


def _keep_judged(ds: Dataset, token: str, maps: MapLayer | None, inputs: _Inputs, judged: Judged) -> None:
    """Keep the logged trajectory's judgement with the keyframe's kept inputs (if they are still these),
    so that the next plans on the keyframe are judged alone."""
    cache = _cache(ds)
    key = (token, id(maps), maps)
    with cache.lock:
        if cache.keyframes.get(key) is inputs:
            cache.keyframes[key] = replace(inputs, logged_judged=judged)


def plan_states(ds: Dataset, frame_or_token, plan, *, plan_kind: Literal["pairs", "xy"] = "pairs"
                ) -> EgoStates | None:
    """The plan's ego states on its keyframe, as `pdm_scores` integrates them (None for a plan with values
    that are not finite): the `previous` of the same run's next keyframe, from a stored plan."""
    token = getattr(frame_or_token, "sample_token", frame_or_token)
    cache = _cache(ds)
    with cache.lock:
        values = cache.starts.get(token)  # kept where the keyframe's inputs were read (the group before)
    if values is None:
        scene = ds.scene_of(token)
        _, *values = _start(ds, token, scene, ds.sample_tokens(scene).index(token))
        cache.keep_start(token, tuple(values))
    stamp, v0, k0, ahead_m = values
    plan = np.asarray(plan, dtype=float).reshape(-1, 2)
    if not np.isfinite(plan).all():
        return None
    return _integrated(plan, plan_kind, stamp, v0, k0, ahead_m)


def _integrated(plan: np.ndarray, plan_kind: str, stamp_us: int, v0, k0, ahead_m: float) -> EgoStates:
    if plan_kind == "pairs":
        return EgoStates.from_pairs(plan, v0, k0, ahead_m, timestamp_us=stamp_us)
    return EgoStates.from_xy(plan, 0.5 * np.arange(1, len(plan) + 1), v0, ahead_m, timestamp_us=stamp_us)


def _states(inputs: _Inputs, plan: np.ndarray, plan_kind: str) -> EgoStates:
    return _integrated(plan, plan_kind, inputs.stamp_us, inputs.speed0_mps, inputs.curvature0_per_m, inputs.ahead_m)


def _plan_and_keyframe(ds: Dataset, token: str, scene: str, i: int, plan, gt_future_xy, maps, plan_kind):
    """(the plan's EgoStates, the `Keyframe` to score it on), or (None, absent scores) for a plan that
    cannot be scored."""
    return _plan_on(_inputs(ds, token, scene, i, maps), plan, gt_future_xy, plan_kind)


def _plan_on(inputs: _Inputs, plan, gt_future_xy, plan_kind):
    """`_plan_and_keyframe` on the keyframe's inputs."""
    plan = np.asarray(plan, dtype=float).reshape(-1, 2)
    if not np.isfinite(plan).all():
        return None, absent_scores("the plan holds values that are not finite numbers")
    states = _states(inputs, plan, plan_kind)
    logged, why_logged = inputs.logged, "no logged future (the scene's last keyframe)"
    if gt_future_xy is not None:
        gt = np.asarray(gt_future_xy, dtype=float).reshape(-1, 2)
        if not (gt.shape == inputs.future_xy.shape and np.array_equal(gt, inputs.future_xy)):
            logged = None
            if len(gt):
                t_gt = inputs.future_t_s[:len(gt)] if len(gt) <= len(inputs.future_t_s) \
                    else 0.5 * np.arange(1, len(gt) + 1)
                logged = EgoStates.from_xy(gt, t_gt, inputs.speed0_mps, inputs.ahead_m, timestamp_us=inputs.stamp_us)
    keyframe = inputs.keyframe(logged, why_logged)
    if logged is inputs.logged and inputs.logged_judged is not None:  # the dataset's own: judged once
        keyframe = replace(keyframe, logged_judged=inputs.logged_judged)
    return states, keyframe
