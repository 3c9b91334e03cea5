"""The demo scenes: designed ego manoeuvres in worlds of roads, traffic and street furniture.

Each scene teaches something a planner that only continues the history gets wrong: braking
behind a lead car that stops for pedestrians, slowing into a right turn, yielding to a car that
cuts in and then to an oncoming left turner, pulling away from a red light into a curve at night.
The manoeuvres are fixed; the seed varies the decoration (parked cars, buildings, walkers,
colours). Coordinates are the scene's local frame (right-hand traffic, lanes 3.5 m); `origin`
places that frame in the nuScenes world frame, far from (0, 0) as real logs are.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from openemma.demo import roads, shapes
from openemma.demo.map_expansion import MappedRoad
from openemma.demo.profiles import Motion, Path, Piecewise, lane_change, turn
from openemma.demo.roads import Road
from openemma.demo.world import Agent, GroundPolygon, Lighting, Prop, World

DURATION_S = 20.5  # motions are integrated this long: 40 keyframes from t = 0.1 s
N_KEYFRAMES = 40
FIRST_KEYFRAME_S = 0.1

PAINTS = [(0.90, 0.90, 0.88), (0.68, 0.69, 0.70), (0.07, 0.07, 0.08), (0.33, 0.34, 0.36), (0.10, 0.17, 0.36),
          (0.55, 0.06, 0.06), (0.18, 0.28, 0.20), (0.72, 0.62, 0.44), (0.80, 0.78, 0.72)]
SHIRTS = [(0.75, 0.15, 0.12), (0.15, 0.30, 0.65), (0.85, 0.85, 0.80), (0.12, 0.12, 0.14), (0.85, 0.65, 0.15),
          (0.25, 0.50, 0.30)]
TROUSERS = [(0.10, 0.12, 0.20), (0.20, 0.20, 0.22), (0.40, 0.32, 0.22), (0.05, 0.05, 0.05)]
SKIN = [(0.85, 0.66, 0.52), (0.55, 0.38, 0.26), (0.36, 0.24, 0.16), (0.93, 0.78, 0.66)]


@dataclass
class Scenario:
    name: str
    description: str
    location: str
    world: World
    ego: Motion  # the ego frame's origin (rear axle, on the ground)
    origin: tuple[float, float, float]  # (x, y, yaw) of the local frame in the nuScenes world frame
    start_us: int  # timestamp of scene time 0


class _Builder:
    """Collects a scene's ground layers, agents and props, with seeded decoration."""

    def __init__(self, rng: np.random.Generator, night: bool, base_material: str):
        self.rng, self.night = rng, night
        self.layers: dict[str, list[GroundPolygon]] = {k: [] for k in ("asphalt", "patch", "sidewalk", "fillet",
                                                                       "marking")}
        big = 2000.0
        self.base = GroundPolygon(np.array([[-big, -big], [big, -big], [big, big], [-big, big]]), base_material)
        self.agents: list[Agent] = []
        self.props: list[Prop] = []
        self.lamps: list[np.ndarray] = []
        self.roads: list[MappedRoad] = []

    def pick(self, options):
        return options[self.rng.integers(len(options))]

    # --- road users ------------------------------------------------------------------------
    def car(self, name: str, motion: Motion, lights: bool | None = None) -> Agent:
        wlh = np.array([self.rng.uniform(1.78, 2.0), self.rng.uniform(4.3, 4.9), self.rng.uniform(1.45, 1.75)])
        lit = self.night and (not motion.is_static() if lights is None else lights)
        return self._add(Agent(name, "vehicle.car", wlh, motion, shapes.car(wlh, self.pick(PAINTS), lit)))

    def truck(self, name: str, motion: Motion, lights: bool | None = None) -> Agent:
        wlh = np.array([2.5, self.rng.uniform(7.5, 9.0), self.rng.uniform(3.2, 3.6)])
        lit = self.night and (not motion.is_static() if lights is None else lights)
        box = self.pick([(0.92, 0.92, 0.90), (0.80, 0.80, 0.78), (0.65, 0.20, 0.15), (0.20, 0.35, 0.60)])
        return self._add(Agent(name, "vehicle.truck", wlh, motion, shapes.truck(wlh, self.pick(PAINTS), box, lit)))

    def bus(self, name: str, motion: Motion) -> Agent:
        wlh = np.array([2.9, 12.0, 3.2])
        paint = self.pick([(0.85, 0.75, 0.15), (0.15, 0.35, 0.65), (0.75, 0.15, 0.12)])
        return self._add(Agent(name, "vehicle.bus.rigid", wlh, motion, shapes.bus(wlh, paint, self.night)))

    def pedestrian(self, name: str, motion: Motion) -> Agent:
        wlh = np.array([self.rng.uniform(0.6, 0.75), self.rng.uniform(0.6, 0.8), self.rng.uniform(1.6, 1.9)])
        shape = shapes.pedestrian(wlh, self.pick(SHIRTS), self.pick(TROUSERS), self.pick(SKIN))
        return self._add(Agent(name, "human.pedestrian.adult", wlh, motion, shape))

    def cone(self, name: str, xy) -> Agent:
        wlh = np.array([0.42, 0.42, 0.72])
        return self._add(Agent(name, "movable_object.trafficcone", wlh, Motion.parked(xy, 0.0),
                               shapes.traffic_cone(wlh)))

    def _add(self, agent: Agent) -> Agent:
        self.agents.append(agent)
        return agent

    def parked_row(self, road: Road, side: int, s0: float, s1: float, prefix: str, fill: float = 0.75,
                   trucks: float = 0.1) -> None:
        """Cars (and the odd truck) parked along one kerb, facing the traffic of that side."""
        offset = road.kerb_offset(side) - side * 1.25
        s = s0 + self.rng.uniform(0, 4)
        while s < s1 - 5.0:
            is_truck = self.rng.random() < trucks
            length = 8.5 if is_truck else 4.8
            if self.rng.random() < fill and s + length < s1:
                x, y, yaw = (float(v) for v in road.path.at(s + length / 2))
                xy = (x - np.sin(yaw) * offset, y + np.cos(yaw) * offset)
                heading = yaw if side < 0 else yaw + np.pi
                (self.truck if is_truck else self.car)(f"{prefix}{len(self.agents)}", Motion.parked(xy, heading))
            s += length + self.rng.uniform(1.0, 3.0)

    def walkers(self, road: Road, side: int, s0: float, s1: float, n: int, prefix: str) -> None:
        """Pedestrians strolling along one sidewalk, both ways, never reaching a junction."""
        spans = road.spans(s0, s1)
        for i in range(n):
            offset = road.kerb_offset(side) + side * self.rng.uniform(1.0, road.sidewalk_m - 0.6)
            speed = self.rng.uniform(1.1, 1.6)
            walk = speed * DURATION_S
            start = self.rng.uniform(s0, s1)
            forward = self.rng.random() < 0.5
            lo, hi = (start, start + walk) if forward else (start - walk, start)
            if not any(a <= lo and hi <= b for a, b in spans):
                continue
            path = road.path.offset(offset)
            if not forward:  # walking against the road's direction
                path, start = path.reversed(), path.length_m - start
            self.pedestrian(f"{prefix}{i}", _drive(path, Piecewise.constant(speed), s0=start))

    # --- ground and furniture ----------------------------------------------------------------
    def add_road(self, road: Road, crosswalks=(), stop_lines=()) -> None:
        self.roads.append(MappedRoad(road, tuple(crosswalks), tuple(stop_lines)))
        self.layers["asphalt"] += roads.asphalt(road)
        self.layers["patch"] += roads.patches(road, self.rng)
        self.layers["sidewalk"] += roads.sidewalks(road)
        self.layers["marking"] += roads.markings(road, phase_m=self.rng.uniform(0, roads.DASH_PERIOD_M))
        for s in crosswalks:
            self.layers["marking"] += roads.crosswalk(road, s)
        for s, right in stop_lines:
            self.layers["marking"] += roads.stop_line(road, s, right)

    def junction(self, a: Road, b: Road, s_a: float, s_b: float, radius_m: float) -> None:
        """Rounded kerbs at the four corners where road b crosses road a (at s_a on a, s_b on b)."""
        pa, pb = np.array(a.path.at(s_a)), np.array(b.path.at(s_b))
        ua = np.array([np.cos(pa[2]), np.sin(pa[2])])
        ub = np.array([np.cos(pb[2]), np.sin(pb[2])])
        na, nb = np.array([-ua[1], ua[0]]), np.array([-ub[1], ub[0]])
        for sa in (-1, 1):
            for sb in (-1, 1):
                off_a, off_b = a.kerb_offset(sa), b.kerb_offset(sb)
                # the kerb lines p_a + off_a n_a + x u_a and p_b + off_b n_b + y u_b cross at the corner
                A = np.column_stack([ua, -ub])
                x, _ = np.linalg.solve(A, pb[:2] + off_b * nb - pa[:2] - off_a * na)
                corner = pa[:2] + off_a * na + x * ua
                # away from the junction along a's kerb is towards b's side sb, and vice versa
                dir_a = ua * (1 if np.dot(nb, ua) * sb > 0 else -1)
                dir_b = ub * (1 if np.dot(na, ub) * sa > 0 else -1)
                self.layers["fillet"].append(roads.corner_fillet(corner, dir_a, dir_b, radius_m))

    def buildings(self, road: Road, side: int, s0: float, s1: float, lit: float = 0.0, setback: float = 1.0,
                  sizes=roads.CITY_BLOCKS) -> None:
        self.props += roads.buildings(road, side, s0, s1, self.rng, lit, setback, sizes)

    def lamps_along(self, road: Road, side: int, s0: float, s1: float, spacing: float) -> None:
        props, lamps = roads.street_lamps(road, side, s0, s1, spacing, self.night)
        self.props += props
        self.lamps.append(lamps)

    def world(self, sun_dir=(0.45, -0.45, 0.77)) -> World:
        ground = [self.base] + [p for layer in self.layers.values() for p in layer]
        sun = np.asarray(sun_dir, float)
        lighting = Lighting(self.night, sun / np.linalg.norm(sun),
                            np.concatenate(self.lamps) if self.lamps else np.zeros((0, 3)))
        return World(ground, self.agents, self.props, lighting, self.roads)


def _drive(path: Path, speeds: Piecewise, s0: float = 0.0) -> Motion:
    return Motion(path, speeds, s0_m=s0, duration_s=DURATION_S)


def _speed(*knots: tuple[float, float]) -> Piecewise:
    return Piecewise(tuple(t for t, _ in knots), tuple(v for _, v in knots))


def _translated(path: Path, dxy) -> Path:
    return Path(path.xy + np.asarray(dxy, float), path.yaw_rad, path.s_m)


# ------------------------------------------------------------------------------------------------
def lead_vehicle_braking(rng: np.random.Generator) -> tuple[World, Motion, str]:
    """Straight four-lane street; the lead car brakes hard for pedestrians at a crosswalk."""
    b = _Builder(rng, night=False, base_material="concrete")
    x_int = 105.0  # a side street crosses here
    main = Road(Path.straight((-80.0, 0.0), 0.0, 520.0), lanes_right=2, lanes_left=2, shoulder_m=2.6,
                sidewalk_m=3.5, breaks=((80 + x_int - 4.0, 80 + x_int + 4.0),),
                marking_breaks=((80 + x_int - 8.0, 80 + x_int + 8.0),))
    side = Road(Path.straight((x_int, -150.0), np.pi / 2, 300.0), shoulder_m=0.5,
                breaks=((150 - 9.6, 150 + 9.6),), marking_breaks=((150 - 13.6, 150 + 13.6),))
    b.add_road(main, crosswalks=(80 + x_int - 6.0, 80 + x_int + 6.0),
               stop_lines=((80 + x_int - 9.0, True), (80 + x_int + 8.55, False)))
    b.add_road(side, crosswalks=(150 - 11.6, 150 + 11.6), stop_lines=((150 - 14.1, True), (150 + 13.65, False)))
    b.junction(main, side, 80 + x_int, 150.0, 5.0)

    ego_path = Path.straight((0.0, -1.75), 0.0, 300.0)
    ego = _drive(ego_path, _speed((0, 12), (5.0, 12), (8.5, 0), (12.5, 0), (19.5, 11)))
    b.car("lead", _drive(Path.straight((25.0, -1.75), 0.0, 300.0), _speed((0, 12), (4.2, 12), (7.2, 0), (12.0, 0),
                                                                              (18.0, 12))))
    b.truck("truck-right-lane", _drive(Path.straight((40.0, -5.25), 0.0, 300.0),
                                       _speed((0, 9), (3.5, 9), (7.5, 0), (12.0, 0), (18.0, 10))))
    b.car("oncoming-1", _drive(Path.straight((200.0, 1.75), np.pi, 400.0), _speed((0, 11))))
    b.car("oncoming-2", _drive(Path.straight((330.0, 5.25), np.pi, 400.0), _speed((0, 11))))
    b.car("oncoming-3", _drive(Path.straight((140.0, 5.25), np.pi, 400.0), _speed((0, 10))))
    cross_x = x_int - 6.0
    b.pedestrian("crossing-1", _drive(Path.from_waypoints([(cross_x - 0.6, -12.0), (cross_x - 0.6, 12.0),
                                                           (cross_x - 20, 12.0)]),
                                      _speed((0, 0), (2.6, 0), (3.0, 1.45))))
    b.pedestrian("crossing-2", _drive(Path.from_waypoints([(cross_x + 0.7, -12.5), (cross_x + 0.7, 11.5),
                                                           (cross_x + 20, 11.5)]),
                                      _speed((0, 0), (2.1, 0), (2.5, 1.35))))
    b.pedestrian("waiting-1", Motion.parked((x_int - 8.5, 11.2), -np.pi / 2))
    b.pedestrian("waiting-2", Motion.parked((x_int - 9.5, 11.9), -np.pi / 2 + 0.4))
    b.car("side-street-waiting", Motion.parked((x_int + 1.75, -9.6 - 4.5 - 2.4), np.pi / 2))
    b.car("side-street-queued", Motion.parked((x_int + 1.75, -9.6 - 4.5 - 8.6), np.pi / 2))
    b.car("side-street-north", Motion.parked((x_int - 1.75, 9.6 + 4.5 + 2.4), -np.pi / 2))
    for s0, s1 in ((0.0, 80 + 55.0), (80 + 74.0, 80 + x_int - 12), (80 + x_int + 12, 380.0)):
        b.parked_row(main, -1, s0, s1, "parked-right-")
    for s0, s1 in ((0.0, 80 + x_int - 12), (80 + x_int + 12, 380.0)):
        b.parked_row(main, +1, s0, s1, "parked-left-")
    for i, x in enumerate(np.linspace(58.0, 70.0, 4)):  # a work zone in the right parking lane
        b.cone(f"cone-{i}", (x, -9.6 + 0.6 + 0.4 * i))
    b.walkers(main, -1, 20.0, 80 + x_int - 40, 3, "walker-right-")
    b.walkers(main, +1, 20.0, 80 + x_int - 40, 3, "walker-left-")
    b.walkers(main, -1, 80 + x_int + 12, 420.0, 3, "walker-right-far-")
    b.walkers(main, +1, 80 + x_int + 12, 420.0, 3, "walker-left-far-")
    for sd in (-1, 1):
        b.buildings(main, sd, 10.0, 80 + x_int - 9.0)
        b.buildings(main, sd, 80 + x_int + 9.0, 480.0)
        b.buildings(side, sd, 60.0, 150 - 15.0)
        b.buildings(side, sd, 150 + 15.0, 240.0)
    desc = ("Lead car brakes hard for pedestrians at a crosswalk, ego stops behind it, waits, pulls away; "
            "four-lane street, parked cars, oncoming traffic")
    return b.world(), ego, desc


def right_turn(rng: np.random.Generator) -> tuple[World, Motion, str]:
    """Ego slows from 11 m/s and turns right at a four-way junction, then accelerates away."""
    b = _Builder(rng, night=False, base_material="concrete")
    speeds = _speed((0, 11), (5.5, 11), (9.0, 4.5), (12.8, 4.5), (18.0, 11))
    s_turn = float(_drive(Path.straight((0, 0), 0, 300), speeds).distance_m(9.0)) + 1.0
    radius = 8.0
    ego_path = Path.from_curvature((0.0, -1.75), 0.0, turn(s_turn, -np.pi / 2, radius, 3.5), 300.0)
    s_end = s_turn + 2 * 3.5 + (np.pi / 2 * radius - 3.5)
    x_exit = float(ego_path.at(s_end)[0])
    x_int = x_exit + 1.75  # the cross road's centre: ego leaves in its right lane
    ego = _drive(ego_path, speeds)

    main = Road(Path.straight((-80.0, 0.0), 0.0, 500.0), sidewalk_m=3.0,
                breaks=((80 + x_int - 6.0, 80 + x_int + 6.0),),
                marking_breaks=((80 + x_int - 10.0, 80 + x_int + 10.0),))
    cross = Road(Path.straight((x_int, 200.0), -np.pi / 2, 400.0), shoulder_m=2.5, sidewalk_m=3.0,
                 breaks=((200 - 4.0, 200 + 4.0),), marking_breaks=((200 - 8.0, 200 + 8.0),))
    b.add_road(main, crosswalks=(80 + x_int - 8.0, 80 + x_int + 8.0),
               stop_lines=((80 + x_int - 10.5, True), (80 + x_int + 10.05, False)))
    b.add_road(cross, crosswalks=(200 - 6.0, 200 + 6.0), stop_lines=((200 - 8.5, True), (200 + 8.05, False)))
    b.junction(main, cross, 80 + x_int, 200.0, 3.5)

    b.car("lead-straight", _drive(Path.straight((30.0, -1.75), 0.0, 400.0), _speed((0, 11))))
    # a car two seconds ahead on the ego's own path: it brakes and turns right first
    ahead_s = float(ego.distance_m(2.0))
    b.car("lead-turning", _drive(ego_path, Piecewise(tuple(t - 2.0 for t in speeds.x), speeds.y), s0=ahead_s))
    b.car("oncoming", _drive(Path.straight((200.0, 1.75), np.pi, 400.0), _speed((0, 10))))
    b.truck("oncoming-truck", _drive(Path.straight((265.0, 1.75), np.pi, 400.0), _speed((0, 9))))
    south = Path.straight((x_int - 1.75, 150.0), -np.pi / 2, 400.0)  # southbound lane, from the north
    b.car("ahead-after-turn", _drive(south, _speed((0, 2), (10.0, 7)), s0=150.0 + 22.0))
    b.car("cross-waiting", Motion.parked((x_int + 1.75, -11.0), np.pi / 2))
    b.car("cross-queued", Motion.parked((x_int + 1.75, -17.2), np.pi / 2))
    b.car("cross-north-waiting", Motion.parked((x_int - 1.75, 11.0), -np.pi / 2))
    b.pedestrian("crossing-cross-road", _drive(Path.from_waypoints([(x_int + 8.0, -6.0), (x_int - 7.8, -6.0),
                                                                    (x_int - 7.8, -40.0)]), _speed((0, 1.4))))
    b.pedestrian("corner-waiting", Motion.parked((x_int - 8.2, -5.6), 0.0))
    b.pedestrian("corner-waiting-2", Motion.parked((x_int + 7.5, 5.8), np.pi))
    b.truck("parked-truck", Motion.parked((x_int + 6.0 - 1.25, -45.0), np.pi / 2))
    b.parked_row(cross, -1, 200 + 20.0, 330.0, "parked-cross-right-")
    b.parked_row(cross, +1, 200 + 52.0, 330.0, "parked-cross-left-")
    for i, x in enumerate(np.linspace(x_int - 30.0, x_int - 22.0, 4)):  # around a manhole on the far shoulder
        b.cone(f"cone-{i}", (x, 3.75 - 0.1 * (i % 2)))
    b.walkers(main, -1, 20.0, 80 + x_int - 45, 3, "walker-main-right-")
    b.walkers(main, +1, 20.0, 80 + x_int - 45, 3, "walker-main-left-")
    b.walkers(cross, -1, 200 + 10, 330.0, 3, "walker-cross-")
    for sd in (-1, 1):
        b.buildings(main, sd, 10.0, 80 + x_int - 11.0)
        b.buildings(main, sd, 80 + x_int + 11.0, 420.0)
        b.buildings(cross, sd, 60.0, 200 - 12.0)
        b.buildings(cross, sd, 200 + 12.0, 360.0)
    desc = "Ego slows and turns right at a four-way junction, pedestrians at the corners, cross traffic waiting"
    return b.world(sun_dir=(-0.3, -0.6, 0.74)), ego, desc


def cut_in_and_left_turner(rng: np.random.Generator) -> tuple[World, Motion, str]:
    """A faster car cuts into the ego lane and slows; later an oncoming car turns left across it."""
    b = _Builder(rng, night=False, base_material="concrete")
    x_int = 160.0
    main = Road(Path.straight((-80.0, 0.0), 0.0, 560.0), lanes_right=2, lanes_left=2, sidewalk_m=3.5,
                breaks=((80 + x_int - 4.0, 80 + x_int + 4.0),), marking_breaks=((80 + x_int - 8.0, 80 + x_int + 8.0),))
    cross = Road(Path.straight((x_int, 150.0), -np.pi / 2, 300.0),
                 breaks=((150 - 7.5, 150 + 7.5),), marking_breaks=((150 - 11.5, 150 + 11.5),))
    b.add_road(main, crosswalks=(80 + x_int - 6.0, 80 + x_int + 6.0),
               stop_lines=((80 + x_int - 9.0, True), (80 + x_int + 8.55, False)))
    b.add_road(cross, crosswalks=(150 - 9.5, 150 + 9.5), stop_lines=((150 - 12.0, True), (150 + 11.55, False)))
    b.junction(main, cross, 80 + x_int, 150.0, 5.0)

    ego = _drive(Path.straight((0.0, -5.25), 0.0, 300.0),
                 _speed((0, 12), (6.0, 12), (8.0, 7), (13.0, 7), (15.5, 2.5), (16.5, 2.5), (20.5, 11)))
    s_cut = 5.0 + 15.0 * 3.0  # where the cutter is at t = 3 s
    cutter_path = Path.from_curvature((5.0, -1.75), 0.0, lane_change(s_cut - 5.0, 30.0, -3.5), 420.0)
    b.car("cut-in", _drive(cutter_path, _speed((0, 15), (5.5, 15), (8.0, 8), (14.0, 8), (18.0, 12))))
    # the oncoming left turner: westbound inner lane, 90 degrees left into the cross road southbound
    turner = Path.from_curvature((0.0, 0.0), np.pi, turn(110.0, np.pi / 2, 7.0, 3.0), 260.0)
    s_done = 110.0 + 2 * 3.0 + (np.pi / 2 * 7.0 - 3.0)
    end_x = float(turner.at(s_done)[0])
    turner = _translated(turner, (x_int - 1.75 - end_x, 1.75))
    b.car("left-turner", _drive(turner, _speed((0, 9), (9.0, 9), (12.5, 5), (15.5, 5), (19.0, 10)), s0=0.0))
    b.car("ahead-inner-lane", _drive(Path.straight((40.0, -1.75), 0.0, 500.0), _speed((0, 13))))
    b.car("oncoming-before-turner", _drive(Path.straight((200.0, 1.75), np.pi, 500.0), _speed((0, 10))))
    b.car("oncoming-outer", _drive(Path.straight((300.0, 5.25), np.pi, 500.0), _speed((0, 12))))
    b.bus("oncoming-bus", _drive(Path.straight((420.0, 5.25), np.pi, 500.0), _speed((0, 10))))
    b.car("follower", _drive(Path.straight((-30.0, -1.75), 0.0, 500.0), _speed((0, 11), (8.0, 9), (14.0, 9))))
    b.truck("cross-waiting", Motion.parked((x_int + 1.75, -7.5 - 9.0 - 4.5), np.pi / 2))
    for i, y in enumerate(np.linspace(14.0, 24.0, 5)):  # the cross road's southbound lane is closed north
        b.cone(f"cone-{i}", (x_int - 3.1 + 0.55 * i, y))
    b.pedestrian("corner-1", Motion.parked((x_int - 6.5, -9.0), np.pi / 2))
    b.pedestrian("corner-2", Motion.parked((x_int + 6.8, 9.4), -np.pi / 2))
    b.walkers(main, -1, 20.0, 80 + x_int - 45, 4, "walker-right-")
    b.walkers(main, +1, 20.0, 80 + x_int - 45, 4, "walker-left-")
    b.walkers(main, +1, 80 + x_int + 12, 440.0, 3, "walker-left-far-")
    for sd in (-1, 1):
        b.buildings(main, sd, 10.0, 80 + x_int - 9.0)
        b.buildings(main, sd, 80 + x_int + 9.0, 520.0)
        b.buildings(cross, sd, 40.0, 150 - 13.0)
        b.buildings(cross, sd, 150 + 13.0, 280.0)
    desc = ("A faster car cuts into the ego lane and slows; then an oncoming car turns left across the ego "
            "lane at a junction and the ego yields before accelerating")
    return b.world(sun_dir=(0.6, 0.3, 0.74)), ego, desc


def night_curve(rng: np.random.Generator) -> tuple[World, Motion, str]:
    """Night: waiting at a red light, pulling away, a left-hand curve, slowing behind a truck."""
    b = _Builder(rng, night=True, base_material="grass")
    back = 80.0  # the road starts this far behind the ego
    ego_path = Path.from_curvature((-back, -1.75), 0.0, Piecewise(tuple(back + s for s in (95.0, 105.0, 155.0, 165.0)),
                                                                   (0.0, 1 / 60, 1 / 60, 0.0)), 500.0)
    ego = _drive(ego_path, _speed((0, 0), (2.5, 0), (9.0, 12), (13.5, 12), (16.0, 7.5)), s0=back)
    centre = ego_path.offset(1.75)
    s_cross = back + 9.5  # a side road crosses just ahead of the ego's stop line
    road = Road(centre, shoulder_m=1.5, sidewalk_m=2.0,
                breaks=((s_cross - 4.0, s_cross + 4.0),), marking_breaks=((s_cross - 5.5, s_cross + 5.5),))
    x0, y0, _ = (float(v) for v in centre.at(s_cross))
    side = Road(Path.straight((x0, y0 - 150.0), np.pi / 2, 300.0), breaks=((150 - 5.0, 150 + 5.0),),
                marking_breaks=((150 - 5.0, 150 + 5.0),))
    b.add_road(road, stop_lines=((s_cross - 5.5, True),))
    b.add_road(side)
    b.junction(road, side, s_cross, 150.0, 4.0)

    b.truck("slow-truck", _drive(ego_path, _speed((0, 7.0)), s0=back + 33.0), lights=True)
    b.car("crossing-left-to-right", _drive(Path.straight((x0 - 1.75, y0 + 25.0), -np.pi / 2, 300.0), _speed((0, 11))))
    b.car("crossing-right-to-left", _drive(Path.straight((x0 + 1.75, y0 - 10.0), np.pi / 2, 300.0), _speed((0, 10))))
    oncoming = ego_path.offset(3.5).reversed()
    for i, (s_fwd, v) in enumerate(((back + 400.0, 12.0), (back + 340.0, 11.0), (back + 250.0, 10.0))):
        b.car(f"oncoming-{i + 1}", _drive(oncoming, _speed((0, v)), s0=oncoming.length_m - s_fwd))
    s_broken = back + 62.0
    off = -3.0  # on the right shoulder, half on the kerb
    x, y, yaw = (float(v) for v in ego_path.at(s_broken))
    b.car("broken-down", Motion.parked((x - np.sin(yaw) * off, y + np.cos(yaw) * off), yaw), lights=True)
    for i, ds in enumerate((7.0, 12.0, 17.0)):
        x, y, yaw = (float(v) for v in ego_path.at(s_broken - ds))
        o = off + 0.4 * i
        b.cone(f"cone-{i}", (x - np.sin(yaw) * o, y + np.cos(yaw) * o))
    walk = road.path.offset(road.kerb_offset(-1) - 1.5)
    b.pedestrian("walker-dark", _drive(walk, _speed((0, 1.3)), s0=back + 120.0))
    b.pedestrian("walker-lamp", _drive(walk.reversed(), _speed((0, 1.2)), s0=walk.length_m - back - 60.0))
    b.pedestrian("waiting-at-light", Motion.parked((x0 - 6.2, y0 - 6.0), np.pi / 2))
    b.lamps_along(road, -1, 0.0, 480.0, 38.0)
    b.lamps_along(road, +1, 40.0, 480.0, 76.0)
    b.lamps_along(side, -1, 100.0, 200.0, 40.0)
    for sd in (-1, 1):
        b.buildings(road, sd, 20.0, 460.0, lit=0.35, setback=6.0, sizes=roads.HOUSES)
    desc = ("Night: ego waits at a red light, pulls away into a left-hand curve and slows behind a truck; "
            "broken-down car with cones on the shoulder, pedestrians in the dark")
    return b.world(), ego, desc


SCENES = (
    ("scene-0001", lead_vehicle_braking, "boston-seaport", (1210.0, 860.0, 0.61), 1_533_151_603_547_000),
    ("scene-0002", right_turn, "boston-seaport", (452.0, 1634.0, -1.95), 1_533_152_488_912_000),
    ("scene-0003", cut_in_and_left_turner, "boston-seaport", (1865.0, 1227.0, 2.48), 1_533_153_327_034_000),
    ("scene-0004", night_curve, "boston-seaport", (733.0, 2104.0, -0.42), 1_533_236_971_618_000),
)


def build_scenarios(seed: int, names=None) -> list[Scenario]:
    """The demo scenes (all, or those named), each decorated from its own stream of `seed`."""
    out = []
    for i, (name, design, location, origin, start_us) in enumerate(SCENES):
        if names is not None and name not in names:
            continue
        world, ego, desc = design(np.random.default_rng([seed, i]))
        out.append(Scenario(name, desc, location, world, ego, origin, start_us))
    return out
