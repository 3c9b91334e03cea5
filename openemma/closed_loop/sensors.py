"""A demo scene's sensors at any ego pose: the keyframe a closed-loop step plans on, as a real `Frame`.

At scene time t and the ego's executed pose, CAM_FRONT is rendered (`demo.camera.Camera`, the demo's own
calibration, noise seed and JPEG quality) and LIDAR_TOP is swept (`demo.lidar.Lidar`, the demo's keyframe
columns); both are written as nuScenes files (`.jpg`, `.pcd.bin`) into the rollout's folder, so the Frame
loads them as any dataset frame does and every layer, the detector and the planner read them unchanged.
Camera and LiDAR fire at the same instant (the demo's ~35 ms camera lead is left out: nothing moves between
them, so the sweep needs no motion compensation). Annotations are the world's agents within the demo's
annotation range, with their LiDAR point counts and visibility as the demo's build counts them.
"""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
import shapely
from shapely.geometry import Polygon

from openemma.data.ego_motion import EgoMotion, ego_motion_at
from openemma.data.frame import Box3D, Frame, LidarSweep
from openemma.demo import rig
from openemma.demo.build import (
    ANNOTATION_RANGE_M,
    DEMO_SEED,
    JPEG_QUALITY,
    KEYFRAME_COLUMN_STEP,
    LIDAR_COLUMNS,
    make_camera,
)
from openemma.demo.camera import Camera
from openemma.demo.lidar import Lidar, MaterialMap, points_in_boxes
from openemma.demo.scenarios import Scenario
from openemma.demo.world import World, pose_matrix
from openemma.geometry import invert
from openemma.safety import CENTER_AHEAD_OF_LIDAR_M, DrivableArea

CENTER_AHEAD_M = float(rig.T_ego_lidar()[0, 3]) + CENTER_AHEAD_OF_LIDAR_M  # the footprint's centre, as evaluation's


_CAMERA_LOCK = threading.Lock()


@lru_cache(maxsize=2)
def camera(seed: int = DEMO_SEED) -> Camera:
    """The demo's CAM_FRONT renderer (seconds to prepare: made on the first render, shared by every scene)."""
    return make_camera(seed)


def drivable_area_local(world: World) -> DrivableArea:
    """The scene's drivable area in its local frame: its asphalt, as the demo's map expansion writes it."""
    return DrivableArea.of(shapely.union_all([Polygon(g.xy) for g in world.ground if g.material == "asphalt"]))


def _visibility_token(fraction: float) -> str:
    return "1" if fraction < 0.4 else "2" if fraction < 0.6 else "3" if fraction < 0.8 else "4"


@dataclass(frozen=True)
class Rendered:
    """One rendered keyframe: the Frame (files on disk) and what it cost, in seconds."""
    frame: Frame
    camera_s: float
    lidar_s: float
    annotate_s: float


class SceneSensors:
    """CAM_FRONT and LIDAR_TOP of one scenario, rendering into `folder` (made on first use)."""

    def __init__(self, scenario: Scenario, seed: int = DEMO_SEED):
        self.scenario = scenario
        self.seed = seed
        self.lidar = Lidar(rig.T_ego_lidar(), LIDAR_COLUMNS)
        self._materials: MaterialMap | None = None
        ox, oy, oyaw = scenario.origin
        self.T_world_local = pose_matrix((ox, oy), oyaw)
        self.columns = np.arange(0, LIDAR_COLUMNS, KEYFRAME_COLUMN_STEP)
        self.K, self.T_ego_cam, self.T_ego_lidar = rig.K(), rig.T_ego_cam(), rig.T_ego_lidar()

    def render(self, world: World, t_s: float, T_local_ego: np.ndarray, folder: str, name: str, token: str,
               index_in_scene: int, frame_seed: int, rng: np.random.Generator, sensors: bool = True) -> Rendered:
        """The keyframe at scene time t_s seen from `T_local_ego`, its files `<folder>/<name>.jpg|.pcd.bin`.
        sensors=False renders neither (for planners that read neither): the Frame has its poses and boxes
        (without LiDAR point counts or visibility), no image path and no sweep."""
        t0 = time.perf_counter()
        if not sensors:
            boxes = self._boxes(world, t_s, T_local_ego, None)
            return Rendered(self._frame(token, index_in_scene, t_s, "", T_local_ego, boxes, []), 0.0, 0.0,
                            time.perf_counter() - t0)
        os.makedirs(folder, exist_ok=True)
        with _CAMERA_LOCK:  # one renderer for every scene: it keeps the last world's ground prepared
            rgb, _ = camera(self.seed).render(world, t_s, T_local_ego, frame_seed)
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise RuntimeError(f"OpenCV could not encode {name}.jpg")
        image_path = os.path.join(folder, f"{name}.jpg")
        with open(image_path, "wb") as fh:
            fh.write(jpeg.tobytes())
        t1 = time.perf_counter()
        if self._materials is None:
            self._materials = MaterialMap(self.scenario.world)
        sweep = self.lidar.scan(world, self._materials, t_s, T_local_ego, self.columns, rng)
        lidar_path = os.path.join(folder, f"{name}.pcd.bin")
        sweep.points_lidar.tofile(lidar_path)
        t2 = time.perf_counter()
        boxes = self._boxes(world, t_s, T_local_ego, sweep)
        frame = self._frame(token, index_in_scene, t_s, image_path, T_local_ego, boxes,
                            [LidarSweep(lidar_path, self.T_ego_lidar.copy(), 0.0)])
        return Rendered(frame, t1 - t0, t2 - t1, time.perf_counter() - t2)

    def _frame(self, token: str, index_in_scene: int, t_s: float, image_path: str, T_local_ego: np.ndarray,
               boxes: list[Box3D], sweeps: list[LidarSweep]) -> Frame:
        return Frame(sample_token=token, scene_name=self.scenario.name, index_in_scene=index_in_scene,
                     timestamp_us=self.scenario.start_us + int(round(t_s * 1e6)), image_path=image_path,
                     image_size_wh=tuple(rig.IMAGE_WH), K=self.K.copy(), T_ego_cam=self.T_ego_cam.copy(),
                     T_world_ego=self.T_world_local @ T_local_ego, gt_boxes=boxes, sweeps=sweeps)

    def _boxes(self, world: World, t_s: float, T_local_ego: np.ndarray, sweep) -> list[Box3D]:
        centers, yaws = world.agent_boxes_at(t_s)
        if not len(centers):
            return []
        near = np.flatnonzero(np.hypot(*(centers[:, :2] - T_local_ego[:2, 3]).T) <= ANNOTATION_RANGE_M)
        wlh = np.array([world.agents[i].wlh for i in near]).reshape(-1, 3)
        if sweep is not None:
            T_local_lidar = T_local_ego @ self.T_ego_lidar
            points_local = sweep.points_lidar[:, :3] @ T_local_lidar[:3, :3].T + T_local_lidar[:3, 3]
            counts = points_in_boxes(points_local, centers[near], yaws[near], wlh)
        else:
            counts = np.full(len(near), -1)
        T_ego_local = invert(T_local_ego)
        ego_yaw = float(np.arctan2(T_local_ego[1, 0], T_local_ego[0, 0]))
        out = []
        for i, n_pts in zip(near.tolist(), counts.tolist()):
            agent = world.agents[i]
            center = T_ego_local[:3, :3] @ centers[i] + T_ego_local[:3, 3]
            yaw = float(np.angle(np.exp(1j * (yaws[i] - ego_yaw))))
            v = float(agent.motion.speed_mps(t_s))
            velocity = T_ego_local[:2, :2] @ np.array([np.cos(yaws[i]), np.sin(yaws[i])]) * v
            rays = int(sweep.rays_on_agent[i]) if sweep is not None else 0
            seen = sweep.hits_on_agent[i] / rays if rays else 0.0
            out.append(Box3D(center, np.asarray(agent.wlh, float).copy(), yaw, agent.category, token=agent.name,
                             instance_token=agent.name, velocity_xy_mps=velocity, num_lidar_pts=int(n_pts),
                             visibility=_visibility_token(seen) if sweep is not None else ""))
        return out


def ego_motion(keyframe_poses_local: list[np.ndarray], keyframe_t_s: list[float], now: int,
               start_us: int) -> EgoMotion:
    """EgoMotion at keyframe `now` of a list of keyframe poses (the executed past and present, the logged
    future), with speeds and curvatures differenced as the dataset's are (CAN-like history of the executed path)."""
    poses = np.asarray(keyframe_poses_local, float).reshape(-1, 4, 4)
    stamps = np.array([start_us + int(round(t * 1e6)) for t in keyframe_t_s], dtype=np.int64)
    return ego_motion_at(poses, stamps, now)
