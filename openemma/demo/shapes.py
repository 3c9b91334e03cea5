"""Low-poly shapes of road users and street furniture, in the frame of their ground-truth box.

A shape is what both sensors see: coloured planar faces for the camera (bodies, cabins, wheels,
lights and windows as decals a few centimetres proud of their face) and axis-aligned solids for
the LiDAR. The frame is the nuScenes box's: origin at the box centre, x along the length, y along
the width, z up; every face and solid lies inside the box (street furniture has no box).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DECAL_OFFSET_M = 0.02  # decals float this far in front of their face so the depth test keeps them

# Sides of an axis-aligned box: (axis, sign) -> the two in-plane axes (u, v) decals are given in.
_SIDE_AXES = {"+x": (0, 1, (1, 2)), "-x": (0, -1, (1, 2)), "+y": (1, 1, (0, 2)), "-y": (1, -1, (0, 2)),
              "+z": (2, 1, (0, 1)), "-z": (2, -1, (0, 1))}


@dataclass
class Shape:
    face_vertices: np.ndarray  # (F, 4, 3) quads
    face_normals: np.ndarray  # (F, 3) outward unit normals
    face_rgb: np.ndarray  # (F, 3) albedo in [0, 1]
    face_emissive: np.ndarray  # (F,) bool: lights that glow at night
    solid_center: np.ndarray  # (S, 3) LiDAR solids: centre,
    solid_half_m: np.ndarray  # (S, 3) half extents,
    solid_reflectivity: np.ndarray  # (S,) and intensity scale (0-255) of a head-on return
    solid_corners: np.ndarray  # (8 S, 3) the solids' corners
    reach_m: float  # horizontal distance from the origin to the farthest solid corner


class ShapeBuilder:
    def __init__(self):
        self._faces: list[tuple[np.ndarray, np.ndarray, tuple, bool]] = []
        self._solids: list[tuple[np.ndarray, np.ndarray, float]] = []

    def hexahedron(self, corners: np.ndarray, rgb, skip=(), side_rgb: dict | None = None) -> None:
        """Six quads of a convex 8-corner solid; corner index = 4 ix + 2 iy + iz (each 0 or 1)."""
        quads = {"-x": (0, 1, 3, 2), "+x": (4, 6, 7, 5), "-y": (0, 4, 5, 1), "+y": (2, 3, 7, 6),
                 "-z": (0, 2, 6, 4), "+z": (1, 5, 7, 3)}
        centroid = corners.mean(axis=0)
        for side, idx in quads.items():
            if side in skip:
                continue
            quad = corners[list(idx)]
            n = np.cross(quad[2] - quad[0], quad[3] - quad[1])
            n /= np.linalg.norm(n)
            if n @ (quad.mean(axis=0) - centroid) < 0:
                n = -n
            self._faces.append((quad, n, (side_rgb or {}).get(side, rgb), False))

    def box(self, lo, hi, rgb, reflectivity: float | None = None, skip=("-z",), side_rgb=None) -> None:
        """An axis-aligned box from corner `lo` to `hi`; a LiDAR solid too unless reflectivity is None."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        corners = np.array([[(lo, hi)[ix][0], (lo, hi)[iy][1], (lo, hi)[iz][2]]
                            for ix in (0, 1) for iy in (0, 1) for iz in (0, 1)])
        self.hexahedron(corners, rgb, skip, side_rgb)
        if reflectivity is not None:
            self._solids.append(((lo + hi) / 2, (hi - lo) / 2, reflectivity))

    def frustum(self, z0: float, z1: float, half0: float, half1: float, rgb) -> None:
        """A square frustum about the z axis (a traffic cone's body), without its base."""
        corners = np.array([[(-h, h)[ix], (-h, h)[iy], z] for ix in (0, 1) for iy in (0, 1)
                            for z, h in ((z0, half0), (z1, half1))])
        self.hexahedron(corners, rgb, skip=("-z",))

    def solid(self, lo, hi, reflectivity: float) -> None:
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        self._solids.append(((lo + hi) / 2, (hi - lo) / 2, reflectivity))

    def decal(self, lo, hi, side: str, uv0, uv1, rgb, emissive: bool = False) -> None:
        """A rectangle (u0..u1, v0..v1 in the side's in-plane axes) on a side of the box lo..hi."""
        axis, sign, (ua, va) = _SIDE_AXES[side]
        plane = (hi if sign > 0 else lo)[axis] + sign * DECAL_OFFSET_M
        quad = np.zeros((4, 3))
        for i, (u, v) in enumerate(((uv0[0], uv0[1]), (uv1[0], uv0[1]), (uv1[0], uv1[1]), (uv0[0], uv1[1]))):
            quad[i, axis], quad[i, ua], quad[i, va] = plane, u, v
        n = np.zeros(3)
        n[axis] = sign
        self._faces.append((quad, n, rgb, emissive))

    def build(self) -> Shape:
        f = self._faces
        s = self._solids
        center = np.array([c for c, _, _ in s]).reshape(-1, 3)
        half = np.array([h for _, h, _ in s]).reshape(-1, 3)
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        corners = (center[:, None] + half[:, None] * signs).reshape(-1, 3)
        return Shape(
            face_vertices=np.array([q for q, _, _, _ in f]), face_normals=np.array([n for _, n, _, _ in f]),
            face_rgb=np.array([c for _, _, c, _ in f], float), face_emissive=np.array([e for *_, e in f], bool),
            solid_center=center, solid_half_m=half, solid_reflectivity=np.array([r for _, _, r in s], float),
            solid_corners=corners, reach_m=float(np.hypot(corners[:, 0], corners[:, 1]).max(initial=0.0)))


GLASS = (0.20, 0.25, 0.31)
TYRE = (0.05, 0.05, 0.05)
CHASSIS = (0.16, 0.16, 0.17)
TAIL_LIGHT = (0.85, 0.05, 0.04)
HEAD_LIGHT = (1.0, 0.97, 0.85)
PLATE = (0.9, 0.9, 0.85)


def _wheels(b: ShapeBuilder, xs, half_w: float, z_bottom: float, radius: float) -> None:
    """One dark block per axle, a hair wider than the body: wheels from the side, shadow beneath."""
    for x in xs:
        b.box((x - radius, -half_w - 0.01, z_bottom), (x + radius, half_w + 0.01, z_bottom + 2 * radius), TYRE)


def _vehicle_lights(b: ShapeBuilder, lo, hi, lights_on: bool) -> None:
    """Head lights on the +x face and tail lights and plate on the -x face of the body lo..hi."""
    w, zt = hi[1] - lo[1], hi[2]
    for sy in (-1, 1):
        ys = sorted((sy * 0.30 * w, sy * 0.45 * w))
        b.decal(lo, hi, "+x", (ys[0], zt - 0.22), (ys[1], zt - 0.08), HEAD_LIGHT, emissive=lights_on)
        b.decal(lo, hi, "-x", (ys[0], zt - 0.24), (ys[1], zt - 0.08), TAIL_LIGHT, emissive=lights_on)
    b.decal(lo, hi, "-x", (-0.26, zt - 0.42), (0.26, zt - 0.28), PLATE)


def car(wlh, paint, lights_on: bool) -> Shape:
    """A passenger car: body, glazed cabin set back from the bonnet, wheels, lights."""
    w, l, h = wlh
    zb = -h / 2
    b = ShapeBuilder()
    body_lo, body_hi = np.array([-l / 2, -w / 2, zb + 0.28]), np.array([l / 2, w / 2, zb + 0.58 * h])
    _wheels(b, (-0.31 * l, 0.31 * l), w / 2, zb, 0.33)
    b.box(body_lo, body_hi, paint, reflectivity=40.0)
    cab_lo, cab_hi = np.array([-0.38 * l, -0.44 * w, body_hi[2]]), np.array([0.17 * l, 0.44 * w, zb + h])
    b.box(cab_lo, cab_hi, GLASS, reflectivity=12.0, side_rgb={"+z": paint})
    _vehicle_lights(b, body_lo, body_hi, lights_on)
    return b.build()


def truck(wlh, cab_paint, box_rgb, lights_on: bool) -> Shape:
    """A box truck: cab with windscreen in front, a cargo box behind, dark chassis, three axles."""
    w, l, h = wlh
    zb = -h / 2
    b = ShapeBuilder()
    cab_len = 2.3
    _wheels(b, (l / 2 - 1.3, -l / 2 + 2.4, -l / 2 + 1.3), w / 2 - 0.05, zb, 0.5)
    b.box((-l / 2 + 0.4, -w / 2 + 0.2, zb + 0.5), (l / 2 - cab_len, w / 2 - 0.2, zb + 1.05), CHASSIS)
    cab_lo, cab_hi = np.array([l / 2 - cab_len, -w / 2, zb + 0.5]), np.array([l / 2, w / 2, zb + 0.8 * h])
    b.box(cab_lo, cab_hi, cab_paint, reflectivity=45.0)
    b.decal(cab_lo, cab_hi, "+x", (-w / 2 + 0.15, cab_hi[2] - 1.0), (w / 2 - 0.15, cab_hi[2] - 0.15), GLASS)
    for side, sy in (("+y", 1), ("-y", -1)):
        b.decal(cab_lo, cab_hi, side, (l / 2 - 1.3, cab_hi[2] - 0.95), (l / 2 - 0.2, cab_hi[2] - 0.2), GLASS)
    for sy in (-1, 1):
        ys = sorted((sy * 0.32 * w, sy * 0.44 * w))
        b.decal(cab_lo, cab_hi, "+x", (ys[0], zb + 0.75), (ys[1], zb + 0.95), HEAD_LIGHT, emissive=lights_on)
    box_lo, box_hi = np.array([-l / 2, -w / 2, zb + 1.05]), np.array([l / 2 - cab_len - 0.15, w / 2, zb + h])
    b.box(box_lo, box_hi, box_rgb, reflectivity=55.0)
    for sy in (-1, 1):
        ys = sorted((sy * 0.35 * w, sy * 0.47 * w))
        b.decal(box_lo, box_hi, "-x", (ys[0], box_lo[2] + 0.05), (ys[1], box_lo[2] + 0.3), TAIL_LIGHT,
                emissive=lights_on)
    return b.build()


def bus(wlh, paint, lights_on: bool) -> Shape:
    """A rigid city bus: one tall body with a band of windows and a windscreen."""
    w, l, h = wlh
    zb = -h / 2
    b = ShapeBuilder()
    _wheels(b, (l / 2 - 2.5, -l / 2 + 3.0), w / 2, zb, 0.5)
    lo, hi = np.array([-l / 2, -w / 2, zb + 0.35]), np.array([l / 2, w / 2, zb + h])
    b.box(lo, hi, paint, reflectivity=45.0)
    for side in ("+y", "-y"):
        b.decal(lo, hi, side, (-l / 2 + 0.5, zb + 1.3), (l / 2 - 0.4, hi[2] - 0.35), GLASS, emissive=lights_on)
    b.decal(lo, hi, "+x", (-w / 2 + 0.15, zb + 1.2), (w / 2 - 0.15, hi[2] - 0.3), GLASS)
    _vehicle_lights(b, lo, np.array([hi[0], hi[1], zb + 1.1]), lights_on)
    return b.build()


def pedestrian(wlh, shirt, trousers, skin) -> Shape:
    """Legs, torso and head as three boxes inside the person's box."""
    w, l, h = wlh
    zb = -h / 2
    b = ShapeBuilder()
    b.box((-0.12, -0.16, zb), (0.12, 0.16, zb + 0.48 * h), trousers, reflectivity=20.0)
    b.box((-0.14, -0.23, zb + 0.48 * h), (0.14, 0.23, zb + 0.84 * h), shirt, reflectivity=25.0)
    b.box((-0.10, -0.09, zb + 0.86 * h), (0.10, 0.09, zb + h), skin, reflectivity=15.0)
    return b.build()


def traffic_cone(wlh) -> Shape:
    """An orange cone (a square frustum) with a white retro-reflective band on a black base."""
    w, _, h = wlh
    zb = -h / 2
    b = ShapeBuilder()
    b.box((-w / 2, -w / 2, zb), (w / 2, w / 2, zb + 0.04), TYRE)
    taper = lambda z: 0.4 * w - (0.4 * w - 0.06) * (z - 0.04) / (h - 0.04)  # noqa: E731
    zs = (zb + 0.04, zb + 0.45 * h, zb + 0.65 * h, zb + h)
    for (z0, z1), rgb in zip(zip(zs[:-1], zs[1:]), ((1.0, 0.35, 0.05), (0.95, 0.95, 0.95), (1.0, 0.35, 0.05))):
        b.frustum(z0, z1, taper(z0 - zb), taper(z1 - zb), rgb)
    b.solid((-0.3 * w, -0.3 * w, zb), (0.3 * w, 0.3 * w, zb + h), reflectivity=120.0)
    return b.build()


def building(size_lwh, rgb, window_sides, lit_fraction: float, rng: np.random.Generator,
             window_m: float | None = None) -> Shape:
    """A block with windows per floor on the given sides (some lit at night): a band along the
    facade, or separate windows `window_m` wide."""
    l, w, h = size_lwh
    b = ShapeBuilder()
    lo, hi = np.array([-l / 2, -w / 2, 0.0]), np.array([l / 2, w / 2, h])
    b.box(lo, hi, rgb, reflectivity=30.0)
    n_floors = int(h // 3.2)
    for side in window_sides:
        extent = l if side in ("+y", "-y") else w
        if window_m is None:
            spans = [(-extent / 2 + 0.8, extent / 2 - 0.8)]
        else:
            n = max(1, int(extent // (2.2 * window_m)))
            centres = (np.arange(n) - (n - 1) / 2) * extent / n
            spans = [(c - window_m / 2, c + window_m / 2) for c in centres]
        for floor in range(n_floors):
            z0 = 1.0 + floor * 3.2
            for u0, u1 in spans:
                lit = rng.random() < lit_fraction
                b.decal(lo, hi, side, (u0, z0), (u1, z0 + 1.4), (0.95, 0.75, 0.4) if lit else GLASS, emissive=lit)
    return b.build()


def street_lamp(height_m: float, arm_m: float, lamp_on: bool) -> Shape:
    """A pole with an arm over the road (+y) and a lamp head under its end."""
    b = ShapeBuilder()
    grey = (0.35, 0.36, 0.38)
    b.box((-0.09, -0.09, 0.0), (0.09, 0.09, height_m), grey, reflectivity=60.0)
    b.box((-0.06, 0.0, height_m - 0.15), (0.06, arm_m, height_m), grey)
    head_lo, head_hi = np.array([-0.18, arm_m - 0.6, height_m - 0.3]), np.array([0.18, arm_m, height_m - 0.15])
    b.box(head_lo, head_hi, grey, skip=())
    b.decal(head_lo, head_hi, "-z", (-0.14, arm_m - 0.55), (0.14, arm_m - 0.05), (1.0, 0.85, 0.55), emissive=lamp_on)
    return b.build()
