"""The map in the inspector, in a real browser: roads, crossings and dividers under the ego in 3D, each a
toggle of the Layers panel; none (with a note) on the real sample, which ships no map expansion; and a
run's first collision in the results panel, its object boxed in red where it is at that step."""
from __future__ import annotations

import time

import numpy as np
import pytest
import shapely

from openemma import safety
from openemma.data.future_boxes import future_boxes
from openemma.render.drawing import COLLISION_RGB

from .browser import client, go_to_keyframe, open_page, serve_inspector, session, show_keyframe, wait_until

pytest.importorskip("playwright")

COLLIDING_KEYFRAME = 13  # scene-0001: the kinematic plan runs into the braking car ahead at step 4 (2 s),
# with a crossing 25 m ahead (in the Bird's-eye view)
MAP_TOGGLES = {"map_drivable": ("Map: drivable area", ("map_drivable",)),
               "map_crossings": ("Map: pedestrian crossings", ("map_crossings",)),
               "map_dividers": ("Map: lane and road dividers", ("map_lane_dividers", "map_road_dividers"))}


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"))


@pytest.fixture(scope="module")
def page(app, browser):  # noqa: F811
    return open_page(app, browser, 1600, 950, settle_s=2.0)[0]


def covers(vertices: np.ndarray, faces: np.ndarray, xy) -> bool:
    """Whether a point lies in one of a mesh's triangles (on the ground: x, y of the vertices)."""
    return bool(shapely.union_all(shapely.polygons(vertices[faces][:, :, :2])).covers(shapely.Point(xy)))


def test_map_layers_lie_under_the_ego(page, app):
    s = show_keyframe(session(app), app.scenes[0].name, 0)  # the first keyframe, wherever another test left the tab
    assert s.view.map is not None
    layers = s.layers
    for node in (layers.map_drivable, layers.map_crossings, layers.map_lane_dividers, layers.map_road_dividers):
        assert node.visible
    assert covers(layers.map_drivable.vertices, layers.map_drivable.faces, (0.0, 0.0))  # the ego is on the road
    assert covers(layers.map_drivable.vertices, layers.map_drivable.faces, (20.0, 0.0))  # and so is the road ahead
    # the nodes hold this keyframe's map: the mesh's area is the drivable area's
    mesh_area = shapely.union_all(shapely.polygons(layers.map_drivable.vertices[layers.map_drivable.faces][:, :, :2]))
    assert mesh_area.symmetric_difference(s.view.map.drivable_area_ego).area < 0.01 * mesh_area.area
    assert layers.map_drivable.vertices[:, 2].max() < layers.map_crossings.vertices[:, 2].min() < 0.0
    assert not s.layers_panel.map_note.content


def changed_fraction(a: np.ndarray, b: np.ndarray) -> float:
    return float((np.abs(a[..., :3].astype(int) - b[..., :3].astype(int)).max(axis=2) > 12).mean())


def render(app) -> np.ndarray:
    """The 3D view as the browser draws it (a frame taken while the canvas resizes comes back blank: retried)."""
    frames = []
    wait_until(lambda: frames.append(client(app).get_render(480, 640)) or frames[-1][..., :3].std() > 10,
               timeout_s=60, what="a drawn 3D frame")
    return frames[-1]


def test_each_map_toggle_hides_its_layer(page, app):
    s = go_to_keyframe(page, app, COLLIDING_KEYFRAME)
    page.get_by_role("button", name="Bird's-eye").click()
    time.sleep(1.0)
    for field, (label, nodes) in MAP_TOGGLES.items():
        shown = render(app)
        page.get_by_text(label, exact=True).click()
        wait_until(lambda field=field: not getattr(s.settings, field), what=f"{label} off")
        wait_until(lambda nodes=nodes: not any(getattr(s.layers, n).visible for n in nodes), what=f"{label} hidden")
        time.sleep(0.5)
        assert changed_fraction(shown, render(app)) > 0.002, f"hiding {label} changed nothing on screen"
        page.get_by_text(label, exact=True).click()
        wait_until(lambda nodes=nodes: all(getattr(s.layers, n).visible for n in nodes), what=f"{label} shown again")
        time.sleep(0.5)
    page.get_by_role("button", name="Chase").click()


def test_a_collision_shows_in_the_results_and_its_object_is_boxed_where_it_is_then(page, app):
    s = go_to_keyframe(page, app, COLLIDING_KEYFRAME)
    assert not s.layers.collision.visible  # no run yet
    page.get_by_role("button", name="Run", exact=True).click()
    wait_until(lambda: s.shown is not None and s.job is None, timeout_s=60, what="the kinematic run")
    rec = s.shown.record
    step, category = rec.collision["first_step"], rec.collision["object_category"]
    assert step is not None and category.startswith("vehicle.")
    page.get_by_text(f"Collision: at {step * 0.5:.1f} s (step {step}) with {category}").first.wait_for(timeout=30_000)
    page.get_by_text("Off-road: none within").first.wait_for(timeout=30_000)  # the demo ships a map

    # the box: the hit object at that step, from the dataset's own future annotations, where the plan's ego is
    wait_until(lambda: s.layers.collision.visible, what="the collision box")
    future = future_boxes(app.dataset, s.view.frame.sample_token)
    (box,) = [b for b in future.boxes[step - 1] if b.token == rec.collision["object_token"]]
    drawn = s.layers.collision.points.reshape(-1, 3)
    np.testing.assert_allclose(drawn.mean(axis=0)[:2], box.center[:2], atol=0.01)
    ego = safety.Footprints.of([rec.trajectory_xy], rec.collision["center_ahead_m"]).rectangles.polygons()[step - 1]
    assert ego.intersects(safety.Obstacles.of_boxes([[box]]).rectangles.polygons()[0])
    # and on the image, in red around the same box
    img = s.image_panel.image.image
    corners_cam = (s.view.frame.T_cam_ego @ np.column_stack([box.corners(), np.ones(8)]).T)[:3].T
    uv = corners_cam @ s.view.K_image.T
    uv = uv[:, :2] / uv[:, 2:]
    (u0, v0), (u1, v1) = np.floor(uv.min(axis=0)).astype(int) - 3, np.ceil(uv.max(axis=0)).astype(int) + 3
    patch = img[max(v0, 0):v1, max(u0, 0):u1].astype(int)
    assert (np.abs(patch - COLLISION_RGB).max(axis=2) < 40).sum() > 100
