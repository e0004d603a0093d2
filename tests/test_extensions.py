"""Extensions beyond the paper (SPEC §11-13): sensors, the acceleration-free observer,
baseline controllers under the fair protocol."""

import json
import subprocess
import sys

import numpy as np
import pytest

from auvform_mj.sim import metrics
from auvform_mj.config import scenario
from auvform_mj.sim.simulate import simulate

from conftest import short

H = 1e-3


def with_(name, duration, **edits):
    scn = short(name, duration)
    for path, value in edits.items():
        node = scn
        keys = path.split(".")
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value
    return scenario.resolve(scn)


def settling(scn):
    run = simulate(scn)
    assert run.diverged is None
    m = metrics.compute(run.arrays(), scn, run.bounds)
    return max(v["settling_time_s"] for v in m["vehicles"].values() if v["role"] == "follower")


def test_each_baseline_settles_within_10_percent_of_the_paper_controller():
    # 31 s takes in every fault onset (20, 28, 30 s): settling must also hold through them.
    ref = settling(with_("paper_case1", 31.0))
    assert ref == pytest.approx(1.12, abs=0.02)
    for kind in ("pd", "smc", "ntsm"):
        ts = settling(with_("paper_case1", 31.0, **{"controller.kind": kind}))
        assert abs(ts - ref) <= 0.1 * ref, (kind, ts, ref)


def test_paper_controller_without_observer_loses_accuracy_not_stability():
    scn = with_("paper_case1", 12.0, **{"observer.kind": "none"})
    run = simulate(scn)
    ts = run.arrays()
    late = ts["t"] > 8.0
    assert run.diverged is None and np.all(ts["d_hat"] == 0.0)
    # Without d_hat the O(1) m/s^2 disturbance is fought by the reaching law alone: the
    # error stays bounded but far above the 1e-6 level the observer gives.
    err = np.max(np.abs(ts["x1"][late]))
    assert 1e-4 < err < 0.5


def noisy(kind, sigma, duration, **extra):
    # Per-sample sigma at 1 kHz = density * sqrt(1000): give the density.
    return with_("paper_case2", duration, **{"observer.kind": kind, "sensors.velocity_noise": [sigma / np.sqrt(1000)] * 3, **extra})


def test_paper_observer_noise_is_sqrt2_sigma_over_h():
    sigma = 1e-3  # 1 mm/s per sample
    scn = noisy("paper", sigma, 4.0, **{"output.log_every": 1})
    run = simulate(scn)
    ts = run.arrays()
    d = ts["d_hat"][ts["t"] > 1.0]
    # High-pass: subtract a 101-sample centred moving average (the disturbance is smooth on 0.1 s).
    kern = np.ones(101) / 101
    hp = np.array([[d[:, i, j] - np.convolve(d[:, i, j], kern, mode="same") for j in range(3)] for i in range(3)])
    hp = hp[:, :, 60:-60]
    predicted = np.sqrt(2.0) * sigma / H  # SPEC §11: backward difference of white noise
    assert hp.std() == pytest.approx(predicted, rel=0.2)
    # And the sensed velocity carries exactly that noise: sensed - true has std sigma.
    assert np.std(ts["eta_dot_sensed"] - ts["eta_dot"]) == pytest.approx(sigma, rel=0.05)


def test_accel_free_observer_under_noise_stays_within_its_documented_error():
    scn = noisy("accel_free", 1e-2, 12.0)  # 1 cm/s per sample
    run = simulate(scn)
    ts = run.arrays()
    late = ts["t"] >= 6.0  # case 2 settles by 2.3 s
    err = ts["d_hat"][late] - ts["d_true"][late]
    # Documented (README): RMS <= 0.15 m/s^2 at 1 cm/s (measured 0.11), against ~10 for the paper's.
    assert np.sqrt(np.mean(err**2)) < 0.15
    assert np.max(np.abs(ts["tau_cmd"][late])) < 2000.0  # the paper observer's peaks reach ~12 kN here
    clean = simulate(noisy("accel_free", 0.0, 12.0))
    c = clean.arrays()
    assert np.sqrt(np.mean((c["d_hat"][late] - c["d_true"][late]) ** 2)) < 2e-3


def test_held_dvl_diverges_the_paper_observer_but_not_the_accel_free_one(tmp_path):
    base = short("paper_case2", 3.0)
    base["sensors"]["velocity_rate"] = 10.0
    for kind in ("paper", "accel_free"):
        base["observer"]["kind"] = kind
        path = tmp_path / f"{kind}.toml"
        path.write_text(scenario.dumps(scenario.resolve(base)))
        proc = subprocess.run([sys.executable, "-m", "auvform_mj.cli", "run", str(path), "--out", str(tmp_path / kind)],
                              capture_output=True, text=True)
        met = json.loads((tmp_path / kind / "metrics.json").read_text())
        if kind == "paper":
            assert proc.returncode == 1 and "diverged at t = " in proc.stderr and "Traceback" not in proc.stderr
            assert met["diverged"]["t"] < 0.6  # SPEC §11: non-finite in under 0.5 s
        else:
            assert proc.returncode == 0, proc.stderr
            assert "diverged" not in met


def test_sensor_noise_is_seeded():
    a = simulate(noisy("paper", 1e-3, 0.5)).arrays()
    b = simulate(noisy("paper", 1e-3, 0.5)).arrays()
    c = simulate(noisy("paper", 1e-3, 0.5, **{"scenario.seed": 1})).arrays()
    assert a["eta_dot_sensed"].tobytes() == b["eta_dot_sensed"].tobytes()
    assert not np.array_equal(a["eta_dot_sensed"], c["eta_dot_sensed"])


def test_slower_control_rate_holds_the_command():
    scn = with_("paper_case2", 4.0, **{"scenario.control_every": 5})  # 200 Hz control, 1 kHz physics
    run = simulate(scn)
    ts = run.arrays()
    assert run.diverged is None and np.max(np.abs(ts["x1"][-1])) < 0.01
    with pytest.raises(scenario.ScenarioError, match="output.log_every = 10: must be a multiple of scenario.control_every = 3"):
        with_("paper_case2", 1.0, **{"scenario.control_every": 3})
