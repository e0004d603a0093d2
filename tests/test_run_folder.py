"""Run folder contract, determinism, divergence handling and the CLI's plain commands."""

import json
import subprocess
import sys

import numpy as np
import pytest

from auvform_mj.sim import metrics
from auvform_mj.outputs import runfolder
from auvform_mj.config import scenario
from auvform_mj.sim.recording import SERIES
from auvform_mj.config.scenario import as_scenario
from auvform_mj.sim.setup import build
from auvform_mj.sim.simulate import simulate

from conftest import SCENARIOS, short


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "auvform_mj.cli", *args], capture_output=True, text=True, cwd=cwd)


def write_short(tmp_path, name="paper_case2", duration=2.0, **edits):
    text = (SCENARIOS / f"{name}.toml").read_text().replace("duration = 100.0", f"duration = {duration}")
    for old, new in edits.items():
        text = text.replace(old, new)
    p = tmp_path / f"{name}_short.toml"
    p.write_text(text)
    return p


def test_run_writes_the_contract(tmp_path):
    scn_file = write_short(tmp_path)
    proc = run_cli("run", str(scn_file), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    folder = tmp_path / "renders" / "paper_case2"  # default: renders/<scenario name>/
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.json", "scenario.toml", "timeseries.npz"]
    ts = runfolder.read_timeseries(folder)
    T = 201  # 2 s at 100 Hz, t = 0 included
    assert ts["t"].shape == (T,) and ts["t"][0] == 0.0 and ts["t"][-1] == pytest.approx(2.0)
    assert list(ts["names"]) == ["auv1", "auv2", "auv3"] and list(ts["roles"]) == ["follower", "follower", "leader"]
    for key in SERIES:
        assert ts[key].shape == (T, 3, 3) and ts[key].dtype == np.float64, key
    # x1 = eta - eta_d with the heading wrapped; eta_dot = R nu.
    d = ts["eta"] - ts["eta_d"]
    np.testing.assert_allclose(ts["x1"][..., :2], d[..., :2], atol=1e-12)
    np.testing.assert_allclose(np.cos(ts["x1"][..., 2]), np.cos(d[..., 2]), atol=1e-12)
    c, s = np.cos(ts["eta"][..., 2]), np.sin(ts["eta"][..., 2])
    np.testing.assert_allclose(ts["eta_dot"][..., 0], c * ts["nu"][..., 0] - s * ts["nu"][..., 1], atol=1e-12)
    met = json.loads((folder / "metrics.json").read_text())
    assert set(met) >= {"scenario", "duration_s", "timestep_s", "bounds_s", "min_pairwise_distance_m", "vehicles"}
    assert set(met["bounds_s"]) == {"T0", "T1", "T2", "T"}
    assert set(met["vehicles"]["auv1"]) == {
        "role", "settling_time_s", "spacing_settling_time_s", "final_distance_to_leader_m", "max_abs_x1_after_settling",
        "observer_rms"}
    assert met["vehicles"]["auv3"]["final_distance_to_leader_m"] is None
    # The resolved scenario re-runs the same thing.
    again = tmp_path / "again"
    assert run_cli("run", str(folder / "scenario.toml"), "--out", str(again)).returncode == 0
    ts2 = runfolder.read_timeseries(again)
    for key in ts:
        np.testing.assert_array_equal(ts[key], ts2[key])
    assert not list(folder.glob(".*tmp"))  # no temporaries left behind


def test_same_scenario_twice_is_bit_identical(tmp_path):
    outs = []
    for i in range(2):
        scn = short("paper_case3", 3.0)
        run = simulate(scn)
        folder = runfolder.write_run(tmp_path / str(i), scn, run.arrays(), metrics.compute(run.arrays(), scn, run.bounds))
        outs.append(runfolder.read_timeseries(folder))
    for key in outs[0]:
        assert outs[0][key].tobytes() == outs[1][key].tobytes(), key


def test_divergence_stops_with_a_message_and_keeps_the_record(tmp_path):
    # A 0.2 s physics step is far beyond what the terminal gains allow.
    scn_file = write_short(tmp_path, "paper_case1", 20.0, **{"timestep = 0.001": "timestep = 0.2"})
    text = scn_file.read_text().replace("[scenario]", "[output]\nlog_every = 1\n\n[scenario]", 1)
    scn_file.write_text(text)
    proc = run_cli("run", str(scn_file), "--out", str(tmp_path / "div"))
    assert proc.returncode == 1
    assert "diverged at t = " in proc.stderr and "vehicle auv" in proc.stderr and "Traceback" not in proc.stderr
    met = json.loads((tmp_path / "div" / "metrics.json").read_text())
    ts = runfolder.read_timeseries(tmp_path / "div")
    assert 0 < len(ts["t"]) < 101 and ts["t"][-1] < met["diverged"]["t"] + 1e-12
    assert np.isfinite(ts["eta"]).all()


def test_list_bounds_check_from_any_folder(tmp_path):
    proc = run_cli("list", cwd=tmp_path)
    assert proc.returncode == 0
    names = [line.split()[0] for line in proc.stdout.splitlines()]
    assert {"paper_case1", "paper_case2", "paper_case3", "five_circle"} <= set(names)
    proc = run_cli("bounds", "paper_case1", cwd=tmp_path)
    assert proc.returncode == 0 and "T  = 191.43" in proc.stdout and "T0 = 95.71" in proc.stdout
    proc = run_cli("check", "five_circle", cwd=tmp_path)
    assert proc.returncode == 0 and "5 vehicles" in proc.stdout


def test_five_vehicles_on_a_circle_in_a_current():
    scn = short("five_circle", 6.0)
    run = simulate(scn)
    ts = run.arrays()
    assert len(ts["names"]) == 5 and run.diverged is None
    setup = build(as_scenario(scn))
    assert setup.plant.model.nu == 15
    m = metrics.compute(ts, scn, run.bounds)
    for name, v in m["vehicles"].items():
        assert v["settling_time_s"] is not None and v["settling_time_s"] < 4.0, name
    assert np.max(np.abs(ts["x1"][-1])) < 1e-3
    # The REMUS model is in use (m22 = 30.48 + 35.5 kg) and the current is felt as disturbance.
    np.testing.assert_allclose(setup.plant.hydro.mass[0, 1], 65.98, rtol=1e-12)
    assert np.max(np.abs(ts["d_true"][-100:])) > 0.01


def test_thrust_limits_clip_the_delivered_wrench():
    scn = short("paper_case2", 1.0)
    limit = [400.0, 300.0, 100.0]
    for v in scn["vehicles"]:
        v["thrust_limit"] = limit
    scn = scenario.resolve(scn)
    run = simulate(scn)
    ts = run.arrays()
    setup = build(as_scenario(scn))
    np.testing.assert_array_equal(setup.plant.model.actuator_ctrlrange[:3], [[-400, 400], [-300, 300], [-100, 100]])
    assert np.all(np.abs(ts["tau_applied"]) <= np.array(limit) + 1e-12)
    # The unlimited command asks for more than the limit early on, so the clip is active.
    assert np.any(np.abs(ts["tau_cmd"][:, :2, 1]) > 300.0)
    assert np.any(np.isclose(np.abs(ts["tau_applied"][:, :2, 1]), 300.0))
