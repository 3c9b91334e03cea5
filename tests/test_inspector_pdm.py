"""NAVSIM's PDM terms where the inspector and the videos show them, without a browser, on records the kinematic
baseline plans on the demo: the Results panel's and the comparison's PDMS, EPDMS and sub-scores ("–" with the
reason where absent, never 0 or NaN), the Run scene table's per scene, the Selected box's reason, and the
violations' places (the failing footprint off the drivable area, the agent it hits, the stretch off the
centreline) drawn on the bird's-eye view, the front image and the video frame; every string escaped."""
from __future__ import annotations

import re
from html import escape as html_escape

import numpy as np
import pytest
import shapely

from inspector.controllers.scene_run import PlannedKeyframes, scene_row
from inspector.panels.box_info import box_text
from inspector.panels.results_panel import differences_html, pdm_html
from inspector.panels.scene_panel import scene_table
from inspector.run_store import Run
from inspector.tab_types import Compared
from openemma.backbones import load_backbone
from openemma.data import open_dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.pdm_columns import term_value
from openemma.evaluation.plan_records import plan_records
from openemma.evaluation.records import RunRecord
from openemma.planner import Planner
from openemma.planner.settings import RunSettings
from openemma.render.bev import BevWindow, render_bev
from openemma.render.composition import Layout, compose
from openemma.render.violations import (
    TERM_RGB,
    box_reasons,
    draw_violations_front,
    pdm_line,
    rectangle_corners,
    violation_text,
    violations,
)

# The kinematic plan (hold the last speed and curvature) on the demo, found by a script over every keyframe:
# scene-0002 keyframe 19 leaves the drivable area (DAC 0) and drives against the route (DDC 0.5); keyframe 20
# runs into a parked car (NC 0, "stopped track"), and drifts off the centreline (LK 0).
SCENE, KEYFRAMES = "scene-0002", slice(19, 21)
FORGED = "<img src=x onerror=alert(1)>"


@pytest.fixture(scope="module")
def planned(demo_root):
    ds = open_dataset(demo_root)
    maps = MapLayer(ds)
    tokens = ds.sample_tokens(SCENE)[KEYFRAMES]
    planner = Planner(load_backbone("kinematic"))
    settings = RunSettings(detections="gt")
    batch = plan_records(ds, planner, tokens, settings, maps=maps)  # 20 has 19's plan before it: EC
    (alone,) = plan_records(ds, planner, tokens[:1], settings, maps=maps)  # no plan before it: EC absent
    (no_map,) = plan_records(ds, planner, tokens[1:], settings)  # no map given: no PDM terms
    return ds, maps, [p.record for p in batch], alone.record, no_map.record


def row_of(html: str, name: str) -> str:
    (row,) = [r for r in re.findall(r"<tr>.*?</tr>", html) if f"■ {name}</td>" in r]
    return row


def cells(row: str) -> list[str]:
    return re.findall(r"<td[^>]*>(.*?)</td>", row)[1:]


def test_the_results_table_shows_each_run_s_pdms_epdms_and_sub_scores(planned):
    _, _, (kf19, kf20), _, _ = planned
    html = pdm_html([("prediction", "#000", kf20), ("B", "#111", kf19)])
    shown = cells(row_of(html, "prediction"))
    assert shown[0] == f"<b>{term_value(kf20, 'pdms'):.3f}</b>" and shown[1] == f"<b>{term_value(kf20, 'epdms'):.3f}</b>"
    assert term_value(kf20, "pdms") == 0.0  # NC 0 zeroes it
    nc = re.search(r"<td style='color:#c62828' title='([^']*)'><b>0</b></td>", row_of(html, "prediction"))
    assert nc and "NC (no at-fault collision) at 1.7 s: stopped track collision" in nc.group(1)
    other = cells(row_of(html, "B"))
    assert other[0] == f"<b>{term_value(kf19, 'pdms'):.3f}</b>"
    # below the table, the shown run's failures in words
    for v in violations(kf20.pdm):
        assert html_escape(violation_text(v)) in html
    assert "NC 0 at 1.7 s: stopped track collision" in html and "LK 0 at 3.4 s" in html
    assert "nan" not in html.lower()


def test_an_absent_term_is_a_dash_with_its_reason_never_0(planned):
    _, _, _, alone, no_map = planned
    html = pdm_html([("prediction", "#000", alone), ("B", "#111", no_map)])
    shown = row_of(html, "prediction")
    assert term_value(alone, "EC") is None and term_value(alone, "epdms") is not None  # EPDMS over 14 without EC
    assert "<td title='EC: no plan of the same run at the keyframe before'>–</td>" in shown
    assert "EC: no plan of the same run at the keyframe before" in html.split("</table>")[1]  # said in small text
    assert "EPDMS without TLC, EC" in html
    # a run planned without the map has no PDM terms at all: every cell a dash that says why
    assert not no_map.pdm
    assert cells(row_of(html, "B")) == ["–"] * 10
    assert "no PDM terms" in row_of(html, "B")


def test_the_comparison_rows_show_pdms_and_epdms_and_their_change(planned):
    _, _, (kf19, kf20), _, no_map = planned
    html = differences_html(kf20, [Compared("B", (255, 0, 0), "other run", kf19),
                                   Compared("C", (0, 0, 255), "no map", no_map)])
    assert "<th>PDMS</th><th>EPDMS</th>" in html
    a, b = term_value(kf20, "pdms"), term_value(kf19, "pdms")
    assert f"<td>{a:.3f}</td>" in row_of(html, "shown")
    assert f"{b:.3f} ({b - a:+.3f})</td>" in row_of(html, "B")
    assert "–" in cells(row_of(html, "C"))[3] and "no PDM terms" in row_of(html, "C")


def test_the_scene_table_shows_pdms_and_epdms_per_scene(planned):
    _, _, batch, _, no_map = planned
    conventions = ("stp3", "uniad")
    with_pdm = PlannedKeyframes({r.sample_token: Run(i, r, "inspector") for i, r in enumerate(batch)}, n_planned=2)
    without = PlannedKeyframes({no_map.sample_token: Run(9, no_map, "inspector")})
    table = scene_table([scene_row(SCENE, 2, with_pdm, conventions), scene_row("no map", 1, without, conventions)],
                        None, conventions, "kinematic · openemma")
    pdms = np.mean([term_value(r, "pdms") for r in batch])
    epdms = np.mean([term_value(r, "epdms") for r in batch])
    (line,) = [x for x in table.splitlines() if x.startswith(f"| {SCENE} | 2/2")]
    assert f"| {pdms:.3f} (2) | {epdms:.3f} (2) |" in line
    (line,) = [x for x in table.splitlines() if x.startswith("| no map | 1/1")]
    assert line.endswith("| – | – |")
    (terms,) = [x for x in table.splitlines()[table.splitlines().index("**NAVSIM PDM sub-scores** (mean over the runs "
                                                                      "that have each; how many in brackets)"):]
                if x.startswith(f"| {SCENE} |")]
    nc = np.mean([term_value(r, "NC") for r in batch])
    assert terms.startswith(f"| {SCENE} | {nc:.3f} (2) |")


def test_the_failing_places_are_where_the_terms_failed(planned):
    ds, maps, (kf19, kf20), _, _ = planned
    frame_map = maps.frame_map(ds.frame(kf19.sample_token))
    (dac,) = [v for v in violations(kf19.pdm) if v.term == "DAC"]
    corners = rectangle_corners(dac.ego_box)
    assert not all(frame_map.drivable_area_ego.covers(shapely.Point(c)) for c in corners)  # a corner off the road
    (nc,) = [v for v in violations(kf20.pdm) if v.term == "NC"]
    assert shapely.Polygon(rectangle_corners(nc.ego_box)).intersects(shapely.Polygon(rectangle_corners(nc.agent_box)))
    frame = ds.frame(kf20.sample_token)
    (car,) = [b for b in frame.gt_boxes if b.instance_token == nc.agent_token]
    assert car.category.startswith("vehicle.")
    # the car was parked: where the plan meets it, it stands where it was at the keyframe
    np.testing.assert_allclose(nc.agent_box[:2], car.center[:2], atol=0.05)
    (lk,) = [v for v in violations(kf20.pdm) if v.term == "LK"]
    assert len(lk.path_xy) >= 20  # 2 s at 10 Hz, at least
    plan = np.asarray(kf20.trajectory_xy)
    assert np.min(np.linalg.norm(plan - lk.path_xy[-1], axis=1)) < 4.0  # on the plan's way


def test_the_selected_box_says_when_it_is_the_reason(planned):
    ds, _, (_, kf20), _, _ = planned
    frame = ds.frame(kf20.sample_token)
    (nc,) = [v for v in violations(kf20.pdm) if v.term == "NC"]
    car = next(b for b in frame.gt_boxes if b.instance_token == nc.agent_token)
    text = box_text(car, detected=False, pdm=kf20.pdm)
    assert "NC 0: at-fault collision (stopped track) at 1.7 s with this box" in text
    other = next(b for b in frame.gt_boxes if b.instance_token != nc.agent_token)
    assert "with this box" not in box_text(other, detected=False, pdm=kf20.pdm)
    assert "PDM" not in box_text(car, detected=False)  # no run shown
    assert box_text(frame.gt_boxes[0], True, (car, 0.3), pdm=kf20.pdm).count("with this box") == 1  # via the match


def _near(image: np.ndarray, uv, rgb, radius: int = 6) -> int:
    u, v = np.round(uv).astype(int)
    patch = image[max(v - radius, 0):v + radius, max(u - radius, 0):u + radius].astype(int)
    return int((np.abs(patch - rgb).max(axis=2) < 30).sum())


def _red(image: np.ndarray, uv, radius: int = 6) -> int:
    """Pixels near uv in NC's red, drawn or blended over the dark ground (red well above green and blue)."""
    u, v = np.round(uv).astype(int)
    patch = image[max(v - radius, 0):v + radius, max(u - radius, 0):u + radius].astype(int)
    return int((patch[..., 0] - patch[..., 1:].max(axis=2) > 60).sum())


def test_the_violations_are_drawn_on_the_birds_eye_view_the_front_image_and_the_video(planned):
    ds, maps, (kf19, kf20), _, _ = planned
    found = violations(kf20.pdm)
    (nc,) = [v for v in found if v.term == "NC"]
    w = BevWindow()
    plain = render_bev(None, pred_xy=np.asarray(kf20.trajectory_xy), window=w)
    marked = render_bev(None, pred_xy=np.asarray(kf20.trajectory_xy), window=w, violations=found)
    agent_uv = w.to_px(np.asarray(nc.agent_box[:2]))[0]
    assert _red(marked, agent_uv) > 20 and _red(plain, agent_uv) == 0  # the car filled in NC's red
    (lk,) = [v for v in found if v.term == "LK"]
    assert _near(marked, w.to_px(lk.path_xy[0])[0], TERM_RGB["LK"], 3) > 5

    frame = ds.frame(kf20.sample_token)
    image = np.zeros_like(frame.image_rgb)
    draw_violations_front(image, frame.K, frame.T_cam_ego, [nc], frame.gt_boxes)
    car = next(b for b in frame.gt_boxes if b.instance_token == nc.agent_token)
    corners_cam = (frame.T_cam_ego @ np.column_stack([car.corners(), np.ones(8)]).T)[:3].T
    assert (corners_cam[:, 2] > 0).all()  # in front of the camera
    uv = corners_cam @ frame.K.T
    uv = uv[:, :2] / uv[:, 2:]
    (u0, v0), (u1, v1) = np.floor(uv.min(axis=0)).astype(int) - 3, np.ceil(uv.max(axis=0)).astype(int) + 3
    in_box = image[max(v0, 0):v1, max(u0, 0):u1].astype(int)
    assert (np.abs(in_box - TERM_RGB["NC"]).max(axis=2) < 30).sum() > 100  # its box, in NC's red

    frame_map = maps.frame_map(frame)
    layout = Layout(width_px=960, height_px=540)
    with_pdm = compose(frame, ds.ego_motion(kf20.sample_token), kf20, layout=layout, frame_map=frame_map)
    without = compose(frame, ds.ego_motion(kf20.sample_token), RunRecord.from_json({**kf20.to_json(), "pdm": {}}),
                      layout=layout, frame_map=frame_map)
    changed = np.abs(with_pdm.astype(int) - without.astype(int)).max(axis=2) > 30
    assert changed[:, :].sum() > 500  # the marks, and the strip's PDM line
    assert pdm_line(kf20.pdm).startswith("PDMS 0.00 · EPDMS 0.00 · NC 0 at 1.7 s: stopped track collision")


def test_every_pdm_string_from_a_file_is_escaped_and_a_malformed_place_is_left_undrawn(planned):
    _, _, (_, kf20), _, _ = planned
    pdm = {**kf20.pdm, "human_filtered": [FORGED], "left_out": [FORGED], "terms": {
        **kf20.pdm["terms"],
        "NC": {**kf20.pdm["terms"]["NC"], "detail": FORGED, "agent_token": FORGED, "ego_box": [1, "x", 2, 3, 4]},
        "EC": {"value": None, "why_absent": FORGED},
        "DAC": {"value": 0.0, "detail": FORGED, "t_s": "soon", "path_xy": [[0, 0], [1]]}}}
    rec = RunRecord.from_json({**kf20.to_json(), "pdm": pdm})
    texts = [pdm_html([("prediction", "#000", rec), (FORGED, "#111", rec)]),
             differences_html(rec, [Compared(FORGED, (1, 2, 3), FORGED, rec)])]
    from openemma.data import Box3D
    box = Box3D(np.zeros(3), np.ones(3), 0.0, FORGED, instance_token=FORGED)
    texts.append(box_text(box, detected=False, pdm=pdm))
    for text in texts:
        assert "<img" not in text, text
    assert "&lt;img" in texts[0] and "&lt;img" in texts[2]
    assert box_reasons(pdm, FORGED)  # the forged token still names its box, as text
    found = {v.term: v for v in violations(pdm)}
    assert found["NC"].ego_box is None and found["NC"].agent_box is not None
    assert found["DAC"].t_s is None and found["DAC"].path_xy is None
    assert violations({"terms": "x"}) == violations(None) == violations({}) == []
