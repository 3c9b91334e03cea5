"""Training data in YOLO format (nuImages via the devkit, nuScenes-format dataroots) and a tiny training run."""
import json
from pathlib import Path

import numpy as np
import pytest
import yaml
from PIL import Image

from openemma.detection.boxes2d import gt_in_image
from openemma.detection.train import (YOLO_CLASSES, DetectorTrainArgs, LabelFilter, export_nuimages_yolo,
                                      export_nuscenes_yolo, train_detector, write_data_yaml)


def write_nuimages(root: Path) -> None:
    """A two-image nuImages v1.0-mini: the ten tables the devkit reads, with object_ann boxes."""
    tables = {name: [] for name in ("attribute", "calibrated_sensor", "category", "ego_pose", "log", "object_ann",
                                    "sample", "sample_data", "sensor", "surface_ann")}
    cats = ["vehicle.car", "human.pedestrian.adult", "vehicle.ego", "movable_object.trafficcone"]
    tables["category"] = [{"token": f"c{i}", "name": n, "description": n} for i, n in enumerate(cats)]
    tables["sensor"] = [{"token": "s0", "channel": "CAM_FRONT", "modality": "camera"}]
    tables["calibrated_sensor"] = [{"token": "cs0", "sensor_token": "s0", "translation": [0, 0, 0],
                                    "rotation": [1, 0, 0, 0], "camera_intrinsic": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                    "camera_distortion": []}]
    tables["log"] = [{"token": "l0", "logfile": "x", "vehicle": "v", "date_captured": "2020-01-01",
                      "location": "boston", "map_token": ""}]
    boxes = {0: [(10, 20, 110, 80, "c0"), (200, 50, 220, 120, "c1"), (0, 150, 320, 180, "c2")],
             1: [(300, 100, 302, 140, "c3"), (40, 40, 80, 90, "c3")]}
    (root / "samples" / "CAM_FRONT").mkdir(parents=True)
    for k in range(2):
        sd = f"sd{k}"
        filename = f"samples/CAM_FRONT/{k}.jpg"
        Image.fromarray(np.zeros((180, 320, 3), np.uint8)).save(root / filename)
        tables["sample"].append({"token": f"sa{k}", "timestamp": k, "log_token": "l0", "key_camera_token": sd})
        tables["ego_pose"].append({"token": f"e{k}", "timestamp": k, "rotation": [1, 0, 0, 0], "translation": [0, 0, 0],
                                   "rotation_rate": [0, 0, 0], "acceleration": [0, 0, 0], "speed": 0})
        tables["sample_data"].append({"token": sd, "sample_token": f"sa{k}", "ego_pose_token": f"e{k}",
                                      "calibrated_sensor_token": "cs0", "filename": filename, "fileformat": "jpg",
                                      "width": 320, "height": 180, "timestamp": k, "is_key_frame": True,
                                      "prev": "", "next": ""})
        for j, (x0, y0, x1, y1, c) in enumerate(boxes[k]):
            tables["object_ann"].append({"token": f"o{k}{j}", "sample_data_token": sd, "category_token": c,
                                         "attribute_tokens": [], "bbox": [x0, y0, x1, y1], "mask": None})
    (root / "v1.0-mini").mkdir()
    for name, records in tables.items():
        (root / "v1.0-mini" / f"{name}.json").write_text(json.dumps(records))


def read_labels(path: Path) -> np.ndarray:
    return np.array([[float(v) for v in line.split()] for line in path.read_text().splitlines()]).reshape(-1, 5)


def test_nuimages_to_yolo(tmp_path):
    root = tmp_path / "nuimages"
    write_nuimages(root)
    out = tmp_path / "yolo"
    assert export_nuimages_yolo(str(root), "v1.0-mini", out, "train") == 2
    first = read_labels(out / "labels" / "train" / "sd0.txt")
    # the car and the pedestrian; the ego vehicle is no object class
    np.testing.assert_allclose(first, [[YOLO_CLASSES.index("car"), 60 / 320, 50 / 180, 100 / 320, 60 / 180],
                                       [YOLO_CLASSES.index("pedestrian"), 210 / 320, 85 / 180, 20 / 320, 70 / 180]],
                               atol=1e-6)
    second = read_labels(out / "labels" / "train" / "sd1.txt")
    assert second[:, 0].tolist() == [YOLO_CLASSES.index("traffic_cone")]  # the 2-px-wide cone is dropped
    image = out / "images" / "train" / "sd0.jpg"
    assert image.is_symlink() and image.resolve() == (root / "samples" / "CAM_FRONT" / "0.jpg").resolve()
    data = yaml.safe_load(write_data_yaml(out).read_text())
    assert data["names"] == dict(enumerate(YOLO_CLASSES)) and data["train"] == "images/train"


def test_nuscenes_dataroot_to_yolo(real_sample_root, tmp_path):
    from openemma.data import open_dataset
    f = open_dataset(real_sample_root, "v1.0-mini").frame("ca9a282c9e77460f8360f564131a8af5")
    filters = LabelFilter()
    assert export_nuscenes_yolo(str(real_sample_root), "v1.0-mini", tmp_path, "val", filters) == 1
    labels = read_labels(tmp_path / "labels" / "val" / f"{f.sample_token}.txt")
    idx, boxes = gt_in_image(f.gt_boxes, f.K, f.T_ego_cam, f.image_size_wh, filters.max_range_m,
                             filters.min_visible_fraction, filters.max_occluded_fraction, filters.min_size_px)
    kept = [k for k, i in enumerate(idx) if f.gt_boxes[i].category != "movable_object.pushable_pullable"]
    assert len(labels) == len(kept) > 20
    w, h = f.image_size_wh
    np.testing.assert_allclose(labels[:, 1] * w, (boxes[kept, 0] + boxes[kept, 2]) / 2, atol=1e-3)
    np.testing.assert_allclose(labels[:, 4] * h, boxes[kept, 3] - boxes[kept, 1], atol=1e-3)
    assert (labels[:, 1:] >= 0).all() and (labels[:, 1:] <= 1).all()


@pytest.mark.models  # runs or trains a network: the whole suite's tier, not the fast one
def test_a_tiny_training_run(real_sample_root, tmp_path):
    """The whole command path: export, ultralytics training from a .yaml, validation, weights copied out."""
    args = DetectorTrainArgs(source="nuscenes", dataroot=str(real_sample_root), version="v1.0-mini",
                             workdir=str(tmp_path / "work"), out=str(tmp_path / "best.pt"), model="yolo11n.yaml",
                             epochs=1, batch=2, imgsz=128, workers=0)
    summary = train_detector(args)
    assert Path(summary["weights"]).is_file() and summary["weights"] == str(tmp_path / "best.pt")
    assert 0.0 <= summary["mAP50"] <= 1.0 and summary["start"] == "yolo11n.yaml"


@pytest.mark.models  # runs or trains a network: the whole suite's tier, not the fast one
def test_a_tiny_regressor_run_and_lifting_with_it(real_sample_root, tmp_path):
    from openemma.data import open_dataset
    from openemma.detection import Detection2D, MultiBin, lift_boxes
    from openemma.detection.train import RegressorTrainArgs, train_regressor

    out = tmp_path / "multibin.pt"
    summary = train_regressor(RegressorTrainArgs(source="nuscenes", dataroot=str(real_sample_root),
                                                 version="v1.0-mini", out=str(out), epochs=2, batch=4,
                                                 input_size=32, max_crops=6, min_size_px=8))
    assert summary["n_crops"] == 6 and np.isfinite(summary["final_loss"])
    regressor = MultiBin.load(str(out))
    assert regressor.config.input_size == 32 and regressor.class_dims.means_wlh
    frame = open_dataset(real_sample_root, "v1.0-mini").frame("ca9a282c9e77460f8360f564131a8af5")
    idx, boxes = gt_in_image(frame.gt_boxes, frame.K, frame.T_ego_cam, frame.image_size_wh, max_range_m=30)
    dets = [Detection2D(b, 1.0, frame.gt_boxes[i].category, "gt") for i, b in zip(idx, boxes)]
    lifted = lift_boxes(frame, dets, regressor=regressor)
    assert len(lifted) == len(dets) and {lb.yaw_source for lb in lifted} == {"regressor"}
    assert all((lb.box.wlh > 0).all() for lb in lifted)
