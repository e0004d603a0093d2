"""The discrete fixed-time observer (docs/model.md §6) on a known disturbance.

With the measured x2' from backward differences, docs/model.md §6 predicts exactly

    d_hat_k = d_{k-1} + xt_{k-1},   xt_k = xt_{k-1} - h (g3 g2 xt + (l1 sig^k1(xt) + l2 sig^k2(xt)) / N1(xt)),

with xt_0 = -gamma1 x2(0): the estimate lags one period and its transient
decays at rate >= gamma3 gamma2 independently of d.
"""

import numpy as np

from auvform_mj.config import scenario
from auvform_mj.core.primitives import fast_gain, sig, switch_exponent
from auvform_mj.laws.observers.paper import ObserverParams, observer_init, observer_update

OBS = scenario.load({"scenario": {"name": "t"}, "vehicles": [{"name": "l", "role": "leader"}]}).observer.params
assert isinstance(OBS, ObserverParams)


def d_of(t):
    return np.array([[2 * np.sin(0.1 * t), 1.5 * np.sin(0.2 * t) + 0.3, np.sin(0.05 * t) + 0.2 * np.sign(t - 5.0)]])


def g_of(t):
    return np.array([[np.cos(t), -0.5, 0.2 * np.sin(3 * t)]])


def test_observer_tracks_known_disturbance_as_predicted():
    h, steps = 1e-3, 10_000
    x2 = np.array([[0.5, -0.3, 0.1]])
    st = observer_init(x2)
    g_prev = g_of(0.0)
    p = OBS
    xt = -p.gamma1 * x2  # docs/model.md §6: xt starts at -gamma1 x2(0)
    errs, lagged = [], []
    for k in range(1, steps + 1):
        t_prev = (k - 1) * h
        # Exact discrete plant of eq. (19): x2_k = x2_{k-1} + h (g + d) over the last period.
        x2 = x2 + h * (g_of(t_prev) + d_of(t_prev))
        d_hat, st = observer_update(p, st, x2, g_prev, h)
        g_prev = g_of(k * h)
        np.testing.assert_allclose(d_hat - d_of(t_prev), xt, rtol=0, atol=1e-9)
        k1 = switch_exponent(xt, p.m1, p.n1)
        reach = (p.lambda1 * sig(xt, k1) + p.lambda2 * sig(xt, p.p1 / p.q1)) / fast_gain(xt, p.a1, p.b1, p.c1)
        xt = xt - h * (p.gamma3 * p.gamma2 * xt + reach)
        errs.append((d_hat - d_of(k * h))[0])
        lagged.append((d_hat - d_of(t_prev))[0])
    errs, lagged = np.array(errs), np.array(lagged)
    t = np.arange(1, steps + 1) * h
    # Converged after 1 s: what is left is the one-period lag, |d_k - d_{k-1}| <= h max|d'| (~2e-4 here),
    # except at the step of the jump in d at t = 5 s.
    late = (t > 1.0) & (np.abs(t - 5.0) > 2 * h)
    assert np.max(np.abs(errs[late])) < h * 0.31
    # The transient started at gamma1 |x2(0)| = 1 and decayed by more than exp(-gamma3 gamma2 * 0.5 s).
    assert np.max(np.abs(errs[:5])) > 0.5
    assert np.max(np.abs(lagged[(t > 0.5) & (t < 1.0)])) < 1e-6
