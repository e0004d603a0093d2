"""The paper's claims (docs/model.md §8) on the three shipped paper scenarios, 100 s each.

The three cases run once, as one batched loop (``simulate_many``), and every
assertion below reads that one module-scoped result. Each tolerance is derived
from the numerics it bounds, in the comment beside it.
"""

import math

import numpy as np
import pytest

import auvform_mj as af
from auvform_mj.core.reference import ApfParams, apf_jacobian

CASES = ("paper_case1", "paper_case2", "paper_case3")
APF = ApfParams(0.1, 2.5, 3.5)
SPACING = APF.equilibrium_distance()  # r* = 4.0165322838... m
H = 1e-3  # physics and control period of the paper cases, s
LOG = 0.01  # recording period (output.log_every = 10 steps), s
ONSETS = (20.0, 28.0, 30.0)  # the faults' "after" times (every vehicle)
#: Settling times (0.01) as the README's results table documents them.
SETTLING = {"paper_case1": 1.12, "paper_case2": 2.32, "paper_case3": 1.83}


@pytest.fixture(scope="module")
def runs():
    scns = [af.load(c) for c in CASES]
    for s in scns:  # the constants this file derives its tolerances from
        f, sc = s.formation, s.scenario
        assert (f.a, f.b, f.c, sc.timestep, sc.control_every, s.output.log_every) == (APF.a, APF.b, APF.c, H, 1, 10)
    out = af.simulate_many(scns)
    assert [r.scenario.name for r in out] == list(CASES)
    assert all(r.diverged is None for r in out)
    return dict(zip(CASES, out))


def apf_radius(r0: float, h: float, steps: int) -> float:
    """The APF offset's radius after ``steps`` control periods, from the scalar radial flow.

    A follower offset that starts on a ray stays on it (the gradient of eq. 7
    is radial), so its radius obeys ``r' = -(a - b r exp(-r^2/c))``; the
    reference stage integrates the flow with forward Euler at the control
    period, and so does this independent scalar recursion.
    """
    r = r0
    for _ in range(steps):
        r -= h * (APF.a - APF.b * r * math.exp(-r * r / APF.c))
    return r


@pytest.fixture(scope="module")
def r_ref():
    return apf_radius(5.0, H, 100_000)  # |(-4, +-3)| = 5 m, to t = 100 s


def test_apf_radial_error_decays_at_the_linearised_rate():
    # Near r* the radial error decays at lambda = b exp(-r*^2/c) (2 r*^2/c - 1) = 0.2046 /s
    # (the radial eigenvalue of apf_jacobian there). Between 50 and 100 s the error is <= 1e-4 m,
    # so the quadratic term changes the rate by ~1e-4 relative; Euler at h shifts it by lambda h / 2 = 1e-4.
    lam = APF.b * math.exp(-(SPACING**2) / APF.c) * (2 * SPACING**2 / APF.c - 1)
    e = np.array([[-0.8, 0.6]]) * SPACING
    radial = e[0] / SPACING
    assert radial @ apf_jacobian(e, APF)[0, :, 0, :] @ radial == pytest.approx(lam, rel=1e-9)
    e50, e100 = apf_radius(5.0, H, 50_000) - SPACING, apf_radius(5.0, H, 100_000) - SPACING
    assert 0 < e100 < e50 < 2e-4
    assert math.log(e50 / e100) / 50.0 == pytest.approx(lam, rel=1e-3)


@pytest.mark.slow  # the module's runs: ~30 s of simulation (3 x 10^5 steps of 9 vehicles), shared
@pytest.mark.parametrize("case", CASES)
def test_formation_spacing_and_isosceles_triangle(runs, r_ref, case):
    run = runs[case]
    eta, x1 = run.series["eta"][-1], run.series["x1"][-1]
    assert run.t[-1] == pytest.approx(100.0, abs=1e-12)
    i_lead = run.roles.index("leader")
    # eta = eta_d + x1 and eta_d(follower) - eta_d(leader) = the APF offset, so each leg differs
    # from the APF radius r_ref by at most the difference of follower and leader tracking errors.
    # Those are common mode (same w(t) in acceleration units, same relative model error): < 1e-12 m.
    track = np.abs(x1[:, :2] - x1[i_lead, :2]).max(axis=1) * math.sqrt(2) + 1e-12
    legs = []
    for i, name in enumerate(run.names):
        if i == i_lead:
            continue
        d = run.metrics["vehicles"][name]["final_distance_to_leader_m"]
        assert d == pytest.approx(np.linalg.norm(eta[i, :2] - eta[i_lead, :2]), abs=1e-15)
        assert abs(d - r_ref) <= track[i], (name, d - r_ref)
        legs.append((i, d))
    assert track.max() < 1e-10
    # Claim 1: the legs settle at the APF equilibrium 4.016532 m. The APF leaves r_ref - r* = 3.62e-9 m
    # at 100 s (test above), so 1e-8 m is the tolerance the numerics justify (the old one was 1 mm).
    for _, d in legs:
        assert abs(d - SPACING) < 1e-8
        assert round(d, 6) == 4.016532  # README table
    # Isosceles: both legs equal r_ref to within their own tracking differences.
    (i1, d1), (i2, d2) = legs
    assert abs(d1 - d2) <= track[i1] + track[i2]
    # The APF offsets live in the earth frame (docs/model.md §5) and keep their initial rays
    # (-4, +-3)/5: the followers sit mirror-symmetric about the earth x axis through the leader.
    rel = eta[[i1, i2], :2] - eta[i_lead, :2]
    np.testing.assert_allclose(rel[0], [-0.8 * r_ref, 0.6 * r_ref], rtol=0, atol=track[i1])
    np.testing.assert_allclose(rel[1], [-0.8 * r_ref, -0.6 * r_ref], rtol=0, atol=track[i2])


@pytest.mark.slow  # the module's runs: ~30 s of simulation (3 x 10^5 steps of 9 vehicles), shared
@pytest.mark.parametrize("case", CASES)
def test_settling_time_is_the_documented_one_and_within_the_fixed_time_bound(runs, case):
    run = runs[case]
    bound = run.metrics["bounds_s"]["T"]
    assert bound == pytest.approx(191.435, abs=1e-3)  # eq. (24) twice for the paper gains: 2 x 95.7175 s
    for i, name in enumerate(run.names):
        if run.roles[i] != "follower":
            continue
        ts = run.metrics["vehicles"][name]["settling_time_s"]
        # Claim 2, pinned: settling is read on the 10 ms recording grid, so ts is quantised to LOG;
        # the envelope max|x1| crosses 0.01 with slope ~0.12 m/s (0.0012 per sample), so only a
        # change in the dynamics (not round-off, ~1e-12 m) can move the crossing by one sample.
        assert abs(ts - SETTLING[case]) <= LOG + 1e-9, (name, ts)
        assert ts < bound
        # And it is the definition's time: above 0.01 one sample before, below it from ts on.
        env = np.abs(run.series["x1"][:, i]).max(axis=1)
        k = int(np.searchsorted(run.t, ts - 1e-9))
        assert env[k - 1] >= 0.01 and np.all(env[k:] < 0.01)


@pytest.mark.slow  # the module's runs: ~30 s of simulation (3 x 10^5 steps of 9 vehicles), shared
@pytest.mark.parametrize("case", CASES)
def test_faults_act_as_eq_12_and_do_not_break_the_formation(runs, case):
    run = runs[case]
    t, x1, cmd, app = run.t, run.series["x1"], run.series["tau_cmd"], run.series["tau_applied"]
    # Eq. (12) on every recorded sample: tau = E(t) tau_A + bias, E switching from the first step after
    # each onset (yaw 0.9 after 20 s, sway 1.15 after 28 s, surge 1.2 after 30 s; bias 0.3, 0.4, 0.2 all
    # run). One multiply and one add: equal to within one rounding of |tau| (< 1e-12 N for |tau| < 1e3).
    E = np.ones((len(t), 3))
    E[t > 30.0, 0], E[t > 28.0, 1], E[t > 20.0, 2] = 1.2, 1.15, 0.9
    expected = E[:, None, :] * cmd + np.array([0.3, 0.4, 0.2])
    np.testing.assert_allclose(app, expected, rtol=1e-15, atol=1e-12)

    # Claim 4: after the onsets the formation error stays at its pre-fault level plus what one
    # unobserved jump can do. The observer lags one control period (docs/model.md §6), so a jump
    # Delta in the composite disturbance acts uncancelled for one period and kicks x2 by h Delta;
    # on the surface (|x1| < phi) S = x2 + c x1 with c = lambda3 + lambda4 sigma1, so x1' = S - c x1
    # and the kick moves x1 by at most h Delta / c.
    phi, k4 = 1e-3, 9 / 15
    c = 0.01 + 2.0 * (2 - k4) * phi ** (k4 - 1)  # 44.35 /s
    d = run.series["d_true"]
    jumps = [np.abs(d[np.searchsorted(t, on) + 1] - d[np.searchsorted(t, on)]).max() for on in ONSETS]
    pre = np.abs(x1[(t >= 10.0) & (t <= 20.0)]).max()
    late = np.abs(x1[t > 20.0]).max()
    assert 0.05 < max(jumps) < 0.2  # the jumps are real: ~0.1 rad/s^2 (yaw at 20 s), 0.08 m/s^2 (sway at 28 s)
    assert pre < 1e-6
    assert late <= pre + H * max(jumps) / c, (late, pre)
    assert late < 1e-6 and f"{late:.1e}" == "6.8e-07"  # README table: max |x1| after 20 s


@pytest.mark.slow  # the module's runs: ~30 s of simulation (3 x 10^5 steps of 9 vehicles), shared
@pytest.mark.parametrize("case", CASES)
def test_observer_error_is_the_one_period_lag(runs, case):
    run = runs[case]
    t, d = run.t, run.series["d_true"]
    # Once its transient has decayed (rate >= gamma3 gamma2 = 36 /s: gone by 10 s) the estimate is
    # last period's disturbance, d_hat_k = d_{k-1} (docs/model.md §6), so d_hat - d = -h d' + O(h^2 d'').
    # Predict its RMS from the recorded d_true's derivative (central differences on the 10 ms grid),
    # away from the fault onsets, where d jumps and its sampled derivative means nothing.
    late = t >= 10.0
    for on in ONSETS:
        late &= np.abs(t - on) > 2.5 * LOG
    predicted = np.sqrt(np.mean((H * np.gradient(d, t, axis=0)[late]) ** 2, axis=0))
    for i, name in enumerate(run.names):
        rms = np.array(run.metrics["vehicles"][name]["observer_rms"])  # over every t >= 10 s
        # 3 %: the 10 ms difference misses d's fast content (measured 0.2 % in x, y and 1.2 % in psi),
        # and the metrics' RMS includes the three onset samples (+0.25 %).
        np.testing.assert_allclose(rms, predicted[i], rtol=0.03, err_msg=name)
        assert np.all(rms < 2.5e-4)  # README table: 1.2e-4, 1.9e-4, 3.6e-5 m/s^2
    # The disturbance is real (the paper's w(t) is O(1) m/s^2): the estimate is not trivially small.
    assert np.max(np.abs(d[t > 10])) > 0.5
