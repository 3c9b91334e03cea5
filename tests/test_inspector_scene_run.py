"""Run scene in a real browser: every keyframe planned in the worker with the current inputs (cached runs
reused), the strip under the timeline coloured by each run and clickable, the scene table scored by the
project's Table 1 code; several scenes, a results file's keyframes, failures, cancel, escaping."""
from __future__ import annotations

import json
import time

import pytest

from inspector.panels.scene_panel import (
    BUTTON_LABELS,
    FAILED_COLORS,
    L2_BINS_M,
    RESULTS_FILE,
    THESE_SCENES,
    THIS_SCENE,
    UNPARSED_COLORS,
)
from openemma.evaluation.summary import summary_rows
from openemma.metrics import finite, format_m

from .browser import (
    open_folder,
    open_tab,
    serve_inspector,
    session,
    show_keyframe,
    text_input,
    use_backbone,
    wait_until,
)

pytest.importorskip("playwright")

SCRIPT = '<img src=x onerror="window.__pwned = 1">'
# Which scene each test plans, so that none finds another's runs (runs are shared by the app) in any order:
# the first scene with the kinematic baseline only by the first test (it starts from none), and with the API
# backbone only by the failure test (it counts the requests); the strip test's scene is also one of the
# several-scenes test's (either may plan it first); scene-0003 with the API backbone by none but the cancel test.
PLANNED_SCENE, STRIP_SCENE, API_SCENE, CANCEL_SCENE = "scene-0001", "scene-0002", "scene-0001", "scene-0003"


@pytest.fixture(scope="module")
def results_root(tmp_path_factory):
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory, chat, results_root):  # noqa: F811 - the fixture
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"),
                               api_server=(f"test-server={chat.url}",), results_dir=(results_root,))


@pytest.fixture(scope="module")
def page(app, browser):  # noqa: F811 - the fixture
    page = browser.new_page(viewport={"width": 1700, "height": 1000})
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Run scene").wait_for(timeout=60_000)
    wait_until(lambda: app.sessions and next(iter(app.sessions.values())).view is not None, 60, what="a keyframe")
    time.sleep(1.0)
    return page


def rgb(css_hex: str) -> str:
    """A '#rrggbb' colour as the browser's computed style writes it."""
    r, g, b = (int(css_hex[i:i + 2], 16) for i in (1, 3, 5))
    return f"rgb({r}, {g}, {b})"


def strip_colour(page, index: int) -> str:
    return page.get_by_role("button", name=str(index), exact=True).evaluate("e => getComputedStyle(e).backgroundColor")


def pick_keyframes(page, s, scope: str) -> None:
    """Pick what Run scene plans in the Scene tab's "Scene runs" folder (opened here when closed)."""
    open_tab(page, "Scene")
    open_folder(page, "Scene runs")
    page.get_by_label("Keyframes", exact=True).click()
    page.get_by_role("option", name=scope, exact=True).click()
    wait_until(lambda: s.scene_run_button.label == BUTTON_LABELS[scope], what="the button's label")


def run_scene(page, s, n_keyframes: int, timeout_s: float = 120) -> None:
    before = s.run_status.content
    page.get_by_role("button", name=s.scene_run_button.label, exact=True).click()
    wait_until(lambda: f"{n_keyframes} keyframes in" in s.run_status.content and s.run_status.content != before
               and not s.scene_run.busy, timeout_s, what="the scene run to finish")


def scene_runs(app, s, scene_name: str):
    return [s.lookup(s.run_key(t)) for t in app.dataset.sample_tokens(scene_name)]


def test_run_scene_plans_every_keyframe_and_colours_the_strip(page, app):
    s = session(app)
    use_backbone(app, s, "kinematic")
    scene = PLANNED_SCENE
    show_keyframe(s, scene, 0)
    pick_keyframes(page, s, THIS_SCENE)
    assert all(r is None for r in scene_runs(app, s, scene))
    run_scene(page, s, 40)
    runs = scene_runs(app, s, scene)
    assert all(r is not None and r.record.backbone == "kinematic" for r in runs)
    assert "40 planned, 0 reused" in s.run_status.content
    # each button has its run's colour: L2 at 3 s (stp3, the openemma method's) in the legend's bins
    seen = set()
    for i, run in enumerate(runs):
        l2_3s = finite(run.record.l2["3s"])
        if run.record.l2["failed"] or l2_3s is None:  # failed, or under 3 s of ground truth: another test
            continue
        bg = next(bg for below, bg, _ in L2_BINS_M if l2_3s < below)
        assert strip_colour(page, i) == rgb(bg), i
        seen.add(bg)
    assert len(seen) >= 2  # the scene's keyframes span several bins
    # the table: Table 1's numbers of these runs, in stp3 and uniad
    rows = {r["convention"]: r for r in summary_rows([r.record for r in runs])}
    for conv in ("stp3", "uniad"):
        r = rows[conv]
        cells = " | ".join(format_m(r[k]) for k in ("l2_1s", "l2_2s", "l2_3s"))
        assert f"| {scene} | {cells} |" in s.scene_panel.table.content, conv
        assert f"| {r['n_unparsed']} |" in s.scene_panel.table.content
    page.get_by_text(f"{format_m(rows['stp3']['l2_3s'])}").first.wait_for(timeout=30_000)
    # a second run reuses every run
    ids = [r.run_id for r in runs]
    run_scene(page, s, 40)
    assert "0 planned, 40 reused" in s.run_status.content
    assert [r.run_id for r in scene_runs(app, s, scene)] == ids


def test_a_click_on_the_strip_goes_to_that_keyframe(page, app):
    s = session(app)
    use_backbone(app, s, "kinematic")
    show_keyframe(s, STRIP_SCENE, 0)
    pick_keyframes(page, s, THIS_SCENE)
    run_scene(page, s, 40)  # each keyframe has a run (planned here, or by the several-scenes test)
    page.get_by_role("button", name="17", exact=True).click()
    wait_until(lambda: s.view.frame.index_in_scene == 17, what="keyframe 17")
    assert s.timeline.index == 17
    wait_until(lambda: s.shown is not None and s.shown.record.sample_token == s.view.frame.sample_token,
               what="the keyframe's run")
    def outline(i: int) -> str:
        return page.get_by_role("button", name=str(i), exact=True).evaluate("e => getComputedStyle(e).outlineStyle")
    wait_until(lambda: outline(17) == "solid", what="the keyframe on screen outlined")
    assert outline(3) == "none"


def test_several_scenes_get_a_row_each_and_a_total(page, app):
    s = session(app)
    use_backbone(app, s, "kinematic")
    pick_keyframes(page, s, THESE_SCENES)
    text_input(page, "Scenes").fill("scene-0002, scene-0003")
    text_input(page, "Scenes").blur()
    wait_until(lambda: s.scene_panel.scenes_text.value == "scene-0002, scene-0003", what="the names")
    run_scene(page, s, 80)
    table = s.scene_panel.table.content
    records = [r.record for name in ("scene-0002", "scene-0003") for r in scene_runs(app, s, name)]
    assert all(records)
    total = next(r for r in summary_rows(records) if r["convention"] == "stp3")
    cells = " | ".join(format_m(total[k]) for k in ("l2_1s", "l2_2s", "l2_3s"))
    assert "| scene-0002 | 40/40 |" in table and "| scene-0003 | 40/40 |" in table
    assert f"| All 2 scenes | {cells} |" in table
    # a name the dataset does not have: nothing runs, and the user is told which
    text_input(page, "Scenes").fill("scene-0002 scene-9999")
    text_input(page, "Scenes").blur()
    wait_until(lambda: "9999" in s.scene_panel.scenes_text.value, what="the names")
    page.get_by_role("button", name="Run these scenes").click()
    page.get_by_text("This dataset has no scene scene-9999.").first.wait_for(timeout=30_000)
    assert not s.scene_run.busy


def test_the_keyframes_of_an_opened_results_file(page, app, demo_root, results_root):
    """The file's runs have the inputs on screen (openemma-eval, kinematic): every one is reused, none planned."""
    from openemma.cli.eval import EvalArgs, run
    run(EvalArgs(out=results_root / "eval", dataroot=demo_root, scenes=("scene-0004",), progress=False))
    s = session(app)
    use_backbone(app, s, "kinematic")
    open_tab(page, "Runs")
    open_folder(page, "Results file (openemma-eval)")
    page.get_by_role("button", name="Refresh list").click()
    label = f"{results_root.name}/eval"
    wait_until(lambda: label in s.results_file.file.options, what="the results file in the list")
    page.get_by_label("Results file").click()
    page.get_by_role("option", name=label).click()
    wait_until(lambda: s.results_file.file.value == label, what="the pick")
    page.get_by_role("button", name="Open results").click()
    wait_until(lambda: s.scene_panel.results is not None, what="the results file opened in the tab")
    n = len(s.scene_panel.results.runs)
    pick_keyframes(page, s, RESULTS_FILE)
    run_scene(page, s, n)
    assert f"0 planned, {n} reused" in s.run_status.content
    assert f"| scene-0004 | {n}/{n} | 0 |" in s.scene_panel.table.content


def _load_api_backbone(page, app, url: str, served_model: str) -> None:
    """Load the test server's model named `served_model` through the Model tab; back to the Scene tab."""
    open_tab(page, "Model")
    page.get_by_label("Backbone").click()
    page.get_by_role("option", name="Any OpenAI-compatible server (vLLM, SGLang, Ollama)").click()
    page.get_by_label("Server").click()
    page.get_by_role("option", name=f"test-server ({url})").click()
    text_input(page, "Served model name").fill(served_model)
    text_input(page, "Served model name").blur()
    s = session(app)
    wait_until(lambda: s.backbone_panel.served_model.value == served_model, what="the served model's name")
    page.get_by_role("button", name="Load backbone").click()
    wait_until(lambda: app.backbones.current.key == "openai-compatible"
               and app.backbones.current.options.get("model") == served_model, timeout_s=60, what="the API backbone")
    wait_until(lambda: s.state.inputs.backbone == app.backbones.current.label, what="the tab to plan with it")
    open_tab(page, "Scene")


def test_failed_and_unparsed_keyframes_are_colour_coded_and_counted(page, app, chat):  # noqa: F811
    """A model that fails on some keyframes (an answer 40 m/s too fast) and gives no answer on others."""
    s = session(app)
    keyframes: dict[str, int] = {}  # a trajectory prompt's motion history -> the order it first came in

    def reply(body) -> str:
        text = json.dumps(body)
        if "Plan the next" not in text:
            return "A clear road ahead."
        history = text[text.index("motion history"):].split("\\n")[0]  # a retry asks with the same history
        n = keyframes.setdefault(history, len(keyframes))
        kind = n % 4 if n < 30 else 0  # keyframes with 5 s of ground truth ahead
        pair = {1: None, 2: "[45.0, 0.0]"}.get(kind, "[5.0, 0.01]")
        return "I would rather not say." if pair is None else "Final answer: " + ", ".join([pair] * 10)

    default_reply, chat.reply = chat.reply, reply
    try:
        _load_api_backbone(page, app, chat.url, SCRIPT)
        scene = API_SCENE
        show_keyframe(s, scene, 0)
        pick_keyframes(page, s, THIS_SCENE)
        run_scene(page, s, 40, timeout_s=240)
    finally:
        chat.reply = default_reply
    runs = scene_runs(app, s, scene)
    assert all(r is not None for r in runs)
    unparsed = [i for i, r in enumerate(runs) if not r.record.trajectory_xy]
    failed = [i for i, r in enumerate(runs) if r.record.trajectory_xy and r.record.l2["failed"]]
    assert unparsed and failed
    for i in unparsed:
        assert strip_colour(page, i) == rgb(UNPARSED_COLORS[0]), i
    for i in failed:
        assert strip_colour(page, i) == rgb(FAILED_COLORS[0]), i
    stp3 = next(r for r in summary_rows([r.record for r in runs]) if r["convention"] == "stp3")
    assert stp3["n_failed"] == len(failed)
    table = s.scene_panel.table.content
    rate = f"{100 * stp3['failure_rate']:.0f}% ({stp3['n_failed']}/{stp3['n_scored']}) | {stp3['n_unparsed']} |"
    assert rate in table
    # the served model's name (the backbone's) is shown as text, never as HTML
    page.get_by_text(SCRIPT).first.wait_for(timeout=30_000)
    assert page.evaluate("window.__pwned") is None


def test_cancel_stops_a_scene_run_and_r_meanwhile_starts_nothing(page, app, chat):
    s = session(app)
    if app.backbones.current.key != "openai-compatible":  # alone or first: the served model, as the others use
        _load_api_backbone(page, app, chat.url, "served-model")
    show_keyframe(s, app.scenes[0].name, 0)  # the switch below is a real one
    pick_keyframes(page, s, THIS_SCENE)
    chat.delay_s = 30.0
    try:
        page.get_by_label("Scene", exact=True).click()  # a scene never run with this backbone
        page.get_by_role("option", name=CANCEL_SCENE).click()
        wait_until(lambda: s.view.frame.scene_name == CANCEL_SCENE, what="the scene switch")
        before = len(chat.requests)
        page.get_by_role("button", name="Run scene", exact=True).click()
        wait_until(lambda: len(chat.requests) > before, timeout_s=30, what="a request at the server")
        assert s.scene_run.busy and s.run_button.disabled
        page.keyboard.press("r")  # the Run shortcut during Run scene: refused, nothing starts beside it
        assert s.planning.start(stage2_only=False) is None and s.job is None
        page.get_by_text("A run is in progress").first.wait_for(timeout=30_000)
        page.get_by_role("button", name="Cancel").click()
        wait_until(lambda: not s.scene_run.busy, timeout_s=30, what="the scene run to stop")
        page.get_by_text("Scene run cancelled").first.wait_for(timeout=30_000)
        assert all(r is None for r in scene_runs(app, s, CANCEL_SCENE))
        assert "cancelled" in s.run_status.content and not s.run_button.disabled
    finally:
        chat.delay_s = 0.0


def test_closed_loop_streams_a_rollout_into_the_view_as_a_scene_of_its_own(page, app):
    s = session(app)
    use_backbone(app, s, "kinematic")
    show_keyframe(s, STRIP_SCENE, 4)  # the rollout's steps are keyframes of their own: no other test sees them
    s.closed_loop_panel.max_steps.value = 2  # the folder's values are its panel's (tests/test_closed_loop_inspector.py)
    open_tab(page, "Scene")
    open_folder(page, "Closed loop")
    page.get_by_role("button", name="Closed loop", exact=True).click()
    wait_until(lambda: s.state.busy == "none" and s.state.rollouts and s.view.frame.index_in_scene == 1
               and s.view.frame.scene_name == s.state.rollouts[0].name, timeout_s=60, what="the rollout's last step")
    name = s.state.rollouts[0].name
    page.get_by_text("Ended: the step limit (2 steps)").first.wait_for(timeout=30_000)
    assert page.get_by_label("Scene", exact=True).input_value() == name  # the timeline shows it as a scene
    assert s.rollout_layer.ghost.visible and s.rollout_layer.executed.visible and s.rollout_layer.end.visible
    assert s.shown.source == str(s.closed_loop.folder / s.state.rollouts[0].rollout_id)  # the step's own plan
    assert s.run_button.disabled and s.cancel_button.disabled  # a step's plan is the one it executed
    show_keyframe(s, STRIP_SCENE, 4)
    assert not s.run_button.disabled and not s.rollout_layer.ghost.visible
