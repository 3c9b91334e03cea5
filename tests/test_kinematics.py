import numpy as np
import pytest

from openemma.kinematics import estimate_curvature, integrate


def arc(speed, curvature, t):
    """Closed-form position on a circle of signed curvature starting at the origin heading +x."""
    phi = curvature * speed * t
    return np.stack([np.sin(phi) / curvature, (1 - np.cos(phi)) / curvature], axis=1)


def test_paper_method_is_the_papers_sums():
    s = np.array([5.0, 6.0, 7.0])
    k = np.array([0.01, -0.02, 0.03])
    dt, th0 = 0.5, 0.2
    got = integrate(s, k, dt, method="paper", x0_m=1.0, y0_m=-2.0, heading0_rad=th0)
    x, y, th = 1.0, -2.0, th0
    for i in range(3):  # theta_t = theta_0 + sum_{i<=t} k_i s_i dt; x_t = x_0 + sum s_i cos(theta_i) dt
        th += k[i] * s[i] * dt
        x += s[i] * np.cos(th) * dt
        y += s[i] * np.sin(th) * dt
        assert got[i] == pytest.approx([x, y], abs=1e-12)


def test_lightemma_method_moves_before_it_turns():
    s = np.array([5.0, 6.0, 7.0])
    k = np.array([0.01, -0.02, 0.03])
    got = integrate(s, k, 0.5, method="lightemma", x0_m=1.0, y0_m=-2.0, heading0_rad=0.2)
    x, y, th = 1.0, -2.0, 0.2
    for i in range(3):  # LightEMMA's integrate_driving_commands: position with the old heading, then turn
        x += s[i] * np.cos(th) * 0.5
        y += s[i] * np.sin(th) * 0.5
        th += k[i] * s[i] * 0.5
        assert got[i] == pytest.approx([x, y], abs=1e-12)


def test_straight_constant_speed_is_exact_at_t_dt_to_T_dt():
    for method in ("paper", "trapezoid", "lightemma"):
        xy = integrate([10.0] * 10, [0.0] * 10, 0.5, method=method)
        assert xy.shape == (10, 2)
        np.testing.assert_allclose(xy[:, 0], 5.0 * np.arange(1, 11), atol=1e-12)
        np.testing.assert_allclose(xy[:, 1], 0.0, atol=1e-12)


@pytest.mark.parametrize("curvature", [0.05, -0.02, 0.1])
def test_trapezoid_matches_closed_form_arc_with_second_order_error(curvature):
    errors = []
    for dt in (0.5, 0.25, 0.125):
        n = int(round(5.0 / dt))
        t = np.arange(1, n + 1) * dt
        xy = integrate([8.0] * n, [curvature] * n, dt, method="trapezoid")
        errors.append(np.abs(xy - arc(8.0, curvature, t)).max())
    assert errors[0] < 0.5
    assert errors[1] < errors[0] / 3.0 and errors[2] < errors[1] / 3.0  # halving dt quarters the error


def test_paper_method_converges_to_arc_first_order():
    errors = []
    for dt in (0.5, 0.25, 0.125):
        n = int(round(5.0 / dt))
        xy = integrate([8.0] * n, [0.05] * n, dt, method="paper")
        errors.append(np.abs(xy - arc(8.0, 0.05, np.arange(1, n + 1) * dt)).max())
    assert errors[1] < errors[0] / 1.7 and errors[2] < errors[1] / 1.7


def test_left_turn_goes_to_positive_y():
    xy = integrate([5.0] * 10, [0.05] * 10)
    assert np.all(xy[2:, 1] > 0)
    assert estimate_curvature(xy)[5] > 0


@pytest.mark.parametrize("method", ["paper", "trapezoid", "lightemma"])
@pytest.mark.parametrize("curvature", [0.08, -0.03, 0.0, 1e-4])
def test_round_trip_recovers_curvature(curvature, method):
    xy = np.vstack([[0.0, 0.0], integrate([6.0] * 10, [curvature] * 10, method=method)])
    # Equal steps with equal turns lie on a circle whose radius differs from 1/k by O(phi^2),
    # phi = k s dt the turn per step (0.24 rad here at most).
    phi = abs(curvature) * 6.0 * 0.5
    np.testing.assert_allclose(estimate_curvature(xy), curvature, rtol=phi ** 2 / 10 + 1e-9, atol=1e-9)


def test_estimate_curvature_on_closed_form_circle_and_standstill():
    t = np.linspace(0, 4, 9)
    np.testing.assert_allclose(estimate_curvature(arc(5.0, -0.04, t + 0.1)), -0.04, rtol=1e-9)
    assert np.all(estimate_curvature(np.zeros((5, 2))) == 0.0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="lengths differ"):
        integrate([1.0, 2.0], [0.0])
    with pytest.raises(ValueError, match="unknown integration method"):
        integrate([1.0], [0.0], method="euler")
    assert integrate([], []).shape == (0, 2)
