"""LIDAR_TOP sweeps ray-cast against the world: 32 beams like the HDL-32E nuScenes uses.

Rays leave the sensor at 32 elevations from -30.67 to +10.67 degrees and a fixed set of azimuth
columns; each ray returns the nearest of the ground plane (intensity from the ground material
under the hit: paint is bright) and the axis-aligned solids of every shape (slab test in the
solid's frame). Rays are laid out column by column, so the rays that can see an object are one
contiguous slice found from the object's azimuth extent: a sweep costs a slice per nearby
object, not rays x objects. A sweep is instantaneous at its timestamp. Points are written in the
LiDAR frame as nuScenes' `.pcd.bin`: float32 x, y, z, intensity (0-255), ring (0 = lowest beam).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from openemma.demo.world import MATERIAL_NAMES, MATERIALS, PosedShape, World

BEAM_ELEVATIONS_DEG = np.linspace(-30.67, 10.67, 32)
MAX_RANGE_M = 80.0
RANGE_NOISE_M = 0.015
DROPOUT = 0.015
MAP_RESOLUTION_M = 0.1
_GROUND_REFLECTIVITY = np.array([MATERIALS[m][1] for m in MATERIAL_NAMES])


class MaterialMap:
    """The ground's materials rasterised top-down, for the intensity of ground returns."""

    def __init__(self, world: World, margin_m: float = 5.0):
        detail = world.ground[1:]  # the first polygon is the base that covers everything
        pts = np.concatenate([p.xy for p in detail]) if detail else np.zeros((1, 2))
        self.origin = pts.min(axis=0) - margin_m
        size = np.ceil((pts.max(axis=0) + margin_m - self.origin) / MAP_RESOLUTION_M).astype(int)
        self.base = MATERIAL_NAMES.index(world.ground[0].material)
        self.raster = np.full((size[1], size[0]), self.base, np.uint8)
        for poly in detail:
            px = np.round((poly.xy - self.origin) / MAP_RESOLUTION_M * 8).astype(np.int32)
            cv2.fillPoly(self.raster, [px], MATERIAL_NAMES.index(poly.material), shift=3)

    def material_at(self, xy: np.ndarray) -> np.ndarray:
        ij = np.floor((xy - self.origin) / MAP_RESOLUTION_M).astype(np.int64)
        h, w = self.raster.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
        out = np.full(len(xy), self.base, np.uint8)
        out[inside] = self.raster[ij[inside, 1], ij[inside, 0]]
        return out


@dataclass
class Sweep:
    points_lidar: np.ndarray  # (N, 5) float32 x, y, z, intensity, ring
    owner: np.ndarray  # (N,) agent index of each point, -1 for ground and props
    rays_on_agent: np.ndarray  # (A,) rays whose path would meet each agent before the ground
    hits_on_agent: np.ndarray  # (A,) of those, the rays it actually returned (not occluded)


def _slab(origin_obj: np.ndarray, dirs_obj: np.ndarray, center: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(R, S) entry distances of R rays into S axis-aligned boxes (inf where they miss or start inside)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / dirs_obj[:, None, :]
        t1 = (center - half - origin_obj) * inv
        t2 = (center + half - origin_obj) * inv
    t_near = np.minimum(t1, t2).max(axis=2)
    t_far = np.maximum(t1, t2).min(axis=2)
    return np.where((t_far >= t_near) & (t_near > 0), t_near, np.inf)


class Lidar:
    """A spinning 32-beam LiDAR on the ego car (`T_ego_lidar`), `n_columns` azimuth steps per turn."""

    def __init__(self, T_ego_lidar: np.ndarray, n_columns: int):
        self.T_ego_lidar = np.asarray(T_ego_lidar, float)
        self.n_columns = n_columns
        self.azimuth_rad = 2 * np.pi * np.arange(n_columns) / n_columns
        el = np.radians(BEAM_ELEVATIONS_DEG)
        az = self.azimuth_rad[:, None]
        self.dirs_lidar = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                    np.sin(el) * np.ones_like(az)], -1)  # (C, 32, 3), column-major

    def scan(self, world: World, materials: MaterialMap, t_s: float, T_local_ego: np.ndarray,
             columns: np.ndarray, rng: np.random.Generator) -> Sweep:
        """One sweep at scene time t_s over the given (sorted) azimuth columns."""
        n_beams = len(BEAM_ELEVATIONS_DEG)
        T_local_lidar = T_local_ego @ self.T_ego_lidar
        R, origin = T_local_lidar[:3, :3], T_local_lidar[:3, 3]
        dirs_lidar = self.dirs_lidar[columns].reshape(-1, 3)
        dirs = dirs_lidar @ R.T
        with np.errstate(divide="ignore"):
            t_best = np.where(dirs[:, 2] < 0, -origin[2] / dirs[:, 2], np.inf)
        t_best[t_best > MAX_RANGE_M] = np.inf
        t_ground = t_best.copy()
        owner = np.full(len(dirs), -1, np.int32)
        reflect = np.full(len(dirs), np.nan)  # nan: a ground return

        posed = [p for p in world.objects_at(t_s) if len(p.shape.solid_center)]
        n_agents = len(world.agents)
        rays_on = np.zeros(n_agents, np.int64)
        for p, cols in self._column_windows(posed, np.linalg.inv(T_local_lidar), columns):
            sel = (cols[:, None] * n_beams + np.arange(n_beams)).ravel()
            R_obj, t_obj = p.T_local_obj[:3, :3], p.T_local_obj[:3, 3]
            t_solid = _slab(R_obj.T @ (origin - t_obj), dirs[sel] @ R_obj, p.shape.solid_center, p.shape.solid_half_m)
            nearest = t_solid.argmin(axis=1)
            t_shape = t_solid[np.arange(len(sel)), nearest]
            t_shape[t_shape > MAX_RANGE_M] = np.inf
            if p.owner >= 0:
                rays_on[p.owner] += int(np.count_nonzero(t_shape < t_ground[sel]))
            win = t_shape < t_best[sel]
            idx = sel[win]
            t_best[idx], owner[idx], reflect[idx] = t_shape[win], p.owner, p.shape.solid_reflectivity[nearest[win]]

        hit = np.isfinite(t_best) & (rng.random(len(t_best)) > DROPOUT)
        t = t_best[hit] + rng.normal(0.0, RANGE_NOISE_M, hit.sum())
        d_hit = dirs[hit]
        on_ground = np.isnan(reflect[hit])
        xy_ground = origin[:2] + t[on_ground, None] * d_hit[on_ground, :2]
        refl = reflect[hit]
        refl[on_ground] = _GROUND_REFLECTIVITY[materials.material_at(xy_ground)]
        incidence = np.where(on_ground, np.abs(d_hit[:, 2]), 0.7)
        intensity = np.clip(np.round(refl * (0.4 + 0.6 * incidence) * rng.lognormal(0.0, 0.25, len(t))), 0, 255)
        ring = np.tile(np.arange(n_beams), len(columns))[hit]
        points = np.column_stack([t[:, None] * dirs_lidar[hit], intensity, ring]).astype(np.float32)
        hits_on = np.bincount(owner[hit][owner[hit] >= 0], minlength=n_agents)[:n_agents]
        return Sweep(points, owner[hit], rays_on, hits_on)

    def _column_windows(self, posed: list[PosedShape], T_lidar_local: np.ndarray, columns: np.ndarray):
        """(shape, indices into `columns`) for each shape in range: the columns within its azimuth extent."""
        T = T_lidar_local[None] @ np.array([p.T_local_obj for p in posed])  # (P, 4, 4) lidar <- object
        reach = np.array([p.shape.reach_m for p in posed])
        dist = np.hypot(T[:, 0, 3], T[:, 1, 3])
        keep = np.flatnonzero(dist - reach < MAX_RANGE_M)
        if not len(keep):
            return []
        counts = np.array([len(posed[i].shape.solid_corners) for i in keep])
        owner = np.repeat(np.arange(len(keep)), counts)
        corners = np.concatenate([posed[i].shape.solid_corners for i in keep])
        c = np.einsum("nij,nj->ni", T[keep][owner, :3, :3], corners) + T[keep][owner, :3, 3]
        az_centre = np.arctan2(T[keep, 1, 3], T[keep, 0, 3])
        rel = np.mod(np.arctan2(c[:, 1], c[:, 0]) - az_centre[owner] + np.pi, 2 * np.pi) - np.pi
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        lo = np.minimum.reduceat(rel, starts) + az_centre
        hi = np.maximum.reduceat(rel, starts) + az_centre
        surround = (hi - lo > np.pi) | (dist[keep] < reach[keep])  # the sensor is next to or inside it
        col_az = self.azimuth_rad[columns]
        lo, hi = np.mod(lo, 2 * np.pi), np.mod(hi, 2 * np.pi)
        i_lo, i_hi = np.searchsorted(col_az, lo), np.searchsorted(col_az, hi, side="right")
        n = len(columns)
        out = []
        for k, i in enumerate(keep):
            if surround[k]:
                cols = np.arange(n)
            elif lo[k] <= hi[k]:
                cols = np.arange(i_lo[k], i_hi[k])
            else:  # the extent wraps through azimuth 0
                cols = np.r_[np.arange(i_lo[k], n), np.arange(0, i_hi[k])]
            if len(cols):
                out.append((posed[i], cols))
        return out


def points_in_boxes(points: np.ndarray, centers: np.ndarray, yaws: np.ndarray, wlh: np.ndarray) -> np.ndarray:
    """(A,) number of (N, 3) points inside each yawed box (nuScenes' `points_in_box`, edges inclusive)."""
    counts = np.zeros(len(centers), np.int64)
    for i, (c, yaw, (w, l, h)) in enumerate(zip(centers, yaws, wlh)):
        d = points[:, :3] - c
        near = np.abs(d[:, 0]) + np.abs(d[:, 1]) <= (w + l) * 0.71 + 0.01
        if not near.any():
            continue
        dn = d[near]
        x = np.cos(yaw) * dn[:, 0] + np.sin(yaw) * dn[:, 1]
        y = -np.sin(yaw) * dn[:, 0] + np.cos(yaw) * dn[:, 1]
        counts[i] = np.count_nonzero((np.abs(x) <= l / 2) & (np.abs(y) <= w / 2) & (np.abs(dn[:, 2]) <= h / 2))
    return counts
