"""Per-frame detection quality on hand-made cases, class mapping and class-average sizes."""
import numpy as np
import pytest

from openemma.data import Box3D
from openemma.detection import ClassDimensions, builtin_wlh, match_detections, to_nuscenes_category
from openemma.detection.quality import frame_quality, orientation_error, scale_error
from openemma.detection.train import YOLO_CLASSES, yolo_class_of


def box(x, y, category="vehicle.car", wlh=(2.0, 4.0, 1.5), yaw=0.0, score=1.0):
    return Box3D(center=np.array([x, y, 0.8]), wlh=np.array(wlh, float), yaw=yaw, category=category, score=score)


def test_perfect_and_empty():
    gt = [box(10, 0), box(20, 3, "human.pedestrian.adult", (0.7, 0.7, 1.8))]
    q = match_detections(gt, gt)
    assert (q.n_tp, q.precision, q.recall) == (2, 1.0, 1.0)
    assert q.mean_translation_error_m == 0 and q.mean_scale_error == pytest.approx(0)
    assert q.mean_orientation_error_rad == 0
    none = match_detections([], gt)
    assert none.recall == 0 and np.isnan(none.precision) and np.isnan(none.mean_translation_error_m)
    assert np.isnan(match_detections(gt, []).recall)


def test_two_metre_rule_and_class_match():
    gt = [box(10, 0)]
    assert match_detections([box(11.9, 0)], gt).n_tp == 1
    assert match_detections([box(12.1, 0)], gt).n_tp == 0
    assert match_detections([box(10, 0, "vehicle.truck")], gt).n_tp == 0  # other class
    # nuScenes' detection classes: a rigid bus finds a bendy one
    assert match_detections([box(10, 0, "vehicle.bus.rigid")], [box(10.5, 0, "vehicle.bus.bendy")]).n_tp == 1
    # the height of the centre does not count (ground-plane distance)
    high = box(10, 0)
    high.center[2] = 5.0
    assert match_detections([high], gt).matches[0].translation_error_m == 0


def test_greedy_by_score():
    gt = [box(10, 0), box(11.5, 0)]
    # the confident detection takes the nearest box first, the weaker one gets the other
    pred = [box(11.4, 0, score=0.3), box(10.8, 0, score=0.9)]
    q = match_detections(pred, gt)
    assert {(m.pred_index, m.gt_index) for m in q.matches} == {(1, 1), (0, 0)}
    # a duplicate of one object is a false positive
    q = match_detections([box(10, 0, score=0.9), box(10.2, 0, score=0.5)], [box(10, 0)])
    assert q.n_tp == 1 and q.precision == 0.5 and q.matches[0].pred_index == 0


def test_error_means():
    gt = [box(10, 0, yaw=0.0), box(20, 0, "movable_object.barrier", (2.5, 0.5, 1.0), yaw=0.0),
          box(30, 0, "movable_object.trafficcone", (0.4, 0.4, 1.0))]
    pred = [box(11, 0, wlh=(2.0, 2.0, 1.5), yaw=0.5),
            box(20, 0.5, "movable_object.barrier", (2.5, 0.5, 1.0), yaw=np.pi),
            box(30, 0, "movable_object.trafficcone", (0.4, 0.4, 1.0), yaw=1.0)]
    q = match_detections(pred, gt)
    assert q.n_tp == 3
    assert q.mean_translation_error_m == pytest.approx((1.0 + 0.5 + 0.0) / 3)
    assert q.matches[0].scale_error == pytest.approx(0.5)  # half the volume, same footprint origin
    assert q.matches[1].orientation_error_rad == pytest.approx(0.0)  # barriers: period pi
    assert np.isnan(q.matches[2].orientation_error_rad)  # cones have no heading
    assert q.mean_orientation_error_rad == pytest.approx(0.25)
    assert orientation_error(3.0, -3.0) == pytest.approx(2 * np.pi - 6.0)
    assert scale_error((1, 1, 1), (2, 2, 2)) == pytest.approx(1 - 1 / 8)
    summary = q.summary()
    assert summary["n_tp"] == 3 and summary["precision"] == 1.0


def test_frame_quality_counts_only_what_the_camera_sees():
    from openemma.geometry import T_from_pose
    K = np.array([[1266.4, 0, 816.3], [0, 1266.4, 491.5], [0, 0, 1.0]])
    T_ego_cam = T_from_pose([1.7, 0.0, 1.5], [0.5, -0.5, 0.5, -0.5])
    gt = [box(15, 0), box(-15, 0), box(90, 0), box(15, 30)]  # ahead; behind; too far; outside the view
    q = frame_quality([box(15.5, 0)], gt, K, T_ego_cam, (1600, 900))
    assert (q.n_gt, q.n_tp, q.recall) == (1, 1, 1.0)


def test_class_mapping():
    assert to_nuscenes_category("car") == "vehicle.car"
    assert to_nuscenes_category("person") == "human.pedestrian.adult"
    assert to_nuscenes_category("motorcycle") == "vehicle.motorcycle"
    assert to_nuscenes_category("bus") == "vehicle.bus.rigid"
    assert to_nuscenes_category("chair") is None and to_nuscenes_category("traffic light") is None
    # nuImages names are nuScenes names; its non-object classes are dropped
    assert to_nuscenes_category("vehicle.bus.bendy") == "vehicle.bus.bendy"
    assert to_nuscenes_category("movable_object.trafficcone") == "movable_object.trafficcone"
    assert to_nuscenes_category("vehicle.ego") is None and to_nuscenes_category("flat.driveable_surface") is None
    # nuScenes detection classes and OpenEMMA's nuImages labels, its spelling included
    assert to_nuscenes_category("traffic_cone") == to_nuscenes_category("trafficcone") == "movable_object.trafficcone"
    assert to_nuscenes_category("motocycle") == "vehicle.motorcycle"
    assert to_nuscenes_category("construction_vehicle") == "vehicle.construction"
    # every YOLO training class maps back onto itself
    for i, name in enumerate(YOLO_CLASSES):
        assert yolo_class_of(to_nuscenes_category(name)) == i
    assert yolo_class_of("vehicle.bus.bendy") == YOLO_CLASSES.index("bus")
    assert yolo_class_of("animal") is None


def test_class_average_sizes():
    from openemma.categories import CATEGORIES
    for category in CATEGORIES:  # every nuScenes category has a size
        assert builtin_wlh(category).shape == (3,)
    np.testing.assert_allclose(builtin_wlh("vehicle.car"), [1.95, 4.61, 1.72])
    np.testing.assert_allclose(builtin_wlh("truck"), builtin_wlh("vehicle.truck"))
    with pytest.raises(KeyError, match="no size statistic"):
        builtin_wlh("spaceship")
    dims = ClassDimensions.from_annotations(["vehicle.car", "vehicle.car"], [(2.0, 4.0, 1.5), (1.8, 5.0, 1.7)])
    np.testing.assert_allclose(dims.wlh("vehicle.car"), [1.9, 4.5, 1.6])
    assert dims.source("vehicle.car") == "dataset mean of 2 annotations"
    np.testing.assert_allclose(dims.wlh("vehicle.truck"), builtin_wlh("vehicle.truck"))  # not annotated: the table


def test_class_averages_from_the_real_sample(real_sample_root):
    from openemma.data import open_dataset
    ds = open_dataset(real_sample_root, "v1.0-mini")
    dims = ClassDimensions.from_nusc(ds.nusc)
    cars = [a["size"] for a in ds.nusc.sample_annotation if a["category_name"] == "vehicle.car"]
    np.testing.assert_allclose(dims.wlh("vehicle.car"), np.mean(cars, axis=0))
