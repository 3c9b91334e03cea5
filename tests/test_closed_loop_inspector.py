"""Closed loop in the inspector without a browser: a rollout opened as a scene of the tab (the model's rules), the
Closed loop controller streaming a real kinematic rollout into the model (views, the map, the shown plan, the
ghost and the end, Cancel, a finished rollout reused), and `openemma-record --rollout`."""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from inspector.backbone_manager import BackboneManager
from inspector.controllers.closed_loop import ClosedLoopOptions, ClosedLoopRun, demo_seed, listed_rollouts
from inspector.controllers.services import TabServices
from inspector.run_store import RunStore
from inspector.tab_model import TabModel, rollout_scene_name
from openemma.backbones import load_backbone
from openemma.cli.record import RecordArgs
from openemma.cli.record import run as record_run
from openemma.closed_loop.replay import load_rollout
from openemma.closed_loop.runner import RolloutSpec, run_rollout
from openemma.data import open_dataset
from openemma.data.maps import MapLayer
from openemma.evaluation.records import RunRecord
from openemma.planner import Planner

SCENES = {"scene-a": ["a0", "a1", "a2"]}


@dataclass
class FakeRollout:  # what the model reads of a replay.Rollout
    rollout: str
    identity: dict
    steps: list = field(default_factory=list)

    def record(self, i: int) -> RunRecord:
        return RunRecord(self.steps[i]["frame"]["sample_token"], "scene-a", "kinematic", "openemma", "h",
                         trajectory_xy=[[float(i), 0.0]])

    def grown(self, n: int) -> FakeRollout:
        return FakeRollout(self.rollout, self.identity,
                           [{"frame": {"sample_token": f"{self.rollout}-{i}"}} for i in range(n)])


@dataclass(frozen=True)
class Keyframe:
    sample_token: str
    scene_name: str
    index_in_scene: int


@dataclass(frozen=True)
class View:
    frame: Keyframe


def _model() -> TabModel:
    def add_results(name, records, store, imported, n_not_records=0):
        raise AssertionError("not used here")
    return TabModel(RunStore(), SCENES.__getitem__, add_results)


def test_a_rollout_is_a_scene_of_the_tab_whose_steps_show_their_own_plan():
    model = _model()
    model.request_keyframe("scene-a", 1)
    rollout = FakeRollout("abcdef123456", {"scene": "scene-a"}).grown(1)
    opened, go = model.put_rollout(rollout, "folder", follow_from=("scene-a", 1))
    assert opened.name == rollout_scene_name(rollout) == "scene-a · closed loop abcdef"
    assert go == (opened.name, 0)  # the user is still on the start keyframe: the view follows
    assert model.sample_tokens(opened.name) == ["abcdef123456-0"] and model.sample_tokens("scene-a") == SCENES["scene-a"]
    model.request_keyframe(*go)
    model.arrive(View(Keyframe("abcdef123456-0", opened.name, 0)))
    assert model.reached_target() and model.state.shown.record.trajectory_xy == [[0.0, 0.0]]
    assert model.rollout_step("abcdef123456-0") == (opened, 0) and model.rollout_step("a1") is None
    opened, go = model.put_rollout(rollout.grown(2), "folder", follow_from=("scene-a", 1))
    assert go == (opened.name, 1) and len(model.state.rollouts) == 1  # on the step before: follows the newest
    model.request_keyframe("scene-a", 0)  # the user went elsewhere: the next step does not pull them back
    _, go = model.put_rollout(rollout.grown(3), "folder", follow_from=("scene-a", 1))
    assert go is None
    model.show_run(None)
    other = FakeRollout("0123456789ab", {"scene": "scene-a"}).grown(1)
    model.put_rollout(other, "folder")
    assert [r.name for r in model.state.rollouts] == [opened.name, "scene-a · closed loop 012345"]
    assert model.history("abcdef123456-2")[0].source == "folder"  # the steps' runs are this tab's own


def test_closed_loop_is_one_busy_kind_and_a_closed_page_says_its_steps_are_kept():
    model = _model()
    assert model.begin("closed loop", "Closed loop from scene-a keyframe 1") is None
    assert all(model.begin(busy) is not None for busy in ("run", "scene run", "recording"))
    model.progress("closed loop", "step 3 of at most 10")
    assert "at step 3 of at most 10" in model.interrupted() and "resumes it" in model.interrupted()
    model.end("closed loop")
    assert model.state.busy == "none" and model.interrupted() is None


@pytest.fixture(scope="module")
def demo(demo_root):
    ds = open_dataset(demo_root)
    return ds, MapLayer(ds)


@dataclass
class App:  # the parts of InspectorApp the controller uses
    dataset: object
    maps: object
    cache_dir: Path
    backbones: BackboneManager = field(default_factory=BackboneManager)
    frames: object = None
    detector: object = None
    detection_pool: object = None
    runs: object = None

    def detect(self, frame):
        return [], {}


class Tab:
    """A model and the controller, with the view's outlets recorded; `done` is set when the tab is not busy."""

    def __init__(self, ds, maps, cache_dir: Path, token: str):
        self.model = TabModel(RunStore(), ds.sample_tokens, lambda *a, **k: None)
        self.notes, self.reports, self.followed, self.listed = [], [], [], []
        self.done = threading.Event()
        self.model.on_change(lambda s: s.busy == "none" and self.done.set())
        services = TabServices(App(ds, maps, cache_dir), 1, lambda *a: self.notes.append(a),
                               lambda text, *a, **k: self.reports.append(text), lambda: None, lambda: False)
        self.run = ClosedLoopRun(self.model, services, self.listed.append, self._follow)
        self.ds, self.on_follow = ds, None
        self.show(token)

    def show(self, token: str) -> None:
        """A dataset keyframe on screen, as the drawing thread would leave it."""
        frame = self.ds.frame(token)
        self.model.request_keyframe(frame.scene_name, frame.index_in_scene)
        self.model.arrive(View(Keyframe(frame.sample_token, frame.scene_name, frame.index_in_scene)))

    def _follow(self, scene: str, i: int) -> None:
        self.followed.append((scene, i))
        self.model.request_keyframe(scene, i)
        if self.on_follow is not None:
            self.on_follow()

    def start(self, **options) -> None:
        self.done.clear()
        assert self.run.start(ClosedLoopOptions(**options)), self.notes
        assert self.done.wait(120), "the rollout did not end"


def test_closed_loop_streams_a_real_rollout_into_the_tab_with_its_map_plan_ghost_and_end(demo, tmp_path):
    ds, maps = demo
    start = ds.sample_tokens("scene-0001")[2]
    tab = Tab(ds, maps, tmp_path, start)
    tab.start(max_steps=2)
    (opened,) = tab.model.state.rollouts
    assert opened.name.startswith("scene-0001 · closed loop ") and len(opened.tokens) == 2
    assert tab.followed[:2] == [(opened.name, 0), (opened.name, 1)]  # each step shown as it was planned
    assert "2 steps" in tab.reports[-1] and "step limit" in tab.reports[-1]
    view = tab.run.view_of(opened.tokens[1])
    assert (view.frame.scene_name, view.frame.index_in_scene) == (opened.name, 1)
    assert view.image_rgb.shape == (720, 1280, 3) and len(view.points_xyz) > 5000 and view.error is None
    # the rendered world is the dataset's: step 0 starts on the logged pose where the dataset's keyframe 2 is, but
    # at the LiDAR's instant: the demo's camera fires 35 ms before it (docs/closed-loop.md), 0.31 m at 8.9 m/s
    T_step, T_key = tab.run.view_of(opened.tokens[0]).frame.T_world_ego, ds.frame(start).T_world_ego
    np.testing.assert_allclose(T_step[:3, :3], T_key[:3, :3], atol=1e-6)
    assert 0.2 < np.hypot(*(T_step - T_key)[:2, 3]) < 0.4
    assert view.map is not None and view.map.drivable_area_ego.contains(__import__("shapely").Point(0.0, 0.0))
    tab.model.arrive(view)
    line = opened.rollout.steps[1]
    assert tab.model.state.shown.record.trajectory_xy == line["plan"]["trajectory_xy"]
    assert tab.model.state.shown.record.stages["trajectory"].output == line["stages"]["trajectory"]["output"]
    paths = tab.run.paths_of(opened.tokens[1])
    assert paths.ending.reason == "step_limit" and paths.end_xy is not None
    assert np.hypot(*paths.logged_xy.T).min() < 0.5 and np.hypot(*paths.executed_xy.T).min() < 1e-9
    assert tab.run.view_of(start) is None and tab.run.paths_of(start) is None  # a dataset keyframe
    # listed with the inspector's own rollouts, and Closed loop again from the keyframe reuses the finished one
    (label,) = listed_rollouts([tab.run.folder])
    assert "scene-0001 · kinematic · openemma · log · from keyframe 2 · 2 steps, ended: step limit" in label
    tab.show(start)
    tab.start(max_steps=2)
    assert "finished before" in tab.reports[-1]
    # a rollout's step is no place to start one
    tab.model.arrive(view)
    assert not tab.run.start(ClosedLoopOptions()) and "step of a rollout" in tab.notes[-1][1]
    # nor to plan again (R and Plan while playing reach Planning.start without the disabled Run button)
    from inspector.controllers.planning import Planning
    assert Planning(tab.model, tab.run.services).start(stage2_only=False) is None
    assert tab.notes[-1][0] == "A step of a rollout" and tab.model.state.busy == "none"


def test_cancel_stops_a_rollout_keeping_its_steps_and_the_tab_is_free_again(demo, tmp_path):
    ds, maps = demo
    tab = Tab(ds, maps, tmp_path, ds.sample_tokens("scene-0003")[4])
    tab.on_follow = tab.run.cancel  # cancelled once its first step is shown
    tab.start(traffic="reactive")
    (opened,) = tab.model.state.rollouts
    assert 1 <= len(opened.tokens) < 10 and opened.rollout.ending() is None
    assert tab.notes[-1][0] == "Closed loop cancelled" and tab.model.state.busy == "none"
    assert "unfinished" in next(iter(listed_rollouts([tab.run.folder])))


def test_a_dataset_that_is_not_the_demo_has_no_world_to_drive(tmp_path, demo_root):
    assert demo_seed(tmp_path) is None and demo_seed(demo_root) is not None


def test_openemma_record_makes_a_video_and_a_figure_of_a_rollout(tmp_path, capsys):
    run_rollout(RolloutSpec("scene-0002", start_keyframe=4, max_steps=2), Planner(load_backbone("kinematic")), tmp_path)
    rollout = load_rollout(tmp_path)
    out = record_run(RecordArgs(rollout=tmp_path, scene="scene-0002", out=tmp_path / "cl.mp4", width=640, height=360))
    assert out.stat().st_size > 1000
    said = capsys.readouterr().out
    assert f"rollout {rollout.rollout}: 2 steps, ended: the step limit (2 steps)" in said
    png = record_run(RecordArgs(rollout=tmp_path, select=rollout.rollout, out=tmp_path / "step.png", keyframe=1,
                                width=640, height=360))
    from PIL import Image
    assert Image.open(png).size == (640, 360)
    with pytest.raises(ValueError, match="--keyframe 5"):
        record_run(RecordArgs(rollout=tmp_path, out=tmp_path / "x.png", keyframe=5, width=640, height=360))
    with pytest.raises(ValueError, match="no rollout 'scene-0001'"):
        record_run(RecordArgs(rollout=tmp_path, scene="scene-0001", out=tmp_path / "x.mp4"))


def test_the_record_tab_films_a_rollout_shown_as_a_scene_and_refuses_a_viser_file_of_it(demo, tmp_path):
    import cv2

    from inspector.controllers.planning import Planning
    from inspector.controllers.recording import Recording, RecordingOutlets
    from inspector.tab_types import RecordRequest
    ds, maps = demo
    tab = Tab(ds, maps, tmp_path, ds.sample_tokens("scene-0002")[3])
    tab.start(max_steps=2)
    (opened,) = tab.model.state.rollouts
    tab.model.request_keyframe(opened.name, 1)
    tab.model.arrive(tab.run.view_of(opened.tokens[1]))  # the rollout's last step on screen
    sent, finished = [], []
    recording = Recording(tab.model, tab.run.services, Planning(tab.model, tab.run.services),
                          RecordingOutlets(lambda name, data: sent.append((name, len(data))), None, None))

    def request(kind):
        return RecordRequest(kind, (640, 360), 2.0, False, lambda scene, suffix: tmp_path / f"rec{suffix}",
                             lambda *a: None, finished.append)

    assert not recording.start(request("viser")) and tab.notes[-1][0] == "Not for a rollout"
    tab.done.clear()
    assert recording.start(request("video"))
    assert tab.done.wait(60) and finished == [[tmp_path / "rec.mp4"]], tab.notes[-1]
    video = cv2.VideoCapture(str(tmp_path / "rec.mp4"))
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 2 and video.get(cv2.CAP_PROP_FRAME_WIDTH) == 640
    assert sent == [("rec.mp4", (tmp_path / "rec.mp4").stat().st_size)]
