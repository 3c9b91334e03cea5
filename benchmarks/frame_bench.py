"""Time to build a Frame (image, LiDAR, boxes, ego motion) beside the devkit's own path.

The devkit side is `get_sample_data` (boxes) + `LidarPointCloud.from_file` +
`explorer.map_pointcloud_to_image`, plus decoding the image it returns (a PIL image is lazy; a
consumer needs the pixels, and our Frame decodes them). Target: ratio at most 1.5.

    python benchmarks/frame_bench.py [--dataroot DIR --version V]
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np
from nuscenes.utils.data_classes import LidarPointCloud

sys.path.insert(0, os.path.dirname(__file__))
from common import interleaved_medians, print_result  # noqa: E402

from openemma.data import open_dataset  # noqa: E402

DEFAULT_ROOT = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "nuscenes-real-sample")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataroot", default=DEFAULT_ROOT)
    ap.add_argument("--version", default="v1.0-mini")
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    ds = open_dataset(args.dataroot, args.version)
    scene = ds.scenes()[0].name
    tokens = ds.sample_tokens(scene)
    token = tokens[len(tokens) // 2]
    sample = ds.nusc.get("sample", token)
    cam_token, lidar_token = sample["data"]["CAM_FRONT"], sample["data"]["LIDAR_TOP"]

    def ours():
        f = ds.frame(token)
        return f.image_rgb, f.points_ego, f.gt_boxes, ds.ego_motion(token)

    def devkit():
        _, boxes, _ = ds.nusc.get_sample_data(cam_token)
        pc = LidarPointCloud.from_file(ds.nusc.get_sample_data_path(lidar_token))
        points, _, im = ds.nusc.explorer.map_pointcloud_to_image(lidar_token, cam_token)
        return boxes, pc, points, np.asarray(im)

    t = interleaved_medians({"frame": ours, "devkit": devkit}, repeats=args.repeats)
    print(f"dataroot {args.dataroot} ({args.version}), sample {token}")
    print(f"  openemma Frame (image + LiDAR + boxes + motion): {t['frame'] * 1e3:7.2f} ms")
    print(f"  devkit get_sample_data + from_file + map_pointcloud_to_image + decode: {t['devkit'] * 1e3:7.2f} ms")
    print_result({"frame_s": t["frame"], "devkit_s": t["devkit"], "frame_vs_devkit_ratio": t["frame"] / t["devkit"],
                  "target_ratio_max": 1.5})


if __name__ == "__main__":
    main()
