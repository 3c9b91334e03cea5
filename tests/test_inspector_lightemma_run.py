"""A lightemma run in a real browser: picked in the Prompts tab and run on a served model, it is drawn with
its own horizon and convention: 6 of 6 pairs, a LightEMMA row first, the comparison with an openemma run
in that convention, and the strip's cell coloured by its LightEMMA L2 at 3 s. (The functions behind it are
tested without a browser in tests/test_run_horizon.py.)"""
from __future__ import annotations

import re

import pytest

from inspector.panels.scene_panel import cell_colors
from inspector.run_store import run_scores
from inspector.tab_types import Cell
from openemma.metrics import format_m

from .browser import open_page, serve_inspector, text_input, wait_until
from .chat_server import user_text

pytest.importorskip("playwright")

SPEED_OFFSET_MPS = 1.0  # the served plan drives this much faster than the ground truth: an error growing with t


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory, chat):  # noqa: F811 - the fixture
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"),
                               api_server=(f"test-server={chat.url}",))


def pick(page, dropdown: str, option: str) -> None:
    page.get_by_label(dropdown, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def rgb(css_hex: str) -> str:
    r, g, b = (int(css_hex[i:i + 2], 16) for i in (1, 3, 5))
    return f"rgb({r}, {g}, {b})"


def run_here(page, s, method: str):
    """Press Run with `method` picked and wait for its run of the keyframe on screen to be shown."""
    page.get_by_role("button", name="Run", exact=True).click()
    token = s.view.frame.sample_token
    return wait_until(lambda: s.job is None and s.shown is not None and s.shown.record.method == method
                      and s.shown.record.sample_token == token and s.shown, timeout_s=120, what=f"the {method} run")


def test_a_lightemma_run_is_drawn_with_its_six_pairs_and_its_convention(app, browser, chat):
    page, s = open_page(app, browser)
    try:
        motion = app.dataset.ego_motion(s.view.frame.sample_token)
        gt = list(zip(motion.future_speed_mps, motion.future_curvature_per_m))

        def reply(body) -> str:
            text = user_text(body)
            if "Final answer" not in text:
                return "A clear road ahead; keep the lane."
            n = int(re.search(r"exactly (\d+) pairs", text).group(1))
            return "Final answer: [" + ", ".join(f"({v + SPEED_OFFSET_MPS:.2f}, {k:.4f})" for v, k in gt[:n]) + "]"

        chat.reply = reply
        page.get_by_role("tab", name="Model").click()
        pick(page, "Backbone", "Any OpenAI-compatible server (vLLM, SGLang, Ollama)")
        pick(page, "Server", f"test-server ({chat.url})")
        text_input(page, "Served model name").fill("served-model")
        text_input(page, "Served model name").blur()
        wait_until(lambda: s.backbone_panel.served_model.value == "served-model", what="the served model's name")
        page.get_by_role("button", name="Load backbone").click()
        wait_until(lambda: app.backbones.current.key == "openai-compatible", timeout_s=60, what="the API backbone")

        ours = run_here(page, s, "openemma")
        wait_until(lambda: "parsed: 10 of 10 pairs" in s.results.header.content, what="the run's header drawn")
        page.get_by_role("tab", name="Prompts").click()
        pick(page, "Method", "lightemma")
        wait_until(lambda: s.prompt_panel.method_name == "lightemma", what="the method")
        light = run_here(page, s, "lightemma")
        rec = light.record
        assert (len(rec.pairs), rec.n_future, rec.convention) == (6, 6, "lightemma")
        assert rec.stages["trajectory"].output.count("(") == 6

        s.wait_for_redraw()
        assert "parsed: 6 of 6 pairs" in s.results.header.content and "10 of 10" not in s.results.header.content
        own = run_scores(rec)
        rows = s.results.metrics.content.split("<tr>")
        assert "<td>LightEMMA</td>" in rows[2] and f"<td>{format_m(own['1s'])}</td>" in rows[2]  # head, then own
        page.get_by_text("parsed: 6 of 6 pairs").first.wait_for(timeout=30_000)
        page.get_by_role("cell", name="LightEMMA", exact=True).first.wait_for(timeout=30_000)

        # compared with the openemma run: every row in the shown run's convention
        page.get_by_role("tab", name="Runs").click()
        pick(page, "Compare with", s.runs_panel.label_of(ours))
        wait_until(lambda: s.compare is not None and s.compare.run_id == ours.run_id, what="the comparison")
        s.wait_for_redraw()
        diff = s.results.differences.content
        assert "LightEMMA convention, the shown run's" in diff and "parsed: 10 of 10 pairs" in diff
        other = run_scores(ours.record, "lightemma")
        assert format_m(other["3s"] - own["3s"], signed=True) in diff
        page.get_by_text("LightEMMA convention, the shown run's").first.wait_for(timeout=30_000)

        # the strip's cell: the LightEMMA L2 at 3 s, in a bin the ST-P3 one does not fall in
        own_bg = cell_colors(Cell("scored", own["3s"]))[0]
        assert own_bg != cell_colors(Cell("scored", run_scores(rec, "stp3")["3s"]))[0]  # the check can tell
        page.get_by_role("tab", name="Scene").click()
        button = page.get_by_role("button", name=str(s.view.frame.index_in_scene), exact=True)
        wait_until(lambda: button.evaluate("e => getComputedStyle(e).backgroundColor") == rgb(own_bg),
                   what="the strip cell in the LightEMMA bin")
    finally:
        page.close()
