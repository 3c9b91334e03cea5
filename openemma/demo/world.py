"""What a synthetic scene is made of, in its local frame (x, y on the ground, z up, metres).

The ground is flat (z = 0) and painted with polygons drawn in list order (base, asphalt, kerbs,
sidewalks, markings). Road users are `Agent`s: annotated, with a nuScenes category, a box size and
a `Motion`. Buildings and lamps are unannotated `Prop`s. The camera and the LiDAR see the same
shapes at the same poses; `World.objects_at` is the one place that poses them.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from openemma.demo.profiles import Motion
from openemma.demo.shapes import Shape

if TYPE_CHECKING:
    from openemma.demo.map_expansion import MappedRoad

# name -> (sRGB albedo in [0, 1], LiDAR intensity of a head-on return, 0-255)
MATERIALS = {
    "asphalt": ((0.30, 0.30, 0.31), 6.0),
    "asphalt_patch": ((0.25, 0.25, 0.26), 5.0),
    "kerb": ((0.72, 0.71, 0.68), 25.0),
    "concrete": ((0.58, 0.57, 0.54), 18.0),
    "grass": ((0.26, 0.36, 0.17), 10.0),
    "paint_white": ((0.86, 0.86, 0.84), 75.0),
    "paint_yellow": ((0.86, 0.66, 0.16), 65.0),
}
MATERIAL_NAMES = tuple(MATERIALS)


@dataclass
class GroundPolygon:
    xy: np.ndarray  # (V, 2) vertices on z = 0, any winding, may be concave
    material: str


@dataclass
class Agent:
    """An annotated road user or object; its box is centred at z = h / 2 above its motion's pose."""
    name: str
    category: str  # nuScenes category name
    wlh: np.ndarray  # width, length, height (m)
    motion: Motion
    shape: Shape


@dataclass
class Prop:
    """Unannotated static furniture (buildings, lamps); the shape's origin sits on the ground."""
    shape: Shape
    xy: tuple[float, float]
    yaw_rad: float


@dataclass
class Lighting:
    night: bool
    sun_dir: np.ndarray = field(default_factory=lambda: np.array([0.4, -0.5, 0.77]))  # towards the sun
    lamps_xyz: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # street lamps (night)


@dataclass
class PosedShape:
    shape: Shape
    T_local_obj: np.ndarray  # 4x4
    owner: int  # index into World.agents, -1 for props


@dataclass
class World:
    ground: list[GroundPolygon]
    agents: list[Agent]
    props: list[Prop]
    lighting: Lighting
    roads: list[MappedRoad] = field(default_factory=list)  # what the map expansion describes

    def agent_boxes_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(A, 3) box centres and (A,) yaws of every agent at scene time t_s."""
        if not self.agents:
            return np.zeros((0, 3)), np.zeros(0)
        poses = np.array([a.motion.pose(t_s) for a in self.agents])  # (A, 3): x, y, yaw
        heights = np.array([a.wlh[2] for a in self.agents])
        return np.column_stack([poses[:, 0], poses[:, 1], heights / 2]), poses[:, 2]

    def objects_at(self, t_s: float) -> list[PosedShape]:
        centers, yaws = self.agent_boxes_at(t_s)
        posed = [PosedShape(a.shape, pose_matrix(c, y), i)
                 for i, (a, c, y) in enumerate(zip(self.agents, centers, yaws))]
        posed += [PosedShape(p.shape, pose_matrix((p.xy[0], p.xy[1], 0.0), p.yaw_rad), -1) for p in self.props]
        return posed


def pose_matrix(xyz, yaw: float) -> np.ndarray:
    """4x4 transform of a pose on the ground: translation xyz (or xy), heading yaw about +z."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:len(xyz), 3] = xyz
    return T
