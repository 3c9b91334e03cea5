"""A run's PDM violations in the inspector, in a real browser: the kinematic run of a demo keyframe that hits a
parked car (NC 0) and drifts off the centreline (LK 0) gets the car boxed in NC's colour where the plan meets
it, the failing footprint and the stretch drawn, each labelled with its term and time; the Results panel says
them in words; the Selected box section, for that car, says it is the reason; a keyframe without a run has
no marks. The reasoning tied to the scene (issue 27 item 4): a scene description that names a crossing pedestrian
and a bus that is not there gets the pedestrian marked in the Grounding tab and the bus struck through; clicking
the pedestrian's button outlines its box and names it in Selected box; the missed boxes layer draws the braking
lead car the text left out."""
from __future__ import annotations

import numpy as np
import pytest

from openemma.render.violations import violations

from .browser import client, open_page, open_tab, serve_inspector, show_keyframe, use_backbone, wait_until

pytest.importorskip("playwright")

SCENE, KEYFRAME = "scene-0002", 20  # the kinematic plan meets a parked car at 1.7 s (NC 0) and leaves the
# centreline for over 2 s (LK 0); tests/test_inspector_pdm.py checks those places on the records themselves


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"))


@pytest.fixture(scope="module")
def page(app, browser):  # noqa: F811
    page, _ = open_page(app, browser, 1600, 950, settle_s=2.0)
    yield page
    page.close()


def red_pixels(app) -> int:
    """Pixels of the 3D view in NC's red (the renderer lightens it: (235, 40, 40) comes out near (237, 132, 128),
    still well redder than green and blue; the LiDAR's far returns count too, the same before and after)."""
    f = client(app).get_render(480, 640)[..., :3].astype(int)
    r, g, b = f[..., 0], f[..., 1], f[..., 2]
    return int(((r > 180) & (r - g > 70) & (r - b > 70)).sum())


def test_the_violations_of_a_run_are_drawn_where_they_happen_and_the_box_says_it_is_the_reason(page, app):
    s = show_keyframe(next(iter(app.sessions.values())), SCENE, KEYFRAME)
    use_backbone(app, s)
    marks = s.layers.violations
    assert not marks.agents.visible and not marks.shown  # no run here yet
    before = red_pixels(app)
    page.get_by_role("button", name="Run", exact=True).click()
    wait_until(lambda: s.shown is not None and s.shown.record.sample_token == s.view.frame.sample_token
               and s.job is None, timeout_s=60, what="the kinematic run")
    rec = s.shown.record
    found = {v.term: v for v in violations(rec.pdm)}
    assert {"NC", "LK"} <= found.keys(), rec.pdm
    nc = found["NC"]

    # 3D: the car where the plan meets it, the footprint then, the stretch off the centreline, labelled
    wait_until(lambda: marks.agents.visible and {v.term for v in marks.shown} == found.keys(), what="the marks")
    np.testing.assert_allclose(marks.agents.points.reshape(-1, 3).mean(axis=0)[:2], nc.agent_box[:2], atol=0.01)
    assert marks.footprints.visible and marks.stretches.visible
    stretch = marks.stretches.points.reshape(-1, 3)[:, :2]
    assert np.min(np.linalg.norm(stretch - found["LK"].path_xy[0], axis=1)) < 1e-3
    labels = [label.text for label in marks.labels if label.visible]
    assert "NC 0 at 1.7 s: stopped track collision" in labels
    wait_until(lambda: red_pixels(app) > before + 50, timeout_s=60, what="the NC marks on screen")

    # the Results panel names the failures
    open_tab(page, "Results")  # the Grounding tab beside it may be the one open
    page.get_by_text("NC 0 at 1.7 s: stopped track collision").first.wait_for(timeout=30_000)

    # a click on the car (a ray straight down onto it, as the 3D view's click sends) names it the reason; the
    # car is seen under 40 %, so the Layers panel's default filter hides its box: shown at any visibility
    car = next(b for b in s.view.frame.gt_boxes if b.instance_token == nc.agent_token)
    page.get_by_label("Boxes visible at least").click()
    page.get_by_role("option", name="any").click()
    wait_until(lambda: any(b.instance_token == car.instance_token for b in s.layers.shown_gt_boxes),
               what="the car's box shown")
    s.select_box((float(car.center[0]), float(car.center[1]), 30.0), (0.0, 0.0, -1.0))
    page.get_by_text("NC 0: at-fault collision (stopped track) at 1.7 s with this box").wait_for(timeout=30_000)

    # a keyframe with no run has no marks
    show_keyframe(s, SCENE, 0)
    wait_until(lambda: not (marks.agents.visible or marks.footprints.visible or marks.stretches.visible
                            or any(label.visible for label in marks.labels)), what="the marks hidden")


GROUNDING_SCENE, BRAKING = "scene-0001", 10  # the lead car 22 m ahead, braking; two walkers cross on the right
ANSWER = ("A pedestrian crosses the road on the right, about 35 m ahead. A bus waits on the left.\n"
          "Final answer: " + ", ".join("[5.0, 0.0]" for _ in range(10)))


def test_clicking_a_matched_mention_outlines_its_box(page, app, chat_server):
    s = next(iter(app.sessions.values()))
    chat_server.reply = lambda body: ANSWER
    use_backbone(app, s, "openai-compatible", model="test-model", base_url=chat_server.url, max_retries=0)
    show_keyframe(s, GROUNDING_SCENE, BRAKING)
    page.get_by_role("button", name="Run", exact=True).click()
    wait_until(lambda: s.shown is not None and s.shown.record.sample_token == s.view.frame.sample_token
               and s.job is None, timeout_s=60, what="the run")
    grounding = s.shown.record.extra["grounding"]
    (walker,) = [m for m in grounding["mentions"] if m["kind"] == "pedestrian" and m["stage"] == "scene_description"]
    box = next(b for b in s.view.frame.gt_boxes if b.token == walker["box_tokens"][0])

    open_tab(page, "Grounding")
    page.locator("mark", has_text="pedestrian").first.wait_for(timeout=30_000)
    struck = page.locator("span[style*='line-through']", has_text="bus").first
    struck.wait_for(timeout=30_000)
    assert not s.layers.selected.visible
    page.get_by_role("button", name="1 pedestrian").click()
    wait_until(lambda: s.layers.selected.visible, what="the box outlined")
    np.testing.assert_allclose(s.layers.selected.points.reshape(-1, 3).mean(axis=0), box.center, atol=1e-3)
    page.get_by_text(box.token).first.wait_for(timeout=30_000)  # Selected box names it

    assert not s.missed_layer.shown
    page.get_by_label("Missed boxes layer").check()
    wait_until(lambda: s.missed_layer.node.visible, what="the missed boxes layer")
    (lead,) = s.missed_layer.shown
    assert lead.category == "vehicle.car" and lead.token in {m["token"] for m in grounding["missed"]}
