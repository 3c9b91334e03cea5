"""2D boxes of 3D boxes, the alpha <-> yaw conventions, and the LiDAR heading fit."""
import numpy as np
import pytest

from openemma.data import Box3D
from openemma.detection.boxes2d import box_iou, gt_in_image, occluded_fraction, project_boxes, project_boxes_ego
from openemma.detection.orientation import (LidarInCamera, alpha_from_yaw, fit_yaw_lidar, ray_angle,
                                            rotation_y_from_yaw, wrap_angle, yaw_from_alpha)
from openemma.geometry import T_from_pose, box_corners, invert, transform_points

K = np.array([[1266.4, 0, 816.3], [0, 1266.4, 491.5], [0, 0, 1.0]])
IMAGE_WH = (1600, 900)
# the nuScenes CAM_FRONT mounting of scene-0061 (slight pitch and roll)
T_EGO_CAM = T_from_pose([1.70079, 0.01594, 1.51095], [0.49980, -0.50303, 0.49977, -0.49737])


def test_ray_angle_and_kitti_rotation_y():
    assert ray_angle([816.3 - 10, 0, 816.3 + 10, 10], K) == pytest.approx(0.0)
    assert ray_angle([1500, 0, 1520, 10], K) > 0  # right of the optical axis: positive
    R_cam_ego = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]])  # a level front camera
    # heading along ego -y (to the camera's right) is KITTI's rotation_y = 0; ego +x (away) is -pi/2
    assert rotation_y_from_yaw(-np.pi / 2, R_cam_ego) == pytest.approx(0.0, abs=1e-12)
    assert rotation_y_from_yaw(0.0, R_cam_ego) == pytest.approx(-np.pi / 2)


def test_alpha_yaw_round_trip_with_a_tilted_camera():
    rng = np.random.default_rng(0)
    yaw = rng.uniform(-np.pi, np.pi, 100)
    boxes = np.stack([rng.uniform(0, 1500, 100), rng.uniform(0, 800, 100)], 1)
    boxes = np.concatenate([boxes, boxes + 50], axis=1)
    alpha = alpha_from_yaw(yaw, boxes, K, T_EGO_CAM[:3, :3].T)
    back = yaw_from_alpha(alpha, boxes, K, T_EGO_CAM[:3, :3])
    # O(pitch^2): the heading is projected on the camera's x-z plane and back
    assert np.abs(wrap_angle(back - yaw)).max() < 2e-3


def test_alpha_is_what_the_crop_sees():
    """Two cars with the same heading, left and right in the image, differ in alpha by their ray angles."""
    R_cam_ego = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0.0]])
    left, right = np.array([300.0, 400, 400, 500]), np.array([1300.0, 400, 1400, 500])
    a_left, a_right = alpha_from_yaw(0.0, left, K, R_cam_ego), alpha_from_yaw(0.0, right, K, R_cam_ego)
    assert a_left - a_right == pytest.approx(ray_angle(right, K) - ray_angle(left, K))


def test_near_plane_clipping_keeps_the_visible_part():
    # a long truck beside the ego car, its rear behind the camera plane
    box = Box3D(center=np.array([1.0, -3.0, 1.5]), wlh=np.array([2.5, 10.0, 3.0]), yaw=0.0, category="vehicle.truck")
    view = project_boxes_ego([box], K, T_EGO_CAM, IMAGE_WH)
    assert view.in_view[0]
    x0, y0, x1, y1 = view.box_xyxy[0]
    assert x1 == pytest.approx(1600) and x0 > 816  # on the right half, reaching the border
    assert 0 < view.visible_fraction[0] < 1
    # fully in front: the 2D box is the extent of the projected corners
    far = Box3D(center=np.array([20.0, 0.0, 1.0]), wlh=np.array([2.0, 4.5, 1.6]), yaw=0.3, category="vehicle.car")
    corners_cam = transform_points(invert(T_EGO_CAM), far.corners())
    uv = corners_cam[:, :2] / corners_cam[:, 2:3] * K[0, 0] + K[:2, 2]
    np.testing.assert_allclose(project_boxes(corners_cam[None], K, IMAGE_WH).box_xyxy[0],
                               np.r_[uv.min(0), uv.max(0)], atol=1e-6)
    behind = Box3D(center=np.array([-10.0, 0.0, 1.0]), wlh=np.array([2.0, 4.5, 1.6]), yaw=0.0, category="vehicle.car")
    assert not project_boxes_ego([behind], K, T_EGO_CAM, IMAGE_WH).in_view[0]


def test_occlusion_and_visibility_filters():
    boxes = np.array([[100, 100, 300, 300], [150, 150, 250, 250], [600, 100, 700, 200.0]])
    depth = np.array([20.0, 10.0, 15.0])
    occ = occluded_fraction(boxes, depth)
    assert occ[1] == 0 and occ[2] == 0 and occ[0] == pytest.approx(0.25, abs=0.05)
    near = Box3D(center=np.array([10.0, 0.0, 0.8]), wlh=np.array([1.9, 4.5, 1.6]), yaw=0.0, category="vehicle.car")
    hidden = Box3D(center=np.array([25.0, 0.0, 0.8]), wlh=np.array([1.9, 4.5, 1.6]), yaw=0.0, category="vehicle.car")
    unseen = Box3D(center=np.array([30.0, 8.0, 0.8]), wlh=np.array([1.9, 4.5, 1.6]), yaw=0.0, category="vehicle.car",
                   num_lidar_pts=0)
    idx, xyxy = gt_in_image([near, hidden, unseen], K, T_EGO_CAM, IMAGE_WH, max_occluded_fraction=0.5)
    assert idx.tolist() == [0] and xyxy.shape == (1, 4)
    assert gt_in_image([near, hidden, unseen], K, T_EGO_CAM, IMAGE_WH, require_lidar=False)[0].tolist() == [0, 1, 2]


def surface_points(box: Box3D, viewpoint_xy, rng, n=400):
    """Points on the faces of a box that face a viewpoint, as a LiDAR there would see them."""
    corners = box.corners()
    c, s = np.cos(box.yaw), np.sin(box.yaw)
    axes = np.array([[c, s], [-s, c]])
    half = box.wlh[[1, 0]] / 2
    pts = []
    to_view = np.asarray(viewpoint_xy) - box.center[:2]
    for k in range(2):
        for sign in (1, -1):
            normal = sign * axes[k]
            if normal @ to_view <= 0:
                continue
            u = rng.uniform(-1, 1, n)[:, None] * half[1 - k] * axes[1 - k]
            xy = box.center[:2] + sign * half[k] * axes[k] + u
            z = rng.uniform(corners[:, 2].min(), corners[:, 2].max(), n)
            pts.append(np.column_stack([xy, z]))
    ground = np.column_stack([rng.uniform(0, 40, 300), rng.uniform(-10, 10, 300), rng.normal(0, 0.03, 300)])
    return np.vstack(pts + [ground])


@pytest.mark.parametrize("yaw", [0.0, 0.5, -1.2, 2.8, np.pi / 2])
def test_lidar_yaw_fit(yaw):
    rng = np.random.default_rng(1)
    box = Box3D(center=np.array([15.0, 2.0, 0.8]), wlh=np.array([1.9, 4.6, 1.6]), yaw=yaw, category="vehicle.car")
    pts = surface_points(box, T_EGO_CAM[:2, 3], rng)
    xyxy = project_boxes_ego([box], K, T_EGO_CAM, IMAGE_WH).box_xyxy[0]
    fit = fit_yaw_lidar(LidarInCamera.project(pts, K, T_EGO_CAM), xyxy, box.wlh)
    assert fit is not None and fit.n_points > 50
    err = wrap_angle(fit.yaw - yaw)
    err_mod_pi = min(abs(err), np.pi - abs(err))
    assert err_mod_pi < 0.05
    assert np.cos(fit.yaw) >= -1e-9  # the 180-degree ambiguity resolved towards the ego car's heading
    assert fit_yaw_lidar(LidarInCamera.project(pts[:3], K, T_EGO_CAM), xyxy, box.wlh) is None


def test_lidar_yaw_of_a_rear_view_is_along_the_ray():
    """Only the rear face seen: a line as long as the width, so the heading is across it."""
    rng = np.random.default_rng(2)
    box = Box3D(center=np.array([20.0, 0.0, 0.8]), wlh=np.array([1.9, 4.6, 1.6]), yaw=0.0, category="vehicle.car")
    pts = surface_points(box, T_EGO_CAM[:2, 3], rng)
    xyxy = project_boxes_ego([box], K, T_EGO_CAM, IMAGE_WH).box_xyxy[0]
    fit = fit_yaw_lidar(LidarInCamera.project(pts, K, T_EGO_CAM), xyxy, box.wlh)
    assert abs(wrap_angle(fit.yaw)) < 0.05
    corners = box_corners(box.center, box.wlh, box.yaw)
    assert fit.near_depth_m == pytest.approx(transform_points(invert(T_EGO_CAM), corners)[:, 2].min(), abs=0.3)


def test_box_iou():
    a = np.array([[0, 0, 10, 10], [20, 20, 30, 30.0]])
    b = np.array([[5, 0, 15, 10], [0, 0, 10, 10], [100, 100, 100, 100.0]])
    np.testing.assert_allclose(box_iou(a, b), [[1 / 3, 1, 0], [0, 0, 0]])
