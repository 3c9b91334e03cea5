"""Video frames and figures: the camera fills its panel, the strip ends with its text, text and marks grow
with the output, the LiDAR shows in the bird's-eye panel, and the reasoning strip reads Scene first, once."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from openemma.render.bev import BevWindow, render_bev
from openemma.render.composition import BACKGROUND, Layout, _excerpt, compose


@pytest.fixture(scope="module")
def keyframe(demo_root):
    """scene-0002 keyframe 12 (a right turn ahead) and its kinematic run."""
    from openemma.backbones import load_backbone
    from openemma.data import open_dataset
    from openemma.evaluation.records import plan_record
    from openemma.planner import Planner

    ds = open_dataset(demo_root)
    token = ds.sample_tokens("scene-0002")[12]
    frame, motion = ds.frame(token), ds.ego_motion(token)
    record = plan_record(token, frame.scene_name, motion, Planner(load_backbone("kinematic")).plan(frame, motion))
    return frame, motion, record


def ink_rows(image: np.ndarray) -> np.ndarray:
    """Indices of the rows with any pixel away from the frame's background colour."""
    return np.flatnonzero((np.abs(image.astype(int) - BACKGROUND).max(axis=2) > 30).any(axis=1))


@pytest.mark.parametrize("size_wh", [(1920, 1080), (3840, 2160)])
def test_frame_has_no_dark_bar_on_top_and_no_empty_band_below(keyframe, size_wh):
    frame, motion, record = keyframe
    W, H = size_wh
    img = compose(frame, motion, record, layout=Layout(W, H))
    assert img.shape == (H, W, 3)
    camera_rows = ink_rows(img[:, : W // 2])
    assert camera_rows[0] == 0, f"the camera starts {camera_rows[0]} rows down"
    assert H - 1 - ink_rows(img)[-1] <= 0.02 * H, f"{H - 1 - ink_rows(img)[-1]} empty rows at the bottom"
    # no run of empty rows anywhere: camera, then strip, touching
    gaps = np.diff(camera_rows)
    assert gaps.max() <= 0.05 * H, f"an empty band of {gaps.max()} rows"


def label_height_px(bev: np.ndarray, m: float) -> int:
    """Rows of the '0 m' label: grey text left of the panel's centre, around the 0 m grid line."""
    left = bev[:, : bev.shape[1] // 4]
    grey = (np.abs(left.astype(int) - 150).max(axis=2) < 40).any(axis=1)
    rows = np.flatnonzero(grey)
    zero_line = bev.shape[0] - 12 * bev.shape[0] / 64  # ego x = 0 m in a window from -12 to 52 m
    rows = rows[np.abs(rows - zero_line) < 40 * m]
    return int(rows.max() - rows.min() + 1)


def test_bird_eye_text_and_marks_grow_with_the_output():
    past, future = np.array([[-5.0, 0.0], [-2.5, 0.0]]), np.array([[5.0, 0.0], [10.0, 1.0]])
    small = render_bev(None, past_xy=past, gt_future_xy=future, window=BevWindow(width_px=400, height_px=720))
    big = render_bev(None, past_xy=past, gt_future_xy=future,
                     window=BevWindow(width_px=800, height_px=1440, mark_scale=2.0))
    h_small, h_big = label_height_px(small, 1.0), label_height_px(big, 2.0)
    assert h_small >= 9, h_small  # readable at 1080p
    assert 1.7 <= h_big / h_small <= 2.3, (h_small, h_big)


def test_lidar_shows_in_the_bird_eye_panel(keyframe):
    frame = keyframe[0]
    window = BevWindow(width_px=400, height_px=760)
    with_points = render_bev(frame.points_ego, window=window)
    without = render_bev(None, window=window)
    lit = (np.abs(with_points.astype(int) - without.astype(int)).max(axis=2) > 40)
    assert lit.mean() > 0.01, f"LiDAR lights {lit.mean():.2%} of the panel"


def test_strip_reads_scene_first_and_says_nothing_twice(keyframe):
    _, _, record = keyframe
    text = _excerpt(record, 10_000)
    assert text.startswith("Scene: ")
    sentences = [s.strip() for s in text.replace("  ", " ").split(". ") if s.strip()]
    assert len(sentences) == len(set(sentences)), text
    stages = dict(record.stages)
    stages["critical_objects"] = dataclasses.replace(stages["critical_objects"], output="A cyclist on the right.")
    text = _excerpt(dataclasses.replace(record, stages=stages), 10_000)
    assert text.index("Scene: ") < text.index("Critical objects: A cyclist on the right.") < text.index("Reasoning: ")


def test_the_map_shows_in_the_bird_eye_panel_of_a_video_frame(demo_root, keyframe):
    """Roads (the drivable area's fill, under the ego too), road dividers (yellow) and crossings (light)
    on the bird's-eye panel, and nothing of the map on the camera image (off there by default)."""
    from openemma.data import open_dataset
    from openemma.data.maps import MapLayer
    from openemma.render.drawing import MAP_ROAD_DIVIDER_RGB

    frame, motion, record = keyframe
    frame_map = MapLayer(open_dataset(demo_root)).frame_map(frame)
    W, H = 1920, 1080
    with_map = compose(frame, motion, record, layout=Layout(W, H), frame_map=frame_map)
    without = compose(frame, motion, record, layout=Layout(W, H))
    changed = np.abs(with_map.astype(int) - without.astype(int)).max(axis=2) > 20
    rows, cols = np.nonzero(changed)
    assert cols.min() > W // 2, "the map changed the camera image"
    bev = with_map[: rows.max() + 1, cols.min():]
    assert changed[: rows.max() + 1, cols.min():].mean() > 0.2, "the map covers little of the panel"
    yellow = (np.abs(bev.astype(int) - MAP_ROAD_DIVIDER_RGB).max(axis=2) < 40).sum()
    light = (np.abs(bev.astype(int) - 175).max(axis=2) < 20).sum()  # crossings over the road
    assert yellow > 200 and light > 500, (yellow, light)
    ego_v, ego_u = np.nonzero((bev == (235, 238, 242)).all(axis=2))  # the ego car's footprint
    beside = [(v, u) for v in range(ego_v.min(), ego_v.max() + 1) for u in (ego_u.min() - 4, ego_u.max() + 4)]
    assert np.mean([changed[v, cols.min() + u] for v, u in beside]) > 0.8, "no road beside the ego"  # LiDAR dots aside
