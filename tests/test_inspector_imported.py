"""Imported runs in the inspector: published LightEMMA runs on nuScenes v1.0-test samples, which the demo
dataset does not hold, open in the Imported runs tab from the file alone; several models per frame."""
from __future__ import annotations

import io
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from inspector.panels.imported_panel import badness
from inspector.run_store import RunStore
from openemma.evaluation.lightemma import import_lightemma
from openemma.evaluation.records import RunRecord

from .browser import open_page, serve_inspector, session, wait_until

pytest.importorskip("playwright")

RUNS = Path(os.environ.get("OPENEMMA_LIGHTEMMA_RUNS",
                           Path(__file__).resolve().parents[2] / "shared" / "lightemma-runs"))
MODELS = {"gpt-4o": "gpt-4o", "qwen-2.5-7b": "qwen2.5-7b"}  # folder -> backbone as imported
SCENES = ("scene-0077.json", "scene-0078.json")
SCRIPT = '<img src=x onerror="window.__pwned = 1"> **bold stays**'


@pytest.fixture(scope="module")
def imported(tmp_path_factory) -> Path:
    """A results folder of two models' runs on two scenes, imported as `openemma-eval import lightemma` does."""
    if not (RUNS / "gpt-4o" / "output").is_dir():
        pytest.skip(f"the shared LightEMMA runs are not at {RUNS} (set OPENEMMA_LIGHTEMMA_RUNS)")
    run, out = tmp_path_factory.mktemp("lightemma"), tmp_path_factory.mktemp("imported")
    for folder in MODELS:
        (run / folder / "output").mkdir(parents=True)
        for scene in SCENES:
            shutil.copy(RUNS / folder / "output" / scene, run / folder / "output")
    import_lightemma(run, out)
    return out


@pytest.fixture(scope="module")
def app(demo_root, imported, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, results=imported,
                               cache_dir=tmp_path_factory.mktemp("inspector-cache"),
                               results_dir=(tmp_path_factory.mktemp("runs"),))


@pytest.fixture(scope="module")
def page(app, browser):
    page = browser.new_page(viewport={"width": 1500, "height": 1000})
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
    wait_until(lambda: app.sessions and next(iter(app.sessions.values())).imported is not None,
               what="a session with the Imported runs tab")
    return page


def show_worst_frame(page, s):
    """The Imported runs tab on its worst frame, picked from its list as a user does; its first run."""
    wait_until(lambda: s.imported is not None, what="the Imported runs tab")
    page.get_by_role("tab", name="Imported runs").click()
    page.get_by_text("runs of 2 models").first.wait_for(timeout=30_000)
    worst = next(iter(s.imported.listed.values()))
    page.get_by_label("Frames, worst first").click()
    page.get_by_role("option", name=next(iter(s.imported.listed))).click()
    wait_until(lambda: s.imported.token == worst.record.sample_token, what="the worst frame")
    return worst


def test_records_on_samples_of_the_dataset_open_as_runs_and_the_others_as_imported(app):
    scene = app.scenes[0].name
    own = RunRecord(app.dataset.sample_tokens(scene)[0], scene, "kinematic", "openemma", "abc")
    other = RunRecord("not-a-sample-of-the-demo", "scene-9999", "gpt-4o", "lightemma", "abc")
    opened = app.add_results("mixed.jsonl", [own, other], RunStore(), RunStore())
    assert [r.record for r in opened.runs] == [own] and [r.record for r in opened.imported] == [other]
    with pytest.raises(ValueError, match="none of its 2 lines is a run record"):
        app.add_results("junk.jsonl", [], RunStore(), RunStore(), n_not_records=2)


def test_the_worst_frame_shows_every_model_with_prompts_answers_pairs_and_plots(page, app):
    s = session(app)
    assert len(app.imported.runs()) > 0 and not app.runs.history(app.imported.runs()[0].record.sample_token)
    worst = show_worst_frame(page, s)
    listed = list(s.imported.listed.values())
    assert [badness(r) for r in listed] == sorted((badness(r) for r in listed), reverse=True)
    runs = s.imported_of(worst.record.sample_token)
    assert sorted(r.record.backbone for r in runs) == sorted(MODELS.values())
    assert any(r.record.pairs for r in runs)
    for run in runs:
        rec = run.record
        page.get_by_text(rec.stages["driving_intent"].output[:60]).first.wait_for(timeout=30_000)
        prompt = rec.stages["trajectory"].prompt  # holds this model's own scene description and intent
        page.get_by_text(prompt[len(prompt) // 2:len(prompt) // 2 + 60]).first.wait_for(state="attached")
        if rec.pairs:
            page.locator("td", has_text=f"{rec.pairs[0][0]:.3f}").first.wait_for(timeout=30_000)
    plot = page.get_by_text("Bird's-eye (ego frame at t = 0)").locator("xpath=..").locator("img").first
    plot.scroll_into_view_if_needed()
    pixels = np.asarray(Image.open(io.BytesIO(plot.screenshot())).convert("RGB"))
    assert pixels.std() > 10 and len(np.unique(pixels.reshape(-1, 3), axis=0)) > 100  # lines, legend, grid (a blank plot: 0)


def test_an_answer_with_html_shows_as_text(app, browser):
    page, s = open_page(app, browser, 1500, 1000)  # a tab of its own: the upload stays in it
    try:
        _forged_answer_shows_as_text(page, s, app)
    finally:
        page.close()


def _forged_answer_shows_as_text(page, s, app):
    rec = show_worst_frame(page, s).record.to_json()
    forged = {**rec, "backbone": "forged",
              "stages": {"trajectory": {"prompt": SCRIPT, "output": SCRIPT, "seconds": 0.1}}}
    s.open_results_upload("forged.jsonl", (json.dumps(forged) + "\n").encode())
    page.locator("strong", has_text="bold stays").first.wait_for(timeout=30_000)  # the answer's markdown
    time.sleep(1.0)  # time for any script to run
    assert page.evaluate("window.__pwned") is None and page.locator("img[src='x']").count() == 0
    shown = page.get_by_text('<img src=x onerror="window.__pwned = 1">')
    assert shown.count() >= 2  # the prompt (a closed folder) and the answer, as the text they are
    assert "forged" not in {r.record.backbone for r in app.imported.runs()}  # the upload stays in its tab
