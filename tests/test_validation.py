"""Scenario validation: each invalid input is rejected with its key path and value."""

import copy
import subprocess
import sys
import tomllib

import pytest

from auvform_mj.config import scenario
from auvform_mj.config.scenario import ScenarioError

from conftest import SCENARIOS

BASE = tomllib.loads((SCENARIOS / "paper_case1.toml").read_text())


def edit(path, value):
    data = copy.deepcopy(BASE)
    node = data
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[int(k)] if isinstance(node, list) else node.setdefault(k, {})
    if isinstance(node, list):
        node[int(keys[-1])] = value
    else:
        node[keys[-1]] = value
    return data


CASES = [
    (edit("controller.lamda4", 2.0), "controller.lamda4 = 2.0: unknown key"),
    (edit("colour", {"a": 1}), "colour = {...}: unknown table"),
    (edit("scenario.timestep", 0.0), "scenario.timestep = 0.0: must be > 0"),
    (edit("scenario.timestep", -0.001), "scenario.timestep = -0.001: must be > 0"),
    (edit("scenario.timestep", "fast"), "scenario.timestep = 'fast': expected a number"),
    (edit("scenario.duration", float("nan")), "scenario.duration = nan: must be finite"),
    (edit("controller.p2", 15), "controller.p2 = 15: must be < controller.q2 = 15"),
    (edit("observer.p1", 17), "observer.p1 = 17: must be < observer.q1 = 15"),
    (edit("controller.m3", 34), "controller.m3 = 34: must be a positive odd integer"),
    (edit("observer.m1", 31), "observer.m1 = 31: must be > observer.n1 = 33"),
    (edit("controller.c2", 3), "controller.c2 = 3: must be a positive even integer"),
    (edit("controller.a2", 1.0), "controller.a2 = 1.0: must lie in (0, 1)"),
    (edit("observer.a1", 0.0), "observer.a1 = 0.0: must lie in (0, 1)"),
    (edit("controller.m2", 35.0), "controller.m2 = 35.0: expected an integer"),
    (edit("formation.follower_repulsion", 1), "formation.follower_repulsion = 1: expected true or false"),
    (edit("vehicles.1.name", "auv1"), "vehicles[1].name = 'auv1': duplicate vehicle name"),
    (edit("vehicles.2.role", "follower"), "vehicles[2].offset: missing"),
    (edit("vehicles.2.role", "boss"), "vehicles[2].role = 'boss': must be one of 'leader', 'follower'"),
    (edit("vehicles.0.offset", [-4.0]), "vehicles[0].offset = [-4.0]: expected a list of 2 numbers"),
    (edit("vehicles.0.eta0", [1.0, float("nan"), 0.0]), "vehicles[0].eta0[1] = nan: must be finite"),
    (edit("vehicles.0.model", "nautilus"), "vehicles[0].model = 'nautilus': unknown vehicle model"),
    (edit("leader_path.x", [{"c1": 0.1, "omgea": 1.0}]), "leader_path.x[0].omgea = 1.0: unknown key"),
    (edit("faults.events", [{"after": 3.0, "channel": "heave", "effectiveness": 1.0}]),
     "faults.events[0].channel = 'heave': must be one of"),
    (edit("output.log_every", 0), "output.log_every = 0: must be > 0"),
    (edit("scenario.duration", 0.0015), "scenario.duration = 0.0015: must be a whole number of timesteps"),
]


@pytest.mark.parametrize("data, message", CASES, ids=[m.split(":")[0] for _, m in CASES])
def test_invalid_input_names_key_path_and_value(data, message):
    with pytest.raises(ScenarioError) as err:
        scenario.resolve(data)
    text = str(err.value)
    assert text.startswith(message), text
    assert "\n" not in text


def test_no_leader_and_no_vehicles():
    data = copy.deepcopy(BASE)
    data["vehicles"] = [v for v in data["vehicles"] if v["role"] != "leader"]
    with pytest.raises(ScenarioError, match=r"^vehicles = \['auv1', 'auv2'\]: need exactly one leader, found 0"):
        scenario.resolve(data)
    del data["vehicles"]
    with pytest.raises(ScenarioError, match=r"^vehicles: missing"):
        scenario.resolve(data)


def test_every_shipped_scenario_resolves_and_round_trips():
    for path in sorted(SCENARIOS.glob("*.toml")):
        scn = scenario.load(path)
        text = scn.to_toml()
        assert tomllib.loads(text) == scn.to_dict(), path.name  # the writer loses nothing
        assert scenario.load(tomllib.loads(text)) == scn, path.name  # and resolution is idempotent


def test_paper_scenarios_are_the_paper_set_up():
    r = scenario.load(SCENARIOS / "paper_case2.toml").to_dict()
    assert [v["name"] for v in r["vehicles"]] == ["auv1", "auv2", "auv3"]
    assert r["vehicles"][2]["eta0"] == [0.0, 0.0, 2.5] and r["vehicles"][2]["eta_dot0"] == [0.1, 0.0, 0.01]
    assert r["vehicles"][0]["eta0"] == [-8.0, 2.0, 1.5] and r["vehicles"][1]["eta_dot0"] == [0.02, 0.02, 0.0]
    assert r["uncertainty"]["nominal_scale"] == 0.8
    assert r["vehicles"][0]["faults"]["bias"] == [0.3, 0.4, 0.2]


@pytest.mark.parametrize("args, needle", [
    (["check", "no_such_scenario"], "no such scenario file or shipped scenario"),
    (["run", "{bad}"], "no such scenario"),
    (["bounds"], "the following arguments are required"),
    (["frobnicate"], "invalid choice"),
])
def test_cli_exits_2_with_one_line_and_no_traceback(args, needle):
    proc = subprocess.run([sys.executable, "-m", "auvform_mj.cli", *args], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("auvform: error:")]
    assert len(errors) == 1 and needle in errors[0], proc.stderr


def test_cli_names_the_key_in_a_bad_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((SCENARIOS / "paper_case1.toml").read_text().replace("p2 = 9", "p2 = 21"))
    proc = subprocess.run([sys.executable, "-m", "auvform_mj.cli", "check", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().endswith("controller.p2 = 21: must be < controller.q2 = 15")
    bad.write_text("[scenario\nname = 1")
    proc = subprocess.run([sys.executable, "-m", "auvform_mj.cli", "run", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2 and "not valid TOML" in proc.stderr and "Traceback" not in proc.stderr
