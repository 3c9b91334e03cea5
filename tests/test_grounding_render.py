"""The grounding marks drawn, without a browser (issue 27 items 4 and 5): the selected, matched and missed
boxes on the camera image and the bird's-eye view (pixels), `openemma-record --grounding` on a figure of a
hand-written answer, and each compared run's own marks in the inspector's Grounding tab."""
from __future__ import annotations

import os

import numpy as np
import pytest

from openemma.data import Box3D, open_dataset
from openemma.evaluation.grounding import record_grounding
from openemma.evaluation.records import RunRecord
from openemma.planner.types import StageOutput
from openemma.render.bev import BevWindow, render_bev
from openemma.render.drawing import (
    HALO_RGB,
    MATCHED_RGB,
    MISSED_RGB,
    SELECTED_RGB,
    BoxMarks,
    draw_front_overlays,
    record_box_marks,
)
from openemma.evaluation.grounding import mention_marks

SCENE, BRAKING = "scene-0001", 10  # the lead car 22 m ahead, braking; walkers crossing on the right
ANSWER = {"scene_description": "A pedestrian crosses on the right, 35 m. A bus on the left.",
          "critical_objects": "Traffic light: green."}


def near(image: np.ndarray, rgb, tol: int = 12) -> np.ndarray:
    """Where `image` is within `tol` of `rgb` in every channel."""
    return (np.abs(image.astype(int) - rgb) <= tol).all(axis=2)


# --- drawing on a synthetic camera and window --------------------------------------------------------
K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
T_CAM_EGO = np.array([[0, -1, 0, 0], [0, 0, -1, 1.5], [1, 0, 0, 0], [0, 0, 0, 1]], float)  # camera at the origin, 1.5 m up


def _box(x_m: float, y_m: float, token: str) -> Box3D:
    return Box3D(np.array([x_m, y_m, 0.8]), np.array([1.8, 4.5, 1.6]), 0.0, "vehicle.car", token)


LEFT, AHEAD, RIGHT = _box(20.0, 5.0, "left"), _box(20.0, 0.0, "ahead"), _box(20.0, -5.0, "right")


def _columns(mask: np.ndarray) -> set[int]:
    return set(np.flatnonzero(mask.any(axis=0)).tolist())


def test_the_image_outlines_the_selected_box_and_draws_matched_and_missed_ones_where_they_are():
    blank = np.full((360, 640, 3), 90, np.uint8)
    marks = BoxMarks(matched=((LEFT, "1"),), missed=(RIGHT,), selected=AHEAD)
    image = blank.copy()
    draw_front_overlays(image, K, T_CAM_EGO, box_marks=marks)
    u_of = {b.token: 320 - 500 * b.center[1] / b.center[0] for b in (LEFT, AHEAD, RIGHT)}  # centre columns
    green, orange = _columns(near(image, MATCHED_RGB)), _columns(near(image, MISSED_RGB))
    dark, white = _columns(near(image, SELECTED_RGB, 20)), _columns(near(image, HALO_RGB, 20))
    assert green and max(green) < u_of["ahead"] - 30 and min(green) < u_of["left"] < max(green)  # + its "1"
    assert orange and min(orange) > u_of["ahead"] + 30 and min(orange) < u_of["right"] < max(orange)
    dark = {u for u in dark if u > u_of["ahead"] - 60}  # not the black outline of the "1" label
    assert dark and min(dark) < u_of["ahead"] < max(dark) and white >= dark
    # the missed box is dashed: along its bottom edge its colour comes and goes
    rows = near(image, MISSED_RGB)[:, sorted(orange)]
    bottom = rows[np.flatnonzero(rows.any(axis=1)).max()]
    assert 0.3 < bottom.mean() < 0.95, bottom.mean()
    unmarked = blank.copy()
    draw_front_overlays(unmarked, K, T_CAM_EGO)
    assert not near(unmarked, MATCHED_RGB).any() and not near(unmarked, MISSED_RGB).any()


def test_the_bird_eye_view_draws_the_marks_around_their_boxes():
    window = BevWindow(width_px=400, height_px=640)
    plain = render_bev(None, boxes=[LEFT, AHEAD, RIGHT], window=window)
    marked = render_bev(None, boxes=[LEFT, AHEAD, RIGHT], window=window,
                        box_marks=BoxMarks(matched=((LEFT, "2"),), missed=(RIGHT,), selected=AHEAD))
    u_of = {b.token: window.to_px(b.center[None, :2])[0, 0] for b in (LEFT, AHEAD, RIGHT)}
    green, orange = near(marked, MATCHED_RGB) & ~near(plain, MATCHED_RGB), near(marked, MISSED_RGB, 8)
    assert green.sum() > 40 and abs(np.flatnonzero(green.any(axis=0)).min() - u_of["left"]) < 20
    assert orange.sum() > 40 and np.abs(np.flatnonzero(orange.any(axis=0)) - u_of["right"]).max() < 20
    assert not near(plain, MISSED_RGB, 8).any()  # the car's own orange outline is another orange
    white = near(marked, HALO_RGB, 20) & ~near(plain, HALO_RGB, 20)
    assert np.abs(np.flatnonzero(white.any(axis=0)) - u_of["ahead"]).max() < 20


# --- a hand-written answer on a demo keyframe ----------------------------------------------------------
@pytest.fixture(scope="module")
def keyframe(demo_root):
    ds = open_dataset(demo_root)
    token = ds.sample_tokens(SCENE)[BRAKING]
    return ds, ds.frame(token), ds.ego_motion(token)


def _record(keyframe, texts, backbone: str = "hand-written") -> RunRecord:
    ds, frame, motion = keyframe
    rec = RunRecord(sample_token=frame.sample_token, scene_name=SCENE, backbone=backbone, method="openemma",
                    prompt_hash="p", stages={k: StageOutput(prompt="", output=v, seconds=0.0) for k, v in texts.items()})
    rec.extra["grounding"] = record_grounding(ds, frame, motion, texts)
    return rec


def test_record_grounding_figure_shows_the_named_box_the_missed_one_and_the_text_marks(keyframe, tmp_path):
    from PIL import Image

    from openemma.cli.record import RecordArgs, run
    from openemma.evaluation.results_file import ResultsFile
    from openemma.render.composition import NOT_IN_VIEW, _excerpt_pieces

    ds, frame, _ = keyframe
    record = _record(keyframe, ANSWER)
    marks, boxes = record_box_marks(record, frame.gt_boxes)
    (named, label), (missed,) = boxes.matched[0], boxes.missed
    assert label == "1" and named.category.startswith("human.pedestrian.") and missed.category == "vehicle.car"
    results = ResultsFile(tmp_path / "results.jsonl")
    results.write(record)
    results.close()
    figures = {}
    for grounding in (False, True):
        out = tmp_path / f"figure-{grounding}.png"
        run(RecordArgs(scene=SCENE, keyframe=BRAKING, out=out, dataroot=ds.dataroot, results=tmp_path,
                       width=960, height=540, grounding=grounding))
        figures[grounding] = np.asarray(Image.open(out).convert("RGB"))
    if os.environ.get("OPENEMMA_KEEP_FIGURE"):
        Image.fromarray(figures[True]).save(os.environ["OPENEMMA_KEEP_FIGURE"])
    plain, marked = figures[False], figures[True]
    top = slice(0, 540 * 2 // 3)  # the camera and bird's-eye panels, above the strip
    for rgb, tol in ((MATCHED_RGB, 12), (MISSED_RGB, 8)):
        new = near(marked[top], rgb, tol) & ~near(plain[top], rgb, tol)
        assert new.sum() > 30, (rgb, new.sum())
        assert new[:, :700].any() and new[:, 800:].any(), rgb  # on the camera image and on the bird's-eye view
    pieces = _excerpt_pieces(record, marks)
    assert ("pedestrian", "matched") in pieces and ("[1]", "number") in pieces
    assert ("bus", "hallucinated") in pieces and (" " + NOT_IN_VIEW, "not in view") in pieces
    strip = slice(540 * 2 // 3, 540)
    assert (near(marked[strip], (255, 110, 110), 20).sum() > 20 + near(plain[strip], (255, 110, 110), 20).sum())


def test_figure_with_grounding_of_a_run_that_has_none_says_why(keyframe):
    from openemma.render.composition import Layout, compose, grounding_text

    ds, frame, motion = keyframe
    record = _record(keyframe, ANSWER)
    record.extra["grounding"] = {"computable": False, "why": "the backbone reads no image"}
    assert grounding_text(record) == "Grounding: not computable (the backbone reads no image)."
    assert record_box_marks(record, frame.gt_boxes)[1] == BoxMarks()
    marked, plain = (compose(frame, motion, record, layout=Layout(640, 360, grounding=on)) for on in (True, False))
    top = slice(0, 200)  # above the strip, whose legend names the marks' colours
    assert not (near(marked[top], MATCHED_RGB) & ~near(plain[top], MATCHED_RGB)).any()


def test_the_mentions_are_numbered_over_the_stages_in_text_order(keyframe):
    """grounding.mention_marks, the one numbering of the Grounding tab's buttons and the figure's labels."""
    record = _record(keyframe, {"scene_description": "The lead car ahead brakes. Pedestrians cross on the right.",
                                "critical_objects": "1. The car ahead, 22 m. 2. A bus on the left."})
    marks = mention_marks(record.extra["grounding"], {k: st.output for k, st in record.stages.items()})
    assert [m.number for v in marks.values() for m in v if m.number] == [1, 2, 3]
    assert [m.status for m in marks["critical_objects"]][-1] == "hallucinated"  # the bus


def test_each_compared_run_keeps_its_own_marks(keyframe):
    """The Grounding tab's comparison (session: `run_marks` of each compared record) numbers each run's
    mentions from 1 and keeps its own missed boxes: a run that names the lead car misses nothing."""
    from inspector.grounding_layer import run_marks

    shown = run_marks(_record(keyframe, ANSWER))
    compared = run_marks(_record(keyframe, {"scene_description": "The lead car ahead is braking, 22 m."}, "b"))
    assert list(shown.choices) == ["1 pedestrian"] and list(compared.choices) == ["1 car"]
    assert len(shown.missed_tokens) == 1 and compared.missed_tokens == ()
    assert "car<sup>1</sup>" in compared.stage_markdown["scene_description"]
    assert "0 of 1 boxes to name missed" in compared.counts_html and "1 of 1" in shown.counts_html


def test_the_strip_wraps_marked_words_at_spaces_and_ends_cut_text_with_an_ellipsis():
    from PIL import Image, ImageDraw

    from openemma.render.composition import _layout_words, font

    d, fnt = ImageDraw.Draw(Image.new("RGB", (10, 10))), font(14)
    pieces = [("Scene: a lead ", None), ("car", "matched"), ("[1]", "number"), (" brakes " * 40, None)]
    lines = _layout_words(d, pieces, fnt, 300, 2)
    assert len(lines) == 2 and lines[-1][-1][1:] == (" …", None)
    assert [(t, s) for _, t, s in lines[0][3:5]] == [("car", "matched"), ("[1]", "number")]  # one word, two styles
    assert lines[0][4][0] == lines[0][3][0] + d.textlength("car", font=fnt)  # no space between them
    assert all(x + d.textlength(t, font=fnt) <= 300 for line in lines for x, t, _ in line)
