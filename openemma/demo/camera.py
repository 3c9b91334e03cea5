"""CAM_FRONT images rasterised from the world with OpenCV polygon fills.

The ground is flat and the camera rides on the ego car, so every pixel's ray meets the ground at a
fixed point of the ego frame: ground distance, haze, sky gradient and headlight pools are computed
once per camera. Ground polygons are painted in order (asphalt, kerbs, markings) and shaded by
shadow polygons; object faces are back-face culled, clipped at the near plane, filled with
`cv2.fillPoly` and depth-tested per pixel against a 1/z buffer (1/z is affine in the pixel
coordinates of a planar face), which keeps occlusion right where a painter's sort by object
would fail (a pedestrian beside a bus, a car under a long facade).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from openemma.geometry import invert
from openemma.demo.world import MATERIAL_NAMES, MATERIALS, PosedShape, World

NEAR_M = 0.3
SUBPIXEL_BITS = 3  # cv2.fillPoly fixed-point vertices: 1/8 pixel
MAX_VERTEX_PX = 1e8  # beyond this a vertex's fixed-point pixel coordinate would overflow int32
HAZE_M = 450.0  # distance at which 63% of a colour has faded into the horizon haze
SKY_DAY = ((0.33, 0.52, 0.80), (0.80, 0.85, 0.90))  # zenith-ward, horizon
SKY_NIGHT = ((0.010, 0.014, 0.030), (0.075, 0.065, 0.080))
SHADOW_DAY, SHADOW_NIGHT = 140, 128  # ground brightness (of 255) in a cast shadow / under a car at night
AMBIENT_DAY, AMBIENT_NIGHT = 0.45, 0.035
HEADLAMPS_EGO = np.array([[3.4, 0.65, 0.7], [3.4, -0.65, 0.7]])  # the ego car's low beams
LAMP_POWER = 45.0  # street lamp irradiance scale (x / r^2)
MATERIAL_RGB8 = {m: tuple(int(round(c * 255)) for c in MATERIALS[m][0]) for m in MATERIAL_NAMES}
BRIGHT_UNIT = 127.5  # brightness is stored in 8 bits with 1.0 at 127.5, so lamps can light up to 2x
LAMP_MAP_STEP = 8  # street-lamp light on the ground is computed every 8th pixel and interpolated


def clip_near(poly_cam: np.ndarray, near: float = NEAR_M) -> np.ndarray | None:
    """Sutherland-Hodgman clip of a (V, 3) camera-frame polygon to z >= near (None if nothing is left)."""
    inside = poly_cam[:, 2] >= near
    if inside.all():
        return poly_cam
    if not inside.any():
        return None
    out = []
    for i in range(len(poly_cam)):
        a, b = poly_cam[i], poly_cam[(i + 1) % len(poly_cam)]
        if inside[i]:
            out.append(a)
        if inside[i] != inside[(i + 1) % len(poly_cam)]:
            out.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
    return np.array(out)


def headlight_irradiance(points_ego: np.ndarray, normals_ego: np.ndarray | None = None) -> np.ndarray:
    """Light of the ego car's low beams at (N, 3) ego-frame points, as a brightness factor (about 0.5
    on the road 10 m ahead); with normals, surfaces turned away from the lamps get less."""
    total = np.zeros(len(points_ego))
    for lamp in HEADLAMPS_EGO:
        v = points_ego - lamp
        d = np.linalg.norm(v, axis=1) + 1e-6
        bearing = np.arctan2(v[:, 1], v[:, 0])
        pitch = np.arctan2(v[:, 2], np.hypot(v[:, 0], v[:, 1])) + 0.035  # aimed 2 degrees down
        beam = np.exp(-(bearing / 0.42) ** 2 - (np.minimum(pitch, 0.0) / 0.25) ** 2
                      - (np.maximum(pitch, 0.0) / 0.06) ** 2)  # a sharp cut-off above the beam
        facing = 1.0 if normals_ego is None else np.clip(-(v * normals_ego).sum(1) / d, 0.0, 1.0) * 0.8 + 0.2
        total += 0.55 * beam * facing / (1.0 + (d / 13.0) ** 2) * (v[:, 0] > 0)
    return total


def lamp_irradiance(points: np.ndarray, lamps_xyz: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
    """Light of street lamps at (N, 3) points of the scene frame (normals default to up): inverse
    square, cosine at the surface, and a downward lobe (cos^2 from the vertical) at the lamp."""
    total = np.zeros(len(points), np.float32)
    for lamp in lamps_xyz:
        v = (lamp - points).astype(np.float32)
        d2 = (v ** 2).sum(1) + 1.0
        down = v[:, 2] / np.sqrt(d2)
        cos = down if normals is None else np.clip((v * normals).sum(1) / np.sqrt(d2), 0, 1)
        total += LAMP_POWER * cos * down ** 2 / d2
    return total


@dataclass
class _Faces:
    """Every face of a frame's objects, in the scene frame."""
    vertices: np.ndarray  # (F, 4, 3)
    normals: np.ndarray  # (F, 3)
    rgb: np.ndarray  # (F, 3)
    emissive: np.ndarray  # (F,)
    owner: np.ndarray  # (F,) agent index or -1


def _pose_faces(posed: list[PosedShape]) -> _Faces:
    verts, normals, rgb, emissive, owner = [], [], [], [], []
    for p in posed:
        R, t = p.T_local_obj[:3, :3], p.T_local_obj[:3, 3]
        verts.append(p.shape.face_vertices @ R.T + t)
        normals.append(p.shape.face_normals @ R.T)
        rgb.append(p.shape.face_rgb)
        emissive.append(p.shape.face_emissive)
        owner.append(np.full(len(p.shape.face_rgb), p.owner))
    return _Faces(np.concatenate(verts), np.concatenate(normals), np.concatenate(rgb), np.concatenate(emissive),
                  np.concatenate(owner))


def _gather_rgb(palette_rgb: np.ndarray, index: np.ndarray) -> np.ndarray:
    """palette_rgb[index] for an (H, W) index image (-1: black), through a packed 32-bit palette (fast)."""
    packed = np.zeros(len(palette_rgb) + 1, np.uint32)
    rgb = palette_rgb.astype(np.uint32)
    packed[1:] = rgb[:, 0] | (rgb[:, 1] << 8) | (rgb[:, 2] << 16)
    return cv2.cvtColor(np.take(packed, index + 1).view(np.uint8).reshape(*index.shape, 4), cv2.COLOR_RGBA2RGB)


def _shadow_hulls(posed: list[PosedShape], sun_dir: np.ndarray | None) -> list[np.ndarray]:
    """Ground polygons shadowed by each object's LiDAR solids (their footprints at night)."""
    out = []
    for p in posed:
        if not len(p.shape.solid_center):
            continue
        corners = p.shape.solid_corners @ p.T_local_obj[:3, :3].T + p.T_local_obj[:3, 3]
        xy = corners[:, :2] - (0.0 if sun_dir is None else corners[:, 2:3] * sun_dir[:2] / sun_dir[2])
        out.append(cv2.convexHull(xy.astype(np.float32))[:, 0].astype(float))
    return out


@dataclass
class _Polygons:
    """Ground polygons as one vertex array, so that a frame transforms and culls them at once."""
    xyz: np.ndarray  # (N, 3) all vertices, z = 0
    starts: np.ndarray  # (P,) index of each polygon's first vertex
    values: list  # (P,) what each polygon is filled with

    @staticmethod
    def of(polys: list[np.ndarray], values: list) -> "_Polygons":
        xy = np.concatenate(polys) if polys else np.zeros((0, 2))
        starts = np.cumsum([0] + [len(p) for p in polys[:-1]]) if polys else np.zeros(0, int)
        return _Polygons(np.column_stack([xy, np.zeros(len(xy))]), np.asarray(starts, int), values)


class Camera:
    """A pinhole camera rigidly mounted on the ego car, with its per-pixel ground and sky maps."""

    def __init__(self, K: np.ndarray, T_ego_cam: np.ndarray, size_wh: tuple[int, int], seed: int = 0):
        self.K, self.T_ego_cam = np.asarray(K, float), np.asarray(T_ego_cam, float)
        self.T_cam_ego = invert(self.T_ego_cam)
        self.size_wh = size_wh
        w, h = size_wh
        self.ground_ego, self.ground_dist_m, elevation = self._ground_maps(w, h, 1)
        ramp = np.clip(elevation / 0.35, 0.0, 1.0)[..., None] ** 0.7
        sky = {night: (np.array(hor) * (1 - ramp) + np.array(top) * ramp).astype(np.float32)
               for night, (top, hor) in ((False, SKY_DAY), (True, SKY_NIGHT))}
        fog = (1.0 - np.exp(-self.ground_dist_m / HAZE_M))  # 1 above the horizon (infinite distance)
        below = np.isfinite(self.ground_dist_m)
        # final ground colour = albedo * brightness + additive; the additive term is the sky above the horizon
        self.clear_day = np.round((1.0 - fog) * BRIGHT_UNIT).astype(np.uint8)
        additive = {False: np.where(below[..., None], fog[..., None] * np.array(SKY_DAY[1]), sky[False]),
                    True: np.where(below[..., None], 0.0, sky[True])}
        self.additive = {k: np.round(v * 255).astype(np.uint8) for k, v in additive.items()}
        flat = self.ground_ego.reshape(-1, 3)
        lit = np.zeros(len(flat), np.float32)
        lit[below.ravel()] = headlight_irradiance(flat[below.ravel()].astype(float))
        self.night_base = AMBIENT_NIGHT + lit.reshape(h, w)
        self.ground_ego_coarse, dist_coarse, _ = self._ground_maps(w, h, LAMP_MAP_STEP)
        self.coarse_below = np.isfinite(dist_coarse)
        noise = np.random.default_rng(seed).normal(0.0, 1.0, (h + 64, w + 64, 3))
        self.noise = {night: np.round(noise * 255 * sigma).astype(np.int16)  # more sensor noise at night
                      for night, sigma in ((False, 0.008), (True, 0.012))}
        self.K_inv_T = np.linalg.inv(self.K).T
        self._ground: tuple[World, _Polygons] | None = None  # the last world's ground, prepared

    def _ground_maps(self, w: int, h: int, step: int):
        """Per pixel (every `step`-th): ground point in the ego frame, its distance, and ray elevation."""
        u, v = np.meshgrid(np.arange(0, w, step, dtype=np.float64) + (step - 1) / 2,
                           np.arange(0, h, step, dtype=np.float64) + (step - 1) / 2)
        rays_cam = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(self.K).T
        rays_ego = rays_cam @ self.T_ego_cam[:3, :3].T
        origin = self.T_ego_cam[:3, 3]
        down = rays_ego[..., 2] < -1e-9
        t = np.where(down, -origin[2] / np.where(down, rays_ego[..., 2], -1.0), np.inf)
        ground = np.where(down[..., None], origin + np.where(down, t, 0.0)[..., None] * rays_ego, np.inf)
        dist = np.where(down, t * np.linalg.norm(rays_ego, axis=-1), np.inf)
        elevation = np.arcsin(rays_ego[..., 2] / np.linalg.norm(rays_ego, axis=-1))
        return ground.astype(np.float32), dist.astype(np.float32), elevation

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        uvw = points_cam @ self.K.T
        return uvw[..., :2] / uvw[..., 2:3]

    def _fill_all(self, image: np.ndarray, polys: _Polygons, R: np.ndarray, t: np.ndarray) -> None:
        """Fill ground polygons in order, skipping those behind the camera or off the image."""
        if not len(polys.starts):
            return
        cam = polys.xyz @ R.T + t
        z_min = np.minimum.reduceat(cam[:, 2], polys.starts)
        z_max = np.maximum.reduceat(cam[:, 2], polys.starts)
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = self.project(cam)
        w, h = self.size_wh
        lo_u, hi_u = np.minimum.reduceat(uv[:, 0], polys.starts), np.maximum.reduceat(uv[:, 0], polys.starts)
        lo_v, hi_v = np.minimum.reduceat(uv[:, 1], polys.starts), np.maximum.reduceat(uv[:, 1], polys.starts)
        whole = z_min >= NEAR_M
        off = whole & ((hi_u < 0) | (lo_u > w) | (hi_v < 0) | (lo_v > h))
        ends = np.append(polys.starts[1:], len(cam))
        # int32 fixed point: vertices near the camera plane (of polygons clipped below, never used) set to 0
        fixed = np.round(np.where(np.abs(uv) < MAX_VERTEX_PX, uv, 0.0) * (1 << SUBPIXEL_BITS)).astype(np.int32)
        for i in np.flatnonzero((z_max > NEAR_M) & ~off):
            a, b = polys.starts[i], ends[i]
            if whole[i]:
                pts = fixed[a:b]
            else:
                pts = np.round(self.project(clip_near(cam[a:b])) * (1 << SUBPIXEL_BITS)).astype(np.int32)
            cv2.fillPoly(image, [pts], polys.values[i], shift=SUBPIXEL_BITS)

    def _ground_of(self, world: World) -> _Polygons:
        if self._ground is None or self._ground[0] is not world:
            self._ground = (world, _Polygons.of([g.xy for g in world.ground],
                                                [MATERIAL_RGB8[g.material] for g in world.ground]))
        return self._ground[1]

    def render(self, world: World, t_s: float, T_local_ego: np.ndarray, frame_seed: int = 0
               ) -> tuple[np.ndarray, np.ndarray]:
        """The (H, W, 3) uint8 RGB image and (H, W) int16 mask of visible agent indices (-1: none)."""
        w, h = self.size_wh
        night = world.lighting.night
        T_cam_local = self.T_cam_ego @ invert(T_local_ego)
        R, t = T_cam_local[:3, :3], T_cam_local[:3, 3]
        posed = world.objects_at(t_s)

        # ground: materials painted in order, then shadows and light as an 8-bit brightness
        albedo = np.zeros((h, w, 3), np.uint8)
        self._fill_all(albedo, self._ground_of(world), R, t)
        shade = np.full((h, w), 255, np.uint8)
        hulls = _shadow_hulls([p for p in posed if p.owner >= 0] if night else posed,
                              None if night else world.lighting.sun_dir)
        self._fill_all(shade, _Polygons.of(hulls, [SHADOW_NIGHT if night else SHADOW_DAY] * len(hulls)), R, t)
        light = cv2.convertScaleAbs(self._night_ground_light(world, T_local_ego), alpha=BRIGHT_UNIT) if night \
            else self.clear_day
        brightness = cv2.multiply(shade, light, scale=1 / 255)
        image = cv2.add(cv2.multiply(albedo, cv2.merge([brightness] * 3), scale=1 / BRIGHT_UNIT), self.additive[night])

        # objects: faces depth-tested into a face index image, then coloured from a palette
        faces = _pose_faces(posed)
        face_id = self._rasterise_faces(faces, R, t)
        face_rgb = np.clip(faces.rgb * self._face_light(world, faces, T_local_ego)[:, None], 0.0, 1.0)
        if not night:
            dist = np.linalg.norm(faces.vertices.mean(axis=1) @ R.T + t, axis=1)
            fog = (1.0 - np.exp(-dist / HAZE_M))[:, None]
            face_rgb = face_rgb * (1 - fog) + np.array(SKY_DAY[1]) * fog
        on_face = (face_id >= 0).view(np.uint8)
        face_image = _gather_rgb(np.round(face_rgb * 255).astype(np.uint8), face_id)
        cv2.copyTo(face_image, on_face, image)
        if night:  # glow around lamps and lights
            emissive = np.concatenate([[False], faces.emissive])[face_id + 1].view(np.uint8)
            glow = cv2.copyTo(face_image, emissive, np.zeros_like(face_image))
            glow = cv2.resize(glow, (w // 4, h // 4), interpolation=cv2.INTER_AREA)
            glow = cv2.resize(cv2.GaussianBlur(glow, (0, 0), 4.0), (w, h))
            image = cv2.addWeighted(image, 1.0, glow, 1.6, 0.0)

        dy, dx = np.random.default_rng(frame_seed).integers(0, 64, 2)
        image = cv2.add(image, self.noise[night][dy:dy + h, dx:dx + w], dtype=cv2.CV_8U)
        image = cv2.GaussianBlur(image, (0, 0), 0.6)
        owner = np.concatenate([[-1], faces.owner]).astype(np.int16)[face_id + 1]
        return image, owner

    def _rasterise_faces(self, faces: _Faces, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(H, W) index of the nearest face at each pixel (-1: none)."""
        w, h = self.size_wh
        v_cam = faces.vertices @ R.T + t
        n_cam = faces.normals @ R.T
        z = v_cam[..., 2]
        facing = np.einsum("fj,fj->f", n_cam, v_cam.mean(axis=1)) < 0
        # plane n . X = d in the camera frame, X = z K^-1 (u, v, 1)  =>  1/z = (K^-T n / d) . (u, v, 1)
        planes = (n_cam @ self.K_inv_T.T) / np.einsum("fj,fj->f", n_cam, v_cam[:, 0])[:, None]
        whole = facing & (z.min(axis=1) >= NEAR_M)
        uv = np.zeros(v_cam.shape[:2] + (2,))
        uv[whole] = self.project(v_cam[whole])
        lo, hi = uv.min(axis=1), uv.max(axis=1)
        on_screen = (hi[:, 0] >= 0) & (lo[:, 0] < w) & (hi[:, 1] >= 0) & (lo[:, 1] < h)
        # slivers and faces of about a pixel are skipped (distant decals, wheels, grazing sides)
        extent = hi - lo
        big_enough = (extent.max(axis=1) > 1.5) & (extent.min(axis=1) > 0.3)
        inv_depth = np.zeros((h, w), np.float32)
        face_id = np.full((h, w), -1, np.int32)
        fixed = np.round(uv * (1 << SUBPIXEL_BITS)).astype(np.int32)
        box = np.column_stack([np.floor(lo), np.ceil(hi) + 1]).clip(0, [w, h, w, h]).astype(int)
        for f in np.flatnonzero(whole & on_screen & big_enough):
            self._depth_fill(inv_depth, face_id, fixed[f], box[f], planes[f], f)
        for f in np.flatnonzero(facing & ~whole & (z.max(axis=1) > NEAR_M)):  # faces crossing the near plane
            uv_f = self.project(clip_near(v_cam[f]))
            b = np.concatenate([np.floor(uv_f.min(axis=0)), np.ceil(uv_f.max(axis=0)) + 1]).clip(0, [w, h, w, h])
            self._depth_fill(inv_depth, face_id, np.round(uv_f * (1 << SUBPIXEL_BITS)).astype(np.int32),
                             b.astype(int), planes[f], f)
        return face_id

    @staticmethod
    def _depth_fill(inv_depth, face_id, fixed_uv, box, plane, index: int) -> None:
        """Fill one face (fixed-point pixel vertices) where it is nearer than what is there."""
        x0, y0, x1, y1 = box
        if x0 >= x1 or y0 >= y1:
            return
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillPoly(mask, [fixed_uv], 1, shift=SUBPIXEL_BITS, offset=(-x0 << SUBPIXEL_BITS, -y0 << SUBPIXEL_BITS))
        a, b, c = plane
        iz = (a * np.arange(x0, x1, dtype=np.float32))[None, :] + (b * np.arange(y0, y1, dtype=np.float32) + c)[:, None]
        roi_z = inv_depth[y0:y1, x0:x1]
        win = (iz > roi_z) & mask.view(bool)
        np.copyto(roi_z, iz, where=win)
        np.copyto(face_id[y0:y1, x0:x1], index, where=win)

    def _face_light(self, world: World, faces: _Faces, T_local_ego: np.ndarray) -> np.ndarray:
        centroid = faces.vertices.mean(axis=1)
        if not world.lighting.night:
            sun = world.lighting.sun_dir
            light = AMBIENT_DAY + 0.55 * np.clip(faces.normals @ sun, 0, 1) + 0.1 * faces.normals[:, 2]
        else:
            T_ego_local = invert(T_local_ego)
            c_ego = centroid @ T_ego_local[:3, :3].T + T_ego_local[:3, 3]
            n_ego = faces.normals @ T_ego_local[:3, :3].T
            light = (AMBIENT_NIGHT + 1.4 * headlight_irradiance(c_ego, n_ego)
                     + lamp_irradiance(centroid, world.lighting.lamps_xyz, faces.normals))
        return np.where(faces.emissive, 1.0, light)

    def _night_ground_light(self, world: World, T_local_ego: np.ndarray) -> np.ndarray:
        """Ambient + the ego's low beams + street lamps (computed on a coarse grid: lamp pools are smooth)."""
        lamps = world.lighting.lamps_xyz
        near = lamps[np.linalg.norm(lamps[:, :2] - T_local_ego[:2, 3], axis=1) < 90.0] if len(lamps) else lamps
        if not len(near):
            return self.night_base
        g_ego = self.ground_ego_coarse[self.coarse_below]
        g_local = g_ego @ T_local_ego[:3, :3].T.astype(np.float32) + T_local_ego[:3, 3].astype(np.float32)
        coarse = np.zeros(self.coarse_below.shape, np.float32)
        coarse[self.coarse_below] = lamp_irradiance(g_local, near)
        return self.night_base + cv2.resize(coarse, self.size_wh, interpolation=cv2.INTER_LINEAR)
