"""The scoring conventions of `openemma.metrics.score`: each reproduces its source's numbers."""
import ast
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from openemma.kinematics import integrate
from openemma.metrics import (ALL_CONVENTIONS, CONVENTIONS, CONVENTIONS_BY_NAME, l2_errors, score,
                              summarize_scores)

REPO = Path(__file__).resolve().parents[1]
LIGHTEMMA_RUNS = Path(os.environ.get("OPENEMMA_LIGHTEMMA_RUNS", REPO.parent / "shared" / "lightemma-runs"))
# LightEMMA's published L2 1/2/3 s (m) for the runs in LIGHTEMMA_RUNS (its README).
PUBLISHED = {"gpt-4o": (0.28, 0.92, 2.01), "qwen-2.5-7b": (0.47, 1.33, 2.55), "llama-3.2-11b": (0.52, 1.42, 2.67)}
PUBLISHED_CONSTANT_VELOCITY = (0.29, 0.95, 2.05)


def straight(speed_mps, n=10, dt=0.5):
    return np.stack([speed_mps * dt * np.arange(1, n + 1), np.zeros(n)], axis=1)


def test_registry_names_every_convention_and_keeps_the_old_pair():
    assert set(CONVENTIONS_BY_NAME) == set(ALL_CONVENTIONS) == {"stp3", "uniad", "lightemma", "openemma-reference"}
    assert CONVENTIONS == ("stp3", "uniad") and set(CONVENTIONS) <= set(ALL_CONVENTIONS)
    for name, conv in CONVENTIONS_BY_NAME.items():
        assert conv.name == name and conv.source
        got = score([(8.0, 0.01)] * 10, straight(8.0), name)
        assert tuple(got) == conv.metrics
    assert CONVENTIONS_BY_NAME["lightemma"].horizon_steps == 6
    with pytest.raises(ValueError, match="unknown convention"):
        score([(1.0, 0.0)], straight(1.0), "l1")


@pytest.mark.parametrize("speed", [0.0, 3.0, 10.0, 17.5])
@pytest.mark.parametrize("convention", ["stp3", "uniad", "lightemma"])
def test_perfect_constant_speed_prediction_scores_zero(convention, speed):
    got = score([(speed, 0.0)] * 10, straight(speed), convention)
    for key in ("1s", "2s", "3s", "avg") + (("ade", "fde", "miss_2m") if convention == "lightemma" else ()):
        assert got[key] == pytest.approx(0.0, abs=1e-12), key
    assert not got["failed"]


def test_original_code_scores_a_perfect_10_mps_prediction_at_its_floor():
    got = score([(10.0, 0.0)] * 10, straight(10.0), "openemma-reference")
    assert (got["1s"], got["2s"], got["3s"]) == pytest.approx((0.83, 4.17, 3.61), abs=0.01)
    # docs/evaluation.md: on a straight road a perfect 10-pair prediction at v m/s scores v/12, 5v/12, 13v/36.
    v = 6.0
    got = score([(v, 0.0)] * 10, straight(v), "openemma-reference")
    assert (got["1s"], got["2s"], got["3s"]) == pytest.approx((v / 12, 5 * v / 12, 13 * v / 36), abs=1e-9)


def test_openemma_reference_is_the_original_code_in_world_coordinates():
    # The original (main.py + utils.IntegrateCurvatureForPoints), transcribed: the model writes
    # [metres per frame, curvature * 100]; the trajectory starts at the current world position.
    rng = np.random.default_rng(3)
    v_per_frame = rng.uniform(2.0, 6.0, 10)
    k_times_100 = rng.uniform(-3.0, 3.0, 10)
    start, heading = np.array([410.0, 1170.0]), 0.7
    gt_ego = integrate(rng.uniform(3.0, 12.0, 10), rng.uniform(-0.03, 0.03, 10))
    rot = np.array([[np.cos(heading), -np.sin(heading)], [np.sin(heading), np.cos(heading)]])
    gt_world = start + gt_ego @ rot.T
    n = 10
    t = np.linspace(0, n, n)
    theta = cumulative_trapezoid(k_times_100 / 100 * v_per_frame, t, initial=0) + heading
    pred = np.stack([cumulative_trapezoid(v_per_frame * np.cos(theta), t, initial=0) + start[0],
                     cumulative_trapezoid(v_per_frame * np.sin(theta), t, initial=0) + start[1]], axis=1)
    original = (np.linalg.norm(gt_world[:2] - pred[1:3], axis=1).mean(),
                np.linalg.norm(gt_world[:4] - pred[:4], axis=1).mean(),
                np.linalg.norm(gt_world[:6] - pred[:6], axis=1).mean())
    got = score(np.stack([v_per_frame / 0.5, k_times_100 / 100], axis=1), gt_ego, "openemma-reference")
    assert (got["1s"], got["2s"], got["3s"]) == pytest.approx(original, abs=1e-9)


@pytest.mark.parametrize("convention", CONVENTIONS)
def test_stp3_and_uniad_score_the_paper_trajectory_as_l2_errors_does(convention):
    pairs = np.stack([np.linspace(4.0, 9.0, 10), np.linspace(-0.02, 0.04, 10)], axis=1)
    gt = integrate([6.0] * 10, [0.01] * 10)
    assert score(pairs, gt, convention) == l2_errors(integrate(pairs[:, 0], pairs[:, 1]), gt, convention)


def test_missing_horizons_are_nan():
    gt = straight(10.0)
    assert math.isnan(score([(10.0, 0.0)] * 3, gt, "stp3")["2s"])
    short = score([(10.0, 0.0)] * 5, gt, "lightemma")
    assert short["2s"] == 0.0 and math.isnan(short["3s"])
    assert math.isnan(short["ade"]) and math.isnan(short["miss_2m"])
    # the original's 1 s compares true points 1-2 with predicted points 2-3 (index 0 is t = 0)
    assert math.isnan(score([(10.0, 0.0)] * 2, gt, "openemma-reference")["1s"])
    assert all(math.isnan(score([], gt, c)["1s"]) for c in ALL_CONVENTIONS)


def test_summarize_scores_excludes_failures_only_where_the_convention_does():
    gt = straight(10.0)
    good = [(10.0, 0.0)] * 6
    wild = [(60.0, 0.0)] * 6  # 25 m ahead after 1 s: failed, and a miss
    stray = [(10.0, 0.02)] * 6  # drifts left: a miss only late
    for conv in ("stp3", "lightemma"):
        scores = [score(p, gt, conv) for p in (good, wild, stray)] + [score(good[:2], gt, conv), {"1s": None}]
        row = summarize_scores(scores, conv)
        assert (row.n_samples, row.n_scored, row.n_failed, row.n_unparsed) == (5, 3, 1, 2)
        assert row.failure_rate == pytest.approx(1 / 3)
        kept = [scores[0], scores[2]] if conv == "stp3" else scores[:3]
        assert row.l2_1s == pytest.approx(np.mean([s["1s"] for s in kept]))
        if conv == "lightemma":
            assert [s["miss_2m"] for s in scores[:3]] == [0.0, 1.0, 1.0]
            assert row.miss_rate_2m == pytest.approx(2 / 3)
            assert row.ade == pytest.approx(np.mean([s["ade"] for s in scores[:3]]))
        else:
            assert math.isnan(row.ade) and math.isnan(row.miss_rate_2m)
    assert math.isnan(summarize_scores([], "uniad").l2_1s)


def lightemma_recipe(pairs, gt):
    """LightEMMA's scoring as its README states it, step by step."""
    x = y = h = 0.0
    pred = []
    for v, k in pairs:
        x += v * math.cos(h) * 0.5
        y += v * math.sin(h) * 0.5
        h += k * v * 0.5
        pred.append((x, y))
    e = [math.dist(p, g) for p, g in zip(pred, gt)]
    return {"1s": (e[0] + e[1]) / 2, "2s": (e[2] + e[3]) / 2, "3s": (e[4] + e[5]) / 2,
            "ade": sum(e) / 6, "fde": e[5], "miss_2m": float(any(d > 2.0 for d in e))}


def six_pairs(text):
    """The pairs when `text` is a Python list of six (number, number) pairs, else None."""
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return None
    ok = isinstance(value, list) and len(value) == 6 and all(
        isinstance(p, (tuple, list)) and len(p) == 2
        and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in p) for p in value)
    return value if ok else None


def lightemma_frames(model):
    """Every frame of one LightEMMA run of ../shared (set OPENEMMA_LIGHTEMMA_RUNS to move it)."""
    files = sorted((LIGHTEMMA_RUNS / model / "output").glob("scene-*.json"))
    if not files:
        pytest.skip(f"LightEMMA runs not found at {LIGHTEMMA_RUNS / model} (set OPENEMMA_LIGHTEMMA_RUNS)")
    return [frame for f in files for frame in json.loads(f.read_text())["frames"]]


@pytest.fixture(scope="module", params=sorted(PUBLISHED))
def lightemma_run(request):
    return request.param, lightemma_frames(request.param)


def test_lightemma_convention_reproduces_lightemma_scoring(lightemma_run):
    model, frames = lightemma_run
    scores = []
    for frame in frames:
        pairs = six_pairs(frame["inference"]["pred_actions_str"])
        if pairs is None:
            continue
        gt = frame["ego_info"]["gt_positions"]
        got = score(pairs, gt, "lightemma")
        expected = lightemma_recipe(pairs, gt)
        assert {k: got[k] for k in expected} == pytest.approx(expected, abs=1e-6), frame["sample_token"]
        scores.append(got)
    row = summarize_scores(scores, "lightemma")
    means = (row.l2_1s, row.l2_2s, row.l2_3s)
    print(f"\n{model}: {row.n_scored} of {len(frames)} frames, L2 " + " / ".join(f"{m:.4f}" for m in means)
          + f", ADE {row.ade:.4f}, FDE {row.fde:.4f}, miss rate {row.miss_rate_2m:.4f}; published "
          + " / ".join(map(str, PUBLISHED[model])))
    assert row.n_scored > 0.9 * len(frames)
    assert means == pytest.approx(PUBLISHED[model], abs=0.02)


def test_constant_velocity_baseline_matches_lightemmas():
    model = "qwen-2.5-7b"  # every run holds the same frames, and so the same histories and futures
    frames = lightemma_frames(model)
    row = summarize_scores([score([f["ego_info"]["obs_actions"][-1]] * 6, f["ego_info"]["gt_positions"],
                                  "lightemma") for f in frames], "lightemma")
    means = (row.l2_1s, row.l2_2s, row.l2_3s)
    print(f"\nconstant velocity on {model}'s {row.n_scored} frames: L2 " + " / ".join(f"{m:.4f}" for m in means)
          + f", ADE {row.ade:.4f}, FDE {row.fde:.4f}, miss rate {row.miss_rate_2m:.4f}")
    assert row.n_scored == len(frames)
    assert means == pytest.approx(PUBLISHED_CONSTANT_VELOCITY, abs=0.02)
