"""A fuzzer over scenario text: every mutation of a shipped scenario ends in exit 0 or 2, never a traceback.

``auvform check`` runs in-process (the MuJoCo import is paid once) on the shipped
scenarios mutated line by line: lines deleted or duplicated, numbers replaced by
extreme values, values replaced by other types, junk bytes inserted, brackets
nested deep. ``check`` does everything ``run`` does before its first step
(validation, resource limits, vehicle models compiled, the loop's setup built),
so an input it passes would start to run.
"""

from __future__ import annotations

import contextlib
import io
import re
import time
from datetime import timedelta

import pytest
from conftest import SCENARIOS
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from auvform_mj import cli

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
#: Longest an in-process ``check`` may take: it compiles the vehicle models, about 20 ms each.
TIME_BOUND_S = 5.0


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
    deadline=timedelta(seconds=TIME_BOUND_S),
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@pytest.mark.slow
@given(doc=mutated())
@_examples(KNOWN)
def test_check_on_mutated_scenarios_ends_in_0_or_2(fuzz_file, doc):
    fuzz_file.write_bytes(doc)
    out, err = io.StringIO(), io.StringIO()
    t0 = time.monotonic()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(["check", str(fuzz_file)])
    took = time.monotonic() - t0
    text = err.getvalue()
    assert "Traceback" not in text, text
    assert rc in (0, 2), text
    if rc == 2:
        lines = text.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("auvform: error: "), text
    else:
        assert ": ok (" in out.getvalue() and text == ""
    assert took < TIME_BOUND_S
