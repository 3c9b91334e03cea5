"""The prompt lab (issue 17, items 1 and 2): a wide editor with clickable placeholders, the diff against
a saved set, the exact prompts the shown run sent, and named variants that label the runs."""
from __future__ import annotations

import json
import re
import time
from pathlib import Path

import pytest

from inspector.panels.prompt_editor import edit_end, insert_placeholder, sent_html, sent_text
from inspector.run_store import Run
from inspector.variants import (
    Variant,
    VariantBook,
    VariantError,
    describe,
    describe_prompts,
    variant_file_name,
)
from openemma.evaluation.records import Experiment, RunRecord
from openemma.prompts import PromptSet

from .browser import SHOTS, serve_inspector, session, text_input, wait_until

EDITOR = ".mantine-ScrollArea-content:has(.oe-lab-editor) textarea"


# --- names and files, without a browser -------------------------------------------------------------
def test_default_names_say_what_changed():
    base = PromptSet.default()
    two_lines = base.replace(trajectory=base.prompts["trajectory"] + "\nBe brief.\nNo lists.")
    assert describe_prompts(two_lines, base) == "stage 2 edited +2 lines"
    one_swapped = base.replace(system="You drive a car.")
    assert describe_prompts(one_swapped, base) == "system edited +1 −2 lines"
    assert describe_prompts(base, base) == "default prompts"
    exp = Experiment.of("kinematic", "zero-shot", two_lines.hash, {"detections": "gt", "carry_intent": True})
    assert describe(exp, two_lines) == "stage 2 edited +2 lines · zero-shot · detections gt · intent carried · kinematic"
    assert describe(exp, None).startswith(f"prompts {two_lines.hash[:6]} · zero-shot")


@pytest.mark.parametrize("name, file_name", [("../../evil", "evil.json"), ("/etc/passwd", "etc_passwd.json"),
                                             ("short answers", "short answers.json"),
                                             ("stage 2 edited +2 lines", "stage 2 edited _2 lines.json")])
def test_variant_files_have_plain_names(name, file_name, tmp_path):
    assert variant_file_name(name) == file_name
    assert VariantBook(tmp_path).path_of(name).parent == tmp_path


@pytest.mark.parametrize("name", ["", "   ", "...", "·", "a\x00b", "x" * 81])
def test_unusable_variant_names_are_refused(name):
    with pytest.raises(VariantError):
        variant_file_name(name)


def test_variant_files_round_trip_and_bad_ones_are_refused(tmp_path):
    book = VariantBook(tmp_path)
    edited = PromptSet.default().replace(trajectory="Plan {n_future} pairs. {history}")
    variant = Variant("terse", edited, "kinematic", "openemma", {"n_images": 3}, "kinematic", {"max_new_tokens": 64})
    book.save(variant)
    again = VariantBook(tmp_path)
    loaded = again.load(again.saved()["terse"])
    assert loaded.experiment == variant.experiment and loaded.backbone_options == {"max_new_tokens": 64}
    assert again.name_of(variant.experiment) == "terse"
    data = json.loads(variant.dumps())
    for broken in ({**data, "settings": {"no_such_switch": 1}}, {**data, "method": "magic"},
                   {**data, "prompts": {**data["prompts"], "system": "{secret.__class__}"}}, [1, 2]):
        (tmp_path / "broken.json").write_text(json.dumps(broken))
        with pytest.raises(VariantError):
            book.load(tmp_path / "broken.json")
    assert list(book.saved()) == ["terse"]  # a broken file is not offered


def test_run_labels_carry_the_variant_time_and_l2():
    rec = RunRecord("tok", "scene-0001", "kinematic", "openemma", "c3a4f0aa", l2={"avg": 2.153},
                    created_unix=time.mktime((2026, 1, 2, 9, 5, 0, 0, 0, -1)))
    run = Run(7, rec, "inspector")
    assert run.label_as("stage 2 edited +2 lines") == "#7 stage 2 edited +2 lines · 09:05 · L2 2.15 m"
    from_file = Run(8, RunRecord("tok", "scene-0001", "gpt-4o", "openemma", "c3a4f0aa", status="none"), "x.jsonl")
    assert from_file.label == "#8 gpt-4o · openemma · c3a4f0 · none"


def test_a_placeholder_goes_where_the_last_edit_ended_or_at_the_end():
    assert edit_end("Plan the path.", "Plan the safe path.") == len("Plan the safe ")  # typed in the middle
    assert edit_end("Plan the safe path.", "Plan the path.") == len("Plan the ")  # deleted there
    assert edit_end("", "Plan.") == 5 and edit_end("aaa", "aaaa") == 4  # an ambiguous edit: at its end
    assert insert_placeholder("Speed is now. Go.", len("Speed is"), "{speed}") == ("Speed is {speed} now. Go.",
                                                                                 len("Speed is {speed}"))
    assert insert_placeholder("Speed:", None, "{speed}") == ("Speed: {speed}", len("Speed: {speed}"))
    assert insert_placeholder("", 7, "{speed}") == ("{speed}", 7)
    assert insert_placeholder("at (x)", len("at ("), "{a}")[0] == "at ({a} x)"  # no space after a bracket


def test_the_sent_text_marks_where_images_went_and_escapes_what_the_run_holds():
    stage = {"prompt": "History: [[5.00, 0.0000]] <b>now</b>", "output": "", "seconds": 0.0, "system": "Drive."}
    rec = RunRecord.from_json({"sample_token": "tok", "scene_name": "s", "backbone": "qwen", "method": "openemma",
                               "prompt_hash": "abc", "n_images": 3, "stages": {"trajectory": stage}})
    html_text = sent_html(rec, "#1 v")
    assert ">IMAGE</b> 3 images sent with this text: the front camera at the 2 keyframes before this one" in html_text
    assert "&lt;b&gt;now&lt;/b&gt;" in html_text and "<b>now</b>" not in html_text
    assert sent_text(rec, "#1 v") == ("#1 v\n\n===== System (sent with every request) =====\nDrive.\n\n"
                                      "===== Stage 2 · trajectory =====\n[3 images sent with this text: the front "
                                      "camera at the 2 keyframes before this one, then at this one]\n"
                                      "History: [[5.00, 0.0000]] <b>now</b>\n")


# --- in the browser -----------------------------------------------------------------------------------
pytest.importorskip("playwright")


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("lab-cache")


@pytest.fixture(scope="module")
def app(demo_root, cache):
    yield from serve_inspector(dataroot=demo_root, cache_dir=cache)


@pytest.fixture(scope="module")
def page(app, browser):  # noqa: F811  (the fixture imported above)
    page = browser.new_page(viewport={"width": 1700, "height": 1000})
    page.goto(f"http://127.0.0.1:{app.server.get_port()}")
    page.get_by_role("button", name="Run", exact=True).wait_for(timeout=60_000)
    wait_until(lambda: app.sessions and next(iter(app.sessions.values())).view is not None, what="a keyframe")
    return page


def open_lab(page, tab: str) -> None:
    page.get_by_role("tab", name="Prompts").click()
    opener = page.get_by_role("button", name="Open the prompt lab")
    if opener.is_enabled():
        opener.click()
    page.get_by_role("tab", name=tab, exact=True).click()


def pick(page, label: str, option: str) -> None:
    page.get_by_label(label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def run_here(page, s) -> Run:
    before = s.shown
    page.get_by_role("button", name="Run", exact=True).click()
    wait_until(lambda: s.job is None and s.shown is not None and s.shown is not before, timeout_s=60, what="the run")
    return s.shown


def test_the_lab_is_a_wide_editor_with_clickable_placeholders(page, app):
    s = session(app)
    s.prompt_panel.set_prompts(PromptSet.default())  # the placeholder goes at the end of the default stage 2
    open_lab(page, "Edit")
    pick(page, "Prompt", "Stage 2 · trajectory")
    editor = page.locator(EDITOR).first
    wait_until(lambda: "Final answer" in editor.input_value(), what="the stage-2 text in the lab")
    box = editor.bounding_box()
    assert box["width"] > 900 and box["height"] > 400  # the Prompts tab's editor is about 250 x 100 px
    page.get_by_role("button", name="{previous_intent}", exact=True).click()
    wait_until(lambda: s.prompt_panel.prompts.prompts["trajectory"].endswith(" {previous_intent}"),
               what="the placeholder at the end of stage 2")
    assert s.prompt_panel.editors["trajectory"].value.endswith("{previous_intent}")  # the Prompts tab follows
    wait_until(lambda: editor.input_value().endswith(" {previous_intent}"), what="the placeholder in the lab's box")
    editor.press("Control+Home")
    editor.press_sequentially("Now ")  # typed at the start: the next placeholder goes there
    wait_until(lambda: s.prompt_panel.prompts.prompts["trajectory"].startswith("Now "), what="the typing")
    page.get_by_role("button", name="{previous_intent}", exact=True).click()
    wait_until(lambda: s.prompt_panel.prompts.prompts["trajectory"].startswith("Now {previous_intent} "),
               what="the placeholder where the user typed")
    editor.fill(editor.input_value() + "\nMention {speed_limit}.")
    editor.blur()
    page.get_by_text("unknown placeholder {speed_limit}").first.wait_for(timeout=30_000)
    assert s.run_button.disabled
    page.screenshot(path=str(SHOTS / "prompt_lab_edit.png"))
    s.prompt_panel.set_prompts(PromptSet.default())
    wait_until(lambda: "speed_limit" not in editor.input_value() and not s.run_button.disabled, what="the reset")


def test_the_diff_against_the_default_and_a_saved_set(page, app, cache):
    s = session(app)
    default = PromptSet.default()
    edited = default.replace(trajectory=default.prompts["trajectory"] + "\nKeep <b>it</b> short.")
    s.prompt_panel.set_prompts(edited)
    open_lab(page, "Diff")
    added = page.get_by_text("+Keep <b>it</b> short.", exact=True)
    added.wait_for(timeout=30_000)  # escaped: the tag is shown, not applied
    assert "46, 160, 67" in added.evaluate("e => getComputedStyle(e).backgroundColor")  # green
    page.get_by_text("--- default set · Stage 2 · trajectory").wait_for()
    default.replace(system="You drive a car.").save(cache / "prompts" / "night.yaml")
    page.get_by_role("button", name="Rescan saved sets").click()
    pick(page, "Against", "saved set night.yaml")
    page.get_by_text("-You drive a car.", exact=True).wait_for(timeout=30_000)
    assert page.get_by_text("+Keep <b>it</b> short.", exact=True).is_visible()
    page.screenshot(path=str(SHOTS / "prompt_lab_diff.png"))
    pick(page, "Against", "default set")
    s.prompt_panel.set_prompts(default)
    page.get_by_text("The prompts on screen are the same as the default set.").wait_for(timeout=30_000)


def test_the_sent_tab_shows_the_exact_prompts_of_the_shown_run(page, app):
    s = session(app)
    run = run_here(page, s)
    open_lab(page, "Sent")
    stage2 = run.record.stages["trajectory"].prompt
    assert "{history}" not in stage2
    history_line = next(line for line in stage2.splitlines() if "oldest first" in line)
    page.get_by_text(history_line, exact=False).first.wait_for(timeout=30_000)
    page.get_by_text("System (sent with every request)").wait_for()
    for title in ("Stage 1 · scene description", "Stage 1 · critical objects", "Stage 1 · driving intent",
                  "Stage 2 · trajectory"):
        assert page.get_by_text(title, exact=True).count() >= 1
    assert page.get_by_text("NO IMAGE", exact=True).count() == 4  # each request marked: kinematic reads no image
    with page.expect_download() as download:
        page.get_by_role("button", name="Download as text").click()
    text = Path(download.value.path()).read_text(encoding="utf-8")
    assert text == sent_text(run.record, s.prompt_lab.run_label(run)) and stage2 in text
    page.screenshot(path=str(SHOTS / "prompt_lab_sent.png"))

    hostile = RunRecord.from_json({**run.record.to_json(), "prompt_hash": "feedfacefeed", "stages": {
        "trajectory": {"prompt": "<img id=hostile src=x onerror=alert(1)> plan", "output": "", "seconds": 0.0,
                       "system": "<script>alert(2)</script>"}}})
    planted = app.runs.add(hostile, persist=False)
    s.redraw()
    page.get_by_role("tab", name="Runs").click()
    pick(page, "Show run", s.runs_panel.label_of(planted))
    open_lab(page, "Sent")
    page.get_by_text("<img id=hostile src=x onerror=alert(1)> plan", exact=True).wait_for(timeout=30_000)
    assert page.locator("#hostile").count() == 0
    pick_back = s.runs_panel.label_of(run)
    page.get_by_role("tab", name="Runs").click()
    pick(page, "Show run", pick_back)


def test_runs_are_labelled_by_variant_and_variants_save_rename_and_reload(page, app, cache):
    s = session(app)
    default = PromptSet.default()
    edited = default.replace(trajectory=default.prompts["trajectory"] + "\nKeep the answer short.")
    s.prompt_panel.set_prompts(edited)
    run = run_here(page, s)
    pattern = r"#\d+ stage 2 edited \+1 line · kinematic · \d\d:\d\d · L2 \d+\.\d\d m"
    # the Runs list names the new run once the redraw after it has run (the run ends a moment before)
    wait_until(lambda: re.fullmatch(pattern, s.runs_panel.show.value), what="the run's label in the Runs list")
    open_lab(page, "Variants")
    name = text_input(page, "Variant name")
    wait_until(lambda: name.input_value() == "stage 2 edited +1 line · kinematic", what="the default name")
    name.fill("short answers")
    name.blur()
    wait_until(lambda: s.prompt_lab.name.value == "short answers", what="the typed name at the server")
    page.get_by_role("button", name="Name this variant").click()
    wait_until(lambda: s.runs_panel.show.value.startswith(f"#{run.run_id} short answers · "), what="the new label")
    page.get_by_role("button", name="Save variant").click()
    saved = cache / "variants" / "short answers.json"
    wait_until(saved.is_file, what="the saved variant")
    assert json.loads(saved.read_text())["prompt_hash"] == edited.hash
    page.get_by_role("button", name="Save variant").click()
    page.get_by_text("Replace short answers.json?").wait_for(timeout=30_000)
    page.get_by_role("button", name="Keep the saved one").click()

    name.fill("../../outside")
    name.blur()
    wait_until(lambda: s.prompt_lab.name.value == "../../outside", what="the typed name at the server")
    page.get_by_role("button", name="Save variant").click()
    wait_until((cache / "variants" / "outside.json").is_file, what="the plainly named file")
    assert not (cache.parent / "outside.json").exists() and not (cache / "outside.json").exists()
    name.fill("terse")
    name.blur()
    wait_until(lambda: s.prompt_lab.name.value == "terse", what="the typed name at the server")
    page.get_by_role("button", name="Name this variant").click()  # a rename: the saved file follows
    wait_until(lambda: (cache / "variants" / "terse.json").is_file()
               and not (cache / "variants" / "outside.json").exists(), what="the file to move")

    s.prompt_panel.set_prompts(default)
    wait_until(lambda: name.input_value() == "default prompts · kinematic", what="the default variant's name")
    pick(page, "Saved variants", "short answers")
    wait_until(lambda: s.prompt_lab.saved.value == "short answers", what="the picked variant at the server")
    page.get_by_role("button", name="Load variant").click()
    wait_until(lambda: s.prompt_panel.prompts.hash == edited.hash, what="the loaded prompts")
    wait_until(lambda: s.runs_panel.show.value.startswith(f"#{run.run_id} short answers · "),
               what="the variant's cached run under the loaded name")
    page.screenshot(path=str(SHOTS / "prompt_lab_variants.png"))
    page.get_by_role("button", name="Close the lab").filter(visible=True).click()
    wait_until(lambda: not s.prompt_lab.panel.visible, what="the lab to close")
    s.prompt_panel.set_prompts(default)
