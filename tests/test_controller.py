"""Sliding surface, control law and fixed-time bounds (eqs. 24, 32-39)."""

import math

import numpy as np
import pytest

from auvform_mj.config import scenario
from auvform_mj.laws.bounds import fixed_time_bound, settling_bounds
from auvform_mj.laws.controllers.nfftsm import ControllerParams, nfftsm_control, sliding_surface
from auvform_mj.laws.observers.paper import ObserverParams

DEFAULTS = scenario.load({"scenario": {"name": "t"}, "vehicles": [{"name": "l", "role": "leader"}]})
CTL = DEFAULTS.controller.params
OBS = DEFAULTS.observer.params
assert isinstance(CTL, ControllerParams) and isinstance(OBS, ObserverParams)


@pytest.mark.parametrize("x10, w", [(2.0, 0.7), (0.3, 0.5), (4e-4, 1e-3)])  # |x1| > 1, phi < |x1| < 1, < phi
def test_u1_cancels_the_exact_surface_derivative(x10, w):
    """With d_hat = d, S' = u2 exactly (eq. 40): check by differencing S along a trajectory.

    x1(t) is smooth with x1' = x2 and x2' = u + d - F - eta_d'' (eq. 19); we
    pick x2' freely as a, set the control that the law gives, and compare the
    finite-difference S' with u2 = u - u1. Branches: |x1| above 1, between phi
    and 1, and inside phi.
    """
    t = 0.3
    x1 = lambda s: np.full((1, 3), x10) * np.array([1.0, -0.8, 0.9]) * (1 + 0.1 * np.sin(w * s))  # noqa: E731
    x2 = lambda s: np.full((1, 3), x10) * np.array([1.0, -0.8, 0.9]) * 0.1 * w * np.cos(w * s)  # noqa: E731
    zero = np.zeros((1, 3))
    u, S = nfftsm_control(CTL, x1(t), x2(t), zero, zero, zero)
    # With d = d_hat = F = eta_d'' = 0, x2' = u; the surface derivative is
    # x2' + d/dt[second term]. Split: u1 = -bracket, u2 = u - u1.
    h = 1e-6
    g = lambda s: sliding_surface(CTL, x1(s), x2(s)) - x2(s)  # noqa: E731
    g_dot = (g(t + h) - g(t - h)) / (2 * h)
    u1 = -g_dot
    u2_expected = -(
        CTL.lambda5 * np.abs(S) ** np.where(np.abs(S) > 1, 1 + 35 / 33, 1.0) * np.sign(S)
        + CTL.lambda6 * np.abs(S) ** 0.6 * np.sign(S)
    ) / (CTL.a3 + (1 - CTL.a3) * np.exp(-CTL.b3 * np.abs(S) ** np.where(np.abs(S) >= 1, 2.0, 1.0)))
    np.testing.assert_allclose(u - u1, u2_expected, rtol=1e-5, atol=1e-6 * np.max(np.abs(u)))


def test_control_is_finite_at_the_origin_and_zero_there():
    zero = np.zeros((2, 3))
    u, s = nfftsm_control(CTL, zero, zero, zero, zero, zero)
    assert np.all(u == 0.0) and np.all(s == 0.0)


def test_fixed_time_bound_formula():
    # eq. (24) by hand for the paper gains: mu = 35/33, omega = 9/15.
    mu, om = 35 / 33, 0.6
    expected = 1 / (0.01 * mu) + math.log(1 + 0.01 / (2 ** ((om - 1) / 2) * 2.0)) / (0.01 * (1 - om))
    assert fixed_time_bound(0.01, 2.0, 35, 33, 9, 15) == pytest.approx(expected, rel=1e-14)
    assert expected == pytest.approx(95.7175, abs=1e-4)  # docs/model.md §8: "about 95.7 s"
    b = settling_bounds(OBS, CTL)
    assert b["T"] == pytest.approx(max(b["T0"], b["T1"]) + b["T2"], rel=1e-15)
    assert b["T0"] == b["T1"] == b["T2"] == pytest.approx(expected, rel=1e-14)
