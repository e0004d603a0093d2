"""Math primitives: sig, N, switching exponents, Sc, rotations (Sec. 2.1, eqs. 10, 33)."""

import numpy as np
import pytest

from auvform_mj.core.primitives import (
    fast_gain,
    fast_gain_dx,
    rotate,
    rotate_t,
    rotation_matrix,
    sig,
    skew_times,
    switch_exponent,
    terminal_smooth,
    wrap_angle,
)

RNG = np.random.default_rng(7)


def test_sig_values_and_oddness():
    x = np.array([-8.0, -0.25, 0.0, 0.25, 8.0])
    np.testing.assert_allclose(sig(x, 1 / 3), [-2.0, -(0.25 ** (1 / 3)), 0.0, 0.25 ** (1 / 3), 2.0], rtol=1e-15)
    y = RNG.normal(size=100) * 5
    np.testing.assert_array_equal(sig(-y, 0.6), -sig(y, 0.6))
    np.testing.assert_allclose(sig(y, 1.0), y, rtol=0, atol=0)


def test_fast_gain_range_branches_and_continuity():
    a, b, c = 0.8, 10.0, 2
    x = np.linspace(-5, 5, 10001)
    n = fast_gain(x, a, b, c)
    # (a, 1] in exact arithmetic; far out exp(-b x^2) underflows below a's ulp.
    assert np.all(n >= a) and np.all(n <= 1.0) and np.all(n[np.abs(x) < 1.5] > a)
    assert fast_gain(np.array([0.0]), a, b, c)[0] == 1.0
    # |x| < 1 uses c' = 1, |x| >= 1 uses c' = c (Lemma 1).
    assert fast_gain(np.array([0.5]), a, b, c)[0] == pytest.approx(a + (1 - a) * np.exp(-b * 0.5), rel=1e-15)
    assert fast_gain(np.array([1.5]), a, b, c)[0] == pytest.approx(a + (1 - a) * np.exp(-b * 1.5**2), rel=1e-15)
    # Continuous at |x| = 1: both branches give exp(-b).
    lo, hi = fast_gain(np.array([1 - 1e-12, 1 + 1e-12]), a, b, c)
    assert abs(lo - hi) < 1e-9


def test_fast_gain_slope_matches_finite_difference():
    a, b, c = 0.8, 10.0, 2
    x = np.concatenate([RNG.uniform(0.05, 0.95, 50), RNG.uniform(1.05, 3, 50)]) * RNG.choice([-1, 1], 100)
    eps = 1e-6
    fd = (fast_gain(x + eps, a, b, c) - fast_gain(x - eps, a, b, c)) / (2 * eps)
    # Central differences: error ~ eps^2 |N'''| ~ 1e-12 * b^3 = 1e-9.
    np.testing.assert_allclose(fast_gain_dx(x, a, b, c), fd, rtol=0, atol=1e-7)


def test_switch_exponent():
    k = switch_exponent(np.array([-3.0, -0.5, 0.0, 0.5, 1.0, 3.0]), 35, 33)
    np.testing.assert_allclose(k, [1 + 35 / 33, 1, 1, 1, 1 + 35 / 66, 1 + 35 / 33], rtol=1e-15)


@pytest.mark.parametrize("k4, phi", [(0.6, 1e-3), (9 / 15, 0.05), (3 / 5, 0.2)])
def test_terminal_smooth_continuous_with_continuous_slope(k4, phi):
    for side in (1.0, -1.0):
        xin, xout = side * phi * (1 - 1e-10), side * phi * (1 + 1e-10)
        (s_in, s_out), (p_in, p_out) = terminal_smooth(np.array([xin, xout]), k4, phi)
        assert abs(s_in - s_out) < 1e-9 * phi**k4
        assert abs(p_in - p_out) < 1e-6 * phi ** (k4 - 1)
    # Outside phi it is sig^k4; inside, its slope is finite at 0 (the point of eq. 33).
    x = np.array([-2.0, -0.5, 0.5, 2.0]) * max(phi, 0.5)
    np.testing.assert_allclose(terminal_smooth(x, k4, phi)[0], sig(x, k4), rtol=1e-14)
    sc0, p0 = terminal_smooth(np.array([0.0]), k4, phi)
    assert sc0[0] == 0.0 and np.isfinite(p0[0]) and p0[0] == pytest.approx((2 - k4) * phi ** (k4 - 1), rel=1e-14)
    # Slope equals the finite difference everywhere.
    xs = RNG.uniform(-3 * phi, 3 * phi, 200)
    xs = xs[np.abs(np.abs(xs) - phi) > 1e-3 * phi]
    eps = phi * 1e-7
    fd = (terminal_smooth(xs + eps, k4, phi)[0] - terminal_smooth(xs - eps, k4, phi)[0]) / (2 * eps)
    np.testing.assert_allclose(terminal_smooth(xs, k4, phi)[1], fd, rtol=1e-5)


def test_rotation_identities():
    psi = RNG.uniform(-10, 10, 50)
    v = RNG.normal(size=(50, 3))
    r = RNG.normal(size=50)
    for i in range(50):
        R = rotation_matrix(psi[i])
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-15)
        np.testing.assert_allclose(rotate(psi[i : i + 1], v[i : i + 1])[0], R @ v[i], atol=1e-14)
        S = np.array([[0, -r[i], 0], [r[i], 0, 0], [0, 0, 0]])
        # R^T S R = S (Sec. 2.2.2) and R' = R S: finite difference of R along psi' = r.
        np.testing.assert_allclose(R.T @ S @ R, S, atol=1e-14)
        eps = 1e-7
        Rdot = (rotation_matrix(psi[i] + eps * r[i]) - rotation_matrix(psi[i] - eps * r[i])) / (2 * eps)
        np.testing.assert_allclose(Rdot, R @ S, atol=1e-7 * (1 + abs(r[i])))
        np.testing.assert_allclose(skew_times(r[i : i + 1], v[i : i + 1])[0], S @ v[i], atol=1e-15)
    np.testing.assert_allclose(rotate_t(psi, rotate(psi, v)), v, atol=1e-14)


def test_wrap_angle_interval():
    a = np.array([np.pi, -np.pi, 3 * np.pi, 0.1 - 4 * np.pi, -0.2])
    w = wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    np.testing.assert_allclose(w, [np.pi, np.pi, np.pi, 0.1, -0.2], atol=1e-12)
