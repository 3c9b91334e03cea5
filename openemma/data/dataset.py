"""nuScenes access in the frames and names of DESIGN.md, from a compact index of the tables.

`open_dataset` validates the dataroot (so that a wrong path or version says what was found), then
opens the index of `openemma.data.index` (built once per dataroot and version): frames, ego motion
and boxes come from it, equal to what the devkit gives. The devkit stays the reference and loads
only when something asks for `Dataset.nusc` (maps, its rendering helpers).
"""
from __future__ import annotations

import contextlib
import io
import os
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from openemma.data.ego_motion import EgoMotion, ego_motion_at
from openemma.data.errors import DatasetError
from openemma.data.frame import Box3D, CameraFrame, Frame, LidarSweep
from openemma.data.index import CAMERA, LIDAR, TableIndex, load_index
from openemma.geometry import T_from_pose, invert, rotation_matrices

MAX_CAMERA_FRAMES_BETWEEN = 60  # nuScenes has 5 between two keyframes; a longer chain is a damaged table
TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose",
          "log", "scene", "sample", "sample_data", "sample_annotation", "map")


@dataclass(frozen=True)
class Annotations:
    """Annotations of some keyframes of a scene as arrays in one frame: what geometry over many boxes
    needs, without a Box3D each (`Dataset.boxes` makes those)."""
    rows: np.ndarray  # (n,) rows of the index's annotation columns
    keyframe: np.ndarray  # (n,) position in its scene of the keyframe each belongs to
    center: np.ndarray  # (n, 3) m
    yaw: np.ndarray  # (n,) rad about +z
    wlh: np.ndarray  # (n, 3) m, as nuScenes writes sizes
    category: np.ndarray  # (n,) ids into `TableIndex.categories`

    def take(self, which) -> Annotations:
        """The annotations that an index array or boolean mask picks."""
        return Annotations(self.rows[which], self.keyframe[which], self.center[which], self.yaw[which],
                           self.wlh[which], self.category[which])


@dataclass(frozen=True)
class _SceneAnnotationsWorld:
    """The annotations of one scene (of some categories) in the world frame, keyframe after keyframe."""
    rows: np.ndarray
    starts: np.ndarray  # (n_keyframes + 1,) offsets of each keyframe's annotations
    keyframe: np.ndarray
    center: np.ndarray  # (n, 3)
    x_axis_world: np.ndarray  # (n, 3) each box's forward axis: all a yaw in any frame needs
    wlh: np.ndarray
    category: np.ndarray


@dataclass(frozen=True)
class SceneInfo:
    name: str
    token: str
    description: str
    n_keyframes: int


def _versions_in(dataroot: str) -> list[str]:
    return sorted(d for d in os.listdir(dataroot)
                  if os.path.isfile(os.path.join(dataroot, d, "sample.json")))


def _parent_hint(dataroot: str, version: str) -> str:
    """A pointer to the parent folder when `dataroot` is a version folder itself (it holds the tables) or
    its parent holds `version`: the usual slip of naming .../v1.0-mini as the dataroot."""
    parent = os.path.dirname(dataroot)
    is_tables = any(os.path.isfile(os.path.join(dataroot, t)) for t in ("scene.json", "sample.json"))
    name = os.path.basename(dataroot)
    if parent != dataroot and is_tables:
        return (f". It holds nuScenes tables, so it is a version folder: the dataroot is the folder above it, "
                f"{parent!r}{'' if name == version else f' (with version {name!r})'}")
    if parent != dataroot and os.path.isdir(os.path.join(parent, version)):
        return f". The folder above it, {parent!r}, holds {version!r}: that is probably the dataroot"
    return ""


def _check_dataroot(dataroot: str, version: str) -> None:
    if not os.path.isdir(dataroot):
        raise DatasetError(f"nuScenes dataroot not found: {dataroot!r} is not a directory")
    table_root = os.path.join(dataroot, version)
    if not os.path.isdir(table_root):
        found = _versions_in(dataroot)
        listing = sorted(os.listdir(dataroot))[:20]
        raise DatasetError(
            f"no nuScenes version {version!r} in {dataroot!r}: "
            + (f"versions found there: {found}" if found else f"no version folder found; it holds {listing}")
            + _parent_hint(dataroot, version))
    missing = [t for t in TABLES if not os.path.isfile(os.path.join(table_root, t + ".json"))]
    if missing:
        raise DatasetError(f"{table_root!r} is missing nuScenes tables: {', '.join(t + '.json' for t in missing)}")


def open_dataset(dataroot: str | None, version: str = "v1.0-mini") -> Dataset:
    """Open a nuScenes dataroot (the folder holding `version/`, `samples/`, `sweeps/`, `maps/`);
    None opens the bundled demo dataset (built on first use)."""
    if dataroot is None:
        from openemma.demo import VERSION, demo_dataroot
        dataroot, version = demo_dataroot(), VERSION
    dataroot = os.path.abspath(os.path.expanduser(str(dataroot)))
    _check_dataroot(dataroot, version)
    return Dataset(load_index(dataroot, version), dataroot, version)


class Dataset:
    """Keyframes, frames and ego motion of one nuScenes version; `nusc` is the devkit object, loaded on first use."""

    def __init__(self, index: TableIndex, dataroot: str, version: str):
        self.index = index
        self.dataroot = dataroot
        self.version = version
        self._scene_by_name = {s["name"]: s for s in index.scenes}
        self._sample_tokens: dict[str, list[str]] = {}
        self.scene_poses = lru_cache(maxsize=64)(self._scene_poses)
        self._calibration = lru_cache(maxsize=4096)(self._read_calibration)  # a few per log
        # each scene's annotations in the world frame (all, or of the categories a collision check wants),
        # read and converted once: a frame takes its keyframe's, a collision check the next 10 keyframes'
        self._annotations_world = lru_cache(maxsize=64)(self._read_annotations_world)

    @cached_property
    def nusc(self):
        """The devkit's `NuScenes` of this dataroot (slow and large on trainval: only for what needs it)."""
        from nuscenes.nuscenes import NuScenes
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                return NuScenes(version=self.version, dataroot=self.dataroot, verbose=False)
        except Exception as exc:  # the devkit asserts or raises KeyError on inconsistent tables
            raise DatasetError(f"the nuScenes devkit could not load {self.version!r} from {self.dataroot!r}: "
                               f"{type(exc).__name__}: {exc}") from exc

    # --- scenes and keyframes -------------------------------------------------------------
    def scenes(self) -> list[SceneInfo]:
        return [SceneInfo(s["name"], s["token"], s["description"], s["count"])
                for s in sorted(self.index.scenes, key=lambda s: s["name"])]

    def scene_of(self, sample_token: str) -> str:
        return self.index.scenes[int(self.index.sample_scene[self._sample(sample_token)])]["name"]

    def location_of(self, sample_token: str) -> str:
        """The map location of the keyframe's scene (its log's `location`)."""
        return self.index.scenes[int(self.index.sample_scene[self._sample(sample_token)])]["location"]

    def sample_tokens(self, scene_name: str) -> list[str]:
        """Keyframe tokens of a scene in time order."""
        if scene_name not in self._sample_tokens:
            scene = self._scene_by_name.get(scene_name)
            if scene is None:
                raise DatasetError(f"no scene {scene_name!r} in {self.version}; "
                                   f"scenes: {sorted(self._scene_by_name)[:10]}...")
            rows = self.index.sample_token[scene["first"]:scene["first"] + scene["count"]]
            self._sample_tokens[scene_name] = [t.decode() for t in rows]
        return self._sample_tokens[scene_name]

    @cached_property
    def _sample_row(self) -> dict[str, int]:
        return {t.decode(): i for i, t in enumerate(self.index.sample_token)}

    def _sample(self, sample_token: str) -> int:
        """The keyframe's row in the index."""
        row = self._sample_row.get(sample_token)
        if row is None:
            raise DatasetError(f"no sample with token {sample_token!r} in {self.version}")
        return row

    def _sensor_data(self, sample_token: str, channel: str) -> int:
        """The index row of the keyframe's sample_data of a channel (CAMERA or LIDAR)."""
        sd = int((self.index.sample_cam if channel == CAMERA else self.index.sample_lidar)[self._sample(sample_token)])
        if sd < 0:
            raise DatasetError(f"keyframe {sample_token!r} of {self.version} has no {channel} sample_data")
        return sd

    # --- frames ------------------------------------------------------------------------------
    def _T_world_ego(self, sd: int) -> np.ndarray:
        return T_from_pose(np.array(self.index.sd_translation[sd]), np.array(self.index.sd_rotation[sd]))

    def _T_ego_sensor(self, sd: int) -> np.ndarray:
        return self._calibration(int(self.index.sd_cs[sd])).copy()  # a copy: the cache stays unshared

    def _read_calibration(self, cs: int) -> np.ndarray:
        return T_from_pose(np.array(self.index.cs_translation[cs]), np.array(self.index.cs_rotation[cs]))

    def frame(self, sample_token: str, n_sweeps: int = 1) -> Frame:
        """The keyframe's CAM_FRONT, LiDAR (the keyframe sweep and up to n_sweeps - 1 earlier ones)
        and ground-truth boxes, all in the CAM_FRONT keyframe's ego frame."""
        ix = self.index
        cam = self._sensor_data(sample_token, CAMERA)
        T_world_ego = self._T_world_ego(cam)
        T_ego_world = invert(T_world_ego)
        cam_us = int(ix.sd_timestamp_us[cam])

        sweeps, lidar = [], self._sensor_data(sample_token, LIDAR)
        while lidar >= 0 and len(sweeps) < max(1, n_sweeps):
            T_ego_lidar = T_ego_world @ self._T_world_ego(lidar) @ self._T_ego_sensor(lidar)
            sweeps.append(LidarSweep(os.path.join(self.dataroot, ix.filename(lidar)), T_ego_lidar,
                                     (cam_us - int(ix.sd_timestamp_us[lidar])) * 1e-6))
            lidar = int(ix.sd_prev[lidar])

        scene_name = self.scene_of(sample_token)
        index_in_scene = self._sample(sample_token) - self._scene_by_name[scene_name]["first"]
        width, height = (int(v) for v in ix.sd_wh[cam])
        return Frame(
            sample_token=sample_token, scene_name=scene_name,
            index_in_scene=index_in_scene,
            timestamp_us=cam_us, image_path=os.path.join(self.dataroot, ix.filename(cam)),
            image_size_wh=(width, height), K=np.array(ix.cs_intrinsic[int(ix.sd_cs[cam])], dtype=float),
            T_ego_cam=self._T_ego_sensor(cam), T_world_ego=T_world_ego,
            gt_boxes=self.boxes(self.annotations(scene_name, range(index_in_scene, index_in_scene + 1), T_ego_world),
                                T_ego_world), sweeps=sweeps)

    def annotations(self, scene_name: str, keyframes: range, T_ego_world: np.ndarray,
                    categories: tuple[str, ...] | None = None) -> Annotations:
        """The annotations of a scene's keyframes at positions `keyframes` (clipped to the scene), of the
        categories whose names start with one of `categories` (None: all), as arrays in the ego frame
        that `T_ego_world` maps into."""
        w = self._annotations_world(scene_name, categories)
        n = len(w.starts) - 1
        lo, hi = int(w.starts[min(keyframes.start, n)]), int(w.starts[min(max(keyframes.stop, keyframes.start), n)])
        R_ego_world = T_ego_world[:3, :3]
        x_axis_ego = w.x_axis_world[lo:hi] @ R_ego_world.T  # yaw_of(R_ego_world @ R_world_box), column 0 only
        return Annotations(w.rows[lo:hi], w.keyframe[lo:hi], w.center[lo:hi] @ R_ego_world.T + T_ego_world[:3, 3],
                           np.arctan2(x_axis_ego[:, 1], x_axis_ego[:, 0]),
                           w.wlh[lo:hi].copy(), w.category[lo:hi])  # a copy: the cache stays unshared

    def boxes(self, annotations: Annotations, T_ego_world: np.ndarray) -> list[Box3D]:
        """Box3D of each of `annotations` (in the frame of `T_ego_world`, the one they were read in)."""
        ix, R_ego_world = self.index, T_ego_world[:3, :3]
        return [Box3D(center=c, wlh=wlh, yaw=float(y), category=ix.categories[cat], token=ix.ann_token[a].decode(),
                      instance_token=ix.instance_token[ix.ann_instance[a]].decode(),
                      velocity_xy_mps=(R_ego_world @ np.array(ix.ann_velocity[a]))[:2],
                      num_lidar_pts=int(ix.ann_num_lidar_pts[a]), visibility=ix.visibilities[ix.ann_visibility[a]])
                for a, c, y, wlh, cat in zip(annotations.rows.tolist(), annotations.center, annotations.yaw,
                                             annotations.wlh, annotations.category.tolist())]

    def _read_annotations_world(self, scene_name: str, categories: tuple[str, ...] | None) -> _SceneAnnotationsWorld:
        ix, scene = self.index, self._scene_by_name[scene_name]
        if categories is not None:  # a part of all of them (read once)
            w = self._annotations_world(scene_name, None)
            keep = np.array([c.startswith(categories) for c in ix.categories], dtype=bool)[w.category]
            starts = np.searchsorted(w.keyframe[keep], np.arange(scene["count"] + 1))
            return _SceneAnnotationsWorld(w.rows[keep], starts, w.keyframe[keep], w.center[keep],
                                          w.x_axis_world[keep], w.wlh[keep], w.category[keep])
        starts = np.array(ix.sample_ann_start[scene["first"]:scene["first"] + scene["count"] + 1], dtype=np.int64)
        lo, hi = int(starts[0]), int(starts[-1])
        return _SceneAnnotationsWorld(
            np.arange(lo, hi), starts - lo, np.repeat(np.arange(scene["count"]), np.diff(starts)),
            np.array(ix.ann_translation[lo:hi], dtype=float),
            np.ascontiguousarray(rotation_matrices(ix.ann_rotation[lo:hi])[:, :, 0]),
            np.array(ix.ann_size[lo:hi], dtype=float), np.array(ix.ann_category[lo:hi], dtype=int))

    def camera_frames_between(self, sample_token: str) -> list[CameraFrame]:
        """The CAM_FRONT frames after the keyframe's own image and before the next key frame's, in time
        order (the devkit's `next` chain of sample_data); empty where the dataroot has none (nuScenes'
        blobs hold them under `sweeps/CAM_FRONT`, a keyframes-only download does not)."""
        ix, out = self.index, []
        sd = int(ix.sd_next[self._sensor_data(sample_token, CAMERA)])
        while sd >= 0 and not ix.sd_is_key[sd] and len(out) < MAX_CAMERA_FRAMES_BETWEEN:
            width, height = (int(v) for v in ix.sd_wh[sd])
            out.append(CameraFrame(int(ix.sd_timestamp_us[sd]), os.path.join(self.dataroot, ix.filename(sd)),
                                   (width, height), np.array(ix.cs_intrinsic[int(ix.sd_cs[sd])], dtype=float),
                                   self._T_ego_sensor(sd), self._T_world_ego(sd)))
            sd = int(ix.sd_next[sd])
        return out

    def T_ego_sensor(self, sample_token: str, channel: str) -> np.ndarray:
        """The calibration of the keyframe's CAMERA or LIDAR sample_data: sensor to ego."""
        return self._T_ego_sensor(self._sensor_data(sample_token, channel))

    def history_images(self, sample_token: str, n_images: int) -> list[np.ndarray]:
        """CAM_FRONT images of the up to n_images - 1 keyframes before this one, oldest first
        (for a planner that is sent the last n_images frames)."""
        scene = self.sample_tokens(self.scene_of(sample_token))
        i = scene.index(sample_token)
        return [self.frame(t).image_rgb for t in scene[max(0, i - n_images + 1):i]]

    # --- ego motion ----------------------------------------------------------------------------
    def _scene_poses(self, scene_name: str) -> tuple[np.ndarray, np.ndarray]:
        """(n, 4, 4) T_world_ego of each keyframe's CAM_FRONT and its (n,) timestamps (us), in time order."""
        cams = [self._sensor_data(t, CAMERA) for t in self.sample_tokens(scene_name)]
        poses = [self._T_world_ego(cam) for cam in cams]
        return np.stack(poses), np.array([self.index.sd_timestamp_us[cam] for cam in cams], dtype=np.int64)

    def ego_motion(self, sample_token: str) -> EgoMotion:
        """Past (up to 5 s) and future (up to 5 s) of the ego car in this keyframe's ego frame."""
        scene_name = self.scene_of(sample_token)
        T_world_ego, stamps = self.scene_poses(scene_name)
        return ego_motion_at(T_world_ego, stamps, self.sample_tokens(scene_name).index(sample_token))
