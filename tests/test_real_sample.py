"""Frames on the real nuScenes keyframe match the official devkit's own geometry."""
import numpy as np
import pytest
from nuscenes.eval.common.utils import quaternion_yaw
from nuscenes.utils.geometry_utils import BoxVisibility
from pyquaternion import Quaternion

from openemma.data import open_dataset
from openemma.geometry import invert, project_points, transform_points

SAMPLE = "ca9a282c9e77460f8360f564131a8af5"


@pytest.fixture(scope="module")
def ds(real_sample_root):
    return open_dataset(real_sample_root, "v1.0-mini")


def test_scene_and_keyframe(ds):
    (scene,) = ds.scenes()
    assert scene.name == "scene-0061" and scene.n_keyframes == 1
    assert ds.sample_tokens("scene-0061") == [SAMPLE]
    f = ds.frame(SAMPLE)
    assert f.image_rgb.shape == (900, 1600, 3) and f.image_rgb.dtype == np.uint8
    assert f.points_ego.shape == (34688, 4) and f.points_ego.dtype == np.float32
    assert f.image_size_wh == (1600, 900)


def test_points_project_within_a_pixel_of_the_devkit(ds):
    sample = ds.nusc.get("sample", SAMPLE)
    uv_dev, _, _ = ds.nusc.explorer.map_pointcloud_to_image(sample["data"]["LIDAR_TOP"], sample["data"]["CAM_FRONT"])
    f = ds.frame(SAMPLE)
    uv, depth = project_points(transform_points(invert(f.T_ego_cam), f.points_ego[:, :3].astype(float)), f.K)
    w, h = f.image_size_wh
    keep = (depth > 1.0) & (uv[:, 0] > 1) & (uv[:, 0] < w - 1) & (uv[:, 1] > 1) & (uv[:, 1] < h - 1)
    assert 2900 < keep.sum() < 3200  # the README of the sample: about 3,050 points in the image
    assert keep.sum() == uv_dev.shape[1]
    assert np.abs(uv[keep] - uv_dev[:2].T).max() < 1.0


def test_points_are_motion_compensated_to_the_camera_time(ds):
    f = ds.frame(SAMPLE)
    lidar_only = transform_points(f.sweeps[0].T_ego_lidar, np.zeros((1, 3)))[0]
    sd = ds.nusc.get("sample_data", ds.nusc.get("sample", SAMPLE)["data"]["LIDAR_TOP"])
    cs = ds.nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
    # the car moved between the camera (t) and LiDAR (t + 35 ms) exposures: the sensor origin
    # in the camera-time ego frame is shifted forward from its calibrated mounting position
    assert f.sweeps[0].time_lag_s == pytest.approx(-0.035491, abs=1e-6)
    assert np.linalg.norm(lidar_only - np.array(cs["translation"])) > 0.05


def test_gt_boxes_match_the_devkit(ds):
    sample = ds.nusc.get("sample", SAMPLE)
    _, boxes_cam, _ = ds.nusc.get_sample_data(sample["data"]["CAM_FRONT"], box_vis_level=BoxVisibility.NONE)
    f = ds.frame(SAMPLE)
    ours = {b.token: b for b in f.gt_boxes}
    assert len(ours) == len(boxes_cam) == 69
    for box in boxes_cam:
        mine = ours[box.token]
        box.rotate(Quaternion(matrix=f.T_ego_cam[:3, :3]))
        box.translate(f.T_ego_cam[:3, 3])
        np.testing.assert_allclose(mine.center, box.center, atol=1e-6)
        np.testing.assert_allclose(mine.wlh, box.wlh)
        assert mine.category == box.name
        dyaw = np.angle(np.exp(1j * (mine.yaw - quaternion_yaw(box.orientation))))  # the devkit's yaw
        assert abs(dyaw) < 1e-9
        # corners agree up to the ego pose's small pitch and roll that a yaw-only box drops
        assert np.abs(mine.corners() - box.corners().T).max() < 0.1
