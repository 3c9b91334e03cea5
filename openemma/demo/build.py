"""Write the demo scenes as a nuScenes dataroot: sensor files, all 13 tables and the map expansion.

Per scene: LIDAR_TOP sweeps at 20 Hz (every 10th a keyframe in `samples/`, the others in
`sweeps/` with `is_key_frame` false, as in nuScenes), a CAM_FRONT image per keyframe exposed
~35 ms before its sweep (and, in the scenes of CAMERA_SWEEP_SCENES, the 12 Hz frames between two keyframe
images in `sweeps/CAM_FRONT`, each belonging to the keyframe after it), an ego pose per sample_data at its
own timestamp, and an annotation per keyframe for every agent within range (linked prev/next per instance,
`num_lidar_pts` counted in the keyframe sweep, visibility from the fraction of the agent's LiDAR rays that are
not occluded).
"""
from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from openemma.demo.writer import NuScenesWriter
from openemma.demo import rig
from openemma.demo.camera import Camera
from openemma.demo.lidar import Lidar, MaterialMap, points_in_boxes
from openemma.demo.map_expansion import write_map_expansion
from openemma.demo.scenarios import FIRST_KEYFRAME_S, N_KEYFRAMES, SCENES, Scenario, build_scenarios
from openemma.demo.world import pose_matrix

VERSION = "v1.0-mini"
DEMO_SEED = 0
# The HDL-32E's full pattern (1080 azimuth columns, 1/3 degree) gives ~30k points a sweep; at 20 Hz
# that would be over 1 GB for the demo. Keyframe sweeps keep every 3rd column (1 degree, ~11k
# points), the sweeps between keyframes every 36th (12 degrees, ~1k points), each starting one
# column on from the last, so that aggregated sweeps fill in rather than repeat.
LIDAR_COLUMNS = 1080
KEYFRAME_COLUMN_STEP = 3
SWEEP_COLUMN_STEP = 36
JPEG_QUALITY = 85
# Each CAM_FRONT image takes about 0.12 s to render: the 12 Hz frames between keyframes of all four scenes
# would add 780 images (about 95 s and 78 MB to the build); one scene shows them for 195 (about 25 s, 19 MB).
CAMERA_SWEEP_SCENES = ("scene-0001",)
ANNOTATION_RANGE_M = 60.0  # agents are annotated in the keyframes where they are this close
MOVING_MPS = 0.3


@dataclass(frozen=True)
class Timeline:
    """Timestamps (us from the scene start) of a scene's sweeps and keyframe images."""
    sweep_us: np.ndarray  # (S,) every LiDAR sweep
    keyframe_sweeps: np.ndarray  # (K,) indices into sweep_us of the keyframe sweeps
    camera_us: np.ndarray  # (K,) CAM_FRONT exposure of each keyframe

    def camera_between_us(self, k: int) -> np.ndarray:
        """(CAMERA_FRAMES_BETWEEN,) exposures of the CAM_FRONT frames between keyframe k - 1's image and k's."""
        a, b = int(self.camera_us[k - 1]), int(self.camera_us[k])
        n = rig.CAMERA_FRAMES_BETWEEN + 1
        return a + (b - a) * np.arange(1, n, dtype=np.int64) // n


def timeline(rng: np.random.Generator, n_keyframes: int = N_KEYFRAMES) -> Timeline:
    first_us = int(round(FIRST_KEYFRAME_S * 1e6))
    n_sweeps = (n_keyframes - 1) * rig.SWEEPS_PER_KEYFRAME + 1
    sweep_us = first_us + rig.SWEEP_PERIOD_US * np.arange(n_sweeps, dtype=np.int64)
    key = np.arange(0, n_sweeps, rig.SWEEPS_PER_KEYFRAME)
    jitter = rng.integers(-rig.CAMERA_JITTER_US, rig.CAMERA_JITTER_US + 1, n_keyframes)
    return Timeline(sweep_us, key, sweep_us[key] - rig.CAMERA_LEAD_US + jitter)


def T_local_ego(scenario: Scenario, t_s: float) -> np.ndarray:
    """The ego pose in the scene's local frame at scene time t_s."""
    x, y, yaw = (float(v) for v in scenario.ego.pose(t_s))
    return pose_matrix((x, y), yaw)


def _yaw_quaternion(yaw) -> list[float]:
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def _visibility_token(fraction: float) -> str:
    """nuScenes' visibility bins (0-40, 40-60, 60-80, 80-100 %) of the unoccluded fraction."""
    return "1" if fraction < 0.4 else "2" if fraction < 0.6 else "3" if fraction < 0.8 else "4"


class _SceneRecorder:
    """Writes one scene: its log and scene records, sensor files, sample_data, annotations."""

    def __init__(self, writer: NuScenesWriter, camera: Camera, lidar: Lidar, cam_cs: str, lidar_cs: str,
                 scenario: Scenario, rng: np.random.Generator, between_rng: np.random.Generator | None = None):
        """`between_rng`, where given, seeds the CAM_FRONT frames between keyframes (a stream of their own, so
        that the keyframes' files are the same with or without them); None writes none."""
        self.w, self.camera, self.lidar, self.cam_cs, self.lidar_cs = writer, camera, lidar, cam_cs, lidar_cs
        self.sc, self.rng, self.between_rng = scenario, rng, between_rng
        ox, oy, oyaw = scenario.origin
        self.T_world_local = pose_matrix((ox, oy), oyaw)
        self.materials = MaterialMap(scenario.world)
        stamp = time.gmtime(scenario.start_us / 1e6)
        self.log_name = "n900-" + time.strftime("%Y-%m-%d-%H-%M-%S", stamp) + "-0400"
        log = writer.add_log(self.log_name, scenario.location, "n900", time.strftime("%Y-%m-%d", stamp))
        self.scene = writer.add_scene(scenario.name, scenario.description, log)
        self.instances: dict[int, str] = {}

    def _pose_world(self, t_s: float) -> tuple[list[float], list[float]]:
        T = self.T_world_local @ T_local_ego(self.sc, t_s)
        return [float(T[0, 3]), float(T[1, 3]), 0.0], _yaw_quaternion(np.arctan2(T[1, 0], T[0, 0]))

    def _sweep(self, sample: str, t_us: int, columns: np.ndarray, key: bool):
        t_s = t_us * 1e-6
        sweep = self.lidar.scan(self.sc.world, self.materials, t_s, T_local_ego(self.sc, t_s), columns, self.rng)
        ts = self.sc.start_us + t_us
        folder = "samples" if key else "sweeps"
        filename = f"{folder}/LIDAR_TOP/{self.log_name}__LIDAR_TOP__{ts}.pcd.bin"
        path = os.path.join(self.w.dataroot, filename)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        sweep.points_lidar.tofile(path)
        trans, rot = self._pose_world(t_s)
        self.w.add_sample_data(self.scene, sample, "LIDAR_TOP", self.lidar_cs, ts, trans, rot, filename, key)
        return sweep

    def _image(self, sample: str, t_us: int, frame_seed: int, key: bool = True) -> None:
        t_s = t_us * 1e-6
        rgb, _ = self.camera.render(self.sc.world, t_s, T_local_ego(self.sc, t_s), frame_seed)
        ts = self.sc.start_us + t_us
        filename = f"{'samples' if key else 'sweeps'}/CAM_FRONT/{self.log_name}__CAM_FRONT__{ts}.jpg"
        path = os.path.join(self.w.dataroot, filename)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise RuntimeError(f"OpenCV could not encode {filename}")
        with open(path, "wb") as fh:
            fh.write(jpeg.tobytes())
        trans, rot = self._pose_world(t_s)
        w, h = self.camera.size_wh
        self.w.add_sample_data(self.scene, sample, "CAM_FRONT", self.cam_cs, ts, trans, rot, filename, key, w, h)

    def _annotation_spans(self, tl: Timeline) -> list[tuple[int, int] | None]:
        """First and last keyframe each agent is annotated in (the span where it comes in range)."""
        near = []
        for us in tl.sweep_us[tl.keyframe_sweeps]:
            centers, _ = self.sc.world.agent_boxes_at(us * 1e-6)
            ego_xy = T_local_ego(self.sc, us * 1e-6)[:2, 3]
            near.append(np.linalg.norm(centers[:, :2] - ego_xy, axis=1) <= ANNOTATION_RANGE_M)
        near = np.array(near)  # (K, A)
        return [(int(np.argmax(col)), int(len(col) - 1 - np.argmax(col[::-1]))) if col.any() else None
                for col in near.T]

    def _annotate(self, sample: str, k: int, t_us: int, spans, sweep) -> None:
        t_s = t_us * 1e-6
        world = self.sc.world
        centers, yaws = world.agent_boxes_at(t_s)
        T_local_lidar = T_local_ego(self.sc, t_s) @ self.lidar.T_ego_lidar
        points_local = sweep.points_lidar[:, :3] @ T_local_lidar[:3, :3].T + T_local_lidar[:3, 3]
        active = [i for i, span in enumerate(spans) if span and span[0] <= k <= span[1]]
        wlh = np.array([world.agents[i].wlh for i in active]).reshape(-1, 3)
        counts = points_in_boxes(points_local, centers[active], yaws[active], wlh)
        R, t = self.T_world_local[:3, :3], self.T_world_local[:3, 3]
        world_yaw = np.arctan2(R[1, 0], R[0, 0])
        for i, n_pts in zip(active, counts):
            agent = world.agents[i]
            if i not in self.instances:
                self.instances[i] = self.w.add_instance(agent.category)
            rays = sweep.rays_on_agent[i]
            visible = sweep.hits_on_agent[i] / rays if rays else 0.0
            self.w.add_annotation(sample, self.instances[i], R @ centers[i] + t, agent.wlh,
                                  _yaw_quaternion(yaws[i] + world_yaw), int(n_pts), _visibility_token(visible),
                                  _attributes(agent, t_s))

    def record(self, on_keyframe: Callable[[], None] | None = None) -> None:
        tl = timeline(self.rng)
        spans = self._annotation_spans(tl)
        key_cols = np.arange(0, self.lidar.n_columns, KEYFRAME_COLUMN_STEP)
        for k, (key_sweep, cam_us) in enumerate(zip(tl.keyframe_sweeps, tl.camera_us)):
            key_us = int(tl.sweep_us[key_sweep])
            sample = self.w.add_sample(self.scene, self.sc.start_us + key_us)
            if k:  # the sweeps since the previous keyframe belong to this sample, as in nuScenes
                for j in range(key_sweep - rig.SWEEPS_PER_KEYFRAME + 1, key_sweep):
                    cols = np.arange(j % SWEEP_COLUMN_STEP, self.lidar.n_columns, SWEEP_COLUMN_STEP)
                    self._sweep(sample, int(tl.sweep_us[j]), cols, key=False)
            sweep = self._sweep(sample, key_us, key_cols, key=True)
            if k and self.between_rng is not None:  # the chain of CAM_FRONT frames runs in time order
                for t_us in tl.camera_between_us(k):
                    self._image(sample, int(t_us), int(self.between_rng.integers(1 << 31)), key=False)
            self._image(sample, int(cam_us), frame_seed=int(self.rng.integers(1 << 31)))
            self._annotate(sample, k, key_us, spans, sweep)
            if on_keyframe:
                on_keyframe()


def _attributes(agent, t_s: float) -> tuple[str, ...]:
    moving = float(agent.motion.speed_mps(t_s)) > MOVING_MPS
    if agent.category.startswith("vehicle."):
        if moving:
            return ("vehicle.moving",)
        return ("vehicle.parked",) if agent.motion.is_static() else ("vehicle.stopped",)
    if agent.category.startswith("human.pedestrian"):
        return ("pedestrian.moving",) if moving else ("pedestrian.standing",)
    return ()


def make_camera(seed: int) -> Camera:
    """The CAM_FRONT renderer with nuScenes' calibration (the seed picks its noise pattern)."""
    return Camera(rig.K(), rig.T_ego_cam(), rig.IMAGE_WH, seed)


def generate(dataroot: str, seed: int = DEMO_SEED, scenes=None,
             progress: Callable[[int, int], None] | None = None) -> str:
    """Write the demo scenes (all, or those named in `scenes`) into `dataroot` as nuScenes v1.0-mini.

    The same seed writes the same bytes; each scene's sensor files depend only on the seed and the
    scene, so a subset has the same images and sweeps as the full set (the tokens differ).
    progress(done, total) is called after each keyframe is written (a progress bar's feed)."""
    scenarios = build_scenarios(seed, scenes)
    if scenes is not None and len(scenarios) != len(set(scenes)):
        raise ValueError(f"unknown scene names in {list(scenes)}")
    writer = NuScenesWriter(dataroot, VERSION, seed)
    writer.add_sensor("CAM_FRONT", "camera")
    writer.add_sensor("LIDAR_TOP", "lidar")
    cam_cs = writer.add_calibrated_sensor("CAM_FRONT", rig.CAM_FRONT_TRANSLATION, rig.CAM_FRONT_ROTATION_WXYZ, rig.K())
    lidar_cs = writer.add_calibrated_sensor("LIDAR_TOP", rig.LIDAR_TOP_TRANSLATION, rig.LIDAR_TOP_ROTATION_WXYZ)
    camera = make_camera(seed)
    lidar = Lidar(rig.T_ego_lidar(), LIDAR_COLUMNS)
    written, total = itertools.count(1), len(scenarios) * N_KEYFRAMES
    keyframe_written = (lambda: progress(next(written), total)) if progress else None
    for sc in scenarios:
        index = [name for name, *_ in SCENES].index(sc.name)
        rng = np.random.default_rng([seed, 1000 + index])  # a scene's own stream: subsets give the same files
        between = np.random.default_rng([seed, 2000 + index]) if sc.name in CAMERA_SWEEP_SCENES else None
        _SceneRecorder(writer, camera, lidar, cam_cs, lidar_cs, sc, rng, between).record(keyframe_written)
    write_map_expansion(dataroot, scenarios, writer.token)
    return writer.write()
