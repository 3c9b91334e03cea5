import math

import numpy as np
import pytest

from openemma.kinematics import integrate
from openemma.metrics import l2_errors, summarize


def gt_straight():
    return np.stack([5.0 * np.arange(1, 11), np.zeros(10)], axis=1)


def test_perfect_prediction_scores_zero():
    pred = integrate([10.0] * 10, [0.0] * 10)
    for conv in ("stp3", "uniad"):
        l2 = l2_errors(pred, gt_straight(), conv)
        assert l2["1s"] == l2["2s"] == l2["3s"] == l2["avg"] == 0.0
        assert not l2["failed"]


def test_hand_worked_lateral_offsets():
    # error grows by 1 m per step: e = 1, 2, ..., 10 at t = 0.5 .. 5 s
    gt = gt_straight()
    pred = gt + np.stack([np.zeros(10), np.arange(1, 11)], axis=1)
    stp3 = l2_errors(pred, gt, "stp3")
    assert stp3["1s"] == pytest.approx(1.5)  # mean(1, 2)
    assert stp3["2s"] == pytest.approx(2.5)  # mean(1..4)
    assert stp3["3s"] == pytest.approx(3.5)  # mean(1..6)
    assert stp3["avg"] == pytest.approx(2.5)
    uniad = l2_errors(pred, gt, "uniad")
    assert (uniad["1s"], uniad["2s"], uniad["3s"]) == pytest.approx((2.0, 4.0, 6.0))
    assert uniad["avg"] == pytest.approx(4.0)


def test_failure_rule_is_l2_at_1s_over_10m():
    gt = gt_straight()
    pred = gt.copy()
    pred[:2, 1] = [9.0, 12.0]  # stp3 1s = 10.5 -> failed; uniad 1s = 12 -> failed
    assert l2_errors(pred, gt, "stp3")["failed"]
    pred[:2, 1] = [8.0, 11.0]  # stp3 1s = 9.5 -> not failed; uniad 1s = 11 -> failed
    assert not l2_errors(pred, gt, "stp3")["failed"]
    assert l2_errors(pred, gt, "uniad")["failed"]


def test_short_trajectories_give_nan_horizons():
    l2 = l2_errors(gt_straight()[:4], gt_straight(), "stp3")
    assert l2["2s"] == 0.0 and math.isnan(l2["3s"]) and math.isnan(l2["avg"])
    assert math.isnan(l2_errors([], gt_straight())["1s"])


def test_summarize_counts_failed_and_unparsed_on_their_own():
    gt = gt_straight()
    off = lambda d: gt + [0.0, d]  # noqa: E731  constant lateral offset of d metres
    records = [
        {"trajectory_xy": off(1.0), "gt_future_xy": gt},
        {"trajectory_xy": off(3.0), "gt_future_xy": gt},
        {"trajectory_xy": off(20.0), "gt_future_xy": gt},  # failed
        {"trajectory_xy": [], "gt_future_xy": gt},  # unparsed
        {"trajectory_xy": off(1.0)[:3], "gt_future_xy": gt},  # too short for 3 s: unparsed
    ]
    row = summarize(records, "stp3")
    assert (row.n_samples, row.n_scored, row.n_failed, row.n_unparsed) == (5, 3, 1, 2)
    assert row.l2_1s == row.l2_2s == row.l2_3s == row.l2_avg == pytest.approx(2.0)
    assert row.failure_rate == pytest.approx(1 / 3)
    assert math.isnan(summarize([], "uniad").l2_1s)


def test_unknown_convention():
    with pytest.raises(ValueError, match="unknown convention"):
        l2_errors(gt_straight(), gt_straight(), "l1")
