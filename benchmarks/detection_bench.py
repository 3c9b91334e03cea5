"""Detection + 3D lifting time per frame on CPU, and the vectorised 2D-3D solver against a loop.

Detection is Detector2D at the paper's 640x360 input with the demo weights (or --weights); lifting
is lift_boxes (class-average sizes, LiDAR headings) on its detections and, for a full frame's
worth of boxes whatever the weights find, on the frame's projected ground-truth 2D boxes.
The solver comparison solves one box both ways: every corner-to-edge assignment at once
(`fit_translation`) and one np.linalg.lstsq + reprojection per assignment in Python.

    python benchmarks/detection_bench.py [--dataroot DIR --version V --weights W.pt]
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from common import interleaved_medians, print_result  # noqa: E402

from openemma.data import open_dataset  # noqa: E402
from openemma.detection import (DEMO_WEIGHTS, Detection2D, Detector2D, fit_translation, gt_in_image,  # noqa: E402
                                lift_boxes)
from openemma.detection.orientation import R_cam_box_from_yaw  # noqa: E402
from tests.test_detection_solver import solve_loop  # noqa: E402

DEFAULT_ROOT = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "nuscenes-real-sample")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataroot", default=DEFAULT_ROOT)
    ap.add_argument("--version", default="v1.0-mini")
    ap.add_argument("--weights", default=str(DEMO_WEIGHTS) if DEMO_WEIGHTS.is_file() else "yolo11n.yaml")
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", torch.get_num_threads())))

    ds = open_dataset(args.dataroot, args.version)
    token = ds.sample_tokens(ds.scenes()[0].name)[0]
    frame = ds.frame(token)
    image, _ = frame.image_rgb, frame.points_ego  # decode once: the benchmark times detection, not file reading
    detector = Detector2D.demo() if args.weights == str(DEMO_WEIGHTS) else Detector2D(args.weights)
    detections = detector.detect(image)
    idx, xyxy = gt_in_image(frame.gt_boxes, frame.K, frame.T_ego_cam, frame.image_size_wh, max_range_m=50.0)
    gt_boxes_2d = [Detection2D(b, 1.0, frame.gt_boxes[i].category, "gt") for i, b in zip(idx, xyxy)]

    t = interleaved_medians({"detect": lambda: detector.detect(image),
                             "lift": lambda: lift_boxes(frame, detections),
                             "lift_gt": lambda: lift_boxes(frame, gt_boxes_2d)}, repeats=args.repeats, warmup=2)

    k = int(np.argmin([abs(np.linalg.norm(frame.gt_boxes[i].center[:2]) - 15.0) for i in idx]))  # one about 15 m away
    g, box = frame.gt_boxes[idx[k]], xyxy[k]
    R = R_cam_box_from_yaw(g.yaw, frame.T_ego_cam[:3, :3].T)
    vec = fit_translation(box, g.wlh, R, frame.K).center_cam
    assert np.allclose(vec, solve_loop(box, g.wlh, R, frame.K)[0], atol=1e-9)
    s = interleaved_medians({"vectorised": lambda: fit_translation(box, g.wlh, R, frame.K),
                             "loop": lambda: solve_loop(box, g.wlh, R, frame.K)}, repeats=5, warmup=1)

    n, n_gt = len(detections), len(gt_boxes_2d)
    print(f"dataroot {args.dataroot} ({args.version}), sample {token}, weights {args.weights}, "
          f"torch threads {torch.get_num_threads()}")
    print(f"  detect (640x360 input):                 {t['detect'] * 1e3:8.1f} ms ({n} boxes)")
    print(f"  lift its {n:3d} detections:              {t['lift'] * 1e3:8.1f} ms")
    print(f"  lift the {n_gt:3d} ground-truth 2D boxes:  {t['lift_gt'] * 1e3:8.1f} ms "
          f"({t['lift_gt'] / max(n_gt, 1) * 1e3:.2f} ms per box)")
    print(f"  solver, one box: vectorised {s['vectorised'] * 1e3:.2f} ms, per-assignment loop {s['loop'] * 1e3:.0f} ms")
    print_result({"detect_s": t["detect"], "lift_s": t["lift"], "detect_and_lift_s": t["detect"] + t["lift"],
                  "n_detections": n, "lift_gt_boxes_s": t["lift_gt"], "n_gt_boxes": n_gt,
                  "lift_per_box_s": t["lift_gt"] / max(n_gt, 1), "solver_vectorised_s": s["vectorised"],
                  "solver_loop_s": s["loop"], "solver_loop_vs_vectorised_ratio": s["loop"] / s["vectorised"]})


if __name__ == "__main__":
    main()
