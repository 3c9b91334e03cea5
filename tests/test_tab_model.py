"""The tab's model without a browser: run identity, the shown and compared runs across keyframes, layouts,
results routing, scene-run reuse and the one `busy` rule, each in milliseconds."""
from __future__ import annotations

import threading
from dataclasses import dataclass, replace

import pytest

from inspector.run_store import OpenedResults, RunStore
from inspector.saved_layouts import Layout
from inspector.tab_model import PlanInputs, TabModel
from inspector.tab_types import LayerSettings
from openemma.evaluation.records import RunRecord
from openemma.planner.settings import RunSettings
from openemma.render.drawing import COMPARE_PALETTE

SCENES = {"scene-a": [f"a{i}" for i in range(4)], "scene-b": ["b0", "b1"]}


@dataclass(frozen=True)
class Keyframe:  # the fields of a Frame the model reads
    sample_token: str
    scene_name: str
    index_in_scene: int


@dataclass(frozen=True)
class View:  # a FrameView as the model sees it: its frame
    frame: Keyframe


def view(scene: str, index: int) -> View:
    return View(Keyframe(SCENES[scene][index], scene, index))


def add_results(name, records, store, imported, n_not_records=0):
    """The server's routing rule (InspectorApp.add_results) over this test's scenes."""
    known = {t for tokens in SCENES.values() for t in tokens}
    if n_not_records and not records:
        raise ValueError(f"{name}: no line is a run record")
    return OpenedResults(name, [store.add(r, source=name, persist=False) for r in records if r.sample_token in known],
                         [imported.add(r, source=name, persist=False) for r in records if r.sample_token not in known],
                         n_not_records)


@pytest.fixture
def model() -> TabModel:
    return TabModel(RunStore(), SCENES.__getitem__, add_results)


def record(token: str, backbone: str = "kinematic", l2_3s: float = 1.0, **fields) -> RunRecord:
    scene = next(s for s, tokens in SCENES.items() if token in tokens)
    return RunRecord(token, scene, backbone, "openemma", PlanInputs().prompts.hash, l2={"3s": l2_3s}, **fields)


def test_a_run_with_the_current_inputs_is_shown_and_other_inputs_show_their_own(model):
    here = model.runs.add(record("a1"), persist=False)
    other = model.runs.add(record("a1", backbone="gpt-4o"), persist=False)
    model.arrive(view("scene-a", 1))
    assert model.state.shown is here
    model.set_inputs(backbone="gpt-4o")
    assert model.state.shown is other
    model.set_inputs(settings=RunSettings(n_images=3))  # no run of that identity yet
    assert model.state.shown is None


def test_the_sample_temperature_is_part_of_the_identity_and_carried_runs_count(model):
    sampled = RunSettings(n_samples=3, sample_temperature=0.5)
    model.set_inputs(settings=sampled)
    assert model.experiment().settings == {"n_samples": 3, "temperature": 0.5}
    carried = model.runs.add(replace(record("a2"), settings={**sampled.identity(), "carry_intent": True}), persist=False)
    model.arrive(view("scene-a", 2))
    assert model.state.shown is carried  # planned while playing, with the previous keyframe's intent


def test_a_compared_variant_follows_from_keyframe_to_keyframe(model):
    mine = [model.runs.add(record(t), persist=False) for t in SCENES["scene-a"]]
    theirs = {t: model.runs.add(record(t, backbone="gpt-4o", l2_3s=2.0), persist=False) for t in ("a0", "a2")}
    model.arrive(view("scene-a", 0))
    model.compare_only(theirs["a0"])
    assert model.state.compared == (theirs["a0"],)
    model.arrive(view("scene-a", 1))
    assert model.state.compared == (None,) and model.state.shown is mine[1]  # the variant has no run there
    model.arrive(view("scene-a", 2))
    assert model.state.compared == (theirs["a2"],)
    assert model.scene_changes(model.state) == [[(0, 1.0, 2.0), (2, 1.0, 2.0)]]


def test_slots_keep_one_run_per_variant_and_refuse_beyond_the_palette(model):
    model.arrive(view("scene-a", 0))
    runs = [model.runs.add(record("a0", backbone=f"b{i}"), persist=False) for i in range(len(COMPARE_PALETTE) + 1)]
    assert all(model.add_compare(r) for r in runs[:-1])
    assert not model.add_compare(runs[-1]) and len(model.state.slots) == len(COMPARE_PALETTE)
    again = model.runs.add(record("a0", backbone="b1"), persist=False)
    assert model.add_compare(again) and model.state.compared[1] is again  # the variant's slot, not a new one
    model.remove_compare(0)
    assert [e.backbone for e, _ in model.state.slots][:2] == ["b1", "b2"]
    model.compare_only(None)
    assert model.state.slots == () and model.state.compared == ()


def test_compare_previous_takes_the_run_before_the_shown_one_and_then_stops(model):
    model.arrive(view("scene-a", 3))
    assert model.compare_previous() is False  # no run at all: nothing to compare, said by the view
    first = model.runs.add(record("a3", backbone="gpt-4o"), persist=False)
    shown = model.runs.add(record("a3"), persist=False)
    model.show_run(shown)
    assert model.compare_previous() is True and model.state.compared == (first,)
    assert model.compare_previous() is None and model.state.slots == ()


def test_a_jumped_to_run_is_shown_once_its_keyframe_arrives(model):
    old = model.runs.add(record("b1", backbone="gpt-4o"), persist=False)
    model.arrive(view("scene-a", 0))
    assert model.jump_to(old) == ("scene-b", 1) and not model.reached_target()
    model.arrive(view("scene-b", 1))
    assert model.state.shown is old and model.state.pending is None and model.reached_target()


def test_boxes_of_a_keyframe_left_meanwhile_are_dropped(model):
    first = view("scene-a", 0)
    model.arrive(first)
    model.arrive(view("scene-a", 1))
    assert not model.set_detected(first, "boxes") and model.state.detected is None


def test_a_layout_restores_layers_variants_and_keyframe_and_names_what_is_missing(model):
    shown = model.runs.add(record("a2"), persist=False)
    compared = model.runs.add(record("a2", backbone="gpt-4o"), persist=False)
    model.arrive(view("scene-a", 2))
    model.compare_only(compared)
    model.set_layers(replace(LayerSettings(), lidar=False, box_range_m=30.0))
    camera = {"position": [1.0, 2.0, 3.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 0.0, 1.0]}
    saved = model.layout(camera)
    assert (saved.scene_name, saved.index_in_scene, saved.camera) == ("scene-a", 2, camera)

    fresh = TabModel(model.runs, SCENES.__getitem__, add_results)
    assert fresh.restore(saved) == []
    fresh.arrive(view(*fresh.state.target))
    assert fresh.state.layers == model.state.layers and not fresh.state.layers.lidar
    assert fresh.state.shown is shown and fresh.state.compared == (compared,)

    gone = Layout("scene-b", 9, camera, {}, shown.record.experiment.fields(), [compared.record.experiment.fields()])
    assert len(fresh.restore(gone)) == 2 and fresh.clamped_target() == ("scene-b", 1)


def test_an_opened_file_is_this_tabs_own_and_its_unknown_samples_are_imported(model):
    other_tab = TabModel(model.runs, SCENES.__getitem__, add_results)
    opened = model.open_results("mine.jsonl", [record("a0", backbone="gpt-4o"),
                                               RunRecord("elsewhere", "scene-x", "gpt-4o", "lightemma", "h")])
    assert len(opened.runs) == 1 and len(opened.imported) == 1
    key = opened.runs[0].record.key
    assert model.lookup(key) is opened.runs[0] and other_tab.lookup(key) is None
    assert [r.record.sample_token for r in model.imported_runs(RunStore())] == ["elsewhere"]
    with pytest.raises(ValueError, match="no line is a run record"):
        model.open_results("junk.jsonl", [], n_not_records=3)


def test_the_strip_reuses_the_runs_with_the_current_inputs(model):
    kept = model.runs.add(record("a1"), persist=False)
    model.runs.add(record("a2", backbone="gpt-4o"), persist=False)
    assert model.runs_with_inputs("scene-a") == [None, kept, None, None]


def test_one_busy_at_a_time_so_run_during_a_scene_run_is_refused(model):
    assert model.begin("scene run", "Run scene") is None
    assert model.begin("run", "R pressed") == ("A run is in progress",
                                               "This tab is busy (Run scene). Wait for it or press Cancel.")
    assert model.begin("recording", plans=False) is not None
    model.end("run")  # not what it is busy with: nothing changes
    assert model.state.busy == "scene run"
    model.end("scene run")
    assert model.begin("run", "running", "a0") is None and model.state.busy_token == "a0"


def test_nothing_that_plans_starts_on_a_prompt_with_a_problem_but_a_recording_does(model):
    model.set_inputs(prompt_problem="stage 2 names {nothing}, which is not a field")
    assert model.begin("run") == ("Fix the prompt first", "stage 2 names {nothing}, which is not a field")
    assert model.begin("scene run") is not None and model.state.busy == "none"
    assert model.begin("recording", "recording a screenshot", plans=False) is None


def test_two_threads_racing_to_start_get_one_job(model):
    wins, gate = [], threading.Barrier(8)

    def press():
        gate.wait()
        wins.append(model.begin("run") is None)

    threads = [threading.Thread(target=press) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert wins.count(True) == 1


def test_listeners_hear_each_change_once_after_the_lock_is_released(model):
    heard, free = [], []

    def listener(state):
        heard.append(state)
        if len(heard) == 1:  # from inside the first call, another thread changes the model
            other = threading.Thread(target=lambda: model.begin("recording", plans=False))
            other.start()
            other.join(timeout=10)
            free.append(not other.is_alive())

    model.on_change(listener)
    model.arrive(view("scene-a", 0))
    assert free == [True] and len(heard) == 2  # the lock was free, and the other thread's change was heard
    model.restore(model.layout({}))  # several changes made as one: heard once
    model.request_keyframe("scene-a", 1)  # asked for, not reached: nothing to draw yet
    assert len(heard) == 3


def test_what_a_closed_page_was_doing_is_said_with_how_far_it_got(model):
    assert model.interrupted() is None
    model.begin("scene run", "Run scene")
    model.progress("run", "keyframe 9 of 9")  # not what the tab is busy with: ignored
    model.progress("scene run", "keyframe 52 of 160")
    assert "cancelled at keyframe 52 of 160" in model.interrupted() and "runs it made are kept" in model.interrupted()
    model.end("scene run")
    assert model.state.busy_progress == "" and model.interrupted() is None
    model.begin("run", "running kinematic on keyframe 3", "a3")
    assert model.interrupted() == ("A page was closed while running kinematic on keyframe 3: the run was cancelled "
                                   "and nothing was stored.")
