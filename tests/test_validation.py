"""Scenario validation: each invalid input is rejected with its key path and value."""

import copy
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from conftest import SCENARIOS, short

from auvform_mj import cli
from auvform_mj.config import scenario, text
from auvform_mj.config.scenario import ScenarioError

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
    (
        edit("faults.events", [{"after": 3.0, "channel": "heave", "effectiveness": 1.0}]),
        "faults.events[0].channel = 'heave': must be one of",
    ),
    (edit("output.log_every", 0), "output.log_every = 0: must be > 0"),
    (edit("scenario.duration", 0.0015), "scenario.duration = 0.0015: must be a whole number of timesteps"),
    # Times converted to step counts: refused where the count overflows (these once raised OverflowError)
    (edit("scenario.duration", 1e300), "scenario.duration = 1e+300: it spans more than 2**53 timesteps of 0.001 s"),
    (edit("sensors.velocity_rate", 1e-320), "sensors.velocity_rate = 1e-320: its period spans more than 2**53"),
    (edit("sensors.velocity_rate", 5e-324), "sensors.velocity_rate = 5e-324: its period spans more than 2**53"),
    (
        edit("faults.events", [{"after": 1e308, "channel": "surge", "effectiveness": 1.2}]),
        "faults.events[0].after = 1e+308: it spans more than 2**53 timesteps of 0.001 s",
    ),
    (
        edit("vehicles.0.faults", {"events": [{"after": 1e20, "channel": "yaw", "bias": 1.0}]}),
        "vehicles[0].faults.events[0].after = 1e+20: it spans more than 2**53 timesteps",
    ),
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


@pytest.mark.parametrize(
    "args, needle",
    [
        (["check", "no_such_scenario"], "no such scenario file or shipped scenario"),
        (["run", "{bad}"], "no such scenario"),
        (["bounds"], "the following arguments are required"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_cli_exits_2_with_one_line_and_no_traceback(args, needle):
    proc = subprocess.run([sys.executable, "-m", "auvform_mj.cli", *args], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("auvform") and ": error: " in line]
    assert len(errors) == 1 and needle in errors[0], proc.stderr  # "auvform: error:" or "auvform bounds: error:"


def test_cli_names_the_key_in_a_bad_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((SCENARIOS / "paper_case1.toml").read_text().replace("p2 = 9", "p2 = 21"))
    proc = subprocess.run([sys.executable, "-m", "auvform_mj.cli", "check", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().endswith("controller.p2 = 21: must be < controller.q2 = 15")
    bad.write_text("[scenario\nname = 1")
    proc = subprocess.run([sys.executable, "-m", "auvform_mj.cli", "run", str(bad)], capture_output=True, text=True)
    assert proc.returncode == 2 and "not valid TOML" in proc.stderr and "Traceback" not in proc.stderr


# ------------------------------------------------- check rejects what run would reject
# Each input below once passed `check` and then failed inside `run` (or crashed `check`
# itself) with a traceback; now `check` refuses it in one line with exit 2.

MODELS = SCENARIOS.parent / "models"


def check_line(capsys, path) -> tuple[int, str]:
    """``auvform check PATH`` in-process: exit code and its stderr (which must be one line, no traceback)."""
    rc = cli.main(["check", str(path)])
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and "\n" not in err, err
    return rc, err


def scenario_with(tmp_path, old: str, new: str, name: str = "s.toml") -> Path:
    src = (SCENARIOS / "paper_case1.toml").read_text()
    assert old in src, old
    p = tmp_path / name
    p.write_text(src.replace(old, new, 1))
    return p


def custom_vehicle(tmp_path, toml_edit=("", ""), xml_edit=("", "")) -> Path:
    """A copy of default_auv (.toml and .xml) in tmp_path with one edit in each."""
    xml = (MODELS / "default_auv.xml").read_text().replace(*xml_edit)
    (tmp_path / "v.xml").write_text(xml)
    toml = (MODELS / "default_auv.toml").read_text().replace('mjcf = "default_auv.xml"', 'mjcf = "v.xml"')
    (tmp_path / "v.toml").write_text(toml.replace(*toml_edit))
    return tmp_path / "v.toml"


def with_model(tmp_path, model: str) -> Path:
    return scenario_with(tmp_path, 'name = "auv1"\n', f'name = "auv1"\nmodel = "{model}"\n')


@pytest.mark.parametrize(
    "target, needle",
    [
        ("/etc/passwd", "not valid TOML"),
        ("/etc", "is a directory"),
        ("/bin/sh", "not UTF-8 text"),
        ("/dev/null", "is not a regular file"),
    ],
)
def test_a_model_path_that_is_not_a_vehicle_file(tmp_path, capsys, target, needle):
    if not os.path.exists(target):
        pytest.skip(f"{target} not on this system")
    for model in (target, str(tmp_path / "link.toml")):  # the path, and a symlink to it
        if model != target:
            os.symlink(target, model)
        rc, err = check_line(capsys, with_model(tmp_path, model))
        assert rc == 2 and err.startswith("auvform: error: ") and "vehicles[0].model = " in err, err
        assert needle in err, err


@pytest.mark.parametrize(
    "toml_edit, xml_edit, needle",
    [
        (("", ""), ('mass="185"', 'mass="0"'), "mass and inertia of moving bodies must be larger than mjMINVAL"),
        (("", ""), ('mass="185"', 'mass="-185"'), "mass and inertia of moving bodies must be larger than mjMINVAL"),
        (("X_u = -70.0", 'X_u = "heavy"'), ("", ""), "damping.X_u = 'heavy': expected a finite number"),
        (("N_rdot = -20.0", "N_rdot = [1, 2]"), ("", ""), "added_mass.N_rdot = [1, 2]: expected a finite number"),
        (("[damping]", "[dampin]"), ("", ""), "missing table [damping] of hydrodynamic derivatives"),
        (("max_thrust = [1000.0, 1000.0, 400.0]", "max_thrust = 5"), ("", ""), "limits.max_thrust = 5"),
        (("", ""), ('name="x" type="slide"', 'name="surge_x" type="slide"'), "joint 'x': not in the MJCF"),
        (("", ""), ("<mujoco", "<mujoco><worldbody>"), "XML parse error"),
    ],
)
def test_a_vehicle_model_that_does_not_load_or_compile(tmp_path, capsys, toml_edit, xml_edit, needle):
    model = custom_vehicle(tmp_path, toml_edit, xml_edit)
    scn = with_model(tmp_path, str(model))
    if "max_thrust" in toml_edit[0]:  # the limits are read only where a vehicle asks for them
        scn.write_text(scn.read_text().replace(f'model = "{model}"\n', f'model = "{model}"\nthrust_limit = "model"\n'))
    rc, err = check_line(capsys, scn)
    assert rc == 2 and needle in err, err


def test_the_shipped_vehicles_compile(capsys):
    for name in ("paper_case1", "five_circle"):
        assert cli.main(["check", name]) == 0
    out = capsys.readouterr().out
    assert "paper_case1: ok (paper_case1, 3 vehicles); 100000 steps, recording 11.3 MiB" in out
    assert "five_circle: ok (five_circle, 5 vehicles); 60000 steps, recording 11.5 MiB" in out


def test_text_that_is_not_utf8_or_nests_too_deep(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_bytes((SCENARIOS / "paper_case1.toml").read_bytes().replace(b"Paper case 1", b"Paper \xff case 1"))
    rc, err = check_line(capsys, p)
    assert rc == 2
    assert err == f"auvform: error: {p}: not UTF-8 text (byte 0xff on line 9); a scenario file is UTF-8 TOML"
    for deep in ("x = " + "[" * 5000 + "]" * 5000, "x = " + "{a = " * 5000 + "1" + "}" * 5000):
        p.write_text(deep + "\n")
        rc, err = check_line(capsys, p)
        assert rc == 2
        assert err == f"auvform: error: {p}: brackets nested 5000 deep on line 1; a scenario nests at most 32"
    p.write_text("[scenario\n")
    rc, err = check_line(capsys, p)
    assert rc == 2 and "not valid TOML" in err


def test_nesting_skips_strings_and_comments():
    doc = 'a = "[[[[" # [[[[\nb = \'\'\'\n{{{{\n\'\'\'\nc = [[1], {x = "]"}]\nd = "\\"[["\n'
    assert text.nesting(doc) == (2, 5)
    assert tomllib.loads(doc)["c"] == [[1], {"x": "]"}]  # the scan's reading of the strings is TOML's
    # 32 levels parse; 33 are refused
    assert text.parse_toml("x = " + "[" * 32 + "]" * 32, "t")["x"] is not None
    with pytest.raises(text.TextError, match="nested 33 deep"):
        text.parse_toml("x = " + "[" * 33 + "]" * 33, "t")


def test_a_state_beyond_mujocos_range(tmp_path, capsys):
    p = scenario_with(tmp_path, "eta0 = [-4.0, 3.0, 2.0]", "eta0 = [-4.0, 3.0, 1e11]")
    rc, err = check_line(capsys, p)
    assert rc == 2
    assert err.endswith("vehicles[0].eta0[2] = 100000000000.0: beyond MuJoCo's limit of 1e+10 on a coordinate")


# ---------------------------------------------------------------- resource guards
def test_a_run_too_long_or_too_big_is_refused_with_the_remedy(tmp_path, capsys, monkeypatch):
    from auvform_mj.sim import budget

    monkeypatch.setattr(budget, "available_memory", lambda: 16 << 30)  # the default limit is then 4 GiB
    monkeypatch.setattr(budget, "rlimit_headroom", lambda: None)  # whatever ulimit this machine sets
    # 1e11 steps: above the default 1e8 steps
    rc, err = check_line(capsys, scenario_with(tmp_path, "timestep = 0.001", "timestep = 1e-9"))
    assert rc == 2 and "is 1e+11 steps, above the limit of 1e+08" in err and "--max-steps" in err, err
    # duration = 1e7 s at 1 ms: 1e10 steps
    rc, err = check_line(capsys, scenario_with(tmp_path, "duration = 100.0", "duration = 1e7"))
    assert rc == 2 and "is 1e+10 steps" in err, err
    # log_every = 1 over 1e5 s: 1e8 + 1 samples x (3 x 16 x 3 + 1 + 3 hull pairs) x 8 bytes = 110.3 GiB (the
    # message gives the estimate and how to reduce it)
    p = scenario_with(tmp_path, "duration = 100.0", "duration = 100000.0")
    p.write_text(p.read_text().replace("[scenario]", "[output]\nlog_every = 1\n\n[scenario]", 1))
    rc, err = check_line(capsys, p)
    assert (
        rc == 2
        and (
            "the recording needs 110.3 GiB (100000001 samples x (3 vehicles x 16 series x 3 + 3 hull pairs) x 8 bytes)"
        )
        in err
    )
    assert "above the limit of 4.0 GiB (25% of the memory available now)" in err, err
    assert "raise output.log_every (now 1), shorten scenario.duration (now 100000 s)" in err, err
    # --max-memory and --max-steps move the limits both ways
    assert cli.main(["check", "paper_case1", "--max-memory", "1M"]) == 2
    assert "the recording needs 11.3 MiB" in capsys.readouterr().err
    assert cli.main(["check", "paper_case1", "--max-memory", "12M"]) == 0
    assert cli.main(["check", "paper_case1", "--max-steps", "99999"]) == 2
    assert "is 1e+05 steps, above the limit of 99999;" in capsys.readouterr().err  # the limit as given, exactly
    assert cli.main(["check", "paper_case1", "--max-steps", "100000"]) == 0
    assert cli.main(["check", "paper_case1", "--max-memory", "lots"]) == 2
    assert "--max-memory 'lots': expected a size such as 8G" in capsys.readouterr().err


def test_run_refuses_before_allocating(tmp_path, capsys, no_simulation):
    p = scenario_with(tmp_path, "timestep = 0.001", "timestep = 1e-9")
    assert cli.main(["run", str(p), "--out", str(tmp_path / "out")]) == 2
    assert not (tmp_path / "out").exists()


def test_the_budget_is_the_loops_allocation():
    from auvform_mj.sim import budget
    from auvform_mj.sim.loop import SERIES, Recording

    assert budget.N_SERIES == len(SERIES)
    scn = short("five_circle", 0.37)
    scn["output"]["log_every"] = 7
    b = budget.estimate(scn)
    rec = Recording.allocate(["a"] * b.n_vehicles, ["follower"] * b.n_vehicles, b.n_samples)
    assert b.n_steps == 370 and b.n_samples == 370 // 7 + 1
    from auvform_mj.config.scenario import as_scenario
    from auvform_mj.sim.hulls import HullMonitor
    from auvform_mj.sim.setup import build

    setup = build(as_scenario(scn))
    hulls = HullMonitor(setup.plant, setup.h, b.n_samples)  # the clearance of every vehicle pair, per sample
    assert b.recording_bytes == rec.t.nbytes + sum(v.nbytes for v in rec.series.values()) + hulls.clearance.nbytes
    assert budget.parse_size("8G") == 8 << 30 and budget.parse_size("1.5MiB") == 3 << 19
    assert budget.parse_size("1e9") == 10**9
