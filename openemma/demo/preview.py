"""Look at the demo dataset the way the tools will: read back through `open_dataset`.

Writes three PNGs: `contact_sheet.png` (every scene's CAM_FRONT at a few keyframes, with speed
and curvature), `bev.png` (LiDAR from above in the ego frame, ground-truth boxes, the ego's past
and future path) and `lidar_on_image.png` (the motion-compensated LiDAR projected into the
image with the ground-truth box wireframes: points and boxes should sit on the rendered objects).

    python -m openemma.demo.preview OUT_DIR [--dataroot DIR] [--keyframes 0 12 24 36]
"""
from __future__ import annotations

import os

import cv2
import numpy as np
import tyro

from openemma.geometry import invert, project_points, transform_points
from openemma.data import open_dataset
from openemma.demo import rig
from openemma.demo.cache import demo_dataroot

BOX_EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
CATEGORY_BGR = {"vehicle.car": (60, 200, 60), "vehicle.truck": (40, 160, 255), "vehicle.bus.rigid": (255, 160, 40),
                "human.pedestrian.adult": (60, 60, 255), "movable_object.trafficcone": (0, 220, 255)}


def _label(img: np.ndarray, text: str, org=(10, 28), scale: float = 0.8) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 4, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)


def contact_sheet(ds, keyframes, thumb_wh=(480, 270)) -> np.ndarray:
    """Rows of scenes, columns of keyframes (BGR)."""
    rows = []
    for scene in ds.scenes():
        tokens = ds.sample_tokens(scene.name)
        row = []
        for k in keyframes:
            token = tokens[min(k, len(tokens) - 1)]
            f, m = ds.frame(token), ds.ego_motion(token)
            thumb = cv2.resize(cv2.cvtColor(f.image_rgb, cv2.COLOR_RGB2BGR), thumb_wh, interpolation=cv2.INTER_AREA)
            _label(thumb, f"{scene.name} #{f.index_in_scene}  {m.speed_mps:4.1f} m/s  k={m.curvature_per_m:+.3f}",
                   scale=0.5, org=(6, 18))
            row.append(thumb)
        rows.append(np.hstack(row))
    return np.vstack(rows)


def bev(f, m, size_px: int = 640, px_per_m: float = 6.0) -> np.ndarray:
    """LiDAR (all sweeps of the frame) from above, ego x pointing up, y to the left (BGR)."""
    img = np.zeros((size_px, size_px, 3), np.uint8)
    cx, cy = size_px / 2, size_px * 0.62

    def to_px(xy):
        return np.column_stack([cx - xy[:, 1] * px_per_m, cy - xy[:, 0] * px_per_m])

    p = f.points_ego
    uv = to_px(p[:, :2]).astype(int)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < size_px) & (uv[:, 1] >= 0) & (uv[:, 1] < size_px)
    height = np.clip((p[:, 2] + 0.3) / 3.0, 0, 1)
    colour = cv2.applyColorMap((height[ok] * 255).astype(np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0]
    img[uv[ok, 1], uv[ok, 0]] = colour
    for b in f.gt_boxes:
        c = to_px(b.corners()[[2, 3, 7, 6], :2]).astype(np.int32)  # the bottom face, front edge first
        cv2.polylines(img, [c], True, CATEGORY_BGR.get(b.category, (200, 200, 200)), 2, cv2.LINE_AA)
        cv2.line(img, tuple(c[0]), tuple(c[1]), (255, 255, 255), 2)
    front, rear, half = rig.EGO_FRONT_M, -rig.EGO_REAR_M, rig.EGO_HALF_WIDTH_M
    ego = to_px(np.array([[front, half], [front, -half], [rear, -half], [rear, half]])).astype(np.int32)
    cv2.polylines(img, [ego], True, (255, 255, 255), 2)
    cv2.polylines(img, [to_px(m.past_xy).astype(np.int32)], False, (200, 200, 200), 2)
    if m.n_future:
        cv2.polylines(img, [to_px(np.vstack([[0, 0], m.future_xy])).astype(np.int32)], False, (255, 0, 255), 2)
    _label(img, f"{f.scene_name} #{f.index_in_scene}  {len(p)} pts  {len(f.gt_boxes)} boxes", scale=0.55)
    return img


def lidar_on_image(f) -> np.ndarray:
    """Motion-compensated LiDAR coloured by depth, and ground-truth wireframes, on CAM_FRONT (BGR)."""
    img = cv2.cvtColor(f.image_rgb, cv2.COLOR_RGB2BGR)
    T_cam_ego = invert(f.T_ego_cam)
    uv, depth = project_points(transform_points(T_cam_ego, f.points_ego[:, :3].astype(float)), f.K)
    w, h = f.image_size_wh
    ok = (depth > 1.0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    colour = cv2.applyColorMap((np.clip(depth[ok] / 50.0, 0, 1) * 255).astype(np.uint8)[:, None], cv2.COLORMAP_JET)
    for (u, v), c in zip(uv[ok].astype(int), colour[:, 0]):
        cv2.circle(img, (int(u), int(v)), 2, tuple(int(x) for x in c), -1)
    for b in f.gt_boxes:
        corners = transform_points(T_cam_ego, b.corners())
        if corners[:, 2].min() < 1.0:
            continue
        px, _ = project_points(corners, f.K)
        for i, j in BOX_EDGES:
            cv2.line(img, tuple(px[i].astype(int)), tuple(px[j].astype(int)),
                     CATEGORY_BGR.get(b.category, (200, 200, 200)), 2, cv2.LINE_AA)
    _label(img, f"{f.scene_name} #{f.index_in_scene}: LiDAR (1 sweep) and ground truth")
    return img


def main(out_dir: tyro.conf.Positional[str], dataroot: str | None = None,
         keyframes: tuple[int, ...] = (0, 12, 24, 36)) -> list[str]:
    """Render the three previews of a demo dataroot (default: the cached demo) into out_dir."""
    ds = open_dataset(dataroot or demo_dataroot())
    os.makedirs(out_dir, exist_ok=True)
    scenes = ds.scenes()
    out = []
    sheet = os.path.join(out_dir, "contact_sheet.png")
    cv2.imwrite(sheet, contact_sheet(ds, keyframes))
    out.append(sheet)
    middle = keyframes[len(keyframes) // 2]
    frames = [(ds.frame(ds.sample_tokens(s.name)[middle], n_sweeps=10), ds.ego_motion(ds.sample_tokens(s.name)[middle]))
              for s in scenes]
    out.append(os.path.join(out_dir, "bev.png"))
    cv2.imwrite(out[-1], _grid([bev(f, m) for f, m in frames]))
    overlays = [cv2.resize(lidar_on_image(ds.frame(ds.sample_tokens(s.name)[middle])), (800, 450),
                           interpolation=cv2.INTER_AREA) for s in scenes]
    out.append(os.path.join(out_dir, "lidar_on_image.png"))
    cv2.imwrite(out[-1], _grid(overlays))
    return out


def _grid(tiles: list[np.ndarray], cols: int = 2) -> np.ndarray:
    tiles = tiles + [np.zeros_like(tiles[0])] * (-len(tiles) % cols)
    return np.vstack([np.hstack(tiles[i:i + cols]) for i in range(0, len(tiles), cols)])


if __name__ == "__main__":
    for path in tyro.cli(main):
        print(path)
