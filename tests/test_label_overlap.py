"""Labels never overlap (issue 25 item 8): in the 3D view's preset cameras, box labels and time labels
thinned together, and on the front image. On the real geometry of the two keyframes reported (scene-0001
keyframes 14 and 21 of the demo: a "car" on the "3 s" label, two "car" labels run together), no browser."""
from __future__ import annotations

import numpy as np
import pytest
import viser

from inspector.frames import build_view
from inspector.layers import (
    EGO_CLEAR_M,
    LABEL_CANVAS_H_PX,
    LABEL_GAP_PX,
    PRESET_VIEWS,
    LabelSpot,
    SceneLayers,
    box_label_spots,
    label_rect_px,
    rects_overlap,
    thin_labels,
    time_label_spot,
)
from inspector.tab_types import LayerSettings
from openemma.backbones import load_backbone
from openemma.data import open_dataset
from openemma.data.maps import MapLayer
from openemma.planner import Planner
from openemma.prompts import PromptSet
from openemma.render.drawing import LabelSet, draw_front_overlays, put_label, shown_boxes

from .browser import free_port

REPORTED = (14, 21)  # scene-0001 keyframes of the report
TIME_LABELS_S = (1.0, 2.0, 3.0, 5.0)


@pytest.fixture(scope="module")
def views(demo_root):
    """The reported keyframes' views and the kinematic baseline's prediction of each."""
    ds = open_dataset(demo_root)
    maps = MapLayer(ds)
    tokens = ds.sample_tokens(ds.scenes()[0].name)
    planner = Planner(load_backbone("kinematic"), PromptSet.default())
    out = {}
    for k in REPORTED:
        view = build_view(ds, tokens[k], maps=maps)
        out[k] = (view, planner.plan(view.frame, view.motion).trajectory_xy)
    return out


def spots_of(view, pred_xy) -> list[LabelSpot]:
    """The labels the 3D view asks for at the default layers: the prediction's and the ground truth's
    time labels, then the boxes' (as SceneLayers orders them)."""
    s = LayerSettings()
    timed = [time_label_spot(t, path[i]) for path in (np.asarray(pred_xy, float), view.motion.future_xy)
             for t, i in zip(TIME_LABELS_S, (1, 3, 5, 9)) if i < len(path)]  # points every 0.5 s from 0.5 s
    return timed + box_label_spots(shown_boxes(view.frame.gt_boxes, s.box_min_visibility_pct, s.box_range_m))


def overlapping_pairs(spots: list[LabelSpot], canvas_h_px: float = LABEL_CANVAS_H_PX) -> list:
    pairs = []
    for name, v in PRESET_VIEWS.items():
        rects = [label_rect_px(spot, v, canvas_h_px) for spot in spots]
        pairs += [(name, spots[i].text, spots[j].text) for i in range(len(spots)) for j in range(i + 1, len(spots))
                  if rects[i] is not None and rects[j] is not None and rects_overlap(rects[i], rects[j])]
    return pairs


@pytest.mark.parametrize("keyframe", REPORTED)
def test_thinned_labels_overlap_in_no_preset_view(views, keyframe):
    view, pred_xy = views[keyframe]
    spots = spots_of(view, pred_xy)
    assert overlapping_pairs(spots)  # the keyframe as reported: unthinned, labels overlap
    kept = [spot for spot, ok in zip(spots, thin_labels(spots)) if ok]
    assert len(kept) >= 10  # thinned, not emptied
    for canvas_h_px in (LABEL_CANVAS_H_PX, 800, 1080):  # a taller canvas only spreads the labels further
        assert overlapping_pairs(kept, canvas_h_px) == []
    assert all(np.hypot(*spot.position[:2]) >= EGO_CLEAR_M for spot in kept)  # none on the car


def test_a_time_label_outranks_a_box_label_on_it(views):
    view, pred_xy = views[14]
    spots = spots_of(view, pred_xy)
    three_s = next(s for s in spots if s.text == "3 s")
    on_it = [s for s in spots[8:] if any(
        r is not None and q is not None and rects_overlap(r, q)
        for r, q in ((label_rect_px(s, v), label_rect_px(three_s, v)) for v in PRESET_VIEWS.values()))]
    assert [s.text for s in on_it] == ["car"]  # the reported "car" on "3 s"
    keep = dict(zip(spots, thin_labels(spots)))
    assert keep[three_s] and not keep[on_it[0]]


def test_label_rectangles_follow_the_anchor_viser_uses():
    ahead = PRESET_VIEWS["Chase"]["look_at"]
    left = label_rect_px(LabelSpot("car", ahead, 0.7, "bottom-left"), PRESET_VIEWS["Chase"])
    centre = label_rect_px(LabelSpot("car", ahead, 0.7, "bottom-center"), PRESET_VIEWS["Chase"])
    assert left[0] == pytest.approx(0.0, abs=1e-6) and left[3] == pytest.approx(0.0, abs=1e-6)  # stands right of it
    assert centre[0] == pytest.approx(-centre[2]) and centre[2] - centre[0] == pytest.approx(left[2] - left[0])
    longer = label_rect_px(LabelSpot("pedestrian", ahead, 0.7), PRESET_VIEWS["Chase"])
    assert longer[2] > left[2] and longer[3] - longer[1] == pytest.approx(left[3] - left[1])
    behind = LabelSpot("car", (-30.0, 0.0, 1.0), 0.7)
    assert label_rect_px(behind, PRESET_VIEWS["Chase"]) is None  # behind the camera: takes no room
    # two labels a gap apart are apart; closer than LABEL_GAP_PX, they count as touching
    assert not rects_overlap((0, 0, 10, 10), (10 + LABEL_GAP_PX, 0, 20, 10), LABEL_GAP_PX)
    assert rects_overlap((0, 0, 10, 10), (10 + LABEL_GAP_PX / 2, 0, 20, 10), LABEL_GAP_PX)


def test_the_views_thinned_for_are_the_views_the_app_offers():
    from inspector.session import VIEWS
    assert VIEWS == PRESET_VIEWS


@pytest.mark.parametrize("keyframe", REPORTED)
def test_the_3d_scene_shows_its_labels_apart(views, keyframe):
    """SceneLayers as a session draws a keyframe and its run: the labels it leaves visible, read back from
    viser's label handles, overlap in no preset view."""
    view, pred_xy = views[keyframe]
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        layers = SceneLayers(server.scene)
        s = LayerSettings()
        layers.show_frame(view, s)
        layers.show_runs(pred_xy, None, s)
        labels = [label for label in layers.box_labels if label.visible]
        labels += [label for layer in (layers.prediction, *layers.comparisons, layers.gt_future)
                   for label in layer.labels if label.visible]
        shown = [LabelSpot(label.text, tuple(label.position), label.font_screen_scale, label.anchor)
                 for label in labels]
        assert {"1 s", "2 s", "3 s"} <= {spot.text for spot in shown} or keyframe == 21  # 21: the ego stops
        assert sum(spot.text.startswith("car") for spot in shown) >= 5
        assert overlapping_pairs(shown) == []
    finally:
        server.stop()


def ink_box(shape, label) -> tuple | None:
    """A placed label's drawn pixels (its dark outline included), measured by drawing it alone."""
    ink = np.zeros(shape, np.uint8)
    put_label(ink, label.text, label.org, (255, 255, 255), label.scale)
    ys, xs = np.nonzero(ink.max(axis=2))
    return (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1) if len(xs) else None


def assert_inks_apart(shape, label_set: LabelSet) -> None:
    boxes = [ink_box(shape, label) for label in label_set.placed]
    assert all(b is not None for b in boxes)  # every label placed is on the image
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not rects_overlap(a, b, 1), (a, b)  # at least a pixel of image between two labels


def projected_xyxy(view, boxes) -> np.ndarray:
    """Image rectangles around boxes' projected corners (pixels of the view's image), as a 2D detector's."""
    out = []
    for b in boxes:
        cam = b.corners() @ view.frame.T_cam_ego[:3, :3].T + view.frame.T_cam_ego[:3, 3]
        if (cam[:, 2] > 1.0).all():
            uv = cam @ view.K_image.T
            uv = uv[:, :2] / uv[:, 2:]
            out.append([*uv.min(axis=0), *uv.max(axis=0)])
    return np.array(out).reshape(-1, 4)


@pytest.mark.parametrize("keyframe", REPORTED)
def test_image_labels_never_touch_with_boxes_side_by_side(views, keyframe):
    """The ground-truth boxes' image rectangles labelled as 2D detections are (parked cars in a row,
    labels at each rectangle's corner), with the corridors' labels: no two labels' pixels meet."""
    view, pred_xy = views[keyframe]
    boxes = shown_boxes(view.frame.gt_boxes, 40, 60.0)
    ahead = [b for b in boxes if (b.corners() @ view.frame.T_cam_ego[:3, :3].T + view.frame.T_cam_ego[:3, 3])[:, 2].min() > 1.0]
    xyxy = projected_xyxy(view, ahead)
    names = [b.category.split(".")[-1] for b in ahead]
    image, labels = view.image_rgb.copy(), LabelSet()
    draw_front_overlays(image, view.K_image, view.frame.T_cam_ego, gt_future_xy=view.motion.future_xy,
                        pred_xy=pred_xy, detections_xyxy=xyxy, detection_labels=names, label_set=labels)
    assert len(labels.items) > len(labels.placed) >= 3  # crowded: some labels had to go
    assert_inks_apart(image.shape, labels)


@pytest.mark.models
@pytest.mark.parametrize("keyframe", REPORTED)
def test_image_labels_of_the_detector_never_touch(views, keyframe):
    """The demo detector's boxes on the reported keyframes, drawn as the image panel draws them."""
    from inspector.detector_service import DetectionService
    view, pred_xy = views[keyframe]
    detected = DetectionService().get(view.frame)
    xyxy = np.array([lb.box_xyxy for lb in detected.lifted]) * view.K_image[0, 0] / view.frame.K[0, 0]
    image, labels = view.image_rgb.copy(), LabelSet()
    draw_front_overlays(image, view.K_image, view.frame.T_cam_ego, gt_future_xy=view.motion.future_xy,
                        pred_xy=pred_xy, detections=detected.boxes, detections_xyxy=xyxy,
                        detection_labels=[lb.box.category.split(".")[-1] for lb in detected.lifted], label_set=labels)
    assert sum(label.text == "car" for label in labels.placed) >= 2
    assert_inks_apart(image.shape, labels)
