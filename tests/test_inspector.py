"""The inspector in a real browser: Chromium (Playwright) against the app on the demo dataset."""
from __future__ import annotations

import time

import numpy as np
import pytest

from openemma.prompts import PromptSet

from .browser import (
    keyframe_number,
    open_folder,
    open_page,
    open_tab,
    serve_inspector,
    session,
    show_keyframe,
    text_input,
    use_backbone,
    wait_until,
)
from .tiny_vlms import build_tiny_vlm

pytest.importorskip("playwright")

# Runs are shared by the app, so each test plans on keyframes no other test of this module plans with the same
# inputs: the kinematic test finds keyframe 12 of the second scene without a run, a new tab finds none on the first
# keyframe of the first scene, and the recordings plan the fourth scene whole.
FIRST, SECOND, THIRD, FOURTH = range(4)  # app.scenes[i]


@pytest.fixture(scope="module")
def results_root(tmp_path_factory):
    return tmp_path_factory.mktemp("runs")


@pytest.fixture(scope="module")
def app(demo_root, tmp_path_factory, tiny_vlm_root, chat, results_root):
    yield from serve_inspector(dataroot=demo_root, cache_dir=tmp_path_factory.mktemp("inspector-cache"),
                               api_server=(f"test-server={chat.url}",), model_dir=(tiny_vlm_root,),
                               results_dir=(results_root,))


@pytest.fixture(scope="module")
def page(app, browser):
    page = browser.new_page(viewport={"width": 1700, "height": 1000})
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
    wait_until(lambda: app.sessions, what="a session")
    client = next(iter(app.server.get_clients().values()))
    client.get_render(64, 64)  # returns once the first 3D frame is drawn
    time.sleep(2.0)
    return page


def ready_to_run(app, s, scene: int, index: int):
    """Tab `s` on a keyframe with the kinematic baseline and the default prompts (Run on); returns `s`."""
    use_backbone(app, s, "kinematic")
    s.prompt_panel.set_prompts(PromptSet.default())
    wait_until(lambda: s.state.busy == "none", timeout_s=60, what="the tab to be idle (a recording or run of an "
               "earlier test ending)")
    wait_until(lambda: not s.run_button.disabled, what="Run to be on")
    return show_keyframe(s, app.scenes[scene].name, index)


def test_page_loads_with_every_panel(app, browser):
    """A new tab of its own: the module's page may be on another scene by now."""
    before = len(app.sessions)
    page, s = open_page(app, browser)
    try:
        for text in ("OpenEMMA Inspector", "Front camera", "Results"):
            page.get_by_text(text).first.wait_for(timeout=30_000)
        for tab in ("Scene", "Model", "Prompts", "Runs"):
            assert page.get_by_role("tab", name=tab).is_visible()
        wait_until(lambda: s.view is not None, what="the first keyframe")
        assert s.view.frame.scene_name == app.scenes[0].name
    finally:
        page.close()
    wait_until(lambda: len(app.sessions) == before, what="the tab's session to close")


def test_3d_canvas_is_not_blank(page, app):
    client = next(iter(app.server.get_clients().values()))
    img = client.get_render(240, 320)
    assert img.shape[:2] == (240, 320)
    assert img.std() > 10.0  # LiDAR, boxes, car and grid, not a flat background
    assert len(np.unique(img.reshape(-1, img.shape[-1])[:, :3], axis=0)) > 200


def test_pick_scene_and_keyframe(page, app):
    s = show_keyframe(session(app), app.scenes[FIRST].name, 0)  # the pick below is a switch
    target = app.scenes[SECOND]
    open_tab(page, "Scene")
    page.get_by_label("Scene").click()
    page.get_by_role("option", name=target.name).click()
    wait_until(lambda: s.view is not None and s.view.frame.scene_name == target.name, what="the scene switch")
    slider_number = keyframe_number(page)
    slider_number.fill("12")
    slider_number.press("Enter")
    wait_until(lambda: s.view.frame.index_in_scene == 12, what="keyframe 12")
    page.get_by_role("button", name="Next ▶").click()
    wait_until(lambda: s.view.frame.index_in_scene == 13, what="keyframe 13")
    page.get_by_text("keyframe 13").first.wait_for(timeout=30_000)  # the image caption follows


def test_edit_a_prompt_marks_the_set_modified(page, app):
    s = session(app)
    s.prompt_panel.set_prompts(PromptSet.default())
    default_hash = s.prompt_panel.prompts.hash
    open_tab(page, "Prompts")
    open_folder(page, "Stage 2 · trajectory")
    box = page.locator("textarea.mantine-Textarea-input").filter(has_text="Final answer").first
    box.fill(box.input_value() + "\nKeep the answer short.")
    box.blur()
    wait_until(lambda: s.prompt_panel.prompts.hash != default_hash, what="the edited prompt")
    assert "Keep the answer short." in s.prompt_panel.prompts.prompts["trajectory"]
    page.get_by_text("● modified").wait_for(timeout=30_000)
    open_folder(page, "Prompt-set file")
    page.get_by_role("button", name="Reset to default").click()
    wait_until(lambda: s.prompt_panel.prompts.hash == default_hash, what="the reset")


def test_run_with_the_kinematic_backbone_shows_reasoning_metrics_and_trajectory(page, app):
    s = ready_to_run(app, session(app), SECOND, 13)
    page.get_by_role("button", name="Run", exact=True).click()
    wait_until(lambda: s.shown is not None and s.job is None, timeout_s=60, what="the kinematic run")
    rec = s.shown.record
    assert rec.backbone == "kinematic" and rec.status == "complete"
    assert len(rec.trajectory_xy) == 10 and rec.l2["1s"] is not None
    page.get_by_text("Kinematic baseline").first.wait_for(timeout=30_000)  # the reasoning text
    page.get_by_text("L2 1 s").first.wait_for(timeout=30_000)  # the metrics table
    assert s.layers.prediction.line.visible
    # a revisit shows the cached run at once
    open_tab(page, "Scene")
    page.get_by_role("button", name="◀ Prev").click()
    wait_until(lambda: s.view.frame.index_in_scene == 12, what="keyframe 12")
    assert s.shown is None
    page.get_by_role("button", name="Next ▶").click()
    wait_until(lambda: s.view.frame.index_in_scene == 13 and s.shown is not None, what="the cached run")


def test_a_run_in_one_browser_leaves_another_as_it_was(page, app, browser):
    first = ready_to_run(app, session(app), SECOND, 13)
    open_tab(page, "Scene")
    other_page = browser.new_page(viewport={"width": 1400, "height": 900})
    try:
        other_page.goto(f"http://127.0.0.1:{app.server.get_port()}")
        other_page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
        wait_until(lambda: len(app.sessions) == 2, what="the second session")
        second = next(s for s in app.sessions.values() if s is not first)
        wait_until(lambda: second.view is not None, what="the second browser's first keyframe")
        assert second.view.frame.scene_name == app.scenes[0].name and second.view.frame.index_in_scene == 0
        # the first browser plans a new keyframe; the second keeps its own keyframe and shows no run
        page.get_by_role("button", name="Next ▶").click()
        wait_until(lambda: first.view.frame.index_in_scene == 14, what="keyframe 14")
        page.get_by_role("button", name="Run", exact=True).click()
        wait_until(lambda: first.shown is not None and first.job is None, timeout_s=60, what="the run")
        time.sleep(1.0)
        assert second.view.frame.index_in_scene == 0 and second.view.frame.scene_name == app.scenes[0].name
        assert second.shown is None and not second.layers.prediction.line.visible
        assert first.layers.prediction.line.visible
    finally:
        other_page.close()
    wait_until(lambda: len(app.sessions) == 1, what="the second session to close")
    page.get_by_role("button", name="◀ Prev").click()
    wait_until(lambda: first.view.frame.index_in_scene == 13, what="keyframe 13")


def test_record_button_produces_a_video_of_the_scene(page, app):
    import cv2
    s = ready_to_run(app, session(app), FOURTH, 0)  # the recording plans the whole scene
    folder = app.cache_dir / "recordings"
    before = set(folder.glob("*.mp4")) if folder.exists() else set()
    open_tab(page, "Record")
    page.get_by_role("button", name="Record scene video (mp4)").click()
    new = wait_until(lambda: [p for p in folder.glob("*.mp4") if p not in before] if folder.exists() else [],
                     timeout_s=240, what="the recorded video")
    wait_until(lambda: not s.record_panel.video.disabled, timeout_s=240, what="the recording to finish")
    cap = cv2.VideoCapture(str(new[0]))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, frame = cap.read()
    assert ok and frame.shape == (720, 1280, 3) and frame.std() > 20
    assert n == len(app.dataset.sample_tokens(s.view.frame.scene_name))
    # every keyframe was planned with the kinematic baseline for the video, and is cached now
    assert all(app.runs.history(t) for t in app.dataset.sample_tokens(s.view.frame.scene_name))
    # ... so the keyframe on screen shows its run, and the status line no longer says "running"
    wait_until(lambda: s.shown is not None and s.shown.record.sample_token == s.view.frame.sample_token,
               what="the run the recording planned for this keyframe")
    assert "running" not in s.run_status.content
    open_tab(page, "Scene")


def test_a_scene_video_can_be_cancelled(page, app):
    s = ready_to_run(app, session(app), FOURTH, 0)  # the recorded scene: a new tab opens on the first one, runless
    folder = app.cache_dir / "recordings"
    before = set(folder.glob("*.mp4")) if folder.exists() else set()
    open_tab(page, "Record")
    page.get_by_role("button", name="Record scene video (mp4)").click()
    page.get_by_role("button", name="Cancel recording").click()
    page.get_by_text("Recording cancelled").first.wait_for(timeout=60_000)
    wait_until(lambda: not s.record_panel.video.disabled, what="the recording to stop")
    assert set(folder.glob("*.mp4")) == before  # no partial file left
    open_tab(page, "Scene")


def test_play_with_planning_carries_the_intent_from_keyframe_to_keyframe(page, app):
    s = ready_to_run(app, session(app), THIRD, 20)
    assert not s.inputs.plan_while_playing.value
    open_tab(page, "Prompts")
    open_folder(page, "Planner inputs")
    page.get_by_text("Plan while playing").click()
    try:
        wait_until(lambda: s.state.inputs.plan_while_playing, what="the checkbox, in the tab's inputs")
        open_tab(page, "Scene")
        start = s.view.frame.index_in_scene
        page.get_by_role("button", name="Play").click()
        wait_until(lambda: s.view.frame.index_in_scene >= start + 3, timeout_s=90, what="three keyframes played")
        page.get_by_role("button", name="Pause").click()
        wait_until(lambda: not s.timeline.playing and s.job is None, what="the pause")
        tokens = app.dataset.sample_tokens(s.view.frame.scene_name)
        histories = [s.history(t) for t in tokens[start:start + 3]]  # a run of an opened file is reused too
        assert all(histories), (f"played keyframes with no run: {[start + i for i, h in enumerate(histories) if not h]}; "
                                f"the tab said: {[m[1:3] for m in s.messages.entries][:4]}")
        chain = [max(history, key=lambda r: r.run_id).record for history in histories]
        assert chain[0].previous_intent is None
        for before, after in zip(chain, chain[1:]):
            assert after.previous_intent == before.intent and after.settings == {"carry_intent": True}
            assert before.intent in after.stages["driving_intent"].prompt
    finally:
        if s.inputs.plan_while_playing.value:
            open_tab(page, "Prompts")
            open_folder(page, "Planner inputs")
            page.get_by_text("Plan while playing").click()
            wait_until(lambda: not s.state.inputs.plan_while_playing, what="the checkbox off, in the tab's inputs")
        open_tab(page, "Scene")


def test_screenshot_of_the_3d_view(page, app):
    s = session(app)
    folder = app.cache_dir / "recordings"
    before = set(folder.glob("*.png")) if folder.exists() else set()
    open_tab(page, "Record")
    page.get_by_role("button", name="Save screenshot of the 3D view").click()
    new = wait_until(lambda: [p for p in folder.glob("*.png") if p not in before], timeout_s=60, what="the screenshot")
    wait_until(lambda: not s.record_panel.screenshot.disabled, what="the screenshot to finish")
    from PIL import Image
    img = np.asarray(Image.open(new[0]))
    assert img.shape[:2] == (720, 1280) and img[..., :3].std() > 10
    open_tab(page, "Scene")


def test_open_a_results_file_and_jump_to_the_worst_sample(page, app, demo_root, results_root):
    from openemma.cli.eval import EvalArgs, run
    run(EvalArgs(out=results_root / "eval", dataroot=demo_root, scenes=("scene-0003",), progress=False))
    s = session(app)
    open_tab(page, "Runs")
    open_folder(page, "Results file (openemma-eval)")
    page.get_by_role("button", name="Refresh list").click()
    label = f"{results_root.name}/eval"
    wait_until(lambda: label in s.results_file.file.options, what="the results file in the list")
    page.get_by_label("Results file").click()
    page.get_by_role("option", name=label).click()
    wait_until(lambda: s.results_file.file.value == label, what="the pick")
    page.get_by_role("button", name="Open results").click()
    page.get_by_text("20 samples").first.wait_for(timeout=30_000)
    labels = list(s.results_file.listed)
    worst = s.results_file.listed[labels[0]]
    averages = [r.record.l2["avg"] for r in s.results_file.listed.values()]
    assert averages == sorted(averages, reverse=True)  # worst first (kinematic: all parsed, none failed)
    page.get_by_label("Samples, worst first").click()
    page.get_by_role("option", name=labels[0]).click()
    wait_until(lambda: s.view.frame.sample_token == worst.record.sample_token and s.shown is worst,
               what="the jump to the worst sample")
    assert s.shown.source == label and s.job is None  # the stored run; nothing ran
    page.get_by_text(f"{worst.record.l2['1s']:.2f}").first.wait_for(timeout=30_000)
    open_tab(page, "Scene")


def _load_backbone(page, s, display_name: str, model: str | None = None, server: str | None = None,
                   served_model: str | None = None):
    """Pick a backbone and its options in the Model tab, each seen at the server, then press Load."""
    panel = s.backbone_panel
    open_tab(page, "Model")
    page.get_by_label("Backbone").click()
    page.get_by_role("option", name=display_name).click()
    wait_until(lambda: panel.choice.value == display_name, what="the backbone's pick")
    if model is not None:
        page.get_by_role("button", name="Rescan models").click()
        wait_until(lambda: model in panel.model.options, what="the model in the list")
        page.get_by_label("Model", exact=True).click()
        page.get_by_role("option", name=model).click()
        wait_until(lambda: panel.model.value == model, what="the model's pick")
    if server is not None:
        page.get_by_label("Server").click()
        page.get_by_role("option", name=server).click()
        wait_until(lambda: panel.server.value == server, what="the server's pick")
    if served_model is not None:
        text_input(page, "Served model name").fill(served_model)
        text_input(page, "Served model name").blur()
        wait_until(lambda: panel.served_model.value == served_model, what="the served model's name")
    page.get_by_role("button", name="Load backbone").click()


def test_missing_weights_show_a_notification_and_the_app_keeps_working(page, app, tiny_vlm_root):
    broken = tiny_vlm_root / "broken-model"  # offered (it has a config.json) but holds no weights
    broken.mkdir(parents=True, exist_ok=True)
    (broken / "config.json").write_text('{"model_type": "qwen2_vl"}')
    s = show_keyframe(session(app), app.scenes[SECOND].name, 13)
    use_backbone(app, s, "kinematic")
    _load_backbone(page, s, "Any transformers image-text-to-text model", model=str(broken))
    page.get_by_text("Could not load").first.wait_for(timeout=60_000)  # the notification
    assert app.backbones.current.key == "kinematic"
    page.get_by_text("failed:").first.wait_for(timeout=30_000)  # the Model tab says the load failed
    open_tab(page, "Scene")
    page.get_by_role("button", name="Next ▶").click()
    wait_until(lambda: s.view.frame.index_in_scene == 14, what="the app to keep working")
    page.get_by_role("button", name="◀ Prev").click()
    wait_until(lambda: s.view.frame.index_in_scene == 13, what="keyframe 13 again")


def test_run_with_a_tiny_transformers_model(page, app, tiny_vlm_root):
    from openemma.parsing import parse_speed_curvature
    from openemma.planner import history_pairs, history_text
    model_dir = build_tiny_vlm("qwen2_vl", tiny_vlm_root)
    s = ready_to_run(app, session(app), FIRST, 5)
    _load_backbone(page, s, "Any transformers image-text-to-text model", model=str(model_dir))
    wait_until(lambda: app.backbones.current.key == "transformers", timeout_s=120, what="the tiny model")
    page.get_by_role("button", name="Run", exact=True).click()
    wait_until(lambda: s.job is None and s.shown is not None and s.shown.record.backbone == str(model_dir),
               timeout_s=300, what="the tiny-model run")
    rec = s.shown.record
    stages = rec.stages
    assert set(stages) == {"scene_description", "critical_objects", "driving_intent", "trajectory"}
    for name, stage in stages.items():  # the tiny model's own answers, not the kinematic baseline's
        assert stage.output.strip() and stage.completion_tokens > 0 and stage.prompt_tokens > 50, name
        assert "Kinematic baseline" not in stage.output, name
    trajectory = stages["trajectory"]
    history = history_pairs(app.dataset.ego_motion(rec.sample_token))
    assert history_text(history) in trajectory.prompt
    for name in ("scene_description", "critical_objects", "driving_intent"):  # stage 2 quotes stage 1
        assert stages[name].output.strip() in trajectory.prompt, name
    # random weights: any status, but the one the parser gives the stored answer
    parsed = parse_speed_curvature(trajectory.output, history=history)
    assert (rec.status, rec.message) == (trajectory.status, trajectory.message) == (parsed.status, parsed.message)
    assert len(rec.pairs) == len(parsed.pairs) == len(rec.trajectory_xy)


def test_cancel_stops_a_run(page, app, chat):
    server = chat
    s = ready_to_run(app, session(app), FIRST, 6)
    server.delay_s = 30.0
    try:
        _load_backbone(page, s, "Any OpenAI-compatible server (vLLM, SGLang, Ollama)",
                       server=f"test-server ({chat.url})", served_model="slow")
        wait_until(lambda: app.backbones.current.key == "openai-compatible"
                   and app.backbones.current.options.get("model") == "slow", timeout_s=60, what="the API backbone")
        wait_until(lambda: s.state.inputs.backbone == app.backbones.current.label, what="the tab to plan with it")
        before = len(app.runs.history(s.view.frame.sample_token))
        page.get_by_role("button", name="Run", exact=True).click()
        wait_until(lambda: server.requests, timeout_s=30, what="a request at the server")
        assert s.job is not None
        page.get_by_role("button", name="Cancel").click()
        wait_until(lambda: s.job is None, timeout_s=30, what="the cancelled run to end")
        assert len(app.runs.history(s.view.frame.sample_token)) == before
        page.get_by_text("Run cancelled").first.wait_for(timeout=30_000)
    finally:
        server.delay_s = 0.0


def test_the_comparison_follows_to_the_next_keyframe(page, app):
    """The compare run's experiment is looked up on every keyframe the user moves to."""
    s = ready_to_run(app, session(app), THIRD, 5)
    s.pick_compare(None)
    open_tab(page, "Scene")
    here = s.view.frame.index_in_scene
    for _ in range(2):  # a run here and on the next keyframe, both with the current inputs
        page.get_by_role("button", name="Run", exact=True).click()
        wait_until(lambda: s.job is None and s.shown is not None
                   and s.shown.record.sample_token == s.view.frame.sample_token, timeout_s=60, what="the run")
        page.get_by_role("button", name="Next ▶").click()
        wait_until(lambda: s.view.frame.index_in_scene == here + 1 + _, what="the next keyframe")
    page.get_by_role("button", name="◀ Prev").click()
    page.get_by_role("button", name="◀ Prev").click()
    wait_until(lambda: s.view.frame.index_in_scene == here and s.shown is not None, what="back to the first")
    first = s.shown
    open_tab(page, "Runs")
    page.get_by_label("Compare with").click()
    page.get_by_role("option", name=s.runs_panel.label_of(first)).click()
    try:
        wait_until(lambda: s.compare is first, what="the comparison")
        open_tab(page, "Scene")
        page.get_by_role("button", name="Next ▶").click()
        wait_until(lambda: s.view.frame.index_in_scene == here + 1, what="the next keyframe")
        wait_until(lambda: s.compare is not None and s.compare is not first, what="the comparison to follow")
        assert s.compare.record.sample_token == s.view.frame.sample_token
        assert s.compare.record.experiment == first.record.experiment
    finally:
        s.pick_compare(None)


def test_an_invalid_prompt_turns_run_off_with_the_reason(page, app):
    s = session(app)
    s.prompt_panel.set_prompts(PromptSet.default())
    open_tab(page, "Prompts")
    open_folder(page, "Stage 2 · trajectory")
    box = page.locator("textarea.mantine-Textarea-input").filter(has_text="Final answer").first
    box.fill(box.input_value() + "\nAlso consider {speed_limit}.")
    box.blur()
    wait_until(lambda: s.run_button.disabled and "speed_limit" in (s.prompt_panel.problem or ""),
               what="Run to turn off")
    page.get_by_text("Run is off until the prompt is fixed").first.wait_for(timeout=30_000)
    assert page.get_by_role("button", name="Run", exact=True).is_disabled()
    assert s.planning.start(stage2_only=False) is None  # a hand-made click is refused too
    open_folder(page, "Prompt-set file")
    page.get_by_role("button", name="Reset to default").click()
    wait_until(lambda: not s.run_button.disabled and s.prompt_panel.problem is None, what="Run to turn on again")
    open_tab(page, "Scene")
