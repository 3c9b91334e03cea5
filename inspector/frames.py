"""Keyframes prepared for display, cached and prefetched so that scrubbing stays fast.

A `FrameView` holds what every client draws for one keyframe: the Frame, its ego motion, the
image downscaled once for the browser (with matching intrinsics), LiDAR colours per mode, the LiDAR sweeps
and CAM_FRONT frames between it and the next keyframe (each at its own time and ego pose), and the
map around it (`FrameMap`) with its filled areas triangulated once, in the prefetch thread, so that
a keyframe switch only sends arrays. The cache is shared by all browser sessions; a FrameView is
never mutated after it is built (its lazily computed parts are computed once).
"""
from __future__ import annotations

import logging
import os
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import cv2
import matplotlib
import numpy as np
import shapely
import trimesh
from cachetools import LRUCache

from openemma.data import LIDAR, Box3D, Dataset, EgoMotion, Frame
from openemma.data.files import read_image_rgb, read_lidar_bin
from openemma.data.future_boxes import FutureBoxes, future_boxes
from openemma.data.maps import FrameMap, MapLayer
from openemma.geometry import invert, transform_points
from openemma.render.drawing import scale_intrinsics
from openemma.render.lidar_overlay import LidarDots, lidar_dots

log = logging.getLogger(__name__)

IMAGE_WIDTH_PX = 1280  # the image panel and overlays; K is scaled to match
MAX_SWEEPS_BETWEEN = 30  # LiDAR sweeps read back from the next keyframe (nuScenes has about 9 between two)


@dataclass(frozen=True)
class ColorScale:
    """What a LiDAR colour mode maps onto the turbo colour map, and how the legend names its ends."""
    lo: float
    hi: float
    ends: tuple[str, str]  # the legend's left and right labels


COLOR_SCALES = {
    "height": ColorScale(-2.0, 4.0, ("−2 m", "4 m above the ego frame")),
    "intensity": ColorScale(0.0, 16.0, ("0", "256 intensity (square-root scale)")),  # sqrt of nuScenes' 0-255
    "distance": ColorScale(0.0, 60.0, ("0 m", "60 m from the ego car")),
}
COLOR_MODES = tuple(COLOR_SCALES)


def _lut(name: str) -> np.ndarray:
    return (matplotlib.colormaps[name](np.linspace(0.0, 1.0, 256))[:, :3] * 255).astype(np.uint8)


_TURBO = _lut("turbo")


def colormap_css(n_stops: int = 9) -> str:
    """The LiDAR colour map as a CSS linear-gradient, for legends."""
    stops = ", ".join(f"rgb{tuple(int(c) for c in _TURBO[i])}" for i in np.linspace(0, 255, n_stops).astype(int))
    return f"linear-gradient(to right, {stops})"


def colorize(values: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """(N,) values -> (N, 3) uint8 turbo colours, clipped to [lo, hi]."""
    idx = np.clip((values - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
    return _TURBO[idx]


def lidar_colors(points_xyzi: np.ndarray, mode: str) -> np.ndarray:
    """(N, 3) uint8 colours of (N, 4) ego-frame points in a mode of COLOR_MODES."""
    pts = np.asarray(points_xyzi)
    if mode == "height":
        values = pts[:, 2]
    elif mode == "intensity":
        values = np.sqrt(pts[:, 3])
    elif mode == "distance":
        values = np.hypot(pts[:, 0], pts[:, 1])
    else:
        raise ValueError(f"unknown colour mode {mode!r}; choose one of {COLOR_MODES}")
    scale = COLOR_SCALES[mode]
    return colorize(values, scale.lo, scale.hi)


@dataclass(frozen=True)
class SensorSample:
    """A LiDAR sweep between two keyframes, as nuScenes records it at its own time (20 Hz on the car)."""
    t_us: int  # the sweep's timestamp
    path: str
    T_ego_lidar: np.ndarray  # lidar -> the ego frame at the sweep's time
    T_key_ego: np.ndarray  # the ego pose at the sweep's time, in the keyframe's (CAM_FRONT) ego frame

    def points_ego(self) -> np.ndarray:
        """(N, 4) float32 x, y, z, intensity in the ego frame at the sweep's time (read on each call)."""
        raw = read_lidar_bin(self.path)
        return transform_points(self.T_ego_lidar.astype(np.float32), raw[:, :4])

    def points_key_xyz(self, points_ego: np.ndarray) -> np.ndarray:
        """(N, 3) float32 positions in the keyframe's ego frame of this sweep's `points_ego()` (what a camera
        frame between keyframes projects), from the points already read."""
        return transform_points(self.T_key_ego.astype(np.float32), np.asarray(points_ego)[:, :3])


def sweeps_between(ds: Dataset, token: str, next_token: str) -> list[SensorSample]:
    """The LiDAR sweeps after keyframe `token`'s own sweep and before `next_token`'s, oldest first, each with
    the ego pose at its time in `token`'s ego frame. Read back from the next keyframe's sweep chain (the
    sweeps nuScenes files under `sweeps/` belong to the keyframe that follows them); none where the dataroot
    has no sweeps between keyframes."""
    here, after = ds.frame(token), ds.frame(next_token, n_sweeps=MAX_SWEEPS_BETWEEN)
    if not here.sweeps or len(after.sweeps) < 2:
        return []
    key_us = here.timestamp_us - round(here.sweeps[0].time_lag_s * 1e6)  # this keyframe's own sweep
    T_key_next = invert(here.T_world_ego) @ after.T_world_ego
    T_lidar_ego = invert(ds.T_ego_sensor(next_token, LIDAR))  # the LiDAR's calibration (one per log)
    out = []
    for sweep in after.sweeps[1:]:  # newest first; [0] is the next keyframe's own sweep
        t_us = after.timestamp_us - round(sweep.time_lag_s * 1e6)
        if t_us <= key_us:
            break
        T_key_lidar = T_key_next @ sweep.T_ego_lidar  # lidar at its time -> this keyframe's ego frame
        T_key_ego = T_key_lidar @ T_lidar_ego
        out.append(SensorSample(t_us, sweep.path, invert(T_key_ego) @ T_key_lidar, T_key_ego))
    return out[::-1]


@dataclass(frozen=True)
class CameraStep:
    """A CAM_FRONT frame between two keyframes (nuScenes records 12 Hz), placed in the keyframe's ego frame."""
    t_us: int  # the image's timestamp
    path: str
    T_key_ego: np.ndarray  # the ego pose at the image's time, in the keyframe's (CAM_FRONT) ego frame
    T_cam_key: np.ndarray  # the keyframe's ego frame -> this camera: what the keyframe's layers are projected with

    def image(self, size_wh: tuple[int, int]) -> np.ndarray:
        """The image scaled to `size_wh` (the keyframe's display size), read-only: the image panel and the 3D
        view's frustum both show it, and a few stay cached while sweeps step back and forth (shared by tabs)."""
        return _scaled_image(self.path, tuple(size_wh))


@lru_cache(maxsize=12)  # two keyframes' worth of camera frames at 12 Hz; 2.8 MB each at 1280x720
def _scaled_image(path: str, size_wh: tuple[int, int]) -> np.ndarray:
    image = cv2.resize(read_image_rgb(path), size_wh, interpolation=cv2.INTER_AREA)
    image.flags.writeable = False
    return image


def cameras_between(ds: Dataset, frame: Frame) -> list[CameraStep]:
    """The CAM_FRONT frames between keyframe `frame` and the next, oldest first, each placed in its ego frame
    (Dataset.camera_frames_between); none where the dataroot has none, and only those whose file is there (a
    download of the keyframes alone lists the others in its tables)."""
    T_key_world = invert(frame.T_world_ego)
    out = []
    for c in ds.camera_frames_between(frame.sample_token):
        if not os.path.isfile(c.image_path):
            continue
        T_key_ego = T_key_world @ c.T_world_ego
        out.append(CameraStep(c.timestamp_us, c.image_path, T_key_ego, invert(c.T_ego_cam) @ invert(T_key_ego)))
    return out


def frame_at_time(times_us: list[int], t_us: int) -> int:
    """The position of the last of the (ascending) `times_us` at or before `t_us`; -1 when all are after it."""
    return int(np.searchsorted(np.asarray(times_us, np.int64), t_us, side="right")) - 1


def step_between(step: int, n_between: int, delta: int) -> tuple[int, int]:
    """One step on the sensor timeline: (keyframes to move, step there). Step 0 is the keyframe itself,
    1..n_between the sweeps after it; -1 stands for the last sweep of the keyframe moved back to (its count
    is known once it is loaded)."""
    new = step + delta
    if new > n_between:
        return 1, 0
    if new < 0:
        return -1, -1
    return 0, new


def resolve_step(sensor: tuple[str, int] | None, sample_token: str, n_between: int) -> int:
    """The step of the sensor timeline to draw on keyframe `sample_token` (TabState.sensor): 0 unless the
    state names this keyframe; -1 is its last sweep; past the sweeps it has, the last."""
    if sensor is None or sensor[0] != sample_token:
        return 0
    step = sensor[1]
    return n_between if step < 0 or step > n_between else step


@dataclass(frozen=True)
class GroundMesh:
    """Filled ground polygons as one triangle mesh, in the ego frame (x, y; metres)."""
    vertices_xy: np.ndarray  # (V, 2) float32
    faces: np.ndarray  # (F, 3) uint32

    @property
    def empty(self) -> bool:
        return len(self.faces) == 0


def ground_mesh(polygons) -> GroundMesh:
    """Triangles covering shapely (Multi)Polygons, holes kept (earcut through trimesh)."""
    verts, faces, n = [], [], 0
    for poly in shapely.get_parts(np.asarray(polygons, dtype=object).ravel()):
        if poly.geom_type != "Polygon" or poly.is_empty or poly.area <= 0:
            continue
        v, f = trimesh.creation.triangulate_polygon(poly, engine="earcut")
        verts.append(v)
        faces.append(f + n)
        n += len(v)
    if not faces:
        return GroundMesh(np.zeros((0, 2), np.float32), np.zeros((0, 3), np.uint32))
    return GroundMesh(np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32))


@dataclass(frozen=True)
class MapMeshes:
    """What the 3D view draws of a FrameMap: filled drivable area and crossings, divider segments."""
    drivable: GroundMesh
    crossings: GroundMesh
    lane_dividers_xy: np.ndarray  # (S, 2, 2) segments
    road_dividers_xy: np.ndarray  # (S, 2, 2)


def polyline_segments(lines: list[np.ndarray]) -> np.ndarray:
    """(S, 2, 2) consecutive-point segments of (N, 2) polylines."""
    segs = [np.stack([xy[:-1], xy[1:]], axis=1) for xy in lines if len(xy) >= 2]
    return np.concatenate(segs).astype(np.float32) if segs else np.zeros((0, 2, 2), np.float32)


def map_meshes(fm: FrameMap) -> MapMeshes:
    crossings = [shapely.Polygon(ring) for ring in fm.ped_crossings if len(ring) >= 4]
    return MapMeshes(ground_mesh([fm.drivable_area_ego]), ground_mesh(crossings),
                     polyline_segments(fm.lane_dividers), polyline_segments(fm.road_dividers))


@dataclass(eq=False)
class FrameView:
    frame: Frame
    motion: EgoMotion
    image_rgb: np.ndarray  # downscaled to IMAGE_WIDTH_PX wide
    K_image: np.ndarray  # intrinsics of `image_rgb`
    error: str | None = None  # why the image or LiDAR could not be read (the frame still shows)
    map: FrameMap | None = None  # None: the dataroot has no map expansion for this location
    map_meshes: MapMeshes | None = None  # `map` triangulated for the 3D view
    dataset: Dataset | None = None  # for the future boxes of a collision, read on first need
    _colors: dict = field(default_factory=dict)

    @cached_property
    def future(self) -> FutureBoxes | None:
        """The annotated boxes of the next keyframes in this ego frame (what the safety check used)."""
        return future_boxes(self.dataset, self.frame.sample_token) if self.dataset is not None else None

    def collision_box(self, collision: dict | None) -> Box3D | None:
        """The box a run's first collision hits (a record's `collision` field), at that step; None when
        the run does not collide or was not checked."""
        step, token = (collision or {}).get("first_step"), (collision or {}).get("object_token")
        future = self.future if step else None
        if future is None or step > len(future.boxes):
            return None
        return next((b for b in future.boxes[step - 1] if b.token == token), None)

    @cached_property
    def T_scene_ego(self) -> np.ndarray:
        """The keyframe's ego pose in the ego frame of its scene's first keyframe (the 3D view's world frame);
        the identity without a dataset."""
        if self.dataset is None:
            return np.eye(4)
        poses, _ = self.dataset.scene_poses(self.frame.scene_name)
        return invert(poses[0]) @ self.frame.T_world_ego

    @cached_property
    def points_xyz(self) -> np.ndarray:
        try:
            return np.ascontiguousarray(self.frame.points_ego[:, :3])
        except Exception:  # noqa: BLE001 - a damaged sweep leaves the rest of the frame usable
            return np.zeros((0, 3), np.float32)

    @cached_property
    def lidar_on_image(self) -> LidarDots:
        """The keyframe's LiDAR (its sweeps, as `points_xyz`) as depth-coloured dots on `image_rgb`, made once."""
        h, w = self.image_rgb.shape[:2]
        return lidar_dots(self.points_xyz, self.frame.T_cam_ego, self.K_image, (w, h))

    def point_colors(self, mode: str) -> np.ndarray:
        """LiDAR colours for a mode of COLOR_MODES (computed once per frame and mode)."""
        if mode not in self._colors:
            pts = self.points_xyz
            self._colors[mode] = lidar_colors(self.frame.points_ego if len(pts) else np.zeros((0, 4)), mode)
        return self._colors[mode]

    @cached_property
    def between(self) -> list[SensorSample]:
        """The LiDAR sweeps between this keyframe and the next (sweeps_between; none at a scene's last)."""
        if self.dataset is None:
            return []
        tokens = self.dataset.sample_tokens(self.frame.scene_name)
        i = self.frame.index_in_scene
        try:
            return sweeps_between(self.dataset, self.frame.sample_token, tokens[i + 1]) if i + 1 < len(tokens) else []
        except Exception:  # noqa: BLE001 - a damaged file or row leaves the keyframe usable, without sweeps between
            log.warning("no sweeps between keyframe %s and the next", self.frame.sample_token, exc_info=True)
            return []

    @cached_property
    def cameras_between(self) -> list[CameraStep]:
        """The CAM_FRONT frames between this keyframe and the next (cameras_between; none without a dataset)."""
        if self.dataset is None:
            return []
        try:
            return cameras_between(self.dataset, self.frame)
        except Exception:  # noqa: BLE001 - a damaged row leaves the keyframe usable, with its own image held
            log.warning("no camera frames between keyframe %s and the next", self.frame.sample_token, exc_info=True)
            return []

    def camera_at(self, t_us: int) -> CameraStep | None:
        """The camera frame between keyframes at or just before `t_us`; None: the keyframe's own image is the
        latest then (or the dataroot has none between)."""
        i = frame_at_time([c.t_us for c in self.cameras_between], t_us)
        return self.cameras_between[i] if i >= 0 else None

    def step_time_us(self, step: int) -> int:
        """The time of a step of the sensor timeline: 0 the keyframe's own sweep, k the k-th sweep after it."""
        return self.between[step - 1].t_us if step > 0 else self.key_sweep_us

    @property
    def key_sweep_us(self) -> int:
        """The timestamp of the keyframe's own LiDAR sweep (the camera's where it has none)."""
        f = self.frame
        return f.timestamp_us - round(f.sweeps[0].time_lag_s * 1e6) if f.sweeps else f.timestamp_us


def build_view(ds: Dataset, token: str, n_sweeps: int = 1, maps: MapLayer | None = None) -> FrameView:
    """Load a keyframe and prepare its display arrays (with the map of `maps`); a damaged file becomes
    `error`, not an exception."""
    frame = ds.frame(token, n_sweeps=n_sweeps)
    motion = ds.ego_motion(token)
    w, h = frame.image_size_wh
    scale = IMAGE_WIDTH_PX / w
    size = (IMAGE_WIDTH_PX, round(h * scale))
    errors = []
    try:
        image = cv2.resize(frame.image_rgb, size, interpolation=cv2.INTER_AREA)
    except Exception as exc:  # noqa: BLE001
        errors.append(str(exc))
        image = np.full((size[1], size[0], 3), 40, np.uint8)
    frame_map = maps.frame_map(frame) if maps is not None else None
    view = FrameView(frame, motion, image, scale_intrinsics(frame.K, scale), map=frame_map,
                     map_meshes=map_meshes(frame_map) if frame_map is not None else None, dataset=ds)
    try:
        _ = frame.points_ego  # read now, so a damaged sweep becomes `error`
    except Exception as exc:  # noqa: BLE001
        errors.append(str(exc))
    view.error = "; ".join(errors) or None
    view.point_colors("height")
    return view


class FrameCache:
    """LRU of FrameViews shared by all sessions, with background prefetch of neighbours."""

    def __init__(self, ds: Dataset, capacity: int = 24, n_sweeps: int = 1, maps: MapLayer | None = None):
        self.ds, self.n_sweeps, self.maps = ds, n_sweeps, maps
        self._views: LRUCache[str, FrameView] = LRUCache(maxsize=capacity)
        self._pending: dict[str, Future] = {}
        self._lock = threading.Lock()
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="prefetch")

    def get(self, token: str) -> FrameView:
        with self._lock:
            view = self._views.get(token)  # a hit counts as a use
            if view is not None:
                return view
            pending = self._pending.get(token)
        if pending is not None:
            return pending.result()
        view = build_view(self.ds, token, self.n_sweeps, self.maps)
        self._store(token, view)
        return view

    def prefetch(self, tokens: list[str]) -> None:
        for token in tokens:
            with self._lock:
                if token in self._views or token in self._pending:
                    continue
                self._pending[token] = self._pool.submit(self._build_and_store, token)

    def _build_and_store(self, token: str) -> FrameView:
        try:
            view = build_view(self.ds, token, self.n_sweeps, self.maps)
            self._store(token, view)
            return view
        finally:
            with self._lock:
                self._pending.pop(token, None)

    def _store(self, token: str, view: FrameView) -> None:
        with self._lock:
            self._views[token] = view  # evicts the least recently used beyond capacity
