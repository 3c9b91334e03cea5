"""The map around a keyframe, from the nuScenes map expansion through the devkit's `NuScenesMap`.

`MapLayer(dataset).frame_map(frame)` gives a `FrameMap`: the drivable area, lanes, dividers,
crossings, walkways and stop lines within a radius, in the keyframe's ego frame. Map records are
2-D (world x, y on the ground), so the ego frame here is the ego pose projected onto the ground:
translated to the ego's x, y and rotated by its yaw only, roll and pitch dropped, as the devkit's
own `patch_angle` does. A dataroot without `maps/expansion/<location>.json` gives None and says
so once.

The devkit tests every record of a layer on each query (seconds for a real city); here the devkit
decodes each location's records once (`extract_polygon`, `extract_line`) into an STRtree, loaded on
the first frame of that location, so a frame costs a tree query and a clip.
"""
from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

from openemma.paths import cache_root, dataset_id, write_bytes_whole
from openemma.safety import DrivableArea

log = logging.getLogger(__name__)

DEFAULT_RADIUS_M = 100.0  # 5 s of future at 20 m/s stays inside
POLYGON_LAYERS = ("lane", "ped_crossing", "walkway", "stop_line")
LINE_LAYERS = ("lane_divider", "road_divider")
EXPANSION = "nuScenes-map-expansion-v1.3"
LINESTRING_TYPE, POLYGON_TYPE = 1, 3  # shapely.get_type_id


@dataclass
class FrameMap:
    """Map layers within `radius_m` of a keyframe's ego, in its ego frame (x forward, y left, metres).

    Polygons are closed rings (first vertex repeated), lines polylines, each an (N, 2) float array,
    clipped to the radius; `tokens` names the map records they come from, per layer."""
    sample_token: str
    location: str
    radius_m: float
    drivable_area_ego: Polygon | MultiPolygon  # empty where nothing is drivable; beyond radius_m is not known
    lanes: list[np.ndarray] = field(default_factory=list)
    lane_dividers: list[np.ndarray] = field(default_factory=list)
    road_dividers: list[np.ndarray] = field(default_factory=list)
    ped_crossings: list[np.ndarray] = field(default_factory=list)
    walkways: list[np.ndarray] = field(default_factory=list)
    stop_lines: list[np.ndarray] = field(default_factory=list)
    tokens: dict[str, list[str]] = field(default_factory=dict)


class _LocationIndex:
    """One location's records as shapely geometries in world coordinates, with a tree per layer."""

    def __init__(self, nusc_map):
        self.nusc_map = nusc_map
        self.layers: dict[str, tuple[np.ndarray, np.ndarray, shapely.STRtree]] = {}
        records = {"drivable_area": [(r["token"], nusc_map.extract_polygon(p))
                                     for r in nusc_map.drivable_area for p in r["polygon_tokens"]]}
        for name in POLYGON_LAYERS:
            records[name] = [(r["token"], nusc_map.extract_polygon(r["polygon_token"]))
                             for r in getattr(nusc_map, name)]
        for name in LINE_LAYERS:
            records[name] = [(r["token"], nusc_map.extract_line(r["line_token"])) for r in getattr(nusc_map, name)]
        for name, pairs in records.items():
            pairs = [(t, g) for t, g in pairs if not g.is_empty]  # a few real lines have no nodes
            tokens = np.array([t for t, _ in pairs], dtype=object)
            geoms = np.array([g for _, g in pairs], dtype=object)
            self.layers[name] = (tokens, geoms, shapely.STRtree(geoms))

    def near(self, name: str, disc: Polygon) -> tuple[list[str], np.ndarray]:
        """Tokens of the layer's records that meet `disc`, and their geometries clipped to it."""
        tokens, geoms, tree = self.layers[name]
        idx = tree.query(disc, predicate="intersects")
        return sorted(set(tokens[idx])), shapely.intersection(geoms[idx], disc)


def ground_pose(T_world_ego: np.ndarray) -> np.ndarray:
    """The 3x3 2-D transform world <- ego of an ego pose projected on the ground: its x, y and yaw
    (roll and pitch dropped, as map records are 2-D)."""
    yaw = np.arctan2(T_world_ego[1, 0], T_world_ego[0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, T_world_ego[0, 3]], [s, c, T_world_ego[1, 3]], [0.0, 0.0, 1.0]])


def _pieces(geoms: np.ndarray, type_id: int) -> list[np.ndarray]:
    """Coordinates (N, 2) of each non-empty Polygon exterior (type 3) or LineString (type 1) among
    clipped geometries, multi-parts split, other types (a clip's stray points) dropped."""
    parts = shapely.get_parts(geoms)
    parts = parts[(shapely.get_type_id(parts) == type_id) & ~shapely.is_empty(parts)]
    if type_id == POLYGON_TYPE:
        parts = shapely.get_exterior_ring(parts)
    xy, index = shapely.get_coordinates(parts, return_index=True)
    return np.split(xy, np.flatnonzero(np.diff(index)) + 1) if len(xy) else []


class MapLayer:
    """The map expansion of one dataset, per location (the scene's log `location`), loaded on first use."""

    def __init__(self, dataset):
        self.dataset = dataset
        self.folder = os.path.join(dataset.dataroot, "maps", "expansion")
        self._index: dict[str, _LocationIndex | None] = {}
        self._drivable: dict[str, DrivableArea | None] = {}
        self._said_off = False
        self._lock = threading.RLock()  # the inspector's prefetch, drawing and run threads ask at once

    def _off(self, why: str) -> None:
        if not self._said_off:
            log.warning("map layer off: %s; to turn it on, unzip %s into %s", why, EXPANSION,
                        os.path.join(self.dataset.dataroot, "maps"))
            self._said_off = True

    def _location(self, location: str) -> _LocationIndex | None:
        with self._lock:  # a location decoded once, not by each thread that asks first
            return self._load_location(location)

    def _load_location(self, location: str) -> _LocationIndex | None:
        if location not in self._index:
            path = os.path.join(self.folder, f"{location}.json")
            index = None
            if not os.path.isfile(path):
                self._off(f"no {path}" if os.path.isdir(self.folder) else f"no map expansion in {self.folder}")
            else:
                # the devkit's map module loads matplotlib: imported only when a map is there
                from nuscenes.map_expansion.map_api import NuScenesMap
                try:
                    index = _LocationIndex(NuScenesMap(dataroot=self.dataset.dataroot, map_name=location))
                except Exception as exc:  # noqa: BLE001 - the devkit raises bare Exception on an outdated map
                    self._off(f"the devkit could not load {path}: {type(exc).__name__}: {exc}")
            self._index[location] = index
        return self._index[location]

    def devkit_map(self, location: str):
        """The devkit's `NuScenesMap` of a location (None without the expansion), for its own queries."""
        index = self._location(location)
        return index.nusc_map if index else None

    def drivable_area_world(self, location: str) -> DrivableArea | None:
        """A location's whole drivable area in world coordinates, prepared for many footprint tests; None
        without its map. Off-road checks place each footprint in the world instead of clipping the map
        around every keyframe, and the area is kept in the cache (`_drivable_cache`), so an evaluation
        reads a few kB instead of decoding the map expansion (seconds for a real city)."""
        with self._lock:
            return self._load_drivable(location)

    def _load_drivable(self, location: str) -> DrivableArea | None:
        if location not in self._drivable:
            cache, both = self._drivable_cache(location), None
            if cache is not None and cache.is_file():
                try:
                    both = shapely.get_parts(shapely.from_wkb(cache.read_bytes()))
                except (OSError, shapely.errors.GEOSException):
                    both = None  # damaged: made again below
            if both is not None and len(both) == 2:
                self._drivable[location] = DrivableArea.prepared(*both)
            elif (index := self._location(location)) is not None:
                area = DrivableArea.of(shapely.union_all(index.layers["drivable_area"][1]))
                if cache is not None:
                    write_bytes_whole(cache, shapely.to_wkb(shapely.GeometryCollection([area.area, area.interior])))
                self._drivable[location] = area
            else:
                self._drivable[location] = None
        return self._drivable[location]

    def _drivable_cache(self, location: str) -> Path | None:
        """Where the drivable area of the location's map file is kept."""
        return self.cache_path(location, "drivable", "v3.wkb")

    def cache_path(self, location: str, what: str, version_suffix: str) -> Path | None:
        """Where something made from the location's map file, as it is now (size, mtime), is kept:
        `<cache>/maps/<dataset>/<what>-<location>-<size>-<mtime>-<version_suffix>`; None without the file."""
        try:
            st = os.stat(os.path.join(self.folder, f"{location}.json"))
        except OSError:
            return None
        return (cache_root() / "maps" / dataset_id(self.dataset.dataroot, "maps")
                / f"{what}-{location}-{st.st_size}-{st.st_mtime_ns}-{version_suffix}")

    def frame_map(self, frame, radius_m: float = DEFAULT_RADIUS_M) -> FrameMap | None:
        """The map within `radius_m` of the frame's ego, in its ego frame; None without a map."""
        location = self.dataset.location_of(frame.sample_token)
        index = self._location(location)
        if index is None:
            return None
        world_from_ego = ground_pose(frame.T_world_ego)
        centre_world, R_world_ego = world_from_ego[:2, 2], world_from_ego[:2, :2]
        disc = shapely.Point(*centre_world).buffer(radius_m, quad_segs=16)  # 64 sides: at most 12 cm in at 100 m

        tokens, clipped = {}, {}
        for name in ("drivable_area", *POLYGON_LAYERS, *LINE_LAYERS):
            tokens[name], clipped[name] = index.near(name, disc)
        # (p - centre) @ R is R^T (p - centre) for each row: world to ego
        ego = shapely.transform(np.concatenate(list(clipped.values())), lambda xy: (xy - centre_world) @ R_world_ego)
        ends = np.cumsum([len(g) for g in clipped.values()])
        out = dict(zip(clipped, np.split(ego, ends[:-1])))
        parts = shapely.get_parts(out["drivable_area"])
        drivable = shapely.union_all(parts[shapely.get_type_id(parts) == POLYGON_TYPE])
        if drivable.geom_type not in ("Polygon", "MultiPolygon"):  # nothing drivable within the radius
            drivable = MultiPolygon()
        rings = {name: _pieces(out[name], POLYGON_TYPE) for name in POLYGON_LAYERS}
        lines = {name: _pieces(out[name], LINESTRING_TYPE) for name in LINE_LAYERS}
        return FrameMap(frame.sample_token, location, float(radius_m), drivable, lanes=rings["lane"],
                        lane_dividers=lines["lane_divider"], road_dividers=lines["road_divider"],
                        ped_crossings=rings["ped_crossing"], walkways=rings["walkway"],
                        stop_lines=rings["stop_line"], tokens=tokens)
