"""Detector2D offline: a random-weight architecture runs, missing weights say what to pass."""
import socket

import numpy as np
import pytest

from openemma.detection import Detection2D, Detector2D
from openemma.detection.detector2d import DEMO_WEIGHTS


@pytest.fixture
def no_network(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("network access attempted")
    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(socket, "getaddrinfo", refuse)


@pytest.mark.models  # runs or trains a network: the whole suite's tier, not the fast one
def test_random_weights_offline(no_network):
    image = np.random.default_rng(0).integers(0, 255, (360, 640, 3), dtype=np.uint8)
    # yolo11n.yaml: the architecture with random weights; its classes are named "0".."79"
    det = Detector2D("yolo11n.yaml", conf=1e-6, max_det=50, class_map={str(i): "vehicle.car" for i in range(80)})
    assert len(det.names) == 80 and set(det.category_of.values()) == {"vehicle.car"}
    out = det.detect(image)
    assert 0 < len(out) <= 50
    for d in out:
        assert isinstance(d, Detection2D) and d.category == "vehicle.car" and d.label in det.names.values()
        assert d.box_xyxy.shape == (4,) and d.score >= 1e-6
        x0, y0, x1, y1 = d.box_xyxy
        assert 0 <= x0 <= x1 <= 640 and 0 <= y0 <= y1 <= 360  # in the input image's pixels
    assert [d.score for d in out] == sorted((d.score for d in out), reverse=True)
    # names with no nuScenes category are dropped
    plain = Detector2D("yolo11n.yaml", conf=1e-6, max_det=50)
    assert set(plain.category_of.values()) == {None} and plain.detect(image) == []


def test_missing_weights_say_what_to_pass(tmp_path, no_network):
    with pytest.raises(FileNotFoundError) as err:
        Detector2D(tmp_path / "yolo11n_nuimages.pt")
    message = str(err.value)
    assert "yolo11n_nuimages.pt" in message and "nothing is downloaded" in message
    assert "weights=" in message and str(DEMO_WEIGHTS) in message and "openemma-train-detector" in message
    with pytest.raises(FileNotFoundError, match="weights dir"):
        Detector2D("yolo11x.pt")  # a stock name that is not cached: no download either


def demo_frames(step: int = 4):
    """Every `step`-th keyframe of the bundled demo dataset (seed 0; the demo weights trained on seeds 1 and 2)."""
    from openemma.data import open_dataset
    from openemma.demo import demo_dataroot
    ds = open_dataset(demo_dataroot())
    for scene in ds.scenes():
        for token in ds.sample_tokens(scene.name)[::step]:
            yield ds, ds.frame(token)


@pytest.mark.skipif(not DEMO_WEIGHTS.is_file(), reason=f"demo weights not found at {DEMO_WEIGHTS}")
@pytest.mark.models  # runs or trains a network: the whole suite's tier, not the fast one
def test_demo_weights_find_unoccluded_cars_within_40m():
    from openemma.detection import box_iou, frame_quality, gt_in_image, lift_boxes

    det = Detector2D.demo()
    assert "synthetic" in det.describe()
    found = total = 0
    quality = []
    for ds, f in demo_frames():
        idx, xyxy = gt_in_image(f.gt_boxes, f.K, f.T_ego_cam, f.image_size_wh, max_range_m=40.0,
                                min_visible_fraction=0.8)
        unoccluded = [k for k, i in enumerate(idx) if f.gt_boxes[i].category == "vehicle.car"
                      and ds.nusc.get("sample_annotation", f.gt_boxes[i].token)["visibility_token"] == "4"]
        detections = det.detect(f.image_rgb)
        cars = np.array([d.box_xyxy for d in detections if d.category == "vehicle.car"]).reshape(-1, 4)
        if unoccluded:
            total += len(unoccluded)
            found += int((box_iou(xyxy[unoccluded], cars).max(axis=1, initial=0.0) >= 0.5).sum())
        lifted = lift_boxes(f, detections)
        quality.append(frame_quality([lb.box for lb in lifted], f.gt_boxes, f.K, f.T_ego_cam, f.image_size_wh,
                                     max_range_m=40.0))
    assert total > 50
    assert found / total >= 0.8, f"demo weights found {found} of {total} unoccluded cars within 40 m"
    # and the lifted 3D boxes of all classes, occluded ones included, land within nuScenes' 2 m of the
    # truth for a good part of what is in range (66 of 149 when the weights were made)
    n_tp, n_gt = sum(q.n_tp for q in quality), sum(q.n_gt for q in quality)
    assert n_tp / n_gt > 0.35


# measured on every 4th demo keyframe when the checkpoint was made (openemma/assets/detector/README.md):
# 85 of 149 boxes within 2 m, mean heading error 0.62 rad; the floors leave room for generator changes
REGRESSOR_MIN_TP_RATE = 0.45
REGRESSOR_MAX_AOE_RAD = 0.8


@pytest.mark.models  # runs or trains a network: the whole suite's tier, not the fast one
def test_demo_regressor_lifts_demo_frames():
    from openemma.detection import Detection2D, frame_quality, gt_in_image, lift_boxes
    from openemma.detection.multibin import DEMO_REGRESSOR, MultiBin

    if not DEMO_REGRESSOR.is_file():
        pytest.skip(f"demo regressor not found at {DEMO_REGRESSOR}")
    regressor = MultiBin.demo()
    matches, n_gt = [], 0
    for _, f in demo_frames(step=8):
        idx, xyxy = gt_in_image(f.gt_boxes, f.K, f.T_ego_cam, f.image_size_wh, max_range_m=40.0)
        detections = [Detection2D(b, 1.0, f.gt_boxes[i].category, "gt") for i, b in zip(idx, xyxy)]
        lifted = lift_boxes(f, detections, regressor=regressor)
        assert {lb.size_source for lb in lifted} <= {"regressor"}
        q = frame_quality([lb.box for lb in lifted], f.gt_boxes, f.K, f.T_ego_cam, f.image_size_wh, max_range_m=40.0)
        matches += q.matches
        n_gt += q.n_gt
    assert len(matches) / n_gt > REGRESSOR_MIN_TP_RATE
    assert np.nanmean([m.orientation_error_rad for m in matches]) < REGRESSOR_MAX_AOE_RAD
