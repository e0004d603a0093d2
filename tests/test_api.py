"""The public Python API: load, Scenario, simulate, Run, plug-in laws, the example, the layering."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import auvform_mj as af

ROOT = Path(__file__).resolve().parents[1]


def test_load_overrides_pass_the_same_validation_as_a_file():
    scn = af.load("paper_case1", {"scenario.duration": 2.0, "vehicles[0].eta0[0]": -5.0})
    assert scn.scenario.duration == 2.0 and scn.vehicles[0].eta0 == (-5.0, 3.0, 2.0)
    with pytest.raises(af.ScenarioError, match=r"^scenario.duration = -1.0: must be > 0$"):
        af.load("paper_case1", {"scenario.duration": -1.0})
    with pytest.raises(af.ScenarioError, match=r"^controller.pd.kp = 'x': expected a number$"):
        scn.replace("controller.pd.kp", "x")
    # An override of a top-level default reaches the vehicles that inherit it.
    assert af.load("paper_case1", {"faults.bias[1]": 7.0}).vehicles[2].faults.bias == (0.3, 7.0, 0.2)


def test_scenario_is_frozen_and_round_trips_through_toml(tmp_path):
    scn = af.load("five_circle")
    with pytest.raises(AttributeError):
        scn.scenario.duration = 1.0  # type: ignore[misc]
    path = tmp_path / "s.toml"
    path.write_text(scn.to_toml())
    assert af.load(path) == scn and af.load(path).replace("scenario.seed", 3) != scn


def test_run_carries_metrics_and_saves_the_run_folder(tmp_path):
    run = af.simulate(af.load("paper_case2", {"scenario.duration": 1.0}))
    assert run.series["eta"].shape == (len(run.t), 3, 3) and run.names == ("auv1", "auv2", "auv3")
    assert run.roles == ("follower", "follower", "leader") and run.diverged is None
    assert run.bounds["T"] == pytest.approx(191.43, abs=0.01)
    back = af.Run.load(run.save(tmp_path / "r"))
    assert back.metrics == run.metrics and back.scenario == run.scenario
    for k, v in run.series.items():
        np.testing.assert_array_equal(back.series[k], v)


class Zero:
    """A controller that asks for nothing."""

    def reset(self, context):
        self.n = len(context.names)

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot):
        return np.zeros((self.n, 3))


def test_a_python_object_is_a_controller_without_registering():
    run = af.simulate(af.load("paper_case1", {"scenario.duration": 0.2}), controller=Zero())
    assert np.all(run.series["tau_cmd"] == 0.0) and np.all(run.series["s"] == 0.0)
    with pytest.raises(TypeError, match=r"lacks reset, compute\(\)"):
        af.simulate(af.load("paper_case1", {"scenario.duration": 0.2}), controller=object())


@pytest.mark.slow
def test_a_law_installed_through_an_entry_point_is_selectable_by_kind(tmp_path):
    target, src = tmp_path / "site", tmp_path / "plugin_law"
    shutil.copytree(ROOT / "tests" / "plugin_law", src)  # pip builds in the source folder: not in the repo
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(src)]
    subprocess.run(pip, check=True, capture_output=True)
    code = (
        "import auvform_mj as af, numpy as np\n"
        "scn = af.load('paper_case1', {'scenario.duration': 3.0, 'controller.kind': 'damped',"
        " 'controller.damped.omega': 4.0})\n"
        "assert scn.controller.params.omega == 4.0\n"
        "run = af.simulate(scn)\n"
        "print(run.metrics['vehicles']['auv1']['settling_time_s'])\n"
        "try:\n"
        "    af.load('paper_case1', {'controller.kind': 'damped', 'controller.damped.omega': -1.0})\n"
        "except af.ScenarioError as e:\n"
        "    print(e)\n"
    )
    env = {"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    settle, err = proc.stdout.splitlines()
    # omega = 4 rad/s, critically damped, from |x1| ~ 1 m: ln(100)/4 s plus the polynomial term ~ 1.7 s.
    assert 1.0 < float(settle) < 2.5
    assert err == "controller.damped.omega = -1.0: must be > 0"


@pytest.mark.slow
def test_the_custom_controller_example_runs():
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "custom_controller.py"), "--duration", "4"],
        capture_output=True,
        text=True,
        check=True,
    )
    lines = proc.stdout.splitlines()
    assert lines[0] == "paper's law (nfftsm)   settles in 1.12 s", proc.stdout
    assert lines[1].startswith("surface PD (this file) settles in ")


def test_core_laws_and_config_import_neither_mujoco_matplotlib_nor_rerun():
    code = (
        "import sys, importlib, pkgutil\n"
        "import auvform_mj.core, auvform_mj.laws, auvform_mj.config\n"
        "for pkg in (auvform_mj.core, auvform_mj.laws, auvform_mj.config):\n"
        "    for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + '.'):\n"
        "        importlib.import_module(m.name)\n"
        "import auvform_mj as af\n"
        "af.load('paper_case1')\n"
        "bad = sorted(k for k in sys.modules if k.split('.')[0] in ('mujoco', 'matplotlib', 'rerun'))\n"
        "print(bad)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "[]"


def test_python_dash_m_runs_the_cli():
    proc = subprocess.run([sys.executable, "-m", "auvform_mj", "check", "paper_case1"], capture_output=True, text=True)
    assert proc.returncode == 0 and "ok (paper_case1, 3 vehicles)" in proc.stdout
