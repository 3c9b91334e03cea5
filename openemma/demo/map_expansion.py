"""The demo's map in the nuScenes map expansion format (v1.3): `maps/expansion/<location>.json`.

Written from the roads the scenes are built of, so that the devkit's `NuScenesMap` answers for the
demo as it does for a real city. The drivable area is the painted asphalt (roads, and the fillets
at junction corners); lanes run between the lane lines (right-hand traffic: the lanes right of a
road's centreline travel along it), each with its arc-line centreline; a straight-through lane
connector crosses each junction; crossings, stop lines and sidewalks lie where they are painted.
Coordinates are nuScenes world coordinates: each scene's local frame placed by its origin. The
road_segment, road_block, carpark_area and traffic_light tables are empty: the demo has none of
those drawn, and no record refers to them.
"""
from __future__ import annotations

import json
import os
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from shapely.geometry import Polygon
from shapely.ops import unary_union

from openemma.demo import roads
from openemma.demo.profiles import Path
from openemma.demo.roads import Road
from openemma.demo.world import pose_matrix

MAP_VERSION = "1.3"  # the oldest version NuScenesMap accepts
TABLES = ("polygon", "line", "node", "drivable_area", "road_segment", "road_block", "lane", "ped_crossing",
          "walkway", "stop_line", "carpark_area", "road_divider", "lane_divider", "traffic_light", "lane_connector")
CROSSWALK_DEPTH_M = 3.0  # roads.crosswalk's default, the depth every scene paints
STOP_LINE_DEPTH_M = 0.45  # roads.stop_line's bar
STOP_TO_CROSSING_M = 6.0  # a crossing this close beyond a stop line is what the line stops for
ARC_TURN_RAD, ARC_STEP_M = 0.01, 20.0  # a lane's centreline becomes arcs turning at most this much, this long


@dataclass(frozen=True)
class MappedRoad:
    """A road and what the scene paints across it, as arc lengths along its centreline."""
    road: Road
    crosswalks_s: tuple[float, ...] = ()
    stop_lines: tuple[tuple[float, bool], ...] = ()  # (near edge s, stops the lanes right of the centreline)


def _offset_points(path: Path, s: np.ndarray, left_m: float) -> np.ndarray:
    x, y, yaw = path.at(s)
    return np.stack([x - left_m * np.sin(yaw), y + left_m * np.cos(yaw)], 1)


def _band(path: Path, left0_m: float, left1_m: float, s0: float, s1: float) -> np.ndarray:
    """Ring (open: the last vertex is not repeated) of lateral offsets left0..left1 along s0..s1."""
    s = roads.knots(path, s0, s1)
    return np.vstack([_offset_points(path, s, left0_m), _offset_points(path, s, left1_m)[::-1]])


def _arclines(path: Path, left_m: float, s0: float, s1: float, forward: bool) -> list[dict]:
    """A lane centreline as the devkit's arc-line paths: one circular arc per knot interval, from the
    centreline's pose at one knot through its point at the next, so positions never drift."""
    s = roads.knots(path, s0, s1, max_turn_rad=ARC_TURN_RAD, max_step_m=ARC_STEP_M)
    xy = _offset_points(path, s, left_m)
    yaw = path.at(s)[2]
    if not forward:
        xy, yaw = xy[::-1], yaw[::-1] + np.pi
    out = []
    for i in range(len(s) - 1):
        chord = xy[i + 1] - xy[i]
        half = float(np.angle(np.exp(1j * (np.arctan2(chord[1], chord[0]) - yaw[i]))))  # the arc turns twice this
        length = float(np.linalg.norm(chord)) * (half / np.sin(half) if abs(half) > 1e-9 else 1.0)
        start = [float(xy[i, 0]), float(xy[i, 1]), float(yaw[i])]
        end = [float(xy[i + 1, 0]), float(xy[i + 1, 1]), float(yaw[i] + 2 * half)]
        if abs(half) <= 1e-9:
            out.append({"start_pose": start, "end_pose": end, "shape": "LSL", "radius": 999.0,
                        "segment_length": [0.0, length, 0.0]})
        else:
            out.append({"start_pose": start, "end_pose": end, "shape": "LSL" if half > 0 else "RSR",
                        "radius": length / abs(2 * half), "segment_length": [length, 0.0, 0.0]})
    return out


class _MapTables:
    """The records of one location's map; geometry arrives in a scene's local frame and is stored in
    world coordinates."""

    def __init__(self, token: Callable[[], str]):
        self.token = token
        self.tables: dict[str, list[dict]] = {name: [] for name in TABLES}
        self.arcline_path_3: dict[str, list[dict]] = {}
        self.connectivity: dict[str, dict[str, list[str]]] = {}
        self.T_world_local = np.eye(4)  # of the scene being added

    def _world(self, xy_local: np.ndarray) -> np.ndarray:
        return np.asarray(xy_local, float) @ self.T_world_local[:2, :2].T + self.T_world_local[:2, 3]

    def _pose(self, pose_local: list[float]) -> list[float]:
        x, y = self._world(np.array(pose_local[:2]))
        yaw = pose_local[2] + np.arctan2(self.T_world_local[1, 0], self.T_world_local[0, 0])
        return [round(float(x), 4), round(float(y), 4), float(np.arctan2(np.sin(yaw), np.cos(yaw)))]

    def add(self, table: str, **fields) -> str:
        token = self.token()
        self.tables[table].append({"token": token, **fields})
        return token

    def nodes(self, xy_local: np.ndarray) -> list[str]:
        return [self.add("node", x=round(float(x), 4), y=round(float(y), 4)) for x, y in self._world(xy_local)]

    def polygon(self, ring_local: np.ndarray | None, holes_local=(), exterior_nodes: list[str] | None = None) -> str:
        exterior = exterior_nodes if exterior_nodes is not None else self.nodes(ring_local)
        return self.add("polygon", exterior_node_tokens=exterior,
                        holes=[{"node_tokens": self.nodes(h)} for h in holes_local])

    def line(self, xy_local: np.ndarray | None = None, node_tokens: list[str] | None = None) -> str:
        return self.add("line", node_tokens=node_tokens if node_tokens is not None else self.nodes(xy_local))

    def arcline(self, token: str, pieces_local: list[dict]) -> None:
        self.arcline_path_3[token] = [{**p, "start_pose": self._pose(p["start_pose"]),
                                       "end_pose": self._pose(p["end_pose"])} for p in pieces_local]
        self.connectivity.setdefault(token, {"incoming": [], "outgoing": []})

    def connect(self, before: str, after: str) -> None:
        self.connectivity[before]["outgoing"].append(after)
        self.connectivity[after]["incoming"].append(before)

    def json(self) -> dict:
        xy = np.array([[n["x"], n["y"]] for n in self.tables["node"]]).reshape(-1, 2)
        canvas = np.ceil((xy.max(0) if len(xy) else np.zeros(2)) / 10.0) * 10.0 + 10.0
        return {"version": MAP_VERSION, "canvas_edge": [float(canvas[0]), float(canvas[1])], **self.tables,
                "arcline_path_3": self.arcline_path_3, "connectivity": self.connectivity}


def _divider_type(index: int, n_lanes: int, side: str) -> str:
    """The painted line on one side ('inner', towards the centreline, or 'outer') of lane `index`."""
    if side == "inner":
        return "DOUBLE_SOLID_YELLOW" if index == 0 else "SINGLE_DASHED_WHITE"
    return "SINGLE_SOLID_WHITE" if index == n_lanes - 1 else "SINGLE_DASHED_WHITE"


def _lanes(m: _MapTables, road: Road) -> None:
    """Lanes between the marking breaks, their dividers, and connectors straight across each break."""
    path, lw = road.path, road.lane_width_m
    spans = road.spans(markings=True)
    for s0, s1 in spans:
        m.add("road_divider", line_token=m.line(_offset_points(path, roads.knots(path, s0, s1), 0.0)),
              road_segment_token="")
        for direction, n_lanes in ((-1, road.lanes_right), (1, road.lanes_left)):
            for i in range(1, n_lanes):
                nodes = m.nodes(_offset_points(path, roads.knots(path, s0, s1), direction * i * lw))
                m.add("lane_divider", line_token=m.line(node_tokens=nodes),
                      lane_divider_segments=[{"node_token": t, "segment_type": "SINGLE_DASHED_WHITE"} for t in nodes])
    for direction, n_lanes in ((-1, road.lanes_right), (1, road.lanes_left)):
        forward = direction < 0
        for i in range(n_lanes):
            inner_m, outer_m, centre_m = direction * i * lw, direction * (i + 1) * lw, direction * (i + 0.5) * lw
            tokens = []
            for s0, s1 in spans:
                s = roads.knots(path, s0, s1)
                if not forward:
                    s = s[::-1]
                # travelling along the path the lane's left is its inner side; against it, also
                inner = m.nodes(_offset_points(path, s, inner_m))
                outer = m.nodes(_offset_points(path, s, outer_m))
                token = m.add(
                    "lane", polygon_token=m.polygon(None, exterior_nodes=outer + inner[::-1]), lane_type="CAR",
                    from_edge_line_token=m.line(node_tokens=[outer[0], inner[0]]),
                    to_edge_line_token=m.line(node_tokens=[outer[-1], inner[-1]]),
                    left_lane_divider_segments=[{"node_token": t, "segment_type": _divider_type(i, n_lanes, "inner")}
                                                for t in inner],
                    right_lane_divider_segments=[{"node_token": t, "segment_type": _divider_type(i, n_lanes, "outer")}
                                                 for t in outer])
                m.arcline(token, _arclines(path, centre_m, s0, s1, forward))
                tokens.append(token)
            for k in range(len(spans) - 1):
                b0, b1 = spans[k][1], spans[k + 1][0]
                conn = m.add("lane_connector", polygon_token=m.polygon(_band(path, inner_m, outer_m, b0, b1)))
                m.arcline(conn, _arclines(path, centre_m, b0, b1, forward))
                before, after = (tokens[k], tokens[k + 1]) if forward else (tokens[k + 1], tokens[k])
                m.connect(before, conn)
                m.connect(conn, after)


def _painted(m: _MapTables, mapped: MappedRoad) -> None:
    """Crossings, the stop lines before them (or before the junction), and the sidewalks."""
    road, path, lw = mapped.road, mapped.road.path, mapped.road.lane_width_m
    crossings = []
    for s in mapped.crosswalks_s:
        ring = _band(path, road.right_edge_m, road.left_edge_m, s - CROSSWALK_DEPTH_M / 2, s + CROSSWALK_DEPTH_M / 2)
        crossings.append((s, m.add("ped_crossing", polygon_token=m.polygon(ring), road_segment_token="")))
    for s, right in mapped.stop_lines:
        lo, hi = (-road.lanes_right * lw, 0.0) if right else (0.0, road.lanes_left * lw)
        ahead = [tok for c, tok in crossings
                 if (0.0 < c - s <= STOP_TO_CROSSING_M if right else 0.0 < s - c <= STOP_TO_CROSSING_M)]
        # no crossing ahead: the scenes stop there for the junction's lights (traffic_light is empty)
        m.add("stop_line", polygon_token=m.polygon(_band(path, lo, hi, s, s + STOP_LINE_DEPTH_M)),
              stop_line_type="PED_CROSSING" if ahead else "TRAFFIC_LIGHT", ped_crossing_tokens=ahead,
              traffic_light_tokens=[], road_block_token="")
    for s0, s1 in road.spans():
        for side in (-1, 1):
            edge = road.kerb_offset(side)
            m.add("walkway", polygon_token=m.polygon(_band(path, edge, edge + side * road.sidewalk_m, s0, s1)))


def _drivable_area(m: _MapTables, ground) -> None:
    """One record per scene: the union of its asphalt (taken in the local frame, where the pieces meet
    exactly)."""
    union = unary_union([Polygon(g.xy) for g in ground if g.material == "asphalt"])
    parts = list(getattr(union, "geoms", [union]))
    tokens = [m.polygon(np.asarray(p.exterior.coords)[:-1], [np.asarray(h.coords)[:-1] for h in p.interiors])
              for p in parts]
    m.add("drivable_area", polygon_tokens=tokens)


def write_map_expansion(dataroot: str, scenarios, token: Callable[[], str]) -> list[str]:
    """Write `<dataroot>/maps/expansion/<location>.json` for the scenarios' locations; returns the paths.

    `token` makes record tokens (the dataset writer's, so one seed gives the same bytes)."""
    by_location: dict[str, _MapTables] = defaultdict(lambda: _MapTables(token))
    for sc in scenarios:
        m = by_location[sc.location]
        ox, oy, oyaw = sc.origin
        m.T_world_local = pose_matrix((ox, oy), oyaw)
        _drivable_area(m, sc.world.ground)
        for mapped in sc.world.roads:
            _lanes(m, mapped.road)
            _painted(m, mapped)
    folder = os.path.join(dataroot, "maps", "expansion")
    os.makedirs(folder, exist_ok=True)
    paths = []
    for location, m in sorted(by_location.items()):
        paths.append(os.path.join(folder, f"{location}.json"))
        with open(paths[-1], "w") as fh:
            json.dump(m.json(), fh, separators=(",", ":"))
    return paths
