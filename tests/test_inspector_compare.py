"""Many-way comparison (issue 17, item 4): up to five runs beside the shown one, from this inspector and
from a results file of other models, each in its colour in 3D, on the image and in the plots, their
reasoning side by side, the differences to the shown run, and over the scene which keyframes got better
or worse; the comparison follows the user to the next keyframe."""
from __future__ import annotations

import re

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest

from openemma.evaluation.records import RunRecord, dumps, scores_by_convention
from openemma.evaluation.results_file import RESULTS
from openemma.kinematics import integrate
from openemma.metrics import CONVENTIONS, finite, format_m, l2_errors
from openemma.render.drawing import COMPARE_PALETTE

from .browser import SHOTS, serve_inspector, wait_until

pytest.importorskip("playwright")

SCENE = "scene-0003"
OTHER_MODELS = {"model-slow": 0.7, "model-cautious": 0.85, "model-eager": 1.15, "model-fast": 1.3, "model-racer": 1.5}


def other_model_record(rec: RunRecord, backbone: str, speed_factor: float) -> RunRecord:
    """`rec` as another model's answer: its speeds times `speed_factor`, integrated and scored again, and
    stage texts of its own (with markup that must show as text)."""
    pairs = [[v * speed_factor, k] for v, k in rec.pairs]
    xy = integrate([p[0] for p in pairs], [p[1] for p in pairs]) if pairs else np.zeros((0, 2))
    l2 = {c: l2_errors(xy, rec.gt_future_xy, c) for c in CONVENTIONS}
    stages = {k: dataclasses.replace(st, output=f"{backbone} on keyframe {rec.sample_token[:6]}: {k} | <b>bold?</b>")
              for k, st in rec.stages.items()}
    return dataclasses.replace(rec, backbone=backbone, pairs=pairs, trajectory_xy=xy.tolist(), l2=l2["stp3"],
                               l2_uniad=l2["uniad"], l2_by_convention=scores_by_convention(pairs, rec.gt_future_xy),
                               stages=stages)


def write_other_models(records: list[RunRecord], folder: Path, models: dict[str, float],
                       missing: dict[str, str] = {}) -> Path:  # noqa: B006 - read only
    """A results file of `models` (backbone -> speed factor) on the keyframes of `records`; `missing`
    leaves out one model's run on one sample token."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = [dumps(other_model_record(r, name, f).to_json()) + "\n" for name, f in models.items()
             for r in records if missing.get(name) != r.sample_token]
    (folder / RESULTS).write_text("".join(lines))
    return folder


@pytest.fixture(scope="module")
def results_root(tmp_path_factory):
    return tmp_path_factory.mktemp("compare-results")


@pytest.fixture(scope="module")
def app(demo_root, results_root, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, results_dir=(results_root,),
                               cache_dir=tmp_path_factory.mktemp("inspector-cache"))


def open_page(app, chromium, width: int, height: int):
    before = set(app.sessions)
    page = chromium.new_page(viewport={"width": width, "height": height})
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
    s = wait_until(lambda: next((app.sessions[k] for k in set(app.sessions) - before), None), what="a session")
    wait_until(lambda: s.view is not None, what="the first keyframe")
    return page, s


def go_to(s, index: int):
    s.timeline.set_position(SCENE, index)
    wait_until(lambda: s.view.frame.scene_name == SCENE and s.view.frame.index_in_scene == index,
               what=f"keyframe {index}")


def pick(page, dropdown: str, option: str):
    page.get_by_label(dropdown).click()
    page.get_by_role("option", name=option).click()


def test_four_runs_compared_with_the_shown_one_follow_from_keyframe_to_keyframe(app, browser, results_root):  # noqa: F811
    page, s = open_page(app, browser, 1700, 1000)
    try:
        go_to(s, 0)
        tokens = app.dataset.sample_tokens(SCENE)
        page.get_by_role("button", name="Run scene").click()  # the kinematic baseline on every keyframe
        wait_until(lambda: not s.scene_run.busy and all(s.lookup(s.run_key(t)) for t in tokens), timeout_s=120,
                   what="the scene run")
        ours = [s.lookup(s.run_key(t)).record for t in tokens]
        models = dict(list(OTHER_MODELS.items())[:4])
        write_other_models(ours, results_root / "others", models, missing={"model-fast": tokens[3]})
        page.get_by_role("tab", name="Runs").click()
        page.get_by_role("button", name="Refresh list").click()
        label = wait_until(lambda: next((o for o in s.results_file.file.options if o.endswith("others")), None),
                           what="the results file of the other models")
        pick(page, "Results file", label)
        wait_until(lambda: s.results_file.file.value == label, what="the pick")
        page.get_by_role("button", name="Open results").click()
        wait_until(lambda: len(s.own_runs.history(tokens[2])) == 4, what="the other models' runs")
        go_to(s, 2)
        wait_until(lambda: s.shown is not None and s.shown.record.sample_token == tokens[2], what="the shown run")
        for name in models:  # the Compare with list names a file's run by its experiment
            run = next(r for r in s.own_runs.history(tokens[2]) if r.record.backbone == name)
            pick(page, "Compare with", s.runs_panel.label_of(run))
            wait_until(lambda run=run: any(c is run for c in s.compared), what=f"{name} in the comparison")
        assert [c.record.backbone for c in s.compared] == list(models)
        assert s.compare is s.compared[0]  # the first slot is what a single comparison was

        # each in its own colour in 3D, on the image and in the plots, with a legend entry
        for layer, rgb in zip(s.layers.comparisons, COMPARE_PALETTE):
            assert layer.rgb == rgb
        wait_until(lambda: all(layer.line.visible for layer in s.layers.comparisons[:4])
                   and not s.layers.comparisons[4].line.visible, what="four compared trajectories in 3D")
        s.wait_for_redraw()  # the redraw that drew them has drawn every panel
        caption = re.sub("<[^>]+>", "", s.image_panel.caption.content)  # its text, as the page shows it
        for letter, run in zip("BCDE", s.compared):
            assert f"{letter} {s.runs_panel.label_of(run)}" in caption  # its whole name
        speeds = s.results.speed_plot.data
        for i, run in enumerate(s.compared):
            assert np.allclose(speeds[4 + i][11:21], [v for v, _ in run.record.pairs])
        # the differences to the shown run, per horizon, as the records give them
        shown = s.shown.record
        diff = s.results.differences.content
        for run in s.compared:
            for h in ("1s", "2s", "3s"):
                assert format_m(run.record.l2[h] - shown.l2[h], signed=True) in diff
        # their reasoning side by side, escaped
        table = s.results.side_by_side_md.content
        for name in models:
            assert f"{name} on keyframe {tokens[2][:6]}: driving_intent \\| &lt;b&gt;bold?&lt;/b&gt;" in table
        # over the scene: which keyframes got better or worse at 3 s
        slow = [finite(o.l2.get("3s")) - finite(m.l2.get("3s")) for o, m in zip(ours, (
            other_model_record(r, "model-slow", 0.7) for r in ours)) if finite(o.l2.get("3s")) is not None]
        n_better = sum(d > 0.005 for d in slow)  # the other model lower than ours
        assert 0 < len(slow) and f"on {len(slow)} keyframes: better on {n_better}," in s.results.scene_changes.content
        page.get_by_text("Over the scene").first.wait_for(timeout=30_000)
        page.get_by_text("model-slow on keyframe", exact=False).first.wait_for(timeout=30_000)
        SHOTS.mkdir(parents=True, exist_ok=True)
        time.sleep(1.5)
        page.screenshot(path=str(SHOTS / "compare_4_runs_1700x1000.png"))
        page.set_viewport_size({"width": 1280, "height": 800})
        time.sleep(2.0)
        page.screenshot(path=str(SHOTS / "compare_4_runs_1280x800.png"))
        page.get_by_text("Reasoning side by side").first.scroll_into_view_if_needed()
        time.sleep(1.0)
        page.screenshot(path=str(SHOTS / "compare_4_runs_results_1280x800.png"))

        # the comparison follows to the next keyframe; the model without a run there says so
        page.get_by_role("tab", name="Scene").click()
        page.get_by_role("button", name="Next ▶").click()
        wait_until(lambda: s.view.frame.index_in_scene == 3 and len(s.compared) == 4
                   and s.compared[0] is not None and s.compared[0].record.sample_token == tokens[3],
                   what="the comparison to follow")
        assert [c.record.backbone if c else None for c in s.compared] == \
            ["model-slow", "model-cautious", "model-eager", None]
        wait_until(lambda: not s.layers.comparisons[3].line.visible, what="no trajectory for the missing run")
        s.wait_for_redraw()
        assert "no run on this keyframe" in s.results.differences.content
        assert "(no run here)" in s.image_panel.caption.content

        # Remove B: the others move up a slot
        page.get_by_role("tab", name="Runs").click()
        page.get_by_role("button", name="Remove B").click()
        wait_until(lambda: len(s.compared) == 3, what="B removed")
        assert s.compare.record.backbone == "model-cautious"
        wait_until(lambda: not page.get_by_role("button", name="Remove E").is_visible()
                   and page.get_by_role("button", name="Remove D").is_visible(), what="the remove buttons")
    finally:
        page.close()
