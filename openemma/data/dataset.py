"""nuScenes access through the official devkit, in the frames and names of DESIGN.md.

`open_dataset` validates the dataroot before handing it to `nuscenes.NuScenes`, so that a wrong
path or version says what was found instead of an AssertionError.
"""
from __future__ import annotations

import contextlib
import io
import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from nuscenes.nuscenes import NuScenes

from openemma.geometry import T_from_pose, invert, rotation_matrices, yaw_of
from openemma.data.ego_motion import EgoMotion, ego_motion_at
from openemma.data.errors import DatasetError
from openemma.data.frame import Box3D, Frame, LidarSweep

TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose",
          "log", "scene", "sample", "sample_data", "sample_annotation", "map")
CAMERA = "CAM_FRONT"
LIDAR = "LIDAR_TOP"


@dataclass(frozen=True)
class SceneInfo:
    name: str
    token: str
    description: str
    n_keyframes: int


def _versions_in(dataroot: str) -> list[str]:
    return sorted(d for d in os.listdir(dataroot)
                  if os.path.isfile(os.path.join(dataroot, d, "sample.json")))


def _check_dataroot(dataroot: str, version: str) -> None:
    if not os.path.isdir(dataroot):
        raise DatasetError(f"nuScenes dataroot not found: {dataroot!r} is not a directory")
    table_root = os.path.join(dataroot, version)
    if not os.path.isdir(table_root):
        found = _versions_in(dataroot)
        listing = sorted(os.listdir(dataroot))[:20]
        raise DatasetError(
            f"no nuScenes version {version!r} in {dataroot!r}: "
            + (f"versions found there: {found}" if found else f"no version folder found; it holds {listing}"))
    missing = [t for t in TABLES if not os.path.isfile(os.path.join(table_root, t + ".json"))]
    if missing:
        raise DatasetError(f"{table_root!r} is missing nuScenes tables: {', '.join(t + '.json' for t in missing)}")


def open_dataset(dataroot: str | None, version: str = "v1.0-mini") -> "Dataset":
    """Open a nuScenes dataroot (the folder holding `version/`, `samples/`, `sweeps/`, `maps/`);
    None opens the bundled demo dataset (built on first use)."""
    if dataroot is None:
        from openemma.demo import VERSION, demo_dataroot
        dataroot, version = demo_dataroot(), VERSION
    dataroot = os.path.abspath(os.path.expanduser(str(dataroot)))
    _check_dataroot(dataroot, version)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
    except Exception as exc:  # the devkit asserts or raises KeyError on inconsistent tables
        raise DatasetError(f"the nuScenes devkit could not load {version!r} from {dataroot!r}: "
                           f"{type(exc).__name__}: {exc}") from exc
    return Dataset(nusc)


class Dataset:
    """Keyframes, frames and ego motion of one nuScenes version; `nusc` is the devkit object."""

    def __init__(self, nusc: NuScenes):
        self.nusc = nusc
        self.dataroot = nusc.dataroot
        self.version = nusc.version
        self._scene_by_name = {s["name"]: s for s in nusc.scene}
        self._sample_tokens: dict[str, list[str]] = {}
        self._poses = lru_cache(maxsize=64)(self._scene_poses)

    # --- scenes and keyframes -------------------------------------------------------------
    def scenes(self) -> list[SceneInfo]:
        return [SceneInfo(s["name"], s["token"], s["description"], len(self.sample_tokens(s["name"])))
                for s in sorted(self.nusc.scene, key=lambda s: s["name"])]

    def scene_of(self, sample_token: str) -> str:
        return self.nusc.get("scene", self._sample(sample_token)["scene_token"])["name"]

    def sample_tokens(self, scene_name: str) -> list[str]:
        """Keyframe tokens of a scene in time order."""
        if scene_name not in self._sample_tokens:
            scene = self._scene_by_name.get(scene_name)
            if scene is None:
                raise DatasetError(f"no scene {scene_name!r} in {self.version}; "
                                   f"scenes: {sorted(self._scene_by_name)[:10]}...")
            tokens, token = [], scene["first_sample_token"]
            while token:
                tokens.append(token)
                token = self.nusc.get("sample", token)["next"]
            self._sample_tokens[scene_name] = tokens
        return self._sample_tokens[scene_name]

    def _sample(self, sample_token: str) -> dict:
        try:
            return self.nusc.get("sample", sample_token)
        except KeyError:
            raise DatasetError(f"no sample with token {sample_token!r} in {self.version}") from None

    # --- frames ------------------------------------------------------------------------------
    def _T_world_ego(self, sample_data: dict) -> np.ndarray:
        pose = self.nusc.get("ego_pose", sample_data["ego_pose_token"])
        return T_from_pose(pose["translation"], pose["rotation"])

    def _T_ego_sensor(self, sample_data: dict) -> tuple[np.ndarray, dict]:
        cs = self.nusc.get("calibrated_sensor", sample_data["calibrated_sensor_token"])
        return T_from_pose(cs["translation"], cs["rotation"]), cs

    def frame(self, sample_token: str, n_sweeps: int = 1) -> Frame:
        """The keyframe's CAM_FRONT, LiDAR (the keyframe sweep and up to n_sweeps - 1 earlier ones)
        and ground-truth boxes, all in the CAM_FRONT keyframe's ego frame."""
        sample = self._sample(sample_token)
        cam = self.nusc.get("sample_data", sample["data"][CAMERA])
        T_world_ego = self._T_world_ego(cam)
        T_ego_world = invert(T_world_ego)
        T_ego_cam, cam_cs = self._T_ego_sensor(cam)

        sweeps, lidar = [], self.nusc.get("sample_data", sample["data"][LIDAR])
        while lidar is not None and len(sweeps) < max(1, n_sweeps):
            T_ego_lidar = T_ego_world @ self._T_world_ego(lidar) @ self._T_ego_sensor(lidar)[0]
            sweeps.append(LidarSweep(os.path.join(self.dataroot, lidar["filename"]), T_ego_lidar,
                                     (cam["timestamp"] - lidar["timestamp"]) * 1e-6))
            lidar = self.nusc.get("sample_data", lidar["prev"]) if lidar["prev"] else None

        scene_name = self.scene_of(sample_token)
        return Frame(
            sample_token=sample_token, scene_name=scene_name,
            index_in_scene=self.sample_tokens(scene_name).index(sample_token),
            timestamp_us=int(cam["timestamp"]), image_path=os.path.join(self.dataroot, cam["filename"]),
            image_size_wh=(int(cam["width"]), int(cam["height"])),
            K=np.array(cam_cs["camera_intrinsic"], dtype=float), T_ego_cam=T_ego_cam, T_world_ego=T_world_ego,
            gt_boxes=self._boxes_ego(sample, T_ego_world), sweeps=sweeps)

    def _boxes_ego(self, sample: dict, T_ego_world: np.ndarray) -> list[Box3D]:
        anns = [self.nusc.get("sample_annotation", t) for t in sample["anns"]]
        if not anns:
            return []
        center_world = np.array([a["translation"] for a in anns], dtype=float)
        R_world_box = rotation_matrices([a["rotation"] for a in anns])
        R_ego_world = T_ego_world[:3, :3]
        center_ego = center_world @ R_ego_world.T + T_ego_world[:3, 3]
        R_ego_box = R_ego_world[None] @ R_world_box
        yaw = yaw_of(R_ego_box)
        boxes = []
        for a, c, y in zip(anns, center_ego, yaw):
            v_world = self.nusc.box_velocity(a["token"])
            boxes.append(Box3D(center=c, wlh=np.array(a["size"], dtype=float), yaw=float(y),
                               category=a["category_name"], token=a["token"], instance_token=a["instance_token"],
                               velocity_xy_mps=(R_ego_world @ v_world)[:2],
                               num_lidar_pts=int(a.get("num_lidar_pts", -1))))
        return boxes

    def history_images(self, sample_token: str, n_images: int) -> list[np.ndarray]:
        """CAM_FRONT images of the up to n_images - 1 keyframes before this one, oldest first
        (for a planner that is sent the last n_images frames)."""
        scene = self.sample_tokens(self.scene_of(sample_token))
        i = scene.index(sample_token)
        return [self.frame(t).image_rgb for t in scene[max(0, i - n_images + 1):i]]

    # --- ego motion ----------------------------------------------------------------------------
    def _scene_poses(self, scene_name: str) -> tuple[np.ndarray, np.ndarray]:
        poses, stamps = [], []
        for token in self.sample_tokens(scene_name):
            cam = self.nusc.get("sample_data", self.nusc.get("sample", token)["data"][CAMERA])
            poses.append(self._T_world_ego(cam))
            stamps.append(cam["timestamp"])
        return np.stack(poses), np.array(stamps, dtype=np.int64)

    def ego_motion(self, sample_token: str) -> EgoMotion:
        """Past (up to 5 s) and future (up to 5 s) of the ego car in this keyframe's ego frame."""
        scene_name = self.scene_of(sample_token)
        T_world_ego, stamps = self._poses(scene_name)
        return ego_motion_at(T_world_ego, stamps, self.sample_tokens(scene_name).index(sample_token))
