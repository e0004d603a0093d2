"""Limits of the input and of the machine: nesting through every door, numbers within float and int64,
``log_every`` within the run, the memory guard under an rlimit, an allocation failure in one line,
and ``--max-steps`` as it is printed."""

from __future__ import annotations

import resource
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from conftest import SCENARIOS
from test_validation import check_line, custom_vehicle, scenario_with, with_model

import auvform_mj as af
from auvform_mj import cli
from auvform_mj.config import scenario, text
from auvform_mj.config.scenario import Scenario, ScenarioError
from auvform_mj.sim import budget

CASE1 = (SCENARIOS / "paper_case1.toml").read_text()
DOC = tomllib.loads(CASE1)
DEEP = "tables and arrays nest deeper here than the 32 levels a scenario may"


def nested(depth: int, leaf=1) -> dict:
    """``{"a": {"a": ... leaf}}``: a value ``depth`` tables deep, built without recursion."""
    node = leaf
    for _ in range(depth):
        node = {"a": node}
    return node  # type: ignore[return-value]


def arrays(depth: int) -> list:
    """``[[...[1]...]]``: a value ``depth`` arrays deep."""
    node: list = [1]
    for _ in range(depth - 1):
        node = [node]
    return node


# ------------------------------------------------------------------ nesting
@pytest.mark.parametrize("depth", [33, 2000])
def test_nested_table_headers_are_one_line(tmp_path, capsys, depth):
    # [a.a.a...a] nests tables without a bracket: only the parsed document shows the depth
    p = tmp_path / "s.toml"
    p.write_text(CASE1 + "\n[" + ".".join(["a"] * depth) + "]\n")
    rc, err = check_line(capsys, p)
    assert rc == 2 and err == f"auvform: error: {p}: {'.'.join(['a'] * 33)}: {DEEP}", err


def test_headers_and_brackets_add_up(tmp_path, capsys):
    # 20 tables deep, then 20 brackets: each under the text scan's 32, together 40 levels
    p = tmp_path / "s.toml"
    p.write_text(CASE1 + "\n[" + ".".join(["a"] * 20) + "]\nx = " + "[" * 20 + "]" * 20 + "\n")
    rc, err = check_line(capsys, p)
    assert rc == 2 and err.endswith(f"{'.'.join(['a'] * 20)}.x[0]{'[0]' * 11}: {DEEP}"), err


def test_32_levels_are_accepted_and_33_refused():
    assert text.too_deep({"a": nested(32)}) is None  # the document's table "a" and 31 more within
    assert text.too_deep({"a": nested(33)}) == ["a"] * 33
    assert text.too_deep({"x": [[[]]]}, limit=2) == ["x", 0, 0]  # arrays count as tables do
    assert text.too_deep({"x": ({"y": []},)}, limit=2) == ["x", 0, "y"]  # tuples too (the API's)


def test_deep_python_documents_are_one_line_at_every_door():
    deep = {**DOC, "a": nested(2000)}
    cyclic: dict = {**DOC}
    cyclic["a"] = cyclic  # infinitely deep
    doors = [
        lambda: af.load(deep),
        lambda: af.load(cyclic),
        lambda: Scenario.from_dict(deep),
        lambda: scenario.resolve(deep),
        lambda: af.load(DOC, {".".join(["a"] * 2000): 1.0}),  # a deep key path
        lambda: af.load(DOC, {"scenario.duration": nested(2000)}),  # a deep value
        lambda: af.load(SCENARIOS / "paper_case1.toml", {"vehicles[0].eta0": [nested(2000)] * 3}),  # + fallback
        lambda: af.load("paper_case1").replace("faults.events", [nested(40)]),
        lambda: af.load("paper_case1").with_overrides({"output.log_every": arrays(40)}),
    ]
    for i, door in enumerate(doors):
        with pytest.raises(ScenarioError) as exc:
            door()
        msg = str(exc.value)
        assert msg.endswith(DEEP) and "\n" not in msg and len(msg) < 400, (i, msg)
    # what nests deep only with its key path is refused at that path
    with pytest.raises(ScenarioError, match=r"^faults\.events\[0\](\.a){30}: tables and arrays nest deeper"):
        af.load("paper_case1").replace("faults.events", [nested(31)])  # faults, events, [0] and 30 tables more


# ------------------------------------------------------------------ numbers
BIG = 10**400  # beyond float range (about 1.8e308)


@pytest.mark.parametrize(
    "key, value, why",
    [
        ("scenario.duration", BIG, "scenario.duration = <an integer of 401 digits>: too large for a floating-point"),
        ("vehicles[0].eta0[0]", -BIG, "vehicles[0].eta0[0] = -<an integer of 401 digits>: too large for a floating"),
        ("controller.pd.kp", BIG, "controller.pd.kp = <an integer of 401 digits>: too large"),
        ("output.log_every", 10**30, "output.log_every = <an integer of 31 digits>: beyond the 64-bit integer range"),
        ("scenario.seed", 2**63, "scenario.seed = 9223372036854775808: beyond the 64-bit integer range"),
        ("scenario.control_every", 2**64, "scenario.control_every = 18446744073709551616: beyond the 64-bit"),
        ("observer.m1", -(2**63) - 1, "observer.m1 = -9223372036854775809: beyond the 64-bit"),
        ("scenario.duration", 10**5000, "scenario.duration = <an integer of 5001 digits>: too large"),
        # finite, but what the law computes from it before the first step is not (once OverflowError, exit 70)
        ("controller.phi", 1e-320, "controller.phi = 1e-320: too small: sigma1, sigma2 of eq. (33)"),
        ("controller.los.lookahead", 1e200, "controller.los.lookahead = 1e+200: too large: the law squares it"),
        ("actuation.limit_scale", 1e-320, "actuation.limit_scale = 1e-320: must lie in [1e-06, 1e+06]"),  # SVD failed
    ],
    ids=lambda x: x if isinstance(x, str) and "=" not in x else "",  # pytest cannot print 10**5000 either
)
def test_numbers_beyond_float_or_int64_are_one_line(key, value, why):
    with pytest.raises(ScenarioError) as exc:
        af.load("paper_case1", {key: value})
    assert str(exc.value).startswith(why), str(exc.value)
    # the largest int64 is an integer key's own
    assert af.load("paper_case1", {"scenario.seed": 2**63 - 1}).scenario.seed == 2**63 - 1


def test_numbers_beyond_range_in_a_file(tmp_path, capsys):
    rc, err = check_line(capsys, scenario_with(tmp_path, "duration = 100.0", "duration = 1" + "0" * 400))
    assert rc == 2 and err.endswith(
        "scenario.duration = <an integer of 401 digits>: too large for a floating-point number (at most about 1.8e308)"
    ), err
    rc, err = check_line(capsys, scenario_with(tmp_path, "duration = 100.0", "duration = 1" + "0" * 5000))
    assert rc == 2 and "not valid TOML: Exceeds the limit (4300 digits)" in err, err
    p = tmp_path / "s.toml"
    p.write_text(f"output.log_every = {10**30}\n" + CASE1)
    rc, err = check_line(capsys, p)
    assert rc == 2 and err.endswith(
        "output.log_every = <an integer of 31 digits>: beyond the 64-bit integer range (|n| < 2**63)"
    ), err


@pytest.mark.parametrize(
    "edit",
    [
        ("X_u = -70.0", "X_u = -1" + "0" * 400),
        ("max_thrust = [1000.0, 1000.0, 400.0]", "max_thrust = [1" + "0" * 400 + ", 1, 1]"),
    ],
    ids=["damping", "max_thrust"],
)
def test_numbers_beyond_float_in_a_vehicle_file(tmp_path, capsys, edit):
    model = custom_vehicle(tmp_path, edit)
    scn = with_model(tmp_path, str(model))
    scn.write_text(scn.read_text().replace(f'model = "{model}"\n', f'model = "{model}"\nthrust_limit = "model"\n'))
    rc, err = check_line(capsys, scn)
    assert rc == 2 and ("expected a finite number" in err or "expected three positive numbers" in err), err


def test_log_every_beyond_the_run_is_refused(tmp_path, capsys):
    # 1 s at 1 ms is 1000 steps: log_every = 1001 would record t = 0 only and report it as the end
    p = scenario_with(tmp_path, "duration = 100.0", "duration = 1.0")
    p.write_text("output.log_every = 1001\n" + p.read_text())
    rc, err = check_line(capsys, p)
    assert rc == 2 and err.endswith(
        "output.log_every = 1001: more than the run's 1000 steps (scenario.duration / "
        "scenario.timestep): it would record t = 0 only"
    ), err
    assert af.load("paper_case1", {"scenario.duration": 1.0, "output.log_every": 1000}).output.log_every == 1000


def test_a_leader_alone_with_a_link_is_one_line(tmp_path, capsys):
    head, *vehicles = CASE1.split("[[vehicles]]")
    leader = next(v for v in vehicles if 'role = "leader"' in v)
    p = tmp_path / "s.toml"
    p.write_text(head + "[[vehicles]]" + leader + "\n[communication]\nloss = 0.1\n")
    rc, err = check_line(capsys, p)
    assert rc == 2 and err.endswith(
        "communication = {...}: the scenario has no follower to receive the leader's messages; remove the table"
    ), err


# ------------------------------------------------------------------ check builds what run builds
def test_check_builds_the_loop_that_run_runs(capsys, monkeypatch):
    from auvform_mj.sim import engine
    from auvform_mj.sim.compiled.loop import CompiledLoop

    built = []
    real = engine.prepare

    def spy(*args, **kwargs):
        built.append(real(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(engine, "prepare", spy)
    monkeypatch.delenv("AUVFORM_ENGINE", raising=False)
    assert cli.main(["check", "paper_case1"]) == 0
    assert len(built) == 1 and type(built[0]) is CompiledLoop  # packed for the compiled engine, not compiled
    assert built[0].rec.t.shape == (10001,) and built[0].stages.run.log_every == 10  # recording, packed log_every


# ------------------------------------------------------------------ memory
LOG1 = "output.log_every = 1\n"  # paper case 1 then records 112.9 MiB


def test_the_memory_guard_takes_the_rlimit_into_account(tmp_path, capsys, monkeypatch):
    p = tmp_path / "s.toml"
    p.write_text(LOG1 + CASE1)
    monkeypatch.setattr(budget, "available_memory", lambda: 64 << 30)  # 16 GiB by default
    monkeypatch.setattr(budget, "rlimit_headroom", lambda: 200 << 20)
    for extra in ([], ["--max-memory", "8G"]):  # an rlimit is a hard limit: --max-memory cannot pass it
        rc = cli.main(["check", str(p), *extra])
        err = capsys.readouterr().err
        assert rc == 2 and "the recording needs 112.9 MiB" in err, err
        assert (
            "above the limit of 100.0 MiB (50% of the 200.0 MiB that this process's memory rlimit, ulimit -v or "
            "-d, leaves it); raise output.log_every (now 1)"
            in err
            and err.endswith("or raise the rlimit\n")
        ), err
    monkeypatch.setattr(budget, "rlimit_headroom", lambda: None)
    assert budget.memory_limit()[:2] == (16 << 30, "25% of the memory available now")
    assert budget.memory_limit(8 << 30)[:2] == (8 << 30, "--max-memory")


def test_the_rlimit_headroom_is_read_from_the_process(tmp_path):
    # A real RLIMIT_AS (ulimit -v) in a child: the guard refuses in one line where the base
    # commit went on to allocate. The limit is set from the child's own mapped size once its
    # libraries are loaded, so the room left (200 MiB: a limit of 100 MiB against the 112.9 MiB
    # recording) is known whatever they take.
    p = tmp_path / "s.toml"
    p.write_text(LOG1 + CASE1)
    code = f"""
import resource, sys
from auvform_mj import cli
from auvform_mj.sim import budget, simulate, preflight, loop, compiled, engine
from auvform_mj.sim.compiled import loop as _
mapped = budget._status_bytes("VmSize")
assert mapped > 0
resource.setrlimit(resource.RLIMIT_AS, (mapped + (200 << 20), resource.RLIM_INFINITY))
room = budget.rlimit_headroom()
assert 150 << 20 < room <= 200 << 20, room
sys.exit(cli.main(["check", {str(p)!r}]))
"""
    if resource.getrlimit(resource.RLIMIT_AS)[1] != resource.RLIM_INFINITY:
        pytest.skip("a hard RLIMIT_AS is set already")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "the recording needs 112.9 MiB" in proc.stderr and "memory rlimit, ulimit -v or -d" in proc.stderr


@pytest.mark.parametrize("command", ["check", "run"])
def test_an_allocation_failure_is_one_line(tmp_path, capsys, monkeypatch, command):
    from auvform_mj.sim.recording import Recording

    def allocate(cls, *args, **kwargs):
        return np.zeros(1 << 58)  # numpy's own _ArrayMemoryError: 2 EiB is beyond any address space

    monkeypatch.setattr(Recording, "allocate", classmethod(allocate))
    extra = ["--out", str(tmp_path / "out")] if command == "run" else []
    rc = cli.main([command, "paper_case1", *extra])
    err = capsys.readouterr().err.strip()
    assert rc == cli.EXIT_IO and "\n" not in err and "Traceback" not in err, err
    assert err.startswith("auvform: error: out of memory (Unable to allocate 2.00 EiB"), err
    assert err.endswith("raise output.log_every, shorten scenario.duration, or free memory"), err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ --max-steps
def test_max_steps_is_read_as_it_is_printed(capsys):
    assert cli.main(["check", "paper_case1", "--max-steps", "1e10"]) == 0
    assert cli.main(["check", "paper_case1", "--max-steps", "1e+05"]) == 0  # 100000 steps
    capsys.readouterr()
    assert cli.main(["check", "paper_case1", "--max-steps", "99999"]) == 2
    err = capsys.readouterr().err
    # the limit is printed as given, the remedy in a form the option reads back
    assert "is 1e+05 steps, above the limit of 99999; " in err and err.strip().endswith("--max-steps 1e+05"), err
    for bad in ("1.5", "nan", "inf", "-3", "0", "1e300", "lots"):
        assert cli.main(["check", "paper_case1", "--max-steps", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith(f"auvform: error: --max-steps {bad!r}: expected a whole number") and "\n" not in err
    assert [budget.count_text(n) for n in (10**8, 99999, 123456789, 1)] == ["1e+08", "99999", "123456789", "1"]
    for n in (10**8, 99999, 123456789, 2**62):
        assert budget.parse_count(budget.count_text(n)) == n
