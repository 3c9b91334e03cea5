"""Open a scene of the demo dataset and look at one keyframe.

Demonstrates: `open_dataset` on `demo_dataroot()` (the bundled synthetic nuScenes, built on first use,
nothing downloaded); the scenes and their keyframe tokens; a `Frame` (front camera image, intrinsics,
camera pose, LiDAR points and ground-truth boxes, all in the keyframe's ego frame: x forward, y left);
its `EgoMotion` (the last 5 s and the next 5 s of the ego car, in that same frame).

    python examples/open_a_scene.py --scene scene-0002 --keyframe 20
"""
from collections import Counter

import numpy as np
import tyro

from openemma.data import demo_dataroot, open_dataset


def main(scene: str = "scene-0001", keyframe: int = 20) -> None:
    """Print the demo's scenes, then one keyframe's sensors, boxes and ego motion."""
    ds = open_dataset(demo_dataroot())
    for info in ds.scenes():
        print(f"{info.name}: {info.n_keyframes} keyframes. {info.description}")

    token = ds.sample_tokens(scene)[keyframe]  # keyframe tokens in time order, 2 Hz
    f = ds.frame(token)
    h, w, _ = f.image_rgb.shape
    print(f"\n{f.scene_name}, keyframe {f.index_in_scene}: image {w}x{h}, fx {f.K[0, 0]:.0f} px, "
          f"camera {np.round(f.T_ego_cam[:3, 3], 2).tolist()} m in the ego frame")
    near = np.linalg.norm(f.points_ego[:, :2], axis=1) < 20.0
    print(f"LiDAR: {len(f.points_ego)} points (x, y, z, intensity), {near.sum()} within 20 m")
    counts = Counter(b.category for b in f.gt_boxes)
    print("boxes: " + ", ".join(f"{n} {c}" for c, n in counts.most_common()))
    if f.gt_boxes:
        b = min(f.gt_boxes, key=lambda b: np.hypot(b.center[0], b.center[1]))
        print(f"nearest: {b.category} at x {b.center[0]:.1f} m, y {b.center[1]:+.1f} m, "
              f"size (w, l, h) {np.round(b.wlh, 1).tolist()} m, yaw {np.degrees(b.yaw):+.0f} deg")

    m = ds.ego_motion(token)
    print(f"ego: {m.n_past} past keyframes, now {m.speed_mps:.2f} m/s at curvature {m.curvature_per_m:+.4f} 1/m; "
          f"5 s ago at {np.round(m.past_xy[0], 1).tolist()} m, in 3 s at {np.round(m.future_xy[5], 1).tolist()} m")


if __name__ == "__main__":
    tyro.cli(main)
