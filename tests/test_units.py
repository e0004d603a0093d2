"""Unit tests: the baseline laws in closed form, the tuning protocol on a stand-in, the fault
timeline, the sensors' sample-and-hold and noise, the law registry and the law protocols.

Everything here is cheap: the few simulations run for well under a second of model time.
"""

import dataclasses
import math
import tomllib
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import pytest

import auvform_mj as af
from auvform_mj.core.faults import FaultSchedule, fault_events, fault_onsets, first_step_after
from auvform_mj.laws import registry
from auvform_mj.laws.controllers.ntsm import NTSMParams, ntsm_control
from auvform_mj.laws.controllers.pd import PD, PDParams, pd_control
from auvform_mj.laws.controllers.smc import SMCParams, smc_control
from auvform_mj.laws.gains import gain, positive
from auvform_mj.sim.stages.sense import Sensors
from auvform_mj.sweeps import tuning

RNG = np.random.default_rng(3)
H = 1e-3


# ----------------------------------------------------------------- baseline laws
def closed_loop(law, p, x1, x2, d, F, eta_d_ddot):
    """``(x1', x2')`` of eq. (19) with ``d_hat = d``: ``x2' = u - F - eta_d'' + d``."""
    u, _ = law(p, x1, x2, d, F, eta_d_ddot)
    return x2, u - F - eta_d_ddot + d


def rk4(law, p, x1, x2, consts, dt, steps):
    """Classic RK4 of the closed loop (the laws are smooth where it is used, or nearly: see SMC)."""
    out = [(x1, x2)]
    for _ in range(steps):
        k1 = closed_loop(law, p, x1, x2, *consts)
        k2 = closed_loop(law, p, x1 + dt / 2 * k1[0], x2 + dt / 2 * k1[1], *consts)
        k3 = closed_loop(law, p, x1 + dt / 2 * k2[0], x2 + dt / 2 * k2[1], *consts)
        k4 = closed_loop(law, p, x1 + dt * k3[0], x2 + dt * k3[1], *consts)
        x1 = x1 + dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        x2 = x2 + dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        out.append((x1, x2))
    return out


def random_inputs(n=2):
    """Initial errors and constant d (= d_hat), F, eta_d'' that the law must cancel, each (n, 3)."""
    return RNG.uniform(-2, 2, (n, 3)), RNG.uniform(-1, 1, (n, 3)), tuple(RNG.uniform(-3, 3, (3, n, 3)))


@pytest.mark.parametrize("kp, kd", [(27.282334, 10.446499), (16.0, 8.0), (9.0, 1.2)])  # shipped, critical, underdamped
def test_pd_gives_the_exact_second_order_decay(kp, kd):
    # With d_hat = d the loop is x1'' + kd x1' + kp x1 = 0, whatever d, F and eta_d'' are.
    p = PDParams(kp=kp, kd=kd)
    x10, x20, consts = random_inputs()
    dt, steps = 1e-3, 2000
    traj = rk4(pd_control, p, x10, x20, consts, dt, steps)
    l1, l2 = np.roots([1.0, kd, kp]).astype(complex)
    for k in (500, 1000, 2000):
        t = k * dt
        if kd * kd == 4 * kp:  # critically damped, w = kd/2: (x10 + (x20 + w x10) t) e^{-w t}
            exact = (x10 + (x20 + kd / 2 * x10) * t) * math.exp(-kd / 2 * t)
        else:  # roots l1 != l2 (complex when underdamped)
            exact = (((x20 - l2 * x10) * np.exp(l1 * t) - (x20 - l1 * x10) * np.exp(l2 * t)) / (l1 - l2)).real
        # RK4's global error ~ (wn dt)^4 |x| t ~ 1e-9 for wn = 5.2 /s, dt = 1 ms.
        np.testing.assert_allclose(traj[k][0], exact, rtol=0, atol=1e-8)
    # The PD object is the same function behind the Controller protocol.
    x1, x2 = traj[7]
    out = PD(p).compute(0.0, x1, x2, *consts)
    np.testing.assert_array_equal(out.u, pd_control(p, x1, x2, *consts)[0])
    np.testing.assert_array_equal(out.s, x2 + (kp / kd) * x1)


def test_smc_reaches_the_boundary_layer_at_rate_k_then_decays_at_k_over_eps():
    # With d_hat = d: s' = x2' + c x2 = -k sat(s/eps). Outside the layer |s| falls linearly at k;
    # it reaches eps at t_r = (|s0| - eps)/k, then s = eps e^{-(k/eps)(t - t_r)} and never leaves.
    p = SMCParams()  # shipped: c = k = 4.784369, eps = 0.1
    x10 = np.array([[0.3, -0.2, 0.1]])
    x20 = np.array([[0.4, -0.5, 0.2]])  # s0 = x20 + c x10: 1.835, -1.457, 0.678, all outside the layer
    consts = tuple(RNG.uniform(-3, 3, (3, 1, 3)))
    dt, steps = 1e-4, 6000
    traj = rk4(smc_control, p, x10, x20, consts, dt, steps)
    s = np.array([smc_control(p, x1, x2, *consts)[1][0] for x1, x2 in traj])
    s0 = s[0]
    np.testing.assert_allclose(s0, x20[0] + p.c * x10[0], rtol=1e-15)
    t = np.arange(steps + 1) * dt
    t_r = (np.abs(s0) - p.eps) / p.k
    exact = np.where(
        t[:, None] < t_r,
        s0 - np.sign(s0) * p.k * t[:, None],
        np.sign(s0) * p.eps * np.exp(-(p.k / p.eps) * np.clip(t[:, None] - t_r, 0, None)),
    )
    # RK4 is exact on the linear reaching phase; the kink at |s| = eps costs O(k dt^2) once (~5e-8).
    np.testing.assert_allclose(s, exact, rtol=0, atol=1e-6)
    for j in range(3):  # boundary-layer invariance: once inside, |s| <= eps for good
        inside = np.nonzero(np.abs(s[:, j]) <= p.eps)[0][0]
        assert np.all(np.abs(s[inside:, j]) <= p.eps * (1 + 1e-12))


def test_ntsm_surface_derivative_is_the_reaching_term_alone():
    # s = x1 + sig^g(x2)/beta, so along the loop s' = x2 + (g/beta)|x2|^(g-1) x2'. The control's
    # -(beta/g) sig^(2-g)(x2) cancels the x2 term exactly, leaving s' = -(g k/beta)|x2|^(g-1) sat(s/eps).
    p = NTSMParams()  # shipped: beta = k = 2.741568, g = 5/3, eps = 0.05
    g = p.p / p.q
    x1 = RNG.uniform(-1, 1, (40, 3))
    x2 = RNG.uniform(0.05, 1.5, (40, 3)) * RNG.choice([-1, 1], (40, 3))  # away from x2 = 0 (sig^g'' ~ |x2|^(-1/3))
    consts = tuple(RNG.uniform(-3, 3, (3, 40, 3)))
    u, s = ntsm_control(p, x1, x2, consts[0], *consts[1:])
    np.testing.assert_allclose(s, x1 + np.sign(x2) * np.abs(x2) ** g / p.beta, rtol=1e-14)
    x1_dot, x2_dot = closed_loop(ntsm_control, p, x1, x2, *consts)
    eps = 1e-6
    surf = lambda a, b: ntsm_control(p, a, b, *consts)[1]  # noqa: E731
    s_dot = (surf(x1 + eps * x1_dot, x2 + eps * x2_dot) - surf(x1 - eps * x1_dot, x2 - eps * x2_dot)) / (2 * eps)
    expected = -(g * p.k / p.beta) * np.abs(x2) ** (g - 1) * np.clip(s / p.eps, -1, 1)
    # Central difference: error ~ eps^2 |s'''| ~ 1e-12 * |x2|^(g-3) <= 1e-8 at |x2| >= 0.05.
    np.testing.assert_allclose(s_dot, expected, rtol=1e-6, atol=1e-7)
    # Nonsingular: at x2 = 0 the control is finite (exponent 2 - g = 1/3 > 0) and s = x1.
    zero = np.zeros((1, 3))
    u0, s0 = ntsm_control(p, x1[:1], zero, zero, zero, zero)
    assert np.all(np.isfinite(u0)) and np.array_equal(s0, x1[:1])


def test_ntsm_exponent_rule_names_the_key():
    with pytest.raises(af.ScenarioError, match=r"^controller\.ntsm\.p = 7: p/q must lie in \(1, 2\) \(q = 3\)$"):
        af.load("paper_case1", {"controller.ntsm.p": 7})


# --------------------------------------------------------------------- tuning
def test_tuning_maps_one_rate_to_the_documented_gains():
    w = 3.7
    pd = tuning.gains("pd", w, {"kp": 1.0, "kd": 1.0})
    # Critically damped: s^2 + kd s + kp = (s + w)^2, a double root at -w.
    assert pd == {"kp": w * w, "kd": 2 * w}
    np.testing.assert_allclose(np.roots([1, pd["kd"], pd["kp"]]), [-w, -w], rtol=1e-6)
    assert tuning.gains("smc", w, {"c": 0.0, "k": 0.0, "eps": 0.1}) == {"c": w, "k": w, "eps": 0.1}
    assert tuning.gains("ntsm", w, {"beta": 0, "p": 5, "q": 3, "k": 0, "eps": 0.05}) == {
        "beta": w,
        "p": 5,
        "q": 3,
        "k": w,
        "eps": 0.05,
    }
    with pytest.raises(ValueError, match="unknown baseline 'nfftsm'"):
        tuning.gains("nfftsm", w, {})
    # The shipped baseline gains came from that map (rounded to 6 decimals by as_toml).
    pdp = PDParams()
    assert pdp.kd**2 == pytest.approx(4 * pdp.kp, rel=1e-6)
    assert SMCParams().c == SMCParams().k and NTSMParams().beta == NTSMParams().k


def stand_in(target=1.12, scale=5.6, floor=0.8):
    """A cheap settling(): the paper law settles in ``target``; a baseline of rate w in
    ``scale / w`` (so the matching rate is ``scale / target`` = 5 /s), never below ``floor``."""
    calls = []

    def settling(scn):
        kind = scn["controller"]["kind"]
        if kind == "nfftsm":
            return target
        g = scn["controller"][kind]
        w = math.sqrt(g["kp"]) if kind == "pd" else (g["c"] if kind == "smc" else g["beta"])
        calls.append((kind, w))
        return None if w < floor else scale / w

    return settling, calls


def test_tuning_bisection_finds_the_smallest_matching_rate(monkeypatch):
    settling, calls = stand_in()
    monkeypatch.setattr(tuning, "settling", settling)
    iters = 10
    res = tuning.tune(iters=iters)
    assert res["target_s"] == 1.12 and res["scenario"] == "paper_case1" and res["duration_s"] == 10.0
    # The scan brackets w* = 5 between grid points a factor (200/0.5)^(1/12) = 1.65 apart; each
    # bisection halves the bracket in log w, and the answer is its upper (not slower) end.
    width = math.log(200 / 0.5) / 12 / 2**iters
    for kind in tuning.BASELINES:
        w = res[kind]["omega"]
        assert 5.0 <= w <= 5.0 * math.exp(width) * (1 + 1e-12), (kind, w)
        assert res[kind]["settling_s"] == pytest.approx(5.6 / w, rel=1e-15) and res[kind]["settling_s"] <= 1.12
        assert res[kind]["gains"] == tuning.gains(kind, w, af.load("paper_case1").to_dict()["controller"][kind])
        assert sum(1 for k, _ in calls if k == kind) == 13 + iters  # the scan, then the bisection
    # as_toml writes [controller.<kind>] tables that a scenario accepts as they are.
    doc = tomllib.loads(tuning.as_toml(res))
    assert doc["controller"]["pd"]["kp"] == round(res["pd"]["gains"]["kp"], 6)
    scn = af.load("paper_case1", {f"controller.{k}": v for k, v in doc["controller"].items()})
    assert scn.controller.tables["ntsm"].beta == round(res["ntsm"]["omega"], 6)


def test_tuning_says_when_no_rate_reaches_the_target(monkeypatch):
    settling, _ = stand_in(scale=1e6)  # every baseline far slower than the paper law
    monkeypatch.setattr(tuning, "settling", settling)
    with pytest.raises(RuntimeError, match=r"pd: no rate in \[0.5, 200.0\] 1/s reaches 1.120 s on paper_case1"):
        tuning.tune(kinds=("pd",))


# ------------------------------------------------------------- fault timeline
@pytest.mark.parametrize(
    "t0, h, k",
    [
        (0.3, 0.1, 4),  # 0.3 / 0.1 = 2.9999999999999996: still "at" step 3, so it applies from 4
        (0.7, 0.1, 8),  # 6.999999999999999
        (0.0, 1e-3, 1),  # an event "after 0" applies from the first step after t = 0
        (20.0, 1e-3, 20001),
        (28.0, 1e-3, 28001),
        (30.0, 1e-3, 30001),
        (0.0305, 1e-3, 31),  # between steps: the next one
        (3 * 0.1 * (1 - 5e-10), 0.1, 4),  # within the 1e-9 relative snap: counts as 0.3
        (3 * 0.1 * (1 - 5e-9), 0.1, 3),  # beyond it: genuinely before step 3
        (3 * 0.1 * (1 + 5e-9), 0.1, 4),
    ],
)
def test_first_step_after_edge_cases(t0, h, k):
    assert first_step_after(t0, h) == k


EVENTS = [  # file order matters where two land on one step and channel
    {"after": 0.0104, "channel": "sway", "effectiveness": 0.5},
    {"after": 0.0108, "channel": "sway", "effectiveness": 0.6, "bias": 2.0},  # same step 11: 0.6 wins
    {"after": 0.02, "channel": "yaw", "effectiveness": 0.7, "bias": -1.0},  # 0.02 exactly: from step 21
    {"after": 0.0305, "channel": "surge", "bias": 5.0},
]
OWN = {
    "effectiveness": [0.9, 1.0, 1.0],
    "bias": [0.0, 0.1, 0.0],
    "events": [{"after": 0.015, "channel": "surge", "effectiveness": 1.3}],
}


def fault_scenario(duration=0.05):
    return af.load(
        "paper_case1",
        {"scenario.duration": duration, "output.log_every": 1, "faults.events": EVENTS, "vehicles[1].faults": OWN},
    )


def expected_timeline(scn, k):
    """``(E, bias)`` ``(n, 3)`` at step ``k`` by brute force in exact decimal arithmetic: every event
    whose ``after`` lies strictly before ``k h``, applied in file order."""
    chan = {"surge": 0, "sway": 1, "yaw": 2}
    h = Fraction(str(scn.scenario.timestep))
    E = np.array([v.faults.effectiveness for v in scn.vehicles], dtype=float)
    B = np.array([v.faults.bias for v in scn.vehicles], dtype=float)
    for i, v in enumerate(scn.vehicles):
        for e in v.faults.events:
            if Fraction(str(e.after)) < k * h:
                if e.effectiveness is not None:
                    E[i, chan[e.channel]] = e.effectiveness
                if e.bias is not None:
                    B[i, chan[e.channel]] = e.bias
    return E, B


def test_fault_schedule_and_fault_events_agree_with_a_brute_force_timeline():
    scn = fault_scenario()
    h = scn.scenario.timestep
    sched = FaultSchedule.from_vehicles(scn.vehicles, h)
    events = fault_events(scn.vehicles, h)
    assert sorted({e.step for e in events}) == list(sched.steps) == [11, 16, 21, 31]
    assert all(e.t == e.step * h for e in events)
    assert [(e.step, e.vehicle) for e in events] == sorted((e.step, e.vehicle) for e in events)
    for k in range(60):
        E, B = expected_timeline(scn, k)
        got_E, got_B = sched.at(k)
        np.testing.assert_array_equal(got_E, E, err_msg=f"step {k}")
        np.testing.assert_array_equal(got_B, B, err_msg=f"step {k}")
        # fault_events replayed in order give the same state (they are the schedule's source).
        rep_E = np.array([v.faults.effectiveness for v in scn.vehicles], dtype=float)
        rep_B = np.array([v.faults.bias for v in scn.vehicles], dtype=float)
        for e in events:
            if e.step <= k:
                c = ("surge", "sway", "yaw").index(e.channel)
                if e.effectiveness is not None:
                    rep_E[e.vehicle, c] = e.effectiveness
                if e.bias is not None:
                    rep_B[e.vehicle, c] = e.bias
        np.testing.assert_array_equal(rep_E, E)
        np.testing.assert_array_equal(rep_B, B)
    # Onsets for figures: one entry per distinct step time, labels joined, per vehicle on request.
    onsets = fault_onsets(scn.vehicles, h)
    assert [t for t, _ in onsets] == [11 * h, 16 * h, 21 * h, 31 * h]
    assert onsets[0][1] == "sway e=0.5, sway e=0.6 bias=2"
    assert fault_onsets(scn.vehicles, h, vehicle="auv2") == [(16 * h, "surge e=1.3")]


def test_the_loop_applies_each_fault_from_its_step():
    scn = fault_scenario()
    run = af.simulate(scn)
    k = np.rint(run.t / scn.scenario.timestep).astype(int)
    assert np.array_equal(k, np.arange(scn.n_steps + 1))  # log_every = 1: every physics step
    for j in k:
        E, B = expected_timeline(scn, j)
        # Eq. (12): one multiply and one add (no thrust limits on the paper vehicles).
        np.testing.assert_allclose(
            run.series["tau_applied"][j], E * run.series["tau_cmd"][j] + B, rtol=1e-15, atol=1e-12, err_msg=f"step {j}"
        )


# ------------------------------------------------------------------- sensors
def test_velocity_sample_and_hold_changes_exactly_every_100_steps():
    scn = af.load("paper_case2", {"sensors.velocity_rate": 10.0})  # 10 Hz at h = 1 ms: every 100 steps
    sen = Sensors([scn], np.zeros(3, dtype=int))
    assert sen.vel_every == 100 and sen.active and not sen.pose_on and not sen.vel_on
    held = []
    for k in range(1000):
        eta = RNG.normal(size=(3, 3))
        eta_dot = np.full((3, 3), float(k))  # the true velocity changes every step
        eta_s, v = sen.read(k, eta, eta_dot)
        assert eta_s is eta  # no pose noise: the exact pose
        held.append(v[0, 0])
    held = np.array(held)
    np.testing.assert_array_equal(held, np.arange(1000) // 100 * 100.0)  # the sample taken at k = 100 j


def test_sensor_noise_sigma_is_density_times_sqrt_rate():
    dens_p, dens_v = [1e-3, 2e-3, 5e-4], [4e-3, 1e-3, 2e-3]
    scn = af.load(
        "paper_case2",
        {
            "sensors.velocity_rate": 10.0,
            "scenario.control_every": 2,
            "sensors.pose_noise": dens_p,
            "sensors.velocity_noise": dens_v,
        },
    )
    sen = Sensors([scn], np.zeros(3, dtype=int))
    n_draw = 4000
    zero = np.zeros((3, 3))
    pose, vel = [], []
    for j in range(n_draw):
        eta_s, v = sen.read(100 * j, zero, zero)  # control steps on the velocity sampling grid
        pose.append(eta_s.copy())
        vel.append(v.copy())
    pose, vel = np.array(pose), np.array(vel)  # (n_draw, vehicle, axis)
    # Per-sample sigma = density * sqrt(rate): pose at the control rate 1/(2 h) = 500 Hz, velocity at 10 Hz.
    # The sample std of N = 4000 x 3 vehicles normal draws has relative standard error 1/sqrt(2 N) = 0.65 %
    # per axis; 4 % is six standard errors.
    np.testing.assert_allclose(pose.std(axis=(0, 1)), np.array(dens_p) * math.sqrt(500.0), rtol=0.04)
    np.testing.assert_allclose(vel.std(axis=(0, 1)), np.array(dens_v) * math.sqrt(10.0), rtol=0.04)
    # Zero mean and white: mean within 5 standard errors, lag-one correlation within 5 / sqrt(N).
    n = pose.shape[0] * pose.shape[1]
    for x, dens, rate in ((pose, dens_p, 500.0), (vel, dens_v, 10.0)):
        sigma = np.array(dens) * math.sqrt(rate)
        assert np.all(np.abs(x.mean(axis=(0, 1))) < 5 * sigma / math.sqrt(n))
        z = x / sigma
        rho = np.mean(z[1:] * z[:-1], axis=(0, 1))
        assert np.all(np.abs(rho) < 5 / math.sqrt(n))


def test_sensors_of_a_batch_draw_what_each_scenario_draws_alone():
    a = af.load("paper_case2", {"sensors.velocity_noise": [1e-3] * 3, "scenario.seed": 4})
    b = a.replace("scenario.seed", 9)
    both = Sensors([a, b], np.array([0, 0, 0, 1, 1, 1]))
    alone = [Sensors([s], np.zeros(3, dtype=int)) for s in (a, b)]
    zero6, zero3 = np.zeros((6, 3)), np.zeros((3, 3))
    for k in range(5):
        _, v = both.read(k, zero6, zero6)
        np.testing.assert_array_equal(v[:3], alone[0].read(k, zero3, zero3)[1])
        np.testing.assert_array_equal(v[3:], alone[1].read(k, zero3, zero3)[1])


def test_held_velocity_reaches_the_recording():
    scn = af.load(
        "paper_case2", {"scenario.duration": 0.5, "sensors.velocity_rate": 10.0, "observer.kind": "accel_free"}
    )
    run = af.simulate(scn)
    sensed, true = run.series["eta_dot_sensed"], run.series["eta_dot"]
    block = np.floor(run.t / 0.1 + 1e-9).astype(int)
    for b in np.unique(block):
        rows = np.nonzero(block == b)[0]
        np.testing.assert_array_equal(sensed[rows], np.broadcast_to(true[rows[0]], sensed[rows].shape))
    assert not np.array_equal(sensed, true)  # the true velocity does move within a hold


# ------------------------------------------------------------------ registry
def test_unknown_law_names_the_known_ones():
    with pytest.raises(registry.LawError, match=r"^no controller named 'nope'; known: nfftsm, pd, smc, ntsm"):
        registry.get("controller", "nope")
    with pytest.raises(registry.LawError, match=r"^no observer named 'x'; known: paper, accel_free, none"):
        registry.get("observer", "x")
    with pytest.raises(af.ScenarioError, match=r"^controller\.kind = 'nope': must be one of 'nfftsm', 'pd'"):
        af.load("paper_case1", {"controller.kind": "nope"})


@dataclass(frozen=True)
class ToyGains:
    k: float = gain(2.0, positive, doc="reaching gain")


class ToyLaw:
    """A toy law.

    More text that is not the summary.
    """

    Gains = ToyGains

    def __init__(self, gains):
        self.gains = gains


class NoGains:
    def __init__(self):
        self.built = True


def test_as_spec_from_a_class_and_from_a_lawspec():
    spec = registry.as_spec("toy", ToyLaw, "controller")
    assert (spec.name, spec.role, spec.gains, spec.inline, spec.summary) == (
        "toy",
        "controller",
        ToyGains,
        False,
        "A toy law.",
    )
    built = spec.build(ToyGains(3.0))
    assert isinstance(built, ToyLaw) and built.gains == ToyGains(3.0)
    bare = registry.as_spec("bare", NoGains, "observer")
    assert bare.gains is None and bare.summary == "" and bare.build(None).built
    pd = registry.get("controller", "pd")
    assert registry.as_spec("pd", pd, "controller") is pd
    assert registry.as_spec("mypd", pd, "controller") == dataclasses.replace(pd, name="mypd")
    with pytest.raises(registry.LawError, match="'pd' is a controller, not a observer"):
        registry.as_spec("pd", pd, "observer")
    with pytest.raises(registry.LawError, match="must name a LawSpec or a class, not int"):
        registry.as_spec("three", 3, "controller")

    class BadGains:
        Gains = dict

    with pytest.raises(registry.LawError, match=r"BadGains\.Gains must be a dataclass"):
        registry.as_spec("bad", BadGains, "controller")


# ------------------------------------------------------------------ protocols
class ToyPD:
    """A controller that is nothing but an object with reset() and compute(): PD, returning a bare array."""

    def __init__(self, kp, kd):
        self.kp, self.kd, self.calls = kp, kd, 0

    def reset(self, context):
        self.context = context

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot):
        n = len(self.context.names)
        assert all(a.shape == (n, 3) for a in (x1, x2, d_hat, F, eta_d_ddot))
        self.calls += 1
        return F + eta_d_ddot - d_hat - self.kp * x1 - self.kd * x2  # pd_control's expression, same order


class ZeroObserver:
    """An observer object that estimates nothing (as the built-in ``none``), checking its inputs."""

    def reset(self, context, x2):
        self.context, self.updates = context, 0
        assert x2.shape == (len(context.names), 3)

    def update(self, x2, g_prev, dt):
        assert g_prev.shape == x2.shape and dt == self.context.control_period
        self.updates += 1
        return np.zeros_like(x2)


def test_plain_objects_work_as_controller_and_observer():
    scn = af.load("paper_case1", {"scenario.duration": 0.3, "controller.kind": "pd", "observer.kind": "none"})
    p = scn.controller.params
    ctl, obs = ToyPD(p.kp, p.kd), ZeroObserver()
    assert isinstance(ctl, af.Controller) and isinstance(obs, af.Observer)  # structural, nothing registered
    mine = af.simulate(scn, controller=ctl, observer=obs)
    ref = af.simulate(scn)
    assert ctl.calls == scn.n_steps + 1 and obs.updates == scn.n_steps
    assert ctl.context.names == ("auv1", "auv2", "auv3") and ctl.context.roles == ("follower", "follower", "leader")
    assert ctl.context.control_period == pytest.approx(1e-3, rel=1e-15)
    assert ctl.context.nominal.mass.shape == (3, 3)
    # The same law through the protocol and through the registry: the same run, bit for bit.
    for key in ("eta", "u", "tau_cmd", "d_hat"):
        np.testing.assert_array_equal(mine.series[key], ref.series[key], err_msg=key)
    assert np.all(mine.series["s"] == 0.0)  # a bare array carries no s: recorded as zeros
    with pytest.raises(TypeError, match=r"lacks reset, compute\(\): see auvform_mj.Controller"):
        af.simulate(scn, controller=object())
    with pytest.raises(TypeError, match=r"observer .* lacks update\(\): see auvform_mj.Observer"):
        af.simulate(scn, observer=ToyPD(1.0, 1.0))  # has reset, not update
