"""The 3D scene of one browser session, drawn in the current keyframe's ego frame.

Every node is created once and then updated in place (points, colours, visibility), so a
keyframe switch sends a handful of messages instead of rebuilding the scene. The scene is
ego-centred: the car stays at the origin and the world moves around it, which keeps float16
point positions exact to millimetres and makes the chase camera follow for free. The map lies on the
ground under everything (drivable area, then crossings, then dividers), its meshes triangulated once
per keyframe by the FrameView. Labels (the trajectories' time labels, then the boxes') are thinned
together on screen: each label's rectangle is projected as viser draws it (a constant pixel size) in the
preset views the app offers (PRESET_VIEWS) at the smallest canvas we lay out, and one that would overlap a
label kept before it, or sit on the ego car, is hidden.

The Layers panel's reference frame "world" keeps every node's contents in the ego frame but places the
nodes by `T_ref_ego`, the keyframe's ego pose in the scene's first keyframe's ego frame (`scene_pose`): the
node groups (SCENE_GROUPS) are frames made before their children, the top-level nodes are posed one by one.
Contents stay near their node's origin, so float16 positions stay exact there too.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
import viser
import viser.transforms as vtf

from openemma.data import Box3D
from openemma.geometry import rot_z
from openemma.render.drawing import (
    BOX_EDGES,
    COLLISION_RGB,
    COMPARE_PALETTE,
    DETECTION_RGB,
    EGO_WIDTH_M,
    GT_RGB,
    MAP_CROSSING_RGB,
    MAP_DRIVABLE_RGB,
    MAP_LANE_DIVIDER_RGB,
    MAP_ROAD_DIVIDER_RGB,
    PAST_RGB,
    PRED_RGB,
    category_rgb,
    corridor_edges,
    path_with_origin,
    shown_boxes,
)

from .frames import CameraStep, FrameView, GroundMesh, SensorSample, lidar_colors
from .tab_types import LayerSettings
from .violation_layer import ViolationLayer

log = logging.getLogger(__name__)

EGO_CAR_MESH = Path(__file__).resolve().parent / "assets" / "ego_car.glb"  # package data: ships in the wheel
TRAJECTORY_Z_M = 0.06  # just above the ground: the grid and the map
LABELLED_BOXES = 24  # nearest boxes that get a text label
TIME_LABELS_S = (1.0, 2.0, 3.0, 5.0)
LABEL_SPACING_M = 4.0  # on the ground between two shown labels, and the reach of a group of boxes under one label
EGO_CLEAR_M = 4.5  # labels nearer the ego origin (rear axle; the car's nose is at 3.2 m) would sit on the car
# The camera presets of the View buttons (the session sets them), in the keyframe's ego frame.
PRESET_VIEWS = {
    "Chase": dict(position=(-18.0, -0.01, 14.0), look_at=(18.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)),
    "Bird's-eye": dict(position=(18.0, 0.0, 75.0), look_at=(18.0, 0.0, 0.0), up=(1.0, 0.0, 0.0)),
    # CAM_FRONT's viewpoint (x 1.7 m, z 1.5 m) raised 3.5 m and set back over the car's nose, so the road,
    # the corridors and their time labels ahead spread out as on the image; the frustum image would fill
    # it, so it is hidden there.
    "Front": dict(position=(0.0, 0.0, 5.0), look_at=(30.0, 0.0, 0.0), up=(0.0, 0.0, 1.0)),
}
CAMERA_FOV_RAD = np.deg2rad(75.0)  # viser's default vertical field of view, which the app keeps
# Labels are thinned for a canvas this tall (CSS px): labels keep their pixel size while the scene scales
# with the canvas height, so labels apart here are apart on any taller canvas (1280x800 leaves about 700).
LABEL_CANVAS_H_PX = 600
LABEL_MAX_ASPECT = 3.0  # labels beyond a canvas this wide (for its height) are off screen, and take no room
# viser's screen-space labels (client label/LabelRenderer.tsx, labelLayout.ts): an em of 12 CSS px at
# font_screen_scale 1, a line of about 1.2 em, a background padded by 0.2 of a line. Characters are taken
# 0.62 em wide (the system sans' widest lowercase and digits), so the estimate errs on the wide side.
LABEL_EM_PX, LABEL_LINE_EM, LABEL_PAD_LINES, LABEL_CHAR_EM = 12.0, 1.25, 0.2, 0.62
LABEL_GAP_PX = 2.0  # kept between two label backgrounds
BOX_LABEL_SCALE, TIME_LABEL_SCALE = 0.7, 0.8  # font_screen_scale of box and time labels
DETECTION_DASH_M = (0.5, 0.3)  # dash and gap of detected boxes
LANE_DIVIDER_DASH_M = (3.0, 3.0)  # as painted on US roads, roughly
# Ground layers stacked a few cm apart under the trajectories (TRAJECTORY_Z_M), so none flickers through another;
# the grid lowest, so that the map's road covers it (off the map the grid still shows scale).
GRID_Z_M, MAP_DRIVABLE_Z_M, MAP_CROSSING_Z_M, MAP_DIVIDER_Z_M = -0.07, -0.04, -0.03, -0.02
# Lit from above on the light background, the map needs more opacity than on the image or the dark
# bird's-eye panel (drawing.MAP_FILL_ALPHA) for white dividers and crossings to show on the road.
MAP_OPACITY = {"drivable": 0.9, "crossing": 1.0}
SELECTED_RGB = (15, 15, 15)  # a clicked box: near black, unlike the category and run colours
# The groups of nodes whose contents are in the keyframe's ego frame, placed as one by the reference frame:
# each is a frame made before any node under it (the grounding layer's too, made after SceneLayers).
SCENE_GROUPS = ("/boxes", "/traj", "/map", "/collision", "/violations", "/grounding")
GRID_STEP_M = 10.0  # the grid's section size: in the world frame it moves in whole sections, so it looks still


def scene_pose(T_scene_ego: np.ndarray, reference_frame: str) -> np.ndarray:
    """T_ref_ego: where the 3D view places the keyframe's ego frame. "world": `T_scene_ego` (the ego pose in
    the scene's first keyframe's ego frame), so the world stays and the car moves; otherwise the identity."""
    return np.asarray(T_scene_ego, float) if reference_frame == "world" else np.eye(4)


def node_pose(T_parent_node: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(wxyz, position) of a node placed by a 4x4 transform (viser.transforms' quaternion convention)."""
    T = vtf.SE3.from_matrix(np.asarray(T_parent_node, float))
    return np.asarray(T.rotation().wxyz, float), np.asarray(T.translation(), float)


def grid_position(T_ref_ego: np.ndarray) -> tuple[float, float, float]:
    """The ground grid under the car: at the ego's x, y in the reference frame, snapped to whole sections
    (GRID_STEP_M) so that in the world frame the grid stays still while the car crosses it."""
    x, y = np.round(np.asarray(T_ref_ego, float)[:2, 3] / GRID_STEP_M) * GRID_STEP_M
    return float(x), float(y), float(np.asarray(T_ref_ego, float)[2, 3] + GRID_Z_M)


def carry_camera(camera: dict, T_new_old: np.ndarray) -> dict:
    """A camera pose ({"position", "look_at", "up"}) in one reference frame moved into another, so the view
    of the car stays the same when the reference frame changes (and a preset view follows the car)."""
    T = np.asarray(T_new_old, float)
    return {"position": tuple(T[:3, :3] @ np.asarray(camera["position"], float) + T[:3, 3]),
            "look_at": tuple(T[:3, :3] @ np.asarray(camera["look_at"], float) + T[:3, 3]),
            "up": tuple(T[:3, :3] @ np.asarray(camera["up"], float))}


def ray_in_ego(T_ref_ego: np.ndarray, origin, direction) -> tuple[np.ndarray, np.ndarray]:
    """A click's ray (origin, direction) in the 3D view's reference frame, into the keyframe's ego frame."""
    T = np.asarray(T_ref_ego, float)
    R = T[:3, :3]
    return R.T @ (np.asarray(origin, float) - T[:3, 3]), R.T @ np.asarray(direction, float)


def box_segments(boxes: list[Box3D], rgb=None) -> tuple[np.ndarray, np.ndarray]:
    """(12 B, 2, 3) wireframe segments of boxes and their (12 B, 2, 3) uint8 colours."""
    if not boxes:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    corners = np.stack([b.corners() for b in boxes])  # (B, 8, 3)
    segs = corners[:, BOX_EDGES]  # (B, 12, 2, 3)
    colors = np.array([rgb or category_rgb(b.category) for b in boxes], np.uint8)
    colors = np.broadcast_to(colors[:, None, None, :], segs.shape)
    return segs.reshape(-1, 2, 3).astype(np.float32), np.ascontiguousarray(colors.reshape(-1, 2, 3))


def dashed(segs: np.ndarray, dash_m: float, gap_m: float) -> np.ndarray:
    """(S, 2, 3) segments cut into (D, 2, 3) dashes `dash_m` long, `gap_m` apart."""
    if not len(segs):
        return segs
    a, d = segs[:, 0], segs[:, 1] - segs[:, 0]
    length = np.linalg.norm(d, axis=1)
    counts = np.ceil(length / (dash_m + gap_m)).astype(int)
    seg = np.repeat(np.arange(len(segs)), counts)
    start = (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)) * (dash_m + gap_m)
    end = np.minimum(start + dash_m, length[seg])
    t = np.stack([start, end], 1) / np.maximum(length[seg], 1e-9)[:, None]
    return (a[seg, None] + t[..., None] * d[seg, None]).astype(np.float32)


@dataclass(frozen=True)
class LabelSpot:
    """A label as the 3D view draws it: its text, anchor point (ego frame, m), font_screen_scale and
    anchor (which corner or edge of its rectangle sits on the point)."""
    text: str
    position: tuple[float, float, float]
    scale: float
    anchor: str = "bottom-left"  # or "bottom-center"


def label_size_px(text: str, scale: float) -> tuple[float, float]:
    """Width and height (CSS px) of a label's background as viser draws it, erring on the large side."""
    em = LABEL_EM_PX * scale
    pad = LABEL_PAD_LINES * LABEL_LINE_EM * em
    return LABEL_CHAR_EM * em * len(text) + pad, LABEL_LINE_EM * em + pad


def camera_axes(view: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Position, forward, screen-right and screen-up unit vectors of a look-at camera (three.js' lookAt)."""
    position = np.asarray(view["position"], float)
    forward = np.asarray(view["look_at"], float) - position
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, np.asarray(view["up"], float))
    right /= np.linalg.norm(right)
    return position, forward, right, np.cross(right, forward)


def label_rect_px(spot: LabelSpot, view: dict, canvas_h_px: float = LABEL_CANVAS_H_PX,
                  fov_rad: float = CAMERA_FOV_RAD) -> tuple[float, float, float, float] | None:
    """A label's rectangle (x0, y0, x1, y1) on the canvas, in CSS px from its centre, y down; None where
    the label is behind the camera or off the canvas."""
    position, forward, right, up = camera_axes(view)
    d = np.asarray(spot.position, float) - position
    depth = float(d @ forward)
    if depth < 0.1:
        return None
    f_px = canvas_h_px / 2 / np.tan(fov_rad / 2)
    x, y = f_px * float(d @ right) / depth, -f_px * float(d @ up) / depth
    w, h = label_size_px(spot.text, spot.scale)
    if abs(y) > canvas_h_px / 2 + h or abs(x) > LABEL_MAX_ASPECT * canvas_h_px / 2 + w:
        return None
    x0 = x if spot.anchor.endswith("left") else x - w / 2
    return x0, y - h, x0 + w, y  # "bottom": the rectangle stands on the point


def rects_overlap(a, b, gap_px: float = 0.0) -> bool:
    """Whether two (x0, y0, x1, y1) rectangles overlap or come closer than `gap_px`."""
    return a[0] < b[2] + gap_px and b[0] < a[2] + gap_px and a[1] < b[3] + gap_px and b[1] < a[3] + gap_px


def thin_labels(spots: list[LabelSpot], views: dict = PRESET_VIEWS,
                canvas_h_px: float = LABEL_CANVAS_H_PX) -> list[bool]:
    """Which labels (in order of priority) are shown: none within EGO_CLEAR_M of the ego origin on the
    ground (it would sit on the car), none within LABEL_SPACING_M on the ground of one kept, and none whose
    rectangle would overlap a kept one's in any of `views` on a canvas `canvas_h_px` tall."""
    kept_xy: list[np.ndarray] = []
    kept_rects: list[list] = []  # per kept label, its rectangle in each view (None: not on screen there)
    keep = []
    for spot in spots:
        xy = np.asarray(spot.position[:2], float)
        rects = [label_rect_px(spot, v, canvas_h_px) for v in views.values()]
        ok = (np.hypot(*xy) >= EGO_CLEAR_M
              and all(np.hypot(*(xy - t)) >= LABEL_SPACING_M for t in kept_xy)
              and not any(r is not None and other[i] is not None and rects_overlap(r, other[i], LABEL_GAP_PX)
                          for other in kept_rects for i, r in enumerate(rects)))
        if ok:
            kept_xy.append(xy)
            kept_rects.append(rects)
        keep.append(bool(ok))
    return keep


def box_label_spots(boxes: list[Box3D]) -> list[LabelSpot]:
    """One label per group of nearby boxes, nearest first; "barrier ×3" for three barriers side by side.
    A box near one already labelled joins its group when of its category, and is left unlabelled otherwise."""
    groups: list[list[Box3D]] = []  # boxes under each label, the labelled one first
    for b in sorted(boxes, key=lambda b: float(np.hypot(*b.center[:2]))):
        near = [g for g in groups if np.hypot(*(b.center[:2] - g[0].center[:2])) < LABEL_SPACING_M]
        if near:
            if near[0][0].category == b.category:
                near[0].append(b)
        elif np.hypot(*b.center[:2]) >= EGO_CLEAR_M:
            groups.append([b])
    return [LabelSpot(g[0].category.split(".")[-1] + (f" ×{len(g)}" if len(g) > 1 else ""),
                      (float(g[0].center[0]), float(g[0].center[1]), float(g[0].center[2] + g[0].wlh[2] / 2 + 0.2)),
                      BOX_LABEL_SCALE, "bottom-left") for g in groups]


def time_label_spot(t_s: float, xy) -> LabelSpot:
    """A trajectory's time label ("3 s") standing on its point, 0.5 m above the ground."""
    return LabelSpot(f"{t_s:.0f} s", (float(xy[0]), float(xy[1]), 0.5), TIME_LABEL_SCALE, "bottom-center")


def pick_box(boxes: list[Box3D], origin, direction) -> int | None:
    """Index of the box a click's ray (scene coordinates: the keyframe's ego frame) enters first, or None.

    A slab test in each box's own frame (x along its length, y its width, z up), so a click anywhere
    inside a wireframe picks it: viser does not pick line segments itself."""
    o, d = np.asarray(origin, float), np.asarray(direction, float)
    best, best_t = None, np.inf
    for i, b in enumerate(boxes):
        R = rot_z(b.yaw)
        o_box, d_box = R.T @ (o - b.center), R.T @ d
        half = np.asarray(b.wlh, float)[[1, 0, 2]] / 2.0
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-half - o_box) / d_box, (half - o_box) / d_box
        t1 = np.where(np.isnan(t1), -np.inf, t1)
        t2 = np.where(np.isnan(t2), np.inf, t2)
        t_near, t_far = np.minimum(t1, t2).max(), np.maximum(t1, t2).min()
        if t_near <= t_far and t_far >= 0 and max(t_near, 0.0) < best_t:
            best, best_t = i, max(t_near, 0.0)
    return best


def _ground_vertices(mesh: GroundMesh, z_m: float) -> np.ndarray:
    return np.column_stack([mesh.vertices_xy, np.full(len(mesh.vertices_xy), z_m, np.float32)])


def _on_ground(segs_xy: np.ndarray, z_m: float = MAP_DIVIDER_Z_M) -> np.ndarray:
    """(S, 2, 2) ground segments -> (S, 2, 3) at height `z_m`."""
    return np.concatenate([segs_xy, np.full(segs_xy.shape[:2] + (1,), z_m, np.float32)], axis=2).astype(np.float32)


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
                                       font_screen_scale=TIME_LABEL_SCALE, anchor="bottom-center")
                       for t in TIME_LABELS_S]
        self.label_spots: list = [None] * len(TIME_LABELS_S)  # (x, y) of each time label, None: not shown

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
        for i, t in enumerate(TIME_LABELS_S):
            hit = np.flatnonzero(np.isclose(times, t, atol=0.05))
            self.label_spots[i] = xy[hit[0]] if show and time_labels and hit.size else None


class SceneLayers:
    """All 3D nodes of one session and the update from a FrameView plus runs."""

    def __init__(self, scene: viser.SceneApi):
        self.scene = scene
        scene.set_up_direction("+z")
        self.groups = [scene.add_frame(name, show_axes=False) for name in SCENE_GROUPS]  # before their children
        self.T_ref_ego = np.eye(4)  # where the keyframe's ego frame is placed (scene_pose)
        self.T_ref_car = np.eye(4)  # where the car is now: the keyframe's ego, or a sweep's between keyframes
        self.held = scene.add_label("/held", "", visible=False, font_screen_scale=0.8, anchor="bottom-center")
        self.grid = scene.add_grid("/ground", width=200.0, height=200.0, cell_size=2.0, section_size=10.0,
                                   cell_color=(215, 215, 215), section_color=(170, 170, 170), plane_opacity=0.0,
                                   position=(0.0, 0.0, GRID_Z_M))
        self.lidar = scene.add_point_cloud("/lidar", np.zeros((1, 3), np.float32), (255, 255, 255), point_size=0.06)
        # Per-segment colours from the start: a node made with one colour ignores per-segment colours set
        # later (viser 1.1 keeps the material it compiled), and draws every box white.
        self.gt_boxes = scene.add_line_segments("/boxes/gt", np.zeros((0, 2, 3), np.float32),
                                                np.zeros((0, 2, 3), np.uint8), thickness=2.0, thickness_units="screen")
        self.detections = scene.add_line_segments("/boxes/detected", np.zeros((0, 2, 3), np.float32),
                                                  DETECTION_RGB, thickness=3.0, thickness_units="screen")
        self.shown_gt_boxes: list[Box3D] = []  # after the visibility and range filters
        self.shown_detections: list[Box3D] = []  # after the range filter
        self.box_labels = [scene.add_label(f"/boxes/labels/{i}", "", visible=False,
                                           font_screen_scale=BOX_LABEL_SCALE, anchor="bottom-left")
                           for i in range(LABELLED_BOXES)]
        self._box_spots: list[LabelSpot] = []  # the box labels asked for, nearest first, before thinning
        mesh = trimesh.load(EGO_CAR_MESH, force="mesh")
        self.ego = scene.add_mesh_trimesh("/ego_car", mesh)
        self.frustum: viser.CameraFrustumHandle | None = None
        self.frustum_allowed = True  # False in a view the frustum image would fill (the session's Front view)
        self.past = TrajectoryLayer(scene, "past", PAST_RGB, with_origin=False)
        self.gt_future = TrajectoryLayer(scene, "gt", GT_RGB, with_origin=True)
        self.prediction = TrajectoryLayer(scene, "pred", PRED_RGB, with_origin=True)
        # one per comparison slot, made once; the first keeps the node name of the single comparison
        self.comparisons = [TrajectoryLayer(scene, "compare" if i == 0 else f"compare{i + 1}", rgb, with_origin=True)
                            for i, rgb in enumerate(COMPARE_PALETTE)]
        self.samples = scene.add_line_segments("/traj/samples", np.zeros((0, 2, 3), np.float32), (150, 200, 255),
                                               thickness=1.5, thickness_units="screen", visible=False)
        ground = {"side": "double", "cast_shadow": False, "receive_shadow": False, "visible": False}
        empty_v, empty_f = np.zeros((3, 3), np.float32), np.zeros((1, 3), np.uint32)
        self.map_drivable = scene.add_mesh_simple("/map/drivable_area", empty_v, empty_f, color=MAP_DRIVABLE_RGB,
                                                  opacity=MAP_OPACITY["drivable"], **ground)
        self.map_crossings = scene.add_mesh_simple("/map/ped_crossings", empty_v, empty_f, color=MAP_CROSSING_RGB,
                                                   opacity=MAP_OPACITY["crossing"], **ground)
        empty_segs = np.zeros((0, 2, 3), np.float32)
        self.map_lane_dividers = scene.add_line_segments("/map/lane_dividers", empty_segs, MAP_LANE_DIVIDER_RGB,
                                                         thickness=0.15, visible=False)
        self.map_road_dividers = scene.add_line_segments("/map/road_dividers", empty_segs, MAP_ROAD_DIVIDER_RGB,
                                                         thickness=0.25, visible=False)
        self._map_of: FrameView | None = None  # the view whose map the nodes hold
        self.collision = scene.add_line_segments("/collision/box", empty_segs, COLLISION_RGB, thickness=6.0,
                                                 thickness_units="screen", visible=False)
        self.collision_box: Box3D | None = None  # the box drawn, at the step of the first collision
        self.selected = scene.add_line_segments("/boxes/selected", empty_segs, SELECTED_RGB, thickness=5.0,
                                                thickness_units="screen", visible=False)
        self.selected_box: Box3D | None = None  # the box `selected` outlines
        self.violations = ViolationLayer(scene)  # the shown run's PDM violations, where they happen

    def place(self, T_ref_ego: np.ndarray, T_ego_car: np.ndarray | None = None) -> None:
        """Place the nodes whose contents are in the keyframe's ego frame by T_ref_ego (scene_pose), and the
        car, its LiDAR and camera by T_ref_ego @ T_ego_car (the ego at a sweep's time; None: the keyframe's)."""
        self.T_ref_ego = np.asarray(T_ref_ego, float)
        self.T_ref_car = self.T_ref_ego if T_ego_car is None else self.T_ref_ego @ np.asarray(T_ego_car, float)
        wxyz, position = node_pose(self.T_ref_ego)
        for node in self.groups:
            node.wxyz, node.position = wxyz, position
        wxyz, position = node_pose(self.T_ref_car)
        for node in (self.lidar, self.ego):
            node.wxyz, node.position = wxyz, position
        self.grid.position = grid_position(self.T_ref_car)

    def show_frame(self, view: FrameView, s: LayerSettings, detections: list[Box3D] | None = None,
                   sample: SensorSample | None = None, held_text: str = "", camera: CameraStep | None = None,
                   sample_points_ego: np.ndarray | None = None) -> None:
        """Draw a keyframe; with `sample`, a LiDAR sweep after it: the sweep's points around the car where it
        was then (`sample_points_ego`, its `points_ego()` where the caller read them already), the keyframe-only
        layers (boxes, map, trajectories, runs) held where the keyframe had them, and `held_text` over the car
        to say so; `camera`, the camera frame shown then (in the frustum)."""
        f = view.frame
        if sample is None:
            self.place(scene_pose(view.T_scene_ego, s.reference_frame))
        else:  # the ego frame follows the car at the sweep's time; the world frame stays the scene's
            self.place(scene_pose(view.T_scene_ego, s.reference_frame) if s.reference_frame == "world"
                       else np.linalg.inv(sample.T_key_ego), sample.T_key_ego)
        self.held.text = held_text
        self.held.position = tuple(self.T_ref_car[:3, 3] + (0.0, 0.0, 3.2))
        self.held.visible = sample is not None and bool(held_text)
        if sample is None:
            self.lidar.points, self.lidar.colors = view.points_xyz, view.point_colors(s.color_mode)
        else:
            points = sample.points_ego() if sample_points_ego is None else sample_points_ego
            self.lidar.points = np.ascontiguousarray(points[:, :3])
            self.lidar.colors = lidar_colors(points, s.color_mode)
        self.lidar.point_size = s.point_size_m
        self.lidar.visible = s.lidar and len(self.lidar.points) > 0
        self.shown_gt_boxes = shown_boxes(f.gt_boxes, s.box_min_visibility_pct, s.box_range_m)
        segs, cols = box_segments(self.shown_gt_boxes)
        self.gt_boxes.points, self.gt_boxes.colors = segs, cols
        self.gt_boxes.visible = s.gt_boxes and len(segs) > 0
        self._box_spots = box_label_spots(self.shown_gt_boxes) if s.gt_boxes and s.box_labels else []
        self.show_detections(detections or [], s)
        self._show_frustum(view, s.frustum and self.frustum_allowed, camera)
        self.ego.visible = s.ego_car
        self._show_map(view, s)
        m = view.motion
        self.past.update(m.past_xy, s.past, False, False)
        self.gt_future.update(m.future_xy, s.gt_future, s.corridor, s.time_labels, m.future_t_s)
        self._place_labels()

    def _show_map(self, view: FrameView, s: LayerSettings) -> None:
        """The map's nodes: geometry sent only when the keyframe changed, visibility on every call."""
        meshes = view.map_meshes
        if meshes is not None and self._map_of is not view:
            for node, mesh, z in ((self.map_drivable, meshes.drivable, MAP_DRIVABLE_Z_M),
                                  (self.map_crossings, meshes.crossings, MAP_CROSSING_Z_M)):
                if not mesh.empty:
                    node.vertices, node.faces = _ground_vertices(mesh, z), mesh.faces
            self.map_lane_dividers.points = dashed(_on_ground(meshes.lane_dividers_xy), *LANE_DIVIDER_DASH_M)
            self.map_road_dividers.points = _on_ground(meshes.road_dividers_xy)
        self._map_of = view
        on = meshes is not None
        self.map_drivable.visible = on and s.map_drivable and not meshes.drivable.empty
        self.map_crossings.visible = on and s.map_crossings and not meshes.crossings.empty
        self.map_lane_dividers.visible = on and s.map_dividers and len(meshes.lane_dividers_xy) > 0
        self.map_road_dividers.visible = on and s.map_dividers and len(meshes.road_dividers_xy) > 0

    def show_selected(self, box: Box3D | None) -> None:
        """A thick wireframe around the box whose facts the Selected box section shows (the image outlines
        `selected_box` too)."""
        self.selected_box = box
        if box is not None:
            self.selected.points = box_segments([box])[0]
        self.selected.visible = box is not None

    def show_collision(self, box: Box3D | None) -> None:
        """A thick red wireframe of the object the shown run first collides with, where it is then."""
        self.collision_box = box
        if box is not None:
            self.collision.points = box_segments([box])[0]
        self.collision.visible = box is not None

    def show_detections(self, boxes: list[Box3D], s: LayerSettings) -> None:
        self.shown_detections = shown_boxes(boxes, max_distance_m=s.box_range_m) if s.detections else []
        segs, _ = box_segments(self.shown_detections)
        self.detections.points = dashed(segs, *DETECTION_DASH_M)
        self.detections.visible = s.detections and len(segs) > 0

    @property
    def comparison(self) -> TrajectoryLayer:
        """The first comparison slot (the one a single comparison uses)."""
        return self.comparisons[0]

    def show_runs(self, pred_xy: np.ndarray | None, compared_xy: list[np.ndarray | None] | None, s: LayerSettings,
                  samples_xy: list[np.ndarray] = ()) -> None:
        """The prediction (bold, with corridor), the compared runs (one per slot, None: none in that slot),
        and self-consistency samples (faint)."""
        compared_xy = list(compared_xy or [])[:len(self.comparisons)]
        compared_xy += [None] * (len(self.comparisons) - len(compared_xy))
        # time labels for one comparison only: several stack "1 s" labels on top of each other
        single = sum(xy is not None for xy in compared_xy) <= 1
        for layer, xy in ((self.prediction, pred_xy), *zip(self.comparisons, compared_xy)):
            layer.update(np.zeros((0, 2)) if xy is None else xy, s.prediction and xy is not None,
                         s.corridor, s.time_labels and (layer is self.prediction or single))
        segs = [np.stack([p[:-1], p[1:]], axis=1) for p in
                (np.column_stack([path_with_origin(xy), np.full(len(xy) + 1, TRAJECTORY_Z_M)]) for xy in samples_xy
                 if len(xy))]
        self.samples.points = np.concatenate(segs).astype(np.float32) if segs else np.zeros((0, 2, 3), np.float32)
        self.samples.visible = s.prediction and bool(segs)
        self._place_labels()

    def _place_labels(self) -> None:
        """Time labels of the prediction, the comparisons and the ground truth, then the box labels nearest
        first, thinned together (thin_labels): where a box's label and a time label would overlap, the
        time label stays (the box keeps its category colour)."""
        layers = (self.prediction, *self.comparisons, self.gt_future)
        timed = [(label, time_label_spot(t, xy)) for layer in layers
                 for label, t, xy in zip(layer.labels, TIME_LABELS_S, layer.label_spots) if xy is not None]
        spots = [spot for _, spot in timed] + self._box_spots
        keep = thin_labels(spots)
        shown_timed = {id(label): spot for (label, spot), ok in zip(timed, keep) if ok}
        for layer in layers:
            for label in layer.labels:
                spot = shown_timed.get(id(label))
                if spot is not None:
                    label.position = spot.position
                label.visible = spot is not None
        boxes = [spot for spot, ok in zip(self._box_spots, keep[len(timed):]) if ok][:LABELLED_BOXES]
        for label, spot in zip(self.box_labels, boxes + [None] * (LABELLED_BOXES - len(boxes))):
            if spot is not None:
                label.text, label.position = spot.text, spot.position
            label.visible = spot is not None

    def _show_frustum(self, view: FrameView, visible: bool, camera: CameraStep | None = None) -> None:
        """The front camera's frustum with its image: the keyframe's, or `camera`'s (a frame between keyframes)
        where that camera was at its time."""
        f = view.frame
        h, w = view.image_rgb.shape[:2]
        T_ref_cam = self.T_ref_car @ f.T_ego_cam
        image = view.image_rgb
        if camera is not None:
            try:
                image, T_ref_cam = camera.image((w, h)), self.T_ref_ego @ camera.T_key_ego @ f.T_ego_cam
            except Exception:  # noqa: BLE001 - a damaged file: the image panel says so; the keyframe's image here
                log.warning("camera frame %s unreadable", camera.path, exc_info=True)
        thumb = image[::4, ::4]
        if self.frustum is None:
            fov = 2.0 * np.arctan2(h / 2.0, view.K_image[1, 1])
            self.frustum = self.scene.add_camera_frustum(
                "/cam_front", fov=float(fov), aspect=w / h, scale=1.2, image=thumb, format="jpeg",
                jpeg_quality=70, color=(60, 60, 60), thickness=0.03)
        else:
            self.frustum.image = thumb
        self.frustum.wxyz, self.frustum.position = node_pose(T_ref_cam)
        self.frustum.visible = visible
