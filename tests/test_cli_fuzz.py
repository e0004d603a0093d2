"""Fuzzers over scenario input: ``check`` never crashes, and refuses exactly what ``run`` refuses.

``auvform check`` runs in-process (the MuJoCo import is paid once) on the shipped
scenarios mutated line by line: lines deleted or duplicated, numbers replaced by
extreme values, values replaced by other types, junk bytes inserted, brackets
nested deep. ``check`` does everything ``run`` does before its first step
(validation, resource limits, vehicle models compiled, the loop built as the
run builds it), so an input it passes would start to run: the second fuzzer
runs both on hostile values of every numeric key and holds ``check`` to that.
"""

from __future__ import annotations

import contextlib
import copy
import io
import math
import re

import pytest
import tomli_w
from conftest import SCENARIOS, leaves
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from auvform_mj import cli
from auvform_mj.config import scenario

SHIPPED = {p.name: p.read_bytes() for p in sorted(SCENARIOS.glob("*.toml"))}
NUMBER = re.compile(rb"(?<![A-Za-z_0-9.])-?[0-9]+(?:\.[0-9]+)?(?:[eE][+-]?[0-9]+)?")
EXTREMES = [
    b"0",
    b"-0.0",
    b"-1",
    b"1",
    b"0.5",
    b"3",
    b"1e308",
    b"-1e308",
    b"1e-320",
    b"5e-324",
    b"1e7",
    b"1e-9",
    b"1e10",
    b"1e11",
    b"1e300",
    b"9223372036854775807",
    b"-9223372036854775808",
    b"inf",
    b"-inf",
    b"nan",
]
OTHER_TYPES = [
    b'"text"',
    b"true",
    b"[]",
    b"{}",
    b"[1, 2, 3]",
    b"{ c0 = 1.0 }",
    b'"model"',
    b'"none"',
    b"[[1]]",
    b'"../models/scene.xml"',
    b'"/etc/passwd"',
    b"1979-05-27",
]
#: Keys absent from the shipped files, set by a dotted key at the top (before any table header).
INSERTS = [
    b"sensors.velocity_rate = ",
    b"output.log_every = ",
    b"output.settle_tol = ",
    b"sensors.pose_noise = ",
    b"sensors.velocity_noise = ",
    b"scenario_extra = ",
]


def _examples(docs):
    def deco(f):
        for d in reversed(docs):
            f = example(doc=d)(f)
        return f

    return deco


@st.composite
def mutated(draw) -> bytes:
    lines = SHIPPED[draw(st.sampled_from(sorted(SHIPPED)))].split(b"\n")
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(("delete", "duplicate", "number", "number", "type", "junk", "nest", "insert")))
        numeric = [k for k, line in enumerate(lines) if NUMBER.search(line)]
        i = draw(st.sampled_from(numeric)) if op == "number" and numeric else draw(st.integers(0, len(lines) - 1))
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "number":
            nums = list(NUMBER.finditer(lines[i]))
            if nums:
                m = nums[draw(st.integers(0, len(nums) - 1))]
                lines[i] = lines[i][: m.start()] + draw(st.sampled_from(EXTREMES)) + lines[i][m.end() :]
        elif op == "type":
            if b"=" in lines[i]:
                lines[i] = lines[i].split(b"=", 1)[0] + b"= " + draw(st.sampled_from(OTHER_TYPES))
        elif op == "junk":
            k = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:k] + draw(st.binary(min_size=1, max_size=6)) + lines[i][k:]
        elif op == "insert":
            value = draw(st.sampled_from(EXTREMES + OTHER_TYPES))
            if draw(st.booleans()):
                value = b"[" + value + b", 0.0, 0.0]"
            lines.insert(0, draw(st.sampled_from(INSERTS)) + value)
        else:
            depth = draw(st.sampled_from((3, 31, 33, 200, 3000)))
            key = draw(st.sampled_from((b"x", b"duration", b"eta0")))
            lines.insert(i, key + b" = " + b"[" * depth + b"]" * depth)
        if not lines:
            lines = [b""]
    return b"\n".join(lines)


CASE1 = SHIPPED["paper_case1.toml"]
#: The inputs of the hostile-input trial that ended in tracebacks: always among the examples.
KNOWN = [
    CASE1.replace(b"{ after = 30.0,", b"{ after = 1e308,"),
    b"sensors.velocity_rate = 1e-320\n" + CASE1,
    b"sensors.velocity_rate = 5e-324\n" + CASE1,
    CASE1.replace(b"duration = 100.0", b"duration = 1e7"),
    CASE1.replace(b"timestep = 0.001", b"timestep = 1e-9"),
    CASE1.replace(b"duration = 100.0", b"duration = 1e300").replace(b"timestep = 0.001", b"timestep = 1e-300"),
    b"output.log_every = 1\n" + CASE1.replace(b"duration = 100.0", b"duration = 1e6"),
    CASE1.replace(b"eta0 = [-4.0, 3.0, 2.0]", b"eta0 = [1e300, 3.0, 2.0]"),
    CASE1.replace(b"Paper case 1", b"Paper \xff\xfe case 1"),
    b"x = " + b"[" * 5000 + b"]" * 5000 + b"\n" + CASE1,
    CASE1.replace(b'name = "auv1"', b'name = "auv1"\nmodel = "/etc/passwd"'),
    CASE1.replace(b'name = "auv1"', b'name = "auv1"\nmodel = "/etc"'),
]


@pytest.fixture(scope="module")
def fuzz_file(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz") / "scenario.toml"


@settings(
    max_examples=150,
    deadline=None,  # no wall-clock bound: a loaded machine is no failure
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@pytest.mark.slow
@given(doc=mutated())
@_examples(KNOWN)
def test_check_on_mutated_scenarios_ends_in_0_or_2(fuzz_file, doc):
    fuzz_file.write_bytes(doc)
    rc, out, text = _main("check", str(fuzz_file))
    assert "Traceback" not in text, text
    assert rc in (0, 2), text
    if rc == 2:
        lines = text.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("auvform: error: "), text
    else:
        assert ": ok (" in out and text == ""


def _main(*argv: str) -> tuple[int, str, str]:
    """``auvform ARGV`` in-process: exit status, stdout, stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(list(argv))
    return rc, out.getvalue(), err.getvalue()


# ------------------------------------------------------- check refuses what run refuses
#: Shipped scenarios cut to 20 steps (3 samples), resolved: every default is a key to attack.
SHORT = {
    n: scenario.load(n, {"scenario.duration": 0.02}).to_dict()
    for n in ("paper_case1", "paper_case1_link", "remus_current")  # ideal; a link; fins and the los law
}
#: Hostile values of a numeric key: zero and the signs, the ends of the float range and beyond, the ends of
#: int64 and beyond, a subnormal, non-finite ones. None is so large a time that a run it passes would be long.
HOSTILE = [0, -1, -0.0, 0.5, 3, 1e10, 1e308, -1e308, 10**400, -(10**400), 2**63 - 1, 2**63, -(2**63) - 1, 1e-320]
HOSTILE += [math.inf, -math.inf, math.nan]


#: ``(scenario, key path)`` of every number (not bool) of each: ``vehicles[0].eta0[1]``, ``controller.pd.kp``.
KEYS = [(n, k) for n, d in SHORT.items() for k, v in leaves(d) if type(v) in (int, float)]  # bool is no number


@settings(
    max_examples=40,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
@pytest.mark.slow
@given(where=st.sampled_from(KEYS), value=st.sampled_from(HOSTILE))
@example(where=("paper_case1", "output.log_every"), value=10**30)  # once OverflowError in the compiled loop
@example(where=("paper_case1", "output.log_every"), value=30)  # beyond the run's 20 steps: refused
@example(where=("paper_case1", "scenario.duration"), value=10**400)  # once OverflowError in float()
@example(where=("paper_case1", "scenario.seed"), value=2**63)
@example(where=("paper_case1", "controller.phi"), value=1e-320)  # once OverflowError building the compiled loop
@example(where=("remus_current", "controller.los.lookahead"), value=1e200)  # likewise
@example(where=("paper_case1_link", "communication.latency"), value=1e308)
def test_check_refuses_exactly_what_run_refuses(fuzz_file, tmp_path, where, value):
    name, key = where
    doc = copy.deepcopy(SHORT[name])
    scenario.set_path(doc, key, value)
    fuzz_file.write_text(tomli_w.dumps(doc))
    rc_check, _, err_check = _main("check", str(fuzz_file))
    rc_run, _, err_run = _main("run", str(fuzz_file), "--out", str(tmp_path / "run"))
    assert rc_check in (0, 2) and rc_run in (0, 1, 2, 3), (rc_check, err_check, rc_run, err_run)
    # never "check: ok, run: refused" (or the reverse), and both refuse with the same line
    assert (rc_check == 2) == (rc_run == 2), (key, value, err_check, err_run)
    if rc_check == 2:
        assert err_check == err_run and len(err_check.strip().splitlines()) == 1, (err_check, err_run)
