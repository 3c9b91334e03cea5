"""The inspector against a hostile or clumsy page user: what a page may write, read, send and run.

Each test plays one attack of the security audit on the real app (Chromium where the page matters,
the session's own handlers where the attack is a hand-made websocket message, which reaches the
same handlers with any value it likes).
"""
from __future__ import annotations

import json
import time

import pytest

from inspector.offers import NotOffered
from inspector.panels.prompt_panel import prompt_file_name
from inspector.viser_compat import input_handles, set_value_silently
from openemma.evaluation.records import RunRecord

from .browser import serve_inspector, text_input, wait_until
from .viser_forge import forge_value

pytest.importorskip("playwright")

SCRIPT = ('<iframe srcdoc="<script>parent.window.__pwned = 1</script>"></iframe>'
          '<img src=x onerror="window.__pwned = 2"> ![tracker](http://127.0.0.1:9/pixel.png) **bold stays**')


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("security-cache")


@pytest.fixture(scope="module")
def app(demo_root, cache, chat, tmp_path_factory):
    yield from serve_inspector(dataroot=demo_root, cache_dir=cache, api_server=(f"local={chat.url}",),
                               results_dir=(tmp_path_factory.mktemp("runs"),))


def open_page(browser, app, url: str | None = None):
    before = set(app.sessions)
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    page.goto(url or f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
    new = wait_until(lambda: [s for k, s in app.sessions.items() if k not in before], what="the new session")
    wait_until(lambda: new[0].view is not None, what="the first keyframe")
    return page, new[0]


@pytest.fixture(scope="module")
def page_and_session(app, browser):
    page, session = open_page(browser, app)
    yield page, session
    page.close()


def recorded_notifications(session) -> list[tuple[str, str, bool]]:
    """The messages the tab shows from now on (title, body, error), as they reach its Messages folder: every
    panel and controller notifies through it."""
    seen = []
    original = session.messages.add

    def add(title, body, error):
        seen.append((title, body, error))
        original(title, body, error)

    session.messages.add = add
    return seen


# --- 1. saving prompts writes only inside the prompts folder --------------------------------------
@pytest.mark.parametrize("name", ["../../evil.yaml", "/tmp/evil.yaml", "~/.bashrc", "a/b.yaml", ".bashrc",
                                  "/proc/self/comm", "..", "", "x" * 200, "evil\n.yaml"])
def test_prompt_file_names_are_plain_names(name):
    with pytest.raises(ValueError, match="plain file name"):
        prompt_file_name(name)


def test_prompt_file_names_get_the_yaml_suffix():
    assert prompt_file_name("my set") == "my set.yaml"
    assert prompt_file_name(" night-v2.yml ") == "night-v2.yml"


def test_save_writes_in_the_prompts_folder_and_asks_before_replacing(page_and_session, cache, tmp_path):
    page, s = page_and_session
    notes = recorded_notifications(s)
    page.get_by_role("tab", name="Prompts").click()
    page.get_by_text("Prompt-set file").click()
    field = text_input(page, "File name")
    outside = tmp_path / "evil.yaml"
    field.fill(str(outside))
    field.blur()
    wait_until(lambda: s.prompt_panel.file_name.value == str(outside), what="the typed name at the server")
    page.get_by_role("button", name="Save", exact=True).click()
    wait_until(lambda: any(t == "Could not save prompts" for t, _, _ in notes), what="the refusal")
    assert not outside.exists() and not (cache / "prompts").exists()

    field.fill("lab set")
    field.blur()
    wait_until(lambda: s.prompt_panel.file_name.value == "lab set", what="the typed name at the server")
    page.get_by_role("button", name="Save", exact=True).click()
    saved = cache / "prompts" / "lab set.yaml"
    wait_until(saved.is_file, what="the saved set")
    first = saved.read_text()
    s.prompt_panel.set_prompts(s.prompt_panel.prompts.replace(system="A different system prompt."))
    page.get_by_role("button", name="Save", exact=True).click()
    page.get_by_text("Replace lab set.yaml?").wait_for(timeout=30_000)
    page.get_by_role("button", name="Keep the saved one").click()
    time.sleep(1.0)
    assert saved.read_text() == first  # kept: nothing replaced
    page.get_by_role("button", name="Save", exact=True).click()
    page.get_by_role("button", name="Replace it").click()
    wait_until(lambda: "A different system prompt." in saved.read_text(), what="the confirmed replacement")
    assert sorted(p.name for p in (cache / "prompts").iterdir()) == ["lab set.yaml"]
    s.prompt_panel.set_prompts(type(s.prompt_panel.prompts).default())


# --- 2. a page cannot send a server's environment to a URL of its choice --------------------------
def test_the_model_tab_offers_servers_not_urls_or_variables(page_and_session, app, chat, monkeypatch):
    page, s = page_and_session
    page.get_by_role("tab", name="Model").click()
    for label in ("Base URL", "API key env var", "Model (hub id or dir)"):
        assert page.get_by_text(label, exact=True).count() == 0
    panel = s.backbone_panel
    panel.choice.value = "Any OpenAI-compatible server (vLLM, SGLang, Ollama)"
    for forged in ("http://127.0.0.1:9/v1", "attacker (http://127.0.0.1:9/v1)", "HOME"):
        panel.server.value = forged  # what a hand-made websocket message can set: set back at once
        assert panel.server.value != forged
        set_value_silently(panel.server, forged)  # as viser holds it before that check runs: Load refuses it too
        panel.served_model.value = "m"
        with pytest.raises(NotOffered):
            panel.options()
    # the offered server gets no key: the server's OPENAI_API_KEY is not sent to it
    monkeypatch.setenv("OPENAI_API_KEY", "sk-must-not-leave")
    panel.server.value = f"local ({chat.url})"
    loaded = app.backbones.load("openai-compatible", by=s.client.client_id, **panel.options())
    n = len(chat.requests)
    s.planning.start(stage2_only=False)
    wait_until(lambda: s.job is None, timeout_s=60, what="the run")
    sent = chat.requests[n:]
    assert sent and all("sk-must-not-leave" not in json.dumps(r["headers"]) for r in sent)
    assert "sk-must-not-leave" not in json.dumps(s.shown.record.to_json())
    assert loaded is app.backbones.current
    app.backbones.load("kinematic", by=s.client.client_id)


# --- 3. model text is shown as text; uploads stay in the tab that uploaded them ------------------
def test_script_in_a_model_answer_never_runs_and_an_upload_stays_in_its_tab(page_and_session, app, browser):
    page, s = page_and_session
    token = s.view.frame.sample_token
    forged = {"sample_token": token, "scene_name": s.view.frame.scene_name, "backbone": "kinematic",
              "method": "openemma", "prompt_hash": s.prompt_panel.prompts.hash, "settings": {},
              "status": "complete", "pairs": [], "trajectory_xy": [], "intent": SCRIPT,
              "stages": {"driving_intent": {"prompt": "", "output": SCRIPT, "seconds": 0.1}}}
    other_page, other = open_page(browser, app)
    try:
        s.open_results_upload("forged.jsonl", (json.dumps(forged) + "\n").encode())
        run = next(r for r in s.history(token) if r.source == "forged.jsonl")
        s.jump_to_run(run)
        wait_until(lambda: s.shown is run, what="the uploaded run on screen")
        page.get_by_text("bold stays").first.wait_for(timeout=30_000)
        time.sleep(2.0)  # time for any script to run
        assert page.evaluate("window.__pwned") is None
        assert page.locator("iframe[srcdoc]").count() == 0 and page.locator("img[src='x']").count() == 0
        assert page.locator("img[src*='pixel.png']").count() == 0
        page.get_by_text("<iframe srcdoc=").first.wait_for(timeout=30_000)  # shown as the text it is
        # the other tab neither lists the upload nor takes it for its cached run
        assert all(r.source != "forged.jsonl" for r in other.history(token))
        shared = app.runs.lookup(RunRecord.from_json(forged).key)  # a run this tab made itself may be there
        assert shared is None or shared.source != "forged.jsonl"
        other.request_keyframe(s.view.frame.scene_name, s.view.frame.index_in_scene)
        wait_until(lambda: other.view.frame.sample_token == token, what="the other tab on the same keyframe")
        assert other.shown is None or other.shown.source != "forged.jsonl"
        assert other_page.evaluate("window.__pwned") is None
    finally:
        other_page.close()


# --- 5. scrubbing with detections on keeps at most one detection job per session ------------------
def test_scrubbing_queues_at_most_one_detection_job(page_and_session, app):
    _, s = page_and_session
    assert app.detector.available and s.settings.detections
    scene = s.view.frame.scene_name
    tokens = app.dataset.sample_tokens(scene)
    pool, waiting, queued = app.detection_pool, [0], []

    class CountingPool:  # the shared pool, counting the jobs submitted and not yet started
        def submit(self, work):
            waiting[0] += 1

            def started():
                waiting[0] -= 1
                return work()
            return pool.submit(started)

    app.detection_pool = CountingPool()
    try:
        for i in range(60):
            s.show_keyframe(scene, i % len(tokens))
            queued.append(waiting[0])
    finally:
        app.detection_pool = pool
    assert max(queued) <= 1
    last = s.view
    wait_until(lambda: s.detected is not None and not s.detection.busy, timeout_s=120, what="the last boxes")
    assert s.view is last and s.detection.wanted is None
    assert app.detector.get(last.frame) is s.detected  # the boxes shown are the last keyframe's


# --- 6. typed paths reveal nothing about the server's disk ----------------------------------------
def test_opening_results_by_path_is_refused_the_same_way_for_any_path(page_and_session, tmp_path):
    _, s = page_and_session
    notes = recorded_notifications(s)
    real = tmp_path / "results.jsonl"
    real.write_text("{}\n")
    for path in ("/etc/shadow", "/no/such/file", str(real), str(tmp_path), "../../etc/passwd"):
        s.open_results_path(path)
    bodies = [b.replace(p, "PATH") for (_, b, _), p in zip(notes, ("/etc/shadow", "/no/such/file", str(real),
                                                                  str(tmp_path), "../../etc/passwd"))]
    assert len(bodies) == 5 and len(set(bodies)) == 1, bodies
    assert "0 samples" not in bodies[0]


def test_model_folders_are_refused_the_same_way_whether_or_not_they_exist(app, tmp_path):
    (tmp_path / "config.json").write_text("{}")
    messages = set()
    for label in (str(tmp_path), "/etc", "/no/such/dir"):
        with pytest.raises(NotOffered) as info:
            app.offers.model(label)
        messages.add(str(info.value).replace(label, "X"))
    assert len(messages) == 1


# --- 11. a backbone loaded in one tab is announced in the others, never used unseen --------------
def test_a_load_in_one_tab_is_announced_in_another_and_never_used_unseen(page_and_session, app, browser):
    from inspector.backbone_manager import BackboneChanged
    page, s = page_and_session
    other_page, other = open_page(browser, app)
    try:
        seen_by_other = app.backbones.current
        notes = recorded_notifications(other)
        app.backbones.load("kinematic", by=s.client.client_id)
        wait_until(lambda: any(t == "Backbone changed" for t, _, _ in notes), what="the announcement")
        other_page.get_by_role("tab", name="Model").click()
        other_page.get_by_text("loaded from another browser tab").first.wait_for(timeout=30_000)
        before = len(app.runs.history(other.view.frame.sample_token))
        with pytest.raises(BackboneChanged, match="Press Run again"):
            other.planning.plan(other.view, other.prompt_panel.prompts, "openemma", other.run_settings(),
                                expected=seen_by_other)
        assert len(app.runs.history(other.view.frame.sample_token)) == before  # nothing ran, nothing stored
    finally:
        other_page.close()


# --- #23 items 9 and 14: forged widget values are refused in the page; the tab keeps working ---------
def forge(session, handle, value) -> None:
    forge_value(session.client, handle, value)


def test_a_forged_choice_in_any_dropdown_is_refused_and_the_tab_keeps_working(page_and_session, app):
    import viser
    page, s = page_and_session
    notes = recorded_notifications(s)
    dropdowns = [h for h in input_handles(s.client.gui) if isinstance(h, viser.GuiDropdownHandle)]
    assert len(dropdowns) >= 10  # backbone, method, scene, detections, layers, runs, layouts, ...
    for handle in dropdowns:
        forge(s, handle, "forged")
        wait_until(lambda: handle.value in handle.options, what=f"{handle.label} set back")
    wait_until(lambda: sum(t == "Value not used" for t, _, _ in notes) >= len(dropdowns), what="every refusal")
    page.get_by_text("was not used").first.wait_for(timeout=30_000)  # said in the page
    # the same from code in this process (a test's shortcut for a forged message)
    for handle in (s.backbone_panel.choice, s.prompt_panel.method, s.timeline.scene, s.inputs.detections):
        handle.value = "forged"
        assert handle.value != "forged"
    assert s.prompt_panel.method_name in ("openemma", "zero-shot", "lightemma")
    # the tab still answers: another keyframe, then a run with its inputs
    scene = s.timeline.scene_name
    s.timeline.set_position(scene, 3)
    wait_until(lambda: s.view.frame.index_in_scene == 3, what="keyframe 3")
    s.planning.start(stage2_only=False)
    wait_until(lambda: s.job is None and s.shown is not None and s.shown.record.sample_token ==
               s.view.frame.sample_token, timeout_s=60, what="the run")


def test_forged_numbers_are_refused_and_never_reach_a_run(page_and_session, app):
    page, s = page_and_session
    notes = recorded_notifications(s)
    for handle, forged in ((s.inputs.n_samples, 3000), (s.inputs.temperature, float("nan")),
                           (s.inputs.n_images, 99), (s.backbone_panel.fields["max_new_tokens"], 10 ** 9),
                           (s.backbone_panel.temperature, float("inf")), (s.timeline.slider, 9999),
                           (s.record_panel.fps, -5.0), (s.layers_panel.point_size, float("nan"))):
        before = handle.value
        forge(s, handle, forged)
        wait_until(lambda: handle.value == before, what=f"{handle.label} set back")
        wait_until(lambda: any(handle.label in b for t, b, _ in notes if t == "Value not used"),
                   what=f"the page told that {handle.label}'s value was not used")
    settings = s.run_settings()
    assert settings.n_samples <= 16 and settings.n_images <= 10
    size = app.runs.path.stat().st_size if app.runs.path.is_file() else 0
    s.planning.start(stage2_only=False)
    wait_until(lambda: s.job is None, timeout_s=60, what="the run")
    assert (app.runs.path.stat().st_size - size) < 200_000  # one ordinary line, not 3000 samples
    assert "n_samples" not in s.shown.record.experiment.settings


# --- #23 item 11: one tab never destroys another's saved work -------------------------------------
def test_a_note_of_another_tab_is_never_overwritten_unasked(page_and_session, app, browser):
    page, s = page_and_session
    other_page, other = open_page(browser, app)
    try:
        scene = s.timeline.scene_name
        for tab in (s, other):
            tab.timeline.set_position(scene, 6)
        wait_until(lambda: s.view.frame.index_in_scene == 6 and other.view.frame.index_in_scene == 6,
                   what="both tabs on keyframe 6")
        token = s.view.frame.sample_token
        wait_until(lambda: all(t.notes_panel.keyframe and t.notes_panel.keyframe[0] == token for t in (s, other)),
                   what="both Notes panels on keyframe 6")
        time.sleep(0.5)  # the panels have loaded the (empty) note they show
        other.notes_panel.text.value = "B's newer note"
        other.notes_panel.save()
        s.notes_panel.bookmark.value = True  # A's Note field is still the empty text it opened with
        wait_until(lambda: app.notes.get(token).bookmark, what="A's bookmark")
        assert app.notes.get(token).text == "B's newer note"
        s.notes_panel.text.value = "A's note"
        s.notes_panel.save()
        page.get_by_text("This note was changed in another tab").wait_for(timeout=30_000)
        assert app.notes.get(token).text == "B's newer note"  # nothing replaced before the user chose
        page.locator("pre", has_text="B's newer note").wait_for(timeout=10_000)  # both are shown
        page.locator("pre", has_text="A's note").wait_for(timeout=10_000)
        page.get_by_role("button", name="Keep both, one after the other").click()
        wait_until(lambda: app.notes.get(token).text == "B's newer note\n\nA's note", what="both kept")
        assert app.notes.get(token).bookmark and s.notes_panel.text.value == "B's newer note\n\nA's note"
    finally:
        other_page.close()


def test_a_layout_asks_before_replacing_and_a_rename_moves_only_this_tabs_file(page_and_session, app, browser,
                                                                             cache):
    from inspector.variants import Variant
    from openemma.prompts import PromptSet
    page, s = page_and_session
    scene = s.timeline.scene_name
    s.timeline.set_position(scene, 2)
    wait_until(lambda: s.view.frame.index_in_scene == 2, what="keyframe 2")
    s.save_layout("team view")
    saved = cache / "layouts" / "team view.json"
    wait_until(saved.is_file, what="the layout")
    first = saved.read_text()
    s.timeline.set_position(scene, 4)
    wait_until(lambda: s.view.frame.index_in_scene == 4, what="keyframe 4")
    s.save_layout("team view")  # as another tab saving the same name would
    page.get_by_text("Replace team view.json?").wait_for(timeout=30_000)
    page.get_by_role("button", name="Keep the saved one").click()
    time.sleep(1.0)
    assert saved.read_text() == first
    s.save_layout("team view")
    page.get_by_role("button", name="Replace it").click()
    wait_until(lambda: json.loads(saved.read_text())["index_in_scene"] == 4, what="the confirmed replacement")

    other_page, other = open_page(browser, app)
    try:
        theirs = other.prompt_lab.book.save(Variant("their variant", PromptSet.default().replace(
            system="B's system prompt."), "kinematic", "openemma", {}, "kinematic", {}))
        their_text = theirs.read_text()
        lab = s.prompt_lab
        lab.name.value = "my variant"
        lab.save_variant()
        mine = cache / "variants" / "my variant.json"
        wait_until(mine.is_file, what="A's variant")
        notes = recorded_notifications(s)
        lab.name.value = "their variant"
        lab.rename_variant()
        wait_until(lambda: any(t == "The saved variant did not move" for t, _, _ in notes), what="the refusal")
        assert theirs.read_text() == their_text and mine.is_file()
        lab.name.value = "my variant"  # named back: B's file is not A's to move
        lab.rename_variant()
        assert theirs.read_text() == their_text
        lab.name.value = "my variant renamed"
        lab.rename_variant()
        wait_until(lambda: (cache / "variants" / "my variant renamed.json").is_file() and not mine.exists(),
                   what="A's own file to move")
        assert theirs.read_text() == their_text
    finally:
        other_page.close()
