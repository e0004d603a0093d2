"""Leader path derivatives and the APF reference (eqs. 3-9, docs/model.md §5) against finite differences."""

import numpy as np
import pytest

from auvform_mj.core.reference import ApfParams, HarmonicSeries, apf_flow, apf_gradient, apf_jacobian

RNG = np.random.default_rng(11)
PAPER = ApfParams(0.1, 2.5, 3.5)


def J(delta, p):
    """The potential whose gradient eq. (7)-(8) gives: a|e| + (bc/2) exp(-|e|^2/c) + pair terms."""
    r = np.linalg.norm(delta, axis=1)
    val = np.sum(p.a * r + 0.5 * p.b * p.c * np.exp(-(r**2) / p.c))
    if p.follower_repulsion:
        for i in range(len(delta)):
            for j in range(i + 1, len(delta)):
                d = delta[i] - delta[j]
                val += 0.5 * p.b * p.c * np.exp(-(d @ d) / p.c)
    return val


@pytest.mark.parametrize("rep", [False, True])
def test_gradient_and_hessian_match_finite_differences(rep):
    p = ApfParams(0.1, 2.5, 3.5, rep)
    eps = 1e-6
    for _ in range(20):
        delta = RNG.uniform(-6, 6, size=(3, 2))
        g = apf_gradient(delta, p)
        H = apf_jacobian(delta, p)
        for i in range(3):
            for a in range(2):
                dp, dm = delta.copy(), delta.copy()
                dp[i, a] += eps
                dm[i, a] -= eps
                # Gradient of the potential (central difference, error ~ eps^2).
                assert g[i, a] == pytest.approx((J(dp, p) - J(dm, p)) / (2 * eps), abs=1e-7)
                # Hessian column against differences of the analytic gradient.
                np.testing.assert_allclose(
                    H[:, :, i, a], (apf_gradient(dp, p) - apf_gradient(dm, p)) / (2 * eps), atol=1e-7
                )


@pytest.mark.parametrize("rep", [False, True])
def test_flow_second_derivative_is_the_time_derivative_of_the_first(rep):
    p = ApfParams(0.1, 2.5, 3.5, rep)
    delta = np.array([[-4.0, 3.0], [-4.0, -3.0], [1.0, 5.0]])
    d1, d2 = apf_flow(delta, p)
    h = 1e-6
    fp, _ = apf_flow(delta + h * d1, p)
    fm, _ = apf_flow(delta - h * d1, p)
    np.testing.assert_allclose(d2, (fp - fm) / (2 * h), atol=1e-9)


def test_equilibrium_is_the_papers_4_m_spacing():
    # docs/model.md §5: a = b r exp(-r^2/c) has its stable root at 4.0165 m.
    r = PAPER.equilibrium_distance()
    assert r == pytest.approx(4.0165, abs=5e-5)
    e = np.array([[r * 0.6, -r * 0.8]])
    assert np.linalg.norm(apf_gradient(e, PAPER)) < 1e-12
    # Stable: the radial gradient grows outward.
    assert apf_gradient(e * 1.01, PAPER) @ e[0] > 0 > apf_gradient(e * 0.99, PAPER) @ e[0]


def test_harmonic_series_derivatives_match_finite_differences():
    axes = [
        [{"c0": 1.0, "c1": 0.1}, {"cos": 2.0, "omega": 0.3, "phase": 0.4}],
        [{"c0": -2.0, "cos": 2.0, "omega": 0.1}, {"sin": 0.5, "omega": 1.7}],
        [{"c0": 2.5, "c1": 0.01, "sin": 0.2, "cos": -0.3, "omega": 0.05, "phase": -1.0}],
    ]
    hs = HarmonicSeries.from_terms(axes)
    for t in RNG.uniform(0, 100, 10):
        d = hs.evaluate(t, 3)
        eps = 1e-4
        for j in range(3):
            fd = (hs.evaluate(t + eps, 3)[j] - hs.evaluate(t - eps, 3)[j]) / (2 * eps)
            np.testing.assert_allclose(d[j + 1], fd, atol=1e-7)
    # The paper's path (docs/model.md §5) at t = 10.
    paper = HarmonicSeries.from_terms([[{"c1": 0.1}], [{"c0": -2, "cos": 2, "omega": 0.1}], [{"c0": 2.5, "c1": 0.01}]])
    np.testing.assert_allclose(paper.evaluate(10.0, 0)[0], [1.0, 2 * np.cos(1.0) - 2, 2.6], rtol=1e-15)
