"""The 3D scene of one browser session, drawn in the current keyframe's ego frame.

Every node is created once and then updated in place (points, colours, visibility), so a
keyframe switch sends a handful of messages instead of rebuilding the scene. The scene is
ego-centred: the car stays at the origin and the world moves around it, which keeps float16
point positions exact to millimetres and makes the chase camera follow for free.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
import viser

from openemma.data import Box3D
from openemma.geometry import wxyz_of
from openemma.render.drawing import (BOX_EDGES, COMPARE_RGB, DETECTION_RGB, EGO_WIDTH_M, GT_RGB, PAST_RGB, PRED_RGB,
                              category_rgb, corridor_edges, path_with_origin)

from .frames import FrameView

EGO_CAR_MESH = Path(__file__).resolve().parent / "assets" / "ego_car.glb"  # package data: ships in the wheel
TRAJECTORY_Z_M = 0.06  # just above the ground grid
LABELLED_BOXES = 24  # nearest boxes that get a text label
TIME_LABELS_S = (1.0, 2.0, 3.0, 5.0)


@dataclass
class LayerSettings:
    """What the Layers panel toggles; every field maps to one control."""
    lidar: bool = True
    color_mode: str = "height"
    point_size_m: float = 0.03
    gt_boxes: bool = True
    box_labels: bool = True
    detections: bool = True
    ego_car: bool = True
    frustum: bool = True
    past: bool = True
    gt_future: bool = True
    prediction: bool = True
    corridor: bool = True
    time_labels: bool = True


def box_segments(boxes: list[Box3D], rgb=None) -> tuple[np.ndarray, np.ndarray]:
    """(12 B, 2, 3) wireframe segments of boxes and their (12 B, 2, 3) uint8 colours."""
    if not boxes:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    corners = np.stack([b.corners() for b in boxes])  # (B, 8, 3)
    segs = corners[:, BOX_EDGES]  # (B, 12, 2, 3)
    colors = np.array([rgb or category_rgb(b.category) for b in boxes], np.uint8)
    colors = np.broadcast_to(colors[:, None, None, :], segs.shape)
    return segs.reshape(-1, 2, 3).astype(np.float32), np.ascontiguousarray(colors.reshape(-1, 2, 3))


class TrajectoryLayer:
    """A path with a dot every 0.5 s, time labels and a vehicle-width corridor."""

    def __init__(self, scene: viser.SceneApi, name: str, rgb, with_origin: bool, faint: bool = False):
        self.rgb, self.with_origin = rgb, with_origin
        empty = np.zeros((0, 2, 3), np.float32)
        self.line = scene.add_line_segments(f"/traj/{name}/line", empty, rgb, thickness=0.12 if not faint else 0.05)
        self.dots = scene.add_point_cloud(f"/traj/{name}/dots", np.zeros((0, 3), np.float32), rgb,
                                          point_size=0.3, point_shape="circle", precision="float32")
        self.corridor = scene.add_mesh_simple(f"/traj/{name}/corridor", np.zeros((3, 3), np.float32),
                                              np.zeros((1, 3), np.uint32), color=rgb, opacity=0.25, side="double",
                                              cast_shadow=False, receive_shadow=False)
        self.labels = [scene.add_label(f"/traj/{name}/t{t:.0f}", f"{t:.0f} s", visible=False,
                                       font_screen_scale=0.8, anchor="bottom-center") for t in TIME_LABELS_S]

    def update(self, xy: np.ndarray, visible: bool, corridor: bool, time_labels: bool,
               t_s: np.ndarray | None = None) -> None:
        xy = np.asarray(xy, float).reshape(-1, 2)
        path = path_with_origin(xy) if self.with_origin else xy
        show = visible and len(path) >= 2
        if show:
            p3 = np.column_stack([path, np.full(len(path), TRAJECTORY_Z_M)]).astype(np.float32)
            self.line.points = np.stack([p3[:-1], p3[1:]], axis=1)
            self.dots.points = np.column_stack([xy, np.full(len(xy), TRAJECTORY_Z_M)]).astype(np.float32)
            left, right = corridor_edges(path, EGO_WIDTH_M)
            n = len(path)
            verts = np.concatenate([left, right]).astype(np.float32)
            verts = np.column_stack([verts, np.full(2 * n, TRAJECTORY_Z_M / 2, np.float32)])
            i = np.arange(n - 1, dtype=np.uint32)
            faces = np.concatenate([np.stack([i, i + 1, n + i], 1), np.stack([i + 1, n + i + 1, n + i], 1)])
            self.corridor.vertices, self.corridor.faces = verts, faces
        self.line.visible = self.dots.visible = show
        self.corridor.visible = show and corridor
        times = np.arange(1, len(xy) + 1) * 0.5 if t_s is None else np.asarray(t_s)
        for label, t in zip(self.labels, TIME_LABELS_S):
            hit = np.flatnonzero(np.isclose(times, t, atol=0.05))
            label.visible = bool(show and time_labels and hit.size)
            if label.visible:
                label.position = (float(xy[hit[0], 0]), float(xy[hit[0], 1]), 0.5)


class SceneLayers:
    """All 3D nodes of one session and the update from a FrameView plus runs."""

    def __init__(self, scene: viser.SceneApi):
        self.scene = scene
        scene.set_up_direction("+z")
        scene.add_grid("/ground", width=200.0, height=200.0, cell_size=2.0, section_size=10.0,
                       cell_color=(215, 215, 215), section_color=(170, 170, 170), plane_opacity=0.0,
                       position=(0.0, 0.0, -0.01))
        self.lidar = scene.add_point_cloud("/lidar", np.zeros((1, 3), np.float32), (255, 255, 255), point_size=0.06)
        self.gt_boxes = scene.add_line_segments("/boxes/gt", np.zeros((0, 2, 3), np.float32), (255, 0, 0),
                                                thickness=2.0, thickness_units="screen")
        self.detections = scene.add_line_segments("/boxes/detected", np.zeros((0, 2, 3), np.float32),
                                                  DETECTION_RGB, thickness=3.0, thickness_units="screen")
        self.box_labels = [scene.add_label(f"/boxes/labels/{i}", "", visible=False, font_screen_scale=0.7,
                                           anchor="bottom-left") for i in range(LABELLED_BOXES)]
        mesh = trimesh.load(EGO_CAR_MESH, force="mesh")
        self.ego = scene.add_mesh_trimesh("/ego_car", mesh)
        self.frustum: viser.CameraFrustumHandle | None = None
        self.past = TrajectoryLayer(scene, "past", PAST_RGB, with_origin=False)
        self.gt_future = TrajectoryLayer(scene, "gt", GT_RGB, with_origin=True)
        self.prediction = TrajectoryLayer(scene, "pred", PRED_RGB, with_origin=True)
        self.comparison = TrajectoryLayer(scene, "compare", COMPARE_RGB, with_origin=True)
        self.samples = scene.add_line_segments("/traj/samples", np.zeros((0, 2, 3), np.float32), (150, 200, 255),
                                               thickness=1.5, thickness_units="screen", visible=False)

    def show_frame(self, view: FrameView, s: LayerSettings, detections: list[Box3D] | None = None) -> None:
        f = view.frame
        self.lidar.points = view.points_xyz
        self.lidar.colors = view.point_colors(s.color_mode)
        self.lidar.point_size = s.point_size_m
        self.lidar.visible = s.lidar and len(view.points_xyz) > 0
        segs, cols = box_segments(f.gt_boxes)
        self.gt_boxes.points, self.gt_boxes.colors = segs, cols
        self.gt_boxes.visible = s.gt_boxes and len(segs) > 0
        self._label_boxes(f.gt_boxes, s.gt_boxes and s.box_labels)
        self.show_detections(detections or [], s)
        self._show_frustum(view, s.frustum)
        self.ego.visible = s.ego_car
        m = view.motion
        self.past.update(m.past_xy, s.past, False, False)
        self.gt_future.update(m.future_xy, s.gt_future, s.corridor, s.time_labels, m.future_t_s)

    def show_detections(self, boxes: list[Box3D], s: LayerSettings) -> None:
        segs, _ = box_segments(boxes)
        self.detections.points = segs
        self.detections.visible = s.detections and len(segs) > 0

    def show_runs(self, pred_xy: np.ndarray | None, compare_xy: np.ndarray | None, s: LayerSettings,
                  samples_xy: list[np.ndarray] = ()) -> None:
        """The prediction (bold, with corridor), the comparison, and self-consistency samples (faint)."""
        for layer, xy in ((self.prediction, pred_xy), (self.comparison, compare_xy)):
            layer.update(np.zeros((0, 2)) if xy is None else xy, s.prediction and xy is not None,
                         s.corridor, s.time_labels)
        segs = [np.stack([p[:-1], p[1:]], axis=1) for p in
                (np.column_stack([path_with_origin(xy), np.full(len(xy) + 1, TRAJECTORY_Z_M)]) for xy in samples_xy
                 if len(xy))]
        self.samples.points = np.concatenate(segs).astype(np.float32) if segs else np.zeros((0, 2, 3), np.float32)
        self.samples.visible = s.prediction and bool(segs)

    def _label_boxes(self, boxes: list[Box3D], visible: bool) -> None:
        order = sorted(boxes, key=lambda b: float(np.hypot(*b.center[:2])))[:LABELLED_BOXES]
        for i, label in enumerate(self.box_labels):
            if visible and i < len(order):
                b = order[i]
                label.text = b.category.split(".")[-1]
                label.position = (float(b.center[0]), float(b.center[1]), float(b.center[2] + b.wlh[2] / 2 + 0.2))
                label.visible = True
            else:
                label.visible = False

    def _show_frustum(self, view: FrameView, visible: bool) -> None:
        f = view.frame
        h, w = view.image_rgb.shape[:2]
        thumb = view.image_rgb[::4, ::4]
        if self.frustum is None:
            fov = 2.0 * np.arctan2(h / 2.0, view.K_image[1, 1])
            self.frustum = self.scene.add_camera_frustum(
                "/cam_front", fov=float(fov), aspect=w / h, scale=1.2, image=thumb, format="jpeg",
                jpeg_quality=70, color=(60, 60, 60), thickness=0.03)
        else:
            self.frustum.image = thumb
        self.frustum.position = f.T_ego_cam[:3, 3]
        self.frustum.wxyz = wxyz_of(f.T_ego_cam[:3, :3])
        self.frustum.visible = visible
