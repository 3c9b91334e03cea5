"""Ego motion on a dataroot with known poses, and the errors a researcher meets."""
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from openemma.data import DataFileError, DatasetError, open_dataset
from openemma.kinematics import integrate
from openemma.metrics import l2_errors

from .dataroots import write_motion_dataroot

SPEEDS = np.array([8.0, 8.5, 9.0, 9.5, 10.0, 10.0, 9.0, 8.0, 7.0, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0, 6.0,
                   6.0, 6.0, 6.0, 6.0, 6.0, 6.0])
CURVS = np.array([0.0] * 8 + [0.02, 0.04, 0.06, 0.06, 0.06, 0.04, 0.02] + [0.0] * 7)


@pytest.fixture(scope="module")
def motion_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("motion")
    poses, xy = write_motion_dataroot(root, SPEEDS, CURVS)
    return root, poses


def test_devkit_loads_the_written_dataroot(motion_root):
    ds = open_dataset(motion_root[0])
    (scene,) = ds.scenes()
    assert scene.n_keyframes == len(SPEEDS) + 1


def test_ego_motion_windows_and_counts(motion_root):
    ds = open_dataset(motion_root[0])
    tokens = ds.sample_tokens("scene-test")
    first = ds.ego_motion(tokens[0])
    assert first.n_past == 0 and first.past_xy.shape == (1, 2) and first.n_future == 10
    mid = ds.ego_motion(tokens[12])
    assert mid.n_past == 10 and mid.past_xy.shape == (11, 2) and mid.n_future == 10
    np.testing.assert_allclose(mid.past_t_s, np.arange(-5.0, 0.01, 0.5), atol=1e-9)
    np.testing.assert_allclose(mid.future_t_s, np.arange(0.5, 5.01, 0.5), atol=1e-9)
    np.testing.assert_allclose(mid.past_xy[-1], 0.0, atol=1e-9)
    last = ds.ego_motion(tokens[-1])
    assert last.n_future == 0 and last.n_past == 10
    assert ds.ego_motion(tokens[3]).n_past == 3


def test_speeds_and_curvatures_match_the_designed_profile(motion_root):
    ds = open_dataset(motion_root[0])
    tokens = ds.sample_tokens("scene-test")
    for i in (4, 10, 12):
        m = ds.ego_motion(tokens[i])
        # step j (ending at keyframe j) was driven at SPEEDS[j - 1] with CURVS[j - 1]
        np.testing.assert_allclose(m.past_speed_mps[1:], SPEEDS[i - m.n_past:i], rtol=1e-9)
        np.testing.assert_allclose(m.past_curvature_per_m[1:], CURVS[i - m.n_past:i], atol=1e-9)
        np.testing.assert_allclose(m.future_speed_mps, SPEEDS[i:i + m.n_future], rtol=1e-9)
        np.testing.assert_allclose(m.future_curvature_per_m, CURVS[i:i + m.n_future], atol=1e-9)
        assert m.speed_mps == pytest.approx(SPEEDS[i - 1])


def test_future_in_ego_frame_and_perfect_prediction_scores_zero(motion_root):
    ds = open_dataset(motion_root[0])
    m = ds.ego_motion(ds.sample_tokens("scene-test")[6])
    pred = integrate(m.future_speed_mps, m.future_curvature_per_m, 0.5, method="paper")
    np.testing.assert_allclose(pred, m.future_xy, atol=1e-9)
    assert l2_errors(pred, m.future_xy)["avg"] == pytest.approx(0.0, abs=1e-9)
    assert m.future_xy[0, 0] > 4.0 and abs(m.future_xy[0, 1]) < 0.5  # ahead is +x in the ego frame


def test_left_turn_curvature_is_positive_and_future_bends_left(motion_root):
    ds = open_dataset(motion_root[0])
    m = ds.ego_motion(ds.sample_tokens("scene-test")[8])
    assert np.all(m.future_curvature_per_m[:6] > 0) and m.future_xy[-1, 1] > 2.0


def test_speeds_use_real_timestamps(tmp_path):
    jitter = np.zeros(len(SPEEDS) + 1, dtype=int)
    jitter[5] = 50_000  # keyframe 5 is 50 ms late
    write_motion_dataroot(tmp_path, SPEEDS, CURVS, jitter_us=jitter)
    ds = open_dataset(tmp_path)
    m = ds.ego_motion(ds.sample_tokens("scene-test")[6])
    assert m.past_speed_mps[-2] == pytest.approx(SPEEDS[4] * 0.5 / 0.55)
    assert m.past_speed_mps[-1] == pytest.approx(SPEEDS[5] * 0.5 / 0.45)


def test_wrong_dataroot_and_version_say_what_was_found(tmp_path, motion_root):
    with pytest.raises(DatasetError, match="not a directory"):
        open_dataset(tmp_path / "nope")
    with pytest.raises(DatasetError, match=r"versions found there: \['v1.0-mini'\]"):
        open_dataset(motion_root[0], "v1.0-trainval")
    (tmp_path / "something").mkdir()
    with pytest.raises(DatasetError, match="no version folder found; it holds"):
        open_dataset(tmp_path, "v1.0-mini")
    broken = tmp_path / "broken"
    shutil.copytree(motion_root[0], broken)
    os.remove(broken / "v1.0-mini" / "sample_annotation.json")
    with pytest.raises(DatasetError, match="missing nuScenes tables: sample_annotation.json"):
        open_dataset(broken)
    ds = open_dataset(motion_root[0])
    with pytest.raises(DatasetError, match="no sample with token"):
        ds.frame("0" * 32)
    with pytest.raises(DatasetError, match="no scene 'scene-9999'"):
        ds.sample_tokens("scene-9999")


def test_a_version_folder_or_a_subfolder_named_as_dataroot_points_at_its_parent(tmp_path, motion_root):
    root = Path(motion_root[0])
    with pytest.raises(DatasetError, match=r"it is a version folder: the dataroot is the folder above it, "
                                           + re.escape(repr(str(root)))) as info:
        open_dataset(root / "v1.0-mini", "v1.0-mini")
    assert "with version" not in str(info.value)
    renamed = tmp_path / "copy"
    shutil.copytree(root, renamed)
    os.rename(renamed / "v1.0-mini", renamed / "v1.0-trainval")
    with pytest.raises(DatasetError, match=r"folder above it, .*\(with version 'v1.0-trainval'\)"):
        open_dataset(renamed / "v1.0-trainval", "v1.0-mini")
    (renamed / "samples").mkdir(exist_ok=True)
    with pytest.raises(DatasetError, match=r"The folder above it, .* holds 'v1.0-trainval': that is probably the dataroot"):
        open_dataset(renamed / "samples", "v1.0-trainval")
    (tmp_path / "elsewhere").mkdir()
    with pytest.raises(DatasetError) as info:
        open_dataset(tmp_path / "elsewhere")
    assert "folder above" not in str(info.value)  # no parent suggested where the parent holds no dataset


def test_missing_and_truncated_sensor_files_name_the_file(tmp_path):
    write_motion_dataroot(tmp_path, SPEEDS[:4], CURVS[:4])
    ds = open_dataset(tmp_path)
    tokens = ds.sample_tokens("scene-test")
    f0 = ds.frame(tokens[0])
    with pytest.raises(DataFileError, match=r"LiDAR file not found: .*LIDAR_TOP/000.pcd.bin"):
        f0.points_ego
    with pytest.raises(DataFileError, match=r"image not found: .*CAM_FRONT/000.jpg"):
        f0.image_rgb
    os.makedirs(tmp_path / "samples" / "LIDAR_TOP", exist_ok=True)
    os.makedirs(tmp_path / "samples" / "CAM_FRONT", exist_ok=True)
    (tmp_path / "samples/LIDAR_TOP/001.pcd.bin").write_bytes(np.zeros(7, np.float32).tobytes())
    from PIL import Image
    Image.fromarray(np.zeros((900, 1600, 3), np.uint8)).save(tmp_path / "samples/CAM_FRONT/001.jpg")
    data = (tmp_path / "samples/CAM_FRONT/001.jpg").read_bytes()
    (tmp_path / "samples/CAM_FRONT/001.jpg").write_bytes(data[: len(data) // 2])
    f1 = ds.frame(tokens[1])
    with pytest.raises(DataFileError, match=r"truncated .*001.pcd.bin \(28 bytes"):
        f1.points_ego
    with pytest.raises(DataFileError, match=r"damaged or truncated: .*001.jpg"):
        f1.image_rgb
    # other frames stay usable
    np.zeros((3, 5), np.float32).tofile(tmp_path / "samples/LIDAR_TOP/002.pcd.bin")
    assert ds.frame(tokens[2]).points_ego.shape == (3, 4)
    assert ds.ego_motion(tokens[1]).n_future == 3


@pytest.mark.parametrize("extra", range(1, 20))
def test_a_lidar_file_cut_inside_a_point_is_an_error_that_counts_the_missing_bytes(tmp_path, extra):
    from openemma.data.files import read_lidar_bin
    path = tmp_path / "cut.pcd.bin"
    data = np.arange(50 * 5, dtype=np.float32).tobytes()  # 50 whole points of 20 bytes
    path.write_bytes(data[: 49 * 20 + extra])  # 1-3 extra bytes hold no whole float: numpy alone drops them
    size = 49 * 20 + extra
    with pytest.raises(DataFileError, match=rf"cut.pcd.bin \({size:,} bytes: not a whole number of 20-byte points, "
                                            rf"{20 - extra} bytes missing from the last point\)"):
        read_lidar_bin(str(path))
    path.write_bytes(data[: 49 * 20])
    assert read_lidar_bin(str(path)).shape == (49, 5)
