"""The camera frames between keyframes: the dataset's chain on the demo, placed by their own ego poses, and
which one the inspector shows at a sweep's time, said truthfully (no browser)."""
import numpy as np

from inspector.frames import cameras_between, frame_at_time, sweeps_between
from inspector.panels.sensor_steps import image_note, position_html
from openemma.data import open_dataset
from openemma.data.files import read_image_rgb

CAMERA_PERIOD_US = 1e6 / 12  # CAM_FRONT's 12 Hz
KEYFRAME = 4  # of scene-0001, the demo's scene with camera frames between keyframes


def test_the_frame_at_a_time_is_the_last_one_at_or_before_it():
    times = [100, 183, 266]
    assert [frame_at_time(times, t) for t in (99, 100, 182, 183, 265, 266, 10_000)] == [-1, 0, 0, 1, 1, 2, 2]
    assert frame_at_time([], 500) == -1


def test_the_notes_say_which_image_is_shown_and_what_is_held():
    none = position_html(4, 2, 9, 0.10, None, 0)
    assert "no camera frames between keyframes 4 and 5" in none and "the camera image" in none
    shown = position_html(4, 2, 9, 0.10, 0.05, 5)
    assert "Camera frame at +0.05 s" in shown and "drawn on that camera frame" in shown
    assert "the camera image" not in shown
    assert "9 sweeps and 5 camera frames" in position_html(4, 0, 9, 0.0, None, 5)
    assert image_note(4, 0.10, None).startswith("Image of keyframe 4 (+0.10 s")
    assert image_note(4, 0.10, 0.05).startswith("camera +0.05 s after keyframe 4 (the sweep: +0.10 s)")


def test_the_demo_has_12_hz_camera_frames_between_keyframes_at_their_own_poses(demo_root):
    ds = open_dataset(demo_root)
    tokens = ds.sample_tokens("scene-0001")
    here, after = ds.frame(tokens[KEYFRAME]), ds.frame(tokens[KEYFRAME + 1])
    frames = ds.camera_frames_between(tokens[KEYFRAME])
    stamps = [here.timestamp_us] + [c.timestamp_us for c in frames] + [after.timestamp_us]
    assert len(frames) == 5 and np.allclose(np.diff(stamps), CAMERA_PERIOD_US, atol=2_000)
    for c in frames:
        assert c.image_path.startswith(str(demo_root / "sweeps" / "CAM_FRONT")) and c.image_size_wh == (1600, 900)
        np.testing.assert_array_equal(c.T_ego_cam, here.T_ego_cam)
    image = read_image_rgb(frames[2].image_path)
    assert image.shape == (900, 1600, 3) and np.abs(image.astype(int) - here.image_rgb).mean() > 1  # its own view
    # each frame's ego pose lies where the LiDAR sweeps around its time (their own poses, 50 ms apart) put the car
    sweeps = sweeps_between(ds, tokens[KEYFRAME], tokens[KEYFRAME + 1])
    sweep_us = np.array([here.timestamp_us] + [s.t_us for s in sweeps])
    sweep_xy = np.array([[0.0, 0.0]] + [s.T_key_ego[:2, 3] for s in sweeps])  # the keyframe's image: the origin
    placed = cameras_between(ds, here)
    assert [p.t_us for p in placed] == [c.timestamp_us for c in frames]
    for p in placed:
        expected = [np.interp(p.t_us, sweep_us, sweep_xy[:, k]) for k in (0, 1)]
        np.testing.assert_allclose(p.T_key_ego[:2, 3], expected, atol=0.01)
        assert p.T_key_ego[0, 3] > 0.1  # the car moved on since the keyframe's image
    assert ds.camera_frames_between(tokens[-1]) == []  # the scene's last keyframe
    other = ds.sample_tokens("scene-0002")
    assert ds.camera_frames_between(other[KEYFRAME]) == []  # written for scene-0001 only (the build's time)


