"""Lifting on the real nuScenes keyframe: ground-truth boxes -> 2D boxes -> 3D boxes again."""
import numpy as np
import pytest

from openemma.data import open_dataset
from openemma.detection import (ClassDimensions, Detection2D, frame_quality, gt_in_image, lift_box, lift_boxes,
                                project_boxes_ego)
from openemma.detection.solver import border_edges
from openemma.geometry import invert, transform_points

SAMPLE = "ca9a282c9e77460f8360f564131a8af5"


@pytest.fixture(scope="module")
def ds(real_sample_root):
    return open_dataset(real_sample_root, "v1.0-mini")


@pytest.fixture(scope="module")
def frame(ds):
    return ds.frame(SAMPLE)


def test_gt_sizes_and_headings_recover_the_centres(frame):
    view = project_boxes_ego(frame.gt_boxes, frame.K, frame.T_ego_cam, frame.image_size_wh)
    assert view.in_view.sum() == 48
    n_truncated = 0
    for i in np.flatnonzero(view.in_view):
        g = frame.gt_boxes[i]
        lifted = lift_box(view.box_xyxy[i], g.wlh, g.yaw, frame.K, frame.T_ego_cam, frame.image_size_wh,
                          category=g.category)
        n_truncated += border_edges(view.box_xyxy[i], frame.image_size_wh).sum() == 1
        np.testing.assert_allclose(lifted.box.center, g.center, atol=1e-6)
        np.testing.assert_allclose(lifted.center_cam, transform_points(invert(frame.T_ego_cam), g.center[None])[0],
                                   atol=1e-6)
        np.testing.assert_allclose(lifted.box.corners(), g.corners(), atol=1e-6)
        assert lifted.fit.error_px < 1e-6
    assert n_truncated == 3  # boxes cut by the image border: the border edge is dropped, the rest still exact


def test_lift_boxes_with_class_sizes_and_lidar_headings(ds, frame):
    """GT 2D boxes as detections; sizes, headings and positions all estimated."""
    idx, xyxy = gt_in_image(frame.gt_boxes, frame.K, frame.T_ego_cam, frame.image_size_wh, max_range_m=30.0)
    detections = [Detection2D(b, 0.9, frame.gt_boxes[i].category, "gt") for i, b in zip(idx, xyxy)]
    lifted = lift_boxes(frame, detections, dimensions=ClassDimensions.from_nusc(ds.nusc))
    assert len(lifted) == len(detections) == 14
    assert {lb.yaw_source for lb in lifted} == {"lidar", "prior"}
    assert {lb.size_source for lb in lifted} == {"class average"}
    for lb, det in zip(lifted, detections):
        assert lb.box.category == det.category and lb.box.score == 0.9
        assert lb.corners_cam.shape == (8, 3) and (lb.corners_cam[:, 2] > 0).all()
        np.testing.assert_allclose(transform_points(frame.T_ego_cam, lb.center_cam[None])[0], lb.box.center)
    q = frame_quality([lb.box for lb in lifted], frame.gt_boxes, frame.K, frame.T_ego_cam, frame.image_size_wh,
                      max_range_m=30.0)
    assert q.recall >= 0.8 and q.mean_translation_error_m < 1.0 and q.mean_scale_error < 0.2
    truck = next(lb for lb in lifted if lb.box.category == "vehicle.truck")
    assert truck.yaw_source == "lidar"


def test_truncated_box_on_two_borders_uses_a_ground_prior(frame):
    """A car beside the camera, cut by the right and bottom borders: placed from the ground plane."""
    from openemma.data import Box3D
    car = Box3D(center=np.array([6.0, -3.2, 0.8]), wlh=np.array([1.9, 4.6, 1.6]), yaw=0.1, category="vehicle.car")
    box = project_boxes_ego([car], frame.K, frame.T_ego_cam, frame.image_size_wh).box_xyxy[0]
    assert border_edges(box, frame.image_size_wh).sum() == 2
    lifted = lift_box(box, car.wlh, car.yaw, frame.K, frame.T_ego_cam, frame.image_size_wh)
    assert lifted.fit.used_depth_prior
    assert np.linalg.norm(lifted.box.center[:2] - car.center[:2]) < 1.5


def test_lidar_heading_axis_chosen_by_where_the_points_fit(tmp_path):
    """A car straight ahead shows its rear and, 0.6 m behind it, the rear of its cabin: a footprint
    wider than deep, which reads as a car seen from the side. Placing the box both ways settles it."""
    from openemma.data import Box3D, Frame, LidarSweep
    from openemma.detection import LidarInCamera, fit_yaw_lidar
    from openemma.geometry import T_from_pose

    K = np.array([[1266.4, 0, 816.3], [0, 1266.4, 491.5], [0, 0, 1.0]])
    T_ego_cam = T_from_pose([1.7, 0.0, 1.5], [0.5, -0.5, 0.5, -0.5])
    car = Box3D(center=np.array([20.0, 0.0, 0.8]), wlh=np.array([1.9, 4.6, 1.6]), yaw=0.0, category="vehicle.car")
    rng = np.random.default_rng(0)
    rear = np.column_stack([np.full(300, 17.7), rng.uniform(-0.95, 0.95, 300), rng.uniform(0.3, 1.1, 300)])
    cabin = np.column_stack([np.full(200, 18.3), rng.uniform(-0.8, 0.8, 200), rng.uniform(1.1, 1.6, 200)])
    ground = np.column_stack([rng.uniform(5, 40, 500), rng.uniform(-8, 8, 500), np.zeros(500)])
    points = np.vstack([rear, cabin, ground])
    path = tmp_path / "sweep.pcd.bin"
    np.column_stack([points, np.zeros((len(points), 2))]).astype(np.float32).tofile(path)
    frame = Frame(sample_token="t", scene_name="s", index_in_scene=0, timestamp_us=0, image_path="", K=K,
                  image_size_wh=(1600, 900), T_ego_cam=T_ego_cam, T_world_ego=np.eye(4), gt_boxes=[car],
                  sweeps=[LidarSweep(str(path), np.eye(4), 0.0)])
    box = project_boxes_ego([car], K, T_ego_cam, frame.image_size_wh).box_xyxy[0]
    fit = fit_yaw_lidar(LidarInCamera.project(points, K, T_ego_cam), box, car.wlh)
    assert abs(abs(fit.yaw) - np.pi / 2) < 0.05 and abs(fit.other_axis_yaw) < 0.05  # the footprint alone misleads
    (lifted,) = lift_boxes(frame, [Detection2D(box, 0.9, "vehicle.car", "car")],
                           dimensions=ClassDimensions({"vehicle.car": car.wlh}))
    assert lifted.yaw_source == "lidar" and abs(lifted.box.yaw) < 0.05
    np.testing.assert_allclose(lifted.box.center, car.center, atol=1e-6)
