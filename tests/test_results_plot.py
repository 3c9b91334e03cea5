"""The speed and curvature plots in a real browser: every tick label uPlot draws lies inside its canvas,
so a negative curvature keeps its minus sign and the top tick is not cut in half."""
from __future__ import annotations

import dataclasses

import pytest

from .browser import free_port, launch_chromium, wait_until

pytest.importorskip("playwright")

# Records each text uPlot draws with its box in canvas pixels (after uPlot's own translate and rotate).
RECORD_TEXT = """
window.__texts = [];
const fillText = CanvasRenderingContext2D.prototype.fillText;
CanvasRenderingContext2D.prototype.fillText = function (text, x, y, ...rest) {
  const plot = this.canvas.closest('.uplot');
  if (plot) {
    const m = this.measureText(text), t = this.getTransform();
    const xs = [x - m.actualBoundingBoxLeft, x + m.actualBoundingBoxRight];
    const ys = [y - m.actualBoundingBoxAscent, y + m.actualBoundingBoxDescent];
    const corners = xs.flatMap(cx => ys.map(cy => t.transformPoint(new DOMPoint(cx, cy))));
    const title = plot.querySelector('.u-title');
    window.__texts.push({text: String(text), title: title ? title.textContent : '',
      left: Math.min(...corners.map(p => p.x)), right: Math.max(...corners.map(p => p.x)),
      top: Math.min(...corners.map(p => p.y)), bottom: Math.max(...corners.map(p => p.y)),
      width: this.canvas.width, height: this.canvas.height});
  }
  return fillText.call(this, text, x, y, ...rest);
};
"""


def record_and_view(demo_root, curvature_per_m: float):
    """A real keyframe of a straight road and its kinematic run, with the curvatures set to one value."""
    from inspector.frames import build_view
    from openemma.backbones import load_backbone
    from openemma.data import open_dataset
    from openemma.evaluation.records import plan_record
    from openemma.planner import Planner

    ds = open_dataset(demo_root)
    token = ds.sample_tokens("scene-0001")[10]
    view = build_view(ds, token)
    planned = plan_record(token, "scene-0001", view.motion,
                          Planner(load_backbone("kinematic")).plan(view.frame, view.motion))
    return dataclasses.replace(planned, pairs=[(10.0, curvature_per_m)] * 10), view


def results_panel(gui, record, view):
    from inspector.panels.results_panel import ResultsPanel
    ResultsPanel(gui).show(view, record, None)


def imported_panel(gui, record, view):
    from inspector.panels.imported_panel import ImportedPanel
    from inspector.run_store import Run
    tab = gui.add_tab_group().add_tab("Imported")
    ImportedPanel(gui, tab, lambda token: [Run(1, record, "results.jsonl")], lambda window: None,
                  lambda window: None).show(record.sample_token)  # no camera column to cover here


@pytest.fixture(scope="module")
def chromium():
    from playwright.sync_api import sync_playwright
    with sync_playwright() as p:
        browser = launch_chromium(p)
        yield browser
        browser.close()


def texts_drawn(chromium, build) -> list[dict]:
    """Every text uPlot draws on a page showing what `build(gui)` adds."""
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    server.on_client_connect(lambda client: build(client.gui))
    page = chromium.new_page(viewport={"width": 1400, "height": 1000})
    try:
        page.add_init_script(RECORD_TEXT)
        page.goto(f"http://127.0.0.1:{server.get_port()}")
        wait_until(lambda: any(t["title"].startswith("Curvature") for t in page.evaluate("window.__texts")),
                   timeout_s=60, interval_s=0.5, what="the curvature plot")
        page.wait_for_timeout(1500)  # every draw counts, the first ones and the settled one
        return page.evaluate("window.__texts")
    finally:
        page.close()
        server.stop()


@pytest.mark.parametrize("panel", [results_panel, imported_panel])
@pytest.mark.parametrize("curvature_per_m", [-0.004, -0.04, -0.06])
def test_curvature_tick_labels_keep_their_minus_sign(demo_root, chromium, panel, curvature_per_m):
    record, view = record_and_view(demo_root, curvature_per_m)
    texts = texts_drawn(chromium, lambda gui: panel(gui, record, view))
    curvature_labels = {t["text"] for t in texts if t["title"].startswith("Curvature")}
    assert any(text.startswith("-0.") for text in curvature_labels), \
        f"no negative tick for a curvature of {curvature_per_m}: {sorted(curvature_labels)}"
    clipped = [(t["title"], t["text"], round(t["left"], 1), round(t["top"], 1)) for t in texts
               if t["left"] < 0 or t["top"] < 0 or t["right"] > t["width"] or t["bottom"] > t["height"]]
    assert not clipped, f"text cut off at the plot's edge: {clipped}"
