"""Closed loop on the demo world: the loop's kinematics, traffic, scores, files and resume (no model, no dataset).

Most rollouts here run with sensors off (poses and boxes, no image or LiDAR: the planners used read neither),
which keeps a step at a few milliseconds; one test renders, to check that the frames are real and reproducible.
"""
from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from openemma.backbones import load_backbone
from openemma.backbones.base import Cancelled
from openemma.cli.closed_loop import main as closed_loop_main
from openemma.closed_loop.ego_model import (
    ACCEL_MAX_MPS2,
    ACCEL_MIN_MPS2,
    STEER_RATE_MAX_RADPS,
    SUB_S,
    EgoState,
    execute,
    pairs_to_points,
)
from openemma.closed_loop.oracle import OraclePlanner
from openemma.closed_loop.replay import load_rollout, write_video
from openemma.closed_loop.rollout_file import ROLLOUTS, RolloutFile
from openemma.closed_loop.runner import RolloutSpec, run_rollout, scenario_of
from openemma.closed_loop.sensors import CENTER_AHEAD_M
from openemma.closed_loop.traffic import IDM_MIN_GAP_M, Traffic
from openemma.closed_loop.scores import PENALTY, rollout_scores
from openemma.data.files import read_image_rgb, read_lidar_bin
from openemma.demo.scenarios import SCENES
from openemma.kinematics import integrate
from openemma.planner import Planner
from openemma.render.composition import Layout
from openemma.safety import EGO_LENGTH_M, EGO_WIDTH_M


def _kinematic() -> Planner:
    return Planner(load_backbone("kinematic"))


def _without_timing(lines: list[dict]) -> list[dict]:
    """The lines as they must repeat: everything but the measured seconds."""
    out = []
    for line in lines:
        line = json.loads(json.dumps(line))
        line.pop("timing", None)
        for key in ("planner_s_mean", "planner_s_max", "step_cost_s_mean"):
            line.get("scores", {}).pop(key, None)
        out.append(line)
    return out


def test_the_oracle_pairs_integrate_back_onto_the_points():
    xy = np.array([[5.0, 0.1], [10.2, 0.6], [15.0, 1.8], [15.0, 1.8], [19.0, 3.5]])
    pairs = pairs_to_points(xy)
    back = integrate([p[0] for p in pairs], [p[1] for p in pairs], 0.5)
    np.testing.assert_allclose(back[[0, 1, 2, 4]], xy[[0, 1, 2, 4]], atol=1e-9)
    assert pairs[3][0] == 0.0  # standing still keeps the heading
    behind = pairs_to_points(np.array([[2.0, 0.0], [1.0, 0.0], [3.0, 0.0]]))  # an overshoot: the car waits
    assert behind == [(4.0, 0.0), (0.0, 0.0), (2.0, 0.0)]


def test_the_convention_model_ends_where_the_plans_first_point_is():
    start = EgoState(10.0, -2.0, 0.3, 8.0)
    states = execute(start, (9.0, 0.02), "convention", "paper")
    first = integrate([9.0], [0.02], 0.5)[0]
    c, s = np.cos(0.3), np.sin(0.3)
    expected = np.array([10.0 + c * first[0] - s * first[1], -2.0 + s * first[0] + c * first[1]])
    assert len(states) == 5
    np.testing.assert_allclose([states[-1].x_m, states[-1].y_m], expected, atol=1e-12)
    assert states[-1].yaw_rad == pytest.approx(0.3 + 0.02 * 9.0 * 0.5)


def test_the_bicycle_keeps_its_acceleration_and_steering_rate_limits():
    start = EgoState(0.0, 0.0, 0.0, 10.0, 0.0)
    braking = execute(start, (0.0, 0.0), "bicycle")
    speeds = [start.speed_mps] + [s.speed_mps for s in braking]
    assert np.diff(speeds).min() >= ACCEL_MIN_MPS2 * SUB_S - 1e-12
    assert speeds[-1] == pytest.approx(10.0 + 5 * ACCEL_MIN_MPS2 * SUB_S)
    going = execute(EgoState(0.0, 0.0, 0.0, 2.0), (30.0, 0.5), "bicycle")
    assert max(np.diff([0.0] + [s.speed_mps for s in going])[1:]) <= ACCEL_MAX_MPS2 * SUB_S + 1e-12
    steer = [0.0] + [s.steer_rad for s in going]
    assert max(np.abs(np.diff(steer))) <= STEER_RATE_MAX_RADPS * SUB_S + 1e-12
    assert steer[-1] == pytest.approx(5 * STEER_RATE_MAX_RADPS * SUB_S)  # still turning the wheel


@pytest.mark.parametrize("scene", [name for name, *_ in SCENES])
def test_the_oracle_drives_every_scene_to_its_end_without_an_infraction(scene, tmp_path):
    outcome = run_rollout(RolloutSpec(scene, sensors=False), OraclePlanner(), tmp_path)
    scores = outcome.end["scores"]
    assert outcome.end["reason"] == "scene_end"
    assert scores["route_completion"] == 1.0
    assert scores["collisions"] == [] and scores["off_road_s"] == 0.0
    assert scores["driving_score"] == 1.0 and scores["l2_max_m"] < 1e-6


def test_the_kinematic_baseline_rear_ends_the_braking_lead_car_in_both_modes(tmp_path):
    for traffic in ("log", "reactive"):
        outcome = run_rollout(RolloutSpec("scene-0001", traffic=traffic, sensors=False), _kinematic(), tmp_path)
        scores = outcome.end["scores"]
        assert outcome.end["reason"] == "collision"
        (hit,) = scores["collisions"]
        assert (hit["agent"], hit["class"], hit["at_fault"]) == ("lead", "vehicle", True)
        assert scores["driving_score"] == pytest.approx(scores["route_completion"] * PENALTY["vehicle"])
        assert scores["route_completion"] < 1.0


def _drive_traffic(mode: str, scene: str, ego_xy, ego_yaw: float, agent_name: str, t0_s: float, seconds: float):
    """An agent's positions while the ego stands at ego_xy (the traffic alone, at 10 Hz)."""
    world = scenario_of(scene).world
    traffic = Traffic.start(world, mode, t0_s)
    i = [a.name for a in world.agents].index(agent_name)
    out = []
    for j in range(1, int(round(seconds / SUB_S)) + 1):
        traffic.advance(t0_s + SUB_S * j, ego_xy, ego_yaw, 0.0, CENTER_AHEAD_M)
        out.append(traffic.poses()[0][i])
    return np.array(out), world.agents[i]


def _inside_ego(points_xy, ego_xy, margin_m: float = 0.0) -> np.ndarray:
    """Whether points are within the standing ego's footprint (heading +x), grown by margin_m."""
    d = np.asarray(points_xy)[:, :2] - (np.asarray(ego_xy) + [CENTER_AHEAD_M, 0.0])
    return (np.abs(d[:, 0]) <= EGO_LENGTH_M / 2 + margin_m) & (np.abs(d[:, 1]) <= EGO_WIDTH_M / 2 + margin_m)


def test_a_reactive_car_stops_behind_a_standing_ego_that_log_replay_drives_through():
    """Scene-0003's follower (inner lane, 11 m/s from x = -30 m) with the ego standing in its lane at x = 10 m."""
    ego_xy = (10.0, -1.75)
    log, car = _drive_traffic("log", "scene-0003", ego_xy, 0.0, "follower", 0.1, 8.0)
    assert log[-1, 0] > ego_xy[0] + 20  # it drove through
    reactive, _ = _drive_traffic("reactive", "scene-0003", ego_xy, 0.0, "follower", 0.1, 8.0)
    front_m = reactive[:, 0] + car.wlh[1] / 2
    rear_of_ego_m = ego_xy[0] + CENTER_AHEAD_M - EGO_LENGTH_M / 2
    assert front_m.max() < rear_of_ego_m  # never touched it
    assert rear_of_ego_m - front_m[-1] < IDM_MIN_GAP_M + 1.0  # and stopped close behind
    assert np.ptp(reactive[-10:, 0]) < 0.01  # standing (creeping under 1 cm a second)


def test_a_reactive_pedestrian_waits_while_the_ego_stands_in_the_crossing():
    """Scene-0001's first crossing pedestrian (x = 98.4 m, from y = -12 m at about 1.45 m/s after 3 s), the ego
    standing on the crosswalk in the right lane."""
    ego_xy = (98.4 - CENTER_AHEAD_M, -1.75)
    log, _ = _drive_traffic("log", "scene-0001", ego_xy, 0.0, "crossing-1", 2.0, 12.0)
    assert _inside_ego(log, ego_xy).any()  # walks through the car
    reactive, _ = _drive_traffic("reactive", "scene-0001", ego_xy, 0.0, "crossing-1", 2.0, 12.0)
    assert not _inside_ego(reactive, ego_xy).any()
    assert reactive[-1, 1] < ego_xy[1] - EGO_WIDTH_M / 2  # still waiting on the near side


def test_the_driving_score_takes_the_carla_penalty_of_each_at_fault_collision():
    state = [0.0, 0.0, 0.0, 5.0, 0.0]
    step = {"start_state": state, "executed": {"states": [[0.5 * i, 0.0, 0.0, 5.0, 0.0] for i in range(1, 6)]},
            "off_road": [False] * 5, "route": {"progress_m": 2.5}, "logged_pose_next": [2.5, 0.0, 0.0],
            "timing": {"planner_s": 0.0}, "traffic_after": {"yielded": [0]},
            "collisions": [{"t_s": 1.3, "class": "pedestrian", "at_fault": True},
                           {"t_s": 1.4, "class": "vehicle", "at_fault": False}]}
    scores = rollout_scores([step], route_length_m=10.0, start_t_s=1.1)
    assert scores["route_completion"] == pytest.approx(0.25)
    assert scores["driving_score"] == pytest.approx(0.25 * PENALTY["pedestrian"])
    assert scores["first_infraction_s"] == pytest.approx(0.2)


def test_a_rollout_renders_real_frames_and_repeats_to_the_bit(tmp_path):
    spec = RolloutSpec("scene-0002", start_keyframe=4, max_steps=2)
    first = run_rollout(spec, _kinematic(), tmp_path / "a")
    second = run_rollout(spec, _kinematic(), tmp_path / "b")
    assert _without_timing(first.steps + [first.end]) == _without_timing(second.steps + [second.end])
    for step in first.steps:
        a, b = tmp_path / "a" / step["frame"]["image"], tmp_path / "b" / step["frame"]["image"]
        assert a.read_bytes() == b.read_bytes()
        assert read_image_rgb(str(a)).shape == (900, 1600, 3)
        points = read_lidar_bin(str(tmp_path / "a" / step["frame"]["lidar"]))
        assert len(points) > 5000
    assert first.steps[0]["frame"]["n_boxes"] > 0


def test_a_killed_rollout_resumes_where_it_stopped_and_ends_as_an_uninterrupted_one(tmp_path):
    spec = RolloutSpec("scene-0001", max_steps=6, traffic="reactive", sensors=False)
    whole = run_rollout(spec, _kinematic(), tmp_path / "whole")
    cancel = threading.Event()

    def stop_after_three(line: dict) -> None:
        if line["step"] == 2:
            cancel.set()

    with pytest.raises(Cancelled):
        run_rollout(spec, _kinematic(), tmp_path / "killed", cancel=cancel, on_step=stop_after_three)
    path = tmp_path / "killed" / ROLLOUTS
    with open(path, "a") as fh:  # a kill during the next line's write leaves it cut
        fh.write('{"kind": "step", "rollout": "' + whole.rollout + '", "step": 3, "ident')
    resumed = run_rollout(spec, _kinematic(), tmp_path / "killed")
    assert resumed.resumed_from == 3 and resumed.n_planned == 3
    assert _without_timing(resumed.steps + [resumed.end]) == _without_timing(whole.steps + [whole.end])
    again = run_rollout(spec, _kinematic(), tmp_path / "killed")
    assert again.n_planned == 0 and again.end == resumed.end
    assert len(RolloutFile(path).records) == 6 + 1


def test_the_command_writes_rollouts_and_a_summary_per_backbone_and_method(tmp_path, capsys):
    argv = ["--out", str(tmp_path), "--scenes", "scene-0001", "scene-0004", "--max-steps", "2", "--no-sensors",
            "--traffic", "reactive"]
    with pytest.raises(SystemExit) as exit_:
        closed_loop_main(argv)
    assert exit_.value.code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    (row,) = summary["rows"]
    assert (row["backbone"], row["method"], row["traffic"], row["n_rollouts"]) == ("kinematic", "openemma", "reactive", 2)
    assert {r["identity"]["scene"] for r in summary["rollouts"]} == {"scene-0001", "scene-0004"}
    assert "| kinematic | openemma | reactive |" in (tmp_path / "summary.md").read_text()
    assert "scene-0001: step_limit after 2 steps" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        closed_loop_main(argv)  # again: both finished, nothing planned, the same summary
    assert json.loads((tmp_path / "summary.json").read_text())["rows"] == summary["rows"]


def test_a_rollout_reads_back_as_keyframes_with_the_ghost_and_makes_a_video(tmp_path):
    run_rollout(RolloutSpec("scene-0002", start_keyframe=4, max_steps=2), _kinematic(), tmp_path)
    rollout = load_rollout(tmp_path, "scene-0002")
    assert rollout.end["reason"] == "step_limit" and len(rollout.steps) == 2
    view = rollout.view(1)
    assert view.frame.image_rgb.shape == (900, 1600, 3) and view.frame.points_ego.shape[1] == 4
    assert len(view.frame.gt_boxes) == view.line["frame"]["n_boxes"] > 0
    np.testing.assert_allclose(view.frame.T_world_ego, np.array(view.line["frame"]["T_world_ego"]))
    assert view.record.trajectory_xy == view.line["plan"]["trajectory_xy"]
    assert view.record.stages["trajectory"].output == view.line["stages"]["trajectory"]["output"]
    np.testing.assert_allclose(view.motion.past_xy[-1], [0.0, 0.0], atol=1e-9)
    # the baseline holds 11 m/s as the log does here: the ego is on the ghost, and its own path passes through it
    assert np.hypot(*view.logged_path_ego.T).min() < 0.5
    assert np.hypot(*view.executed_path_ego.T).min() < 1e-9
    assert rollout.caption(1).endswith("ended: step limit")
    assert write_video(rollout, tmp_path / "rollout.mp4", layout=Layout(width_px=640, height_px=360)) == 2
    assert (tmp_path / "rollout.mp4").stat().st_size > 1000
