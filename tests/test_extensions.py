"""Extensions beyond the paper (docs/model.md §11-13): sensors, the acceleration-free observer,
baseline controllers under the fair protocol, a slower control rate."""

import json
import subprocess
import sys

import numpy as np
import pytest

import auvform_mj as af
from auvform_mj.laws import registry
from auvform_mj.sim import plant as plant_mod

H = 1e-3


def with_(name, duration, **overrides):
    """A shipped scenario with a shorter duration and the given key-path overrides."""
    return af.load(name, {"scenario.duration": duration, **overrides})


def settling(scn):
    run = af.simulate(scn)
    assert run.diverged is None
    return max(v["settling_time_s"] for v in run.metrics["vehicles"].values() if v["role"] == "follower")


@pytest.mark.slow  # four 31 s runs
def test_each_baseline_settles_within_10_percent_of_the_paper_controller():
    # 31 s takes in every fault onset (20, 28, 30 s): settling must also hold through them.
    ref = settling(with_("paper_case1", 31.0))
    assert ref == pytest.approx(1.12, abs=0.02)
    for kind in ("pd", "smc", "ntsm"):
        ts = settling(with_("paper_case1", 31.0, **{"controller.kind": kind}))
        assert abs(ts - ref) <= 0.1 * ref, (kind, ts, ref)


def test_paper_controller_without_observer_loses_accuracy_not_stability():
    scn = with_("paper_case1", 6.0, **{"observer.kind": "none"})
    run = af.simulate(scn)
    t, x1, s, d = run.t, run.series["x1"], run.series["s"], run.series["d_true"]
    assert run.diverged is None and np.all(run.series["d_hat"] == 0.0)
    late = t > 3.0  # settled (1.12 s with the observer) and past the transient
    # Without d_hat the O(1) m/s^2 disturbance is fought by the reaching law alone. Quasi-static bound,
    # per axis, with N2, N3 <= 1 and the linear-rate terms (lambda3, lambda5 = 0.01) dropped:
    # lambda6 |S|^k6 <= max|d| and lambda4 |x1|^k4 <= max|S| (lambda4 = lambda6 = 2, k4 = k6 = 0.6).
    S_bound = (np.abs(d[late]).max(axis=0) / 2.0) ** (1 / 0.6)
    x_bound = (np.abs(s[late]).max(axis=0) / 2.0) ** (1 / 0.6)
    assert np.all(np.abs(s[late]).max(axis=0) <= S_bound)
    assert np.all(np.abs(x1[late]).max(axis=0) <= x_bound)
    # Accuracy is lost: the error is four orders above the 1e-6 m the observer gives (test_paper_claims).
    assert np.abs(x1[late]).max() > 1e-2


def noisy(kind, sigma, duration, **extra):
    # Per-sample sigma at 1 kHz = density * sqrt(1000): give the density.
    density = [sigma / np.sqrt(1000)] * 3
    return with_("paper_case2", duration, **{"observer.kind": kind, "sensors.velocity_noise": density, **extra})


def test_paper_observer_noise_is_sqrt2_sigma_over_h():
    sigma = 1e-3  # 1 mm/s per sample
    scn = noisy("paper", sigma, 4.0, **{"output.log_every": 1})
    run = af.simulate(scn)
    ts = run.arrays()
    d = ts["d_hat"][ts["t"] > 1.0]
    # High-pass: subtract a 101-sample centred moving average (the disturbance is smooth on 0.1 s).
    kern = np.ones(101) / 101
    hp = np.array([[d[:, i, j] - np.convolve(d[:, i, j], kern, mode="same") for j in range(3)] for i in range(3)])
    hp = hp[:, :, 60:-60]
    predicted = np.sqrt(2.0) * sigma / H  # docs/model.md §11: backward difference of white noise
    assert hp.std() == pytest.approx(predicted, rel=0.2)
    # And the sensed velocity carries exactly that noise: sensed - true has std sigma.
    assert np.std(ts["eta_dot_sensed"] - ts["eta_dot"]) == pytest.approx(sigma, rel=0.05)


@pytest.mark.slow  # two 12 s runs
def test_accel_free_observer_under_noise_stays_within_its_documented_error():
    scn = noisy("accel_free", 1e-2, 12.0)  # 1 cm/s per sample
    run = af.simulate(scn)
    ts = run.arrays()
    late = ts["t"] >= 6.0  # case 2 settles by 2.3 s
    err = ts["d_hat"][late] - ts["d_true"][late]
    # Documented (README): RMS <= 0.15 m/s^2 at 1 cm/s (measured 0.11), against ~10 for the paper's.
    assert np.sqrt(np.mean(err**2)) < 0.15
    assert np.max(np.abs(ts["tau_cmd"][late])) < 2000.0  # the paper observer's peaks reach ~12 kN here
    clean = af.simulate(noisy("accel_free", 0.0, 12.0))
    c = clean.arrays()
    assert np.sqrt(np.mean((c["d_hat"][late] - c["d_true"][late]) ** 2)) < 2e-3


@pytest.mark.slow
def test_held_dvl_diverges_the_paper_observer_but_not_the_accel_free_one(tmp_path):
    for kind in ("paper", "accel_free"):
        scn = with_("paper_case2", 3.0, **{"sensors.velocity_rate": 10.0, "observer.kind": kind})
        path = tmp_path / f"{kind}.toml"
        path.write_text(scn.to_toml())
        proc = subprocess.run(
            [sys.executable, "-m", "auvform_mj.cli", "run", str(path), "--out", str(tmp_path / kind)],
            capture_output=True,
            text=True,
        )
        met = json.loads((tmp_path / kind / "metrics.json").read_text())
        if kind == "paper":
            assert proc.returncode == 1 and "diverged at t = " in proc.stderr and "Traceback" not in proc.stderr
            assert met["diverged"]["t"] < 0.6  # docs/model.md §11: non-finite in under 0.5 s
        else:
            assert proc.returncode == 0, proc.stderr
            assert "diverged" not in met


def test_sensor_noise_is_seeded():
    a = af.simulate(noisy("paper", 1e-3, 0.5)).arrays()
    b = af.simulate(noisy("paper", 1e-3, 0.5)).arrays()
    c = af.simulate(noisy("paper", 1e-3, 0.5, **{"scenario.seed": 1})).arrays()
    assert a["eta_dot_sensed"].tobytes() == b["eta_dot_sensed"].tobytes()
    assert not np.array_equal(a["eta_dot_sensed"], c["eta_dot_sensed"])


class Recorded:
    """A controller that delegates to a registered law and records when it is called."""

    def __init__(self, inner):
        self.inner, self.times = inner, []

    def reset(self, context):
        self.period = context.control_period
        self.inner.reset(context)

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot):
        self.times.append(t)
        return self.inner.compute(t, x1, x2, d_hat, F, eta_d_ddot)


def test_slower_control_rate_holds_the_command(monkeypatch):
    every = 5  # 200 Hz control, 1 kHz physics
    scn = with_("paper_case2", 1.0, **{"scenario.control_every": every})
    # Spy on the one MuJoCo door: the wrench each physics step hands to the actuators.
    delivered = []
    advance = plant_mod.FormationPlant.advance

    def spy(self, tau_c, force):
        delivered.append(np.array(tau_c))
        advance(self, tau_c, force)

    monkeypatch.setattr(plant_mod.FormationPlant, "advance", spy)
    law = Recorded(registry.get("controller", "nfftsm").build(scn.controller.params))
    run = af.simulate(scn, controller=law)
    assert run.diverged is None
    # The law runs once per control period, on the grid k * every * h, and is told that period.
    assert law.period == pytest.approx(every * H, rel=1e-15)
    np.testing.assert_allclose(law.times, np.arange(0, scn.n_steps + 1, every) * H, rtol=0, atol=1e-12)
    # Zero-order hold: within each period the delivered wrench is bit-for-bit the same (no fault
    # switches before 20 s, no limits), and it changes from one period to the next on every vehicle.
    tau = np.array(delivered[: scn.n_steps // every * every]).reshape(-1, every, len(run.names), 3)
    assert np.all(tau == tau[:, :1])
    assert np.all(np.any(tau[1:, 0] != tau[:-1, 0], axis=-1))
    # What the run records is that held command: tau_cmd (sampled every log_every = 10 steps) equals
    # the wrench delivered at the sample's step, less the bias (E = 1 before the faults).
    k = np.rint(run.t / H).astype(int)
    np.testing.assert_array_equal(run.series["tau_applied"], np.array(delivered)[k])
    np.testing.assert_allclose(
        run.series["tau_cmd"] + np.array([0.3, 0.4, 0.2]), np.array(delivered)[k], rtol=1e-15, atol=1e-12
    )


def test_slower_control_rate_still_tracks_and_log_every_must_fit():
    scn = with_("paper_case2", 4.0, **{"scenario.control_every": 5})
    run = af.simulate(scn)
    assert run.diverged is None and np.max(np.abs(run.series["x1"][-1])) < 0.01
    msg = "output.log_every = 10: must be a multiple of scenario.control_every = 3"
    with pytest.raises(af.ScenarioError, match=msg):
        with_("paper_case2", 1.0, **{"scenario.control_every": 3})
