"""Issue 23, items 9, 10, 11 and 14 without a browser: forged numbers and choices are refused where they
enter (RunSettings, saved variants, any GUI input), names from a dataset or a page stay plain file names
inside their folder, and two tabs writing the same variant, note or layout never lose one's work."""
from __future__ import annotations

import contextlib
import io
import json
import math
import threading

import pytest
import viser

from inspector.guarded_inputs import guard_inputs
from inspector.saved_layouts import Layout, LayoutExists, LayoutFolder
from inspector.notes import NoteConflict, NoteStore
from inspector.panels.record_panel import RecordPanel
from inspector.variants import Variant, VariantBook, VariantError
from openemma.evaluation.records import Experiment
from openemma.paths import plain_file_name, write_text_new
from openemma.planner.settings import RunSettings
from openemma.prompts import PromptSet


# --- 9. every number of a run is checked on the server ---------------------------------------------
@pytest.mark.parametrize("field, value", [
    ("n_samples", 3000), ("n_samples", 0), ("n_samples", 2.5), ("n_samples", True), ("n_samples", "3"),
    ("n_images", 11), ("n_images", -1), ("sample_temperature", math.nan), ("sample_temperature", math.inf),
    ("sample_temperature", -0.1), ("sample_temperature", 2.5), ("sample_temperature", "0.7"), ("decoding_temperature", math.nan),
    ("sample_stage1", "yes"), ("carry_intent", 1), ("detections", "forged")])
def test_run_settings_refuse_what_no_widget_offers(field, value):
    with pytest.raises(ValueError, match=field):
        RunSettings(**{field: value})


def test_run_settings_take_their_bounds():
    assert RunSettings(n_images=10, n_samples=16, sample_temperature=2.0, decoding_temperature=0.0).identity() == {
        "n_images": 10, "n_samples": 16, "temperature": 2.0}
    assert RunSettings().identity() == {}


def test_results_written_before_the_sample_temperature_rename_name_the_same_settings():
    """Lines stored `temperature` for self-consistency before the field became `sample_temperature`: read
    back, they name the same settings and the same experiment as a run made today."""
    old_line = {"settings": {"n_samples": 3, "temperature": 0.5}}
    today = RunSettings(n_samples=3, sample_temperature=0.5)
    assert RunSettings.from_identity(old_line["settings"]) == today
    assert today.identity() == old_line["settings"]
    assert Experiment.of("kinematic", "openemma", "abc", old_line["settings"]) == \
        Experiment.of("kinematic", "openemma", "abc", today.identity())
    with pytest.raises(ValueError, match="unknown run setting"):
        RunSettings.from_identity({"warp_speed": 9})


def variant_text(**changes) -> str:
    data = json.loads(Variant("v", PromptSet.default(), "kinematic", "openemma", {}, "kinematic", {}).dumps())
    for key, value in changes.items():
        data[key] = value
    return json.dumps(data)  # NaN as JSON writes it (Python reads it back)


@pytest.mark.parametrize("changes, field", [
    ({"settings": {"n_samples": 3000}}, "n_samples"), ({"settings": {"temperature": math.nan}}, "temperature"),
    ({"settings": {"n_images": 99}}, "n_images"), ({"backbone_options": {"max_new_tokens": 10 ** 9}}, "max_new_tokens"),
    ({"backbone_options": {"max_new_tokens": 8.5}}, "max_new_tokens"),
    ({"backbone_options": {"dtype": {"nested": 1}}}, "backbone options"),
    ({"backbone_options": {"model": "x" * 10_000}}, "backbone options")])
def test_a_saved_variant_with_forged_values_is_refused_naming_the_file(changes, field):
    with pytest.raises(VariantError, match=f"shared.json.*{field}"):
        Variant.loads(variant_text(**changes), "shared.json")


# --- 10. names from a dataset or a page are plain file names inside their folder -----------------
@pytest.mark.parametrize("name", ["../../../../../tmp/x/scene-escape", "/etc/passwd", "..", ".hidden", "a\\b",
                                  "scene\n-1", "x" * 300, "~/.ssh/id", "CON:", ""])
def test_a_recording_of_any_scene_name_is_a_new_file_in_the_recordings_folder(name, tmp_path):
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        panel = RecordPanel(server.gui, lambda kind: None, tmp_path / "recordings")
        for suffix in (".mp4", ".png", "-3d.mp4", ".viser"):
            path = panel.path(name, suffix)
            assert path.parent == tmp_path / "recordings" and path.name.endswith(suffix)
            assert not path.name.startswith(".") and "/" not in path.name and len(path.name) <= 100
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()


def test_plain_file_names_keep_or_add_the_suffix_and_strict_ones_refuse():
    assert plain_file_name("../../../../../tmp/x/scene-escape-1.mp4", (".mp4",)) == "tmp_x_scene-escape-1.mp4"
    assert plain_file_name("night.YML", (".yaml", ".yml")) == "night.YML"
    assert plain_file_name("night", (".yaml", ".yml")) == "night.yaml"
    for bad in ("../x", "a/b", ".x", ""):
        with pytest.raises(ValueError, match="plain file name"):
            plain_file_name(bad, (".json",), strict=True)
    with pytest.raises(ValueError, match="letter or digit"):
        plain_file_name("../..", (".json",))


# --- 14. a forged choice or number never reaches a handler; a failing handler never stops the tab --
@pytest.fixture
def gui():
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield server.gui
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


def test_forged_choices_and_numbers_are_set_back_and_said(gui):
    early = gui.add_dropdown("Early", ["a", "b"], initial_value="a")  # made before the guard
    said = []
    guard_inputs(gui, lambda title, body, error: said.append((title, body, error)))
    table = {"a": 1, "b": 2}
    acted = []
    early.on_update(lambda _: acted.append(table[early.value]))
    samples = gui.add_number("Self-consistency samples", 1, min=1, max=16, step=1)
    samples.on_update(lambda _: acted.append(samples.value))
    temperature = gui.add_number("Sampling temperature", 0.7, min=0.05, max=2.0, step=0.05)
    keyframe = gui.add_slider("Keyframe", 0, 39, 1, 0)
    early.value = "b"
    assert acted == [2]
    for handle, forged, back in ((early, "forged", "b"), (samples, 3000, 1), (temperature, math.nan, 0.7),
                                 (temperature, math.inf, 0.7), (keyframe, 9999, 0), (keyframe, -1, 0)):
        handle.value = forged
        assert handle.value == back
        title, body, error = said[-1]
        assert error and handle.label in body and "not used" in body
    assert acted == [2]  # no handler saw a forged value
    samples.value = 4
    assert acted == [2, 4]


def test_a_handler_that_raises_becomes_a_message_and_the_control_keeps_answering(gui):
    said = []
    guard_inputs(gui, lambda title, body, error: said.append((title, body, error)))
    pick = gui.add_dropdown("Method", ["openemma", "zero-shot"], initial_value="openemma")
    calls = []

    def handler(_):
        calls.append(pick.value)
        if pick.value == "zero-shot":
            raise KeyError("zero-shot")

    pick.on_update(handler)
    pick.value = "zero-shot"
    assert said[-1][0] == "Could not do that" and said[-1][2] and "Method" in said[-1][1]
    pick.value = "openemma"
    assert calls == ["zero-shot", "openemma"]


# --- 11. two tabs never destroy each other's saved work ----------------------------------------------
def variant(name: str, system: str = "") -> Variant:
    prompts = PromptSet.default().replace(system=system) if system else PromptSet.default()
    return Variant(name, prompts, "kinematic", "openemma", {}, "kinematic", {})


def test_a_rename_moves_only_this_tabs_file_and_never_replaces_one(tmp_path):
    tab_a, tab_b = VariantBook(tmp_path), VariantBook(tmp_path)
    theirs = tab_b.save(variant("taken", "B's prompts."))
    shared = tab_b.save(variant("default prompts · kinematic", "B's too."))
    before = {p.name: p.read_text() for p in tmp_path.iterdir()}
    # A's inputs carry the name B saved a file under: renaming them moves nothing of B's
    assert tab_a.move_saved("default prompts · kinematic", variant("renamed")) is None
    mine = tab_a.save(variant("mine", "A's prompts."))
    with pytest.raises(VariantError, match="taken.json is saved already"):
        tab_a.move_saved("mine", variant("taken", "A's prompts."))
    assert theirs.read_text() == before["taken.json"] and shared.read_text() == before[shared.name]
    assert mine.is_file()
    moved = tab_a.move_saved("mine", variant("better", "A's prompts."))
    assert moved == tmp_path / "better.json" and not mine.exists()
    assert VariantBook.read(moved).name == "better"
    # a file this tab saved but another tab replaced since is no longer this tab's to move
    again = tab_a.save(variant("again", "A's prompts."))
    tab_b.save(variant("again", "B replaced it."))
    assert tab_a.move_saved("again", variant("elsewhere")) is None
    assert "B replaced it." in again.read_text() and not (tmp_path / "elsewhere.json").exists()


def test_a_note_is_saved_only_over_the_text_it_was_edited_from(tmp_path):
    path = tmp_path / "notes-x.jsonl"
    store = NoteStore(path)  # one store per server, shared by its tabs
    shown_in_a = ""  # tab A opened the keyframe before B wrote
    store.save_text("tok", "scene-1", 3, "B's newer note", edited_from="")
    store.set_bookmark("tok", "scene-1", 3, True)  # A toggles its bookmark with a stale Note field
    assert store.get("tok").text == "B's newer note" and store.get("tok").bookmark
    with pytest.raises(NoteConflict) as conflict:
        store.save_text("tok", "scene-1", 3, "A's note", edited_from=shown_in_a)
    assert conflict.value.stored.text == "B's newer note"
    assert NoteStore(path).get("tok").text == "B's newer note"  # nothing lost on disk either
    store.save_text("tok", "scene-1", 3, "B's newer note\n\nA's note", edited_from="B's newer note")
    again = NoteStore(path).get("tok")
    assert again.text == "B's newer note\n\nA's note" and again.bookmark


def test_a_layout_is_replaced_only_when_asked(tmp_path):
    folder = LayoutFolder(tmp_path)
    first = Layout("scene-1", 2, {"position": [0, 0, 1], "look_at": [1, 0, 0], "up": [0, 0, 1]}, {})
    path = folder.save("review", first)
    with pytest.raises(LayoutExists):
        folder.save("review", Layout("scene-2", 5, first.camera, {}))
    assert folder.load("review").scene_name == "scene-1"
    folder.save("review", Layout("scene-2", 5, first.camera, {}), replace=True)
    assert folder.load("review").scene_name == "scene-2" and path.is_file()


def test_of_two_writers_of_a_new_file_exactly_one_wins(tmp_path):
    target, results = tmp_path / "same.json", []
    barrier = threading.Barrier(8)

    def write(i):
        barrier.wait()
        try:
            write_text_new(target, f"writer {i}")
            results.append(i)
        except FileExistsError:
            pass

    threads = [threading.Thread(target=write, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(results) == 1 and target.read_text() == f"writer {results[0]}"
    assert [p.name for p in tmp_path.iterdir()] == ["same.json"]  # no temporary file left
