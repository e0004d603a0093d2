"""Every sweep key changes the run, choices are checked up front, and the resource guards.

The base is paper case 1 as written (shortened to 1 s): its vehicles have no
``faults`` of their own and its leader no ``eta0``, so both come from defaults
that resolution copies, which is where a variation applied after resolution
used to get lost.
"""

import json
import tracemalloc

import pytest
from conftest import SCENARIOS
from conftest import leaves as _leaves

from auvform_mj import cli
from auvform_mj.config import scenario
from auvform_mj.sweeps import sweep
from auvform_mj.sweeps.samples import SamplePlan
from auvform_mj.sweeps.sweep import SweepSpecError


@pytest.fixture(scope="module")
def base():
    raw, folder = sweep.read_raw(SCENARIOS / "paper_case1.toml")
    raw["scenario"]["duration"] = 1.0
    return sweep.Base.of(raw, folder)


_STRINGS = {
    "scenario.description": ["another description"],
    "observer.kind": ["accel_free", "none"],
    "controller.kind": ["pd", "smc", "ntsm"],
    "model": ["remus100_virtual_sway"],
    "thrust_limit": ["model"],
    "channel": ["sway", "yaw", "surge"],
    "name": ["renamed"],
    "leader_path.heading": ["course"],
    "formation.frame": ["leader"],
    "warnings.formation_after": [10.0],
    "observer.input": ["achievable"],
    "actuation.time_constant": [0.1],
    "actuation.rate_limit": ["none", 500.0],
}
#: Keys that only change together with another (a one-value --grid each).
_JOINT = {
    "controller.ntsm.p": {"controller.ntsm.p": 7, "controller.ntsm.q": 5},
    "controller.ntsm.q": {"controller.ntsm.p": 7, "controller.ntsm.q": 5},
}
#: Keys a sweep cannot change alone, and why (each is refused with one line).
_FIXED = {"role": "exactly one leader, and only followers have an offset"}


def _candidates(path, value):
    """Values to try for ``path``, each different from ``value``; the scenario's rules pick which works."""
    last = path.rsplit(".", 1)[-1]
    if isinstance(value, bool):
        return [not value]
    if isinstance(value, int):
        return [value + 2, value - 2, value + 1, value - 1, 2 * value]
    if isinstance(value, float):
        return [value * 1.25, value * 0.8, value + 0.5] if value else [0.5, 0.25]
    options = _STRINGS.get(path, _STRINGS.get(last, []))
    return [o for o in options if o != value]


def _literal(v):
    """A value as --grid writes it."""
    return json.dumps(v) if isinstance(v, (str, bool)) else repr(v)


def _sample(base, settings):
    grid = [sweep.parse_grid(f"{k}={_literal(v)}", base) for k, v in settings.items()]
    return sweep.plan_samples(base, [], grid).sample(0).scenario


def _first_valid(base, path, value):
    settings = [_JOINT[path]] if path in _JOINT else [{path: c} for c in _candidates(path, value)]
    errors = []
    for s in settings:
        try:
            return _sample(base, s)
        except SweepSpecError as exc:
            errors.append(str(exc))
    raise AssertionError(f"{path}: no candidate value resolves: {errors}")


def test_every_sweep_key_changes_the_resolved_sample(base):
    ref = base.resolved
    leaves = [(p, v) for p, v in _leaves(ref) if p not in ("scenario.name", "scenario.seed")]
    tables = {p.split(".")[0].split("[")[0] for p, _ in leaves}
    assert tables == set(scenario.SECTIONS) | {"vehicles"}  # every table of the resolved form
    fixed = 0
    for path, value in leaves:
        if path.rsplit(".", 1)[-1] in _FIXED:
            with pytest.raises(AssertionError, match="no candidate value resolves"):
                _first_valid(base, path, value)
            fixed += 1
            continue
        got = _first_valid(base, path, value)
        assert got != ref and sweep.get_value(got, path) != value, path
        if path.startswith("faults."):  # the top-level faults reach every vehicle that has none of its own
            for v in got["vehicles"]:
                assert v["faults"] == got["faults"], (path, v["name"])
    assert fixed == 3  # vehicles[0..2].role


def test_defaults_follow_the_varied_key(base):
    """faults.effectiveness[0] reaches the vehicles; the leader's default eta0 follows its path;
    a key inside a table the file leaves out keeps the rest of that table resolved."""
    got = _sample(base, {"faults.effectiveness[0]": 0.5})
    assert [v["faults"]["effectiveness"] for v in got["vehicles"]] == [[0.5, 1.0, 1.0]] * 3
    got = _sample(base, {"leader_path.x[0].c0": 2.0})
    leader = got["vehicles"][2]
    assert leader["role"] == "leader" and leader["eta0"][0] == pytest.approx(2.0, abs=1e-15)
    assert got["vehicles"][0]["eta0"] == base.resolved["vehicles"][0]["eta0"]  # written in the file: kept
    got = _sample(base, {"vehicles[2].eta0[1]": 0.25})
    assert got["vehicles"][2]["eta0"] == [base.resolved["vehicles"][2]["eta0"][0], 0.25, 2.5]
    got = _sample(base, {"vehicles[1].faults.bias[2]": -0.7})
    assert got["vehicles"][1]["faults"]["bias"] == [0.3, 0.4, -0.7] and got["vehicles"][0]["faults"]["bias"][2] == 0.2
    got = _sample(base, {"vehicles[0].thrust_limit": "model"})
    assert got["vehicles"][0]["thrust_limit"] == [1000.0, 1000.0, 400.0]  # the model file's max_thrust
    raw = json.loads(json.dumps(base.raw))
    raw["vehicles"][1]["thrust_limit"] = "model"  # written as a word, resolved to numbers
    limited = sweep.Base.of(raw, base.base_dir)
    got = _sample(limited, {"vehicles[1].thrust_limit[0]": 900.0})
    assert got["vehicles"][1]["thrust_limit"] == [900.0, 1000.0, 400.0]


def test_a_varied_fault_changes_the_rows(base, tmp_path):
    """The issue's case: faults.effectiveness[0] drawn per sample used to give identical rows."""
    out, _ = sweep.sweep(
        base,
        ["faults.effectiveness[0]=uniform(0.3,0.9)"],
        ["scenario.duration=0.3"],
        2,
        0,
        tmp_path,
        execution=sweep.Execution("serial", engine="single"),
    )
    a, b = sweep.read_rows(out)
    assert a["faults.effectiveness[0]"] != b["faults.effectiveness[0]"]
    # Surge effectiveness scales the applied surge force from t = 0; 1e-6 relative is far above rounding.
    assert a["auv1.tau_applied_rms_surge"] != pytest.approx(b["auv1.tau_applied_rms_surge"], rel=1e-6)


# ----------------------------------------------------------- choice(...) checks
def test_every_choice_is_checked_even_if_never_drawn(base):
    vary = [sweep.parse_vary("controller.kind=choice(nfftsm,bogus)", base)]
    seed = next(
        s for s in range(50) if sweep.plan_samples(base, vary, [], 1, s).values_of(0)["controller.kind"] == "nfftsm"
    )
    plan = sweep.plan_samples(base, vary, [], 1, seed)
    with pytest.raises(SweepSpecError) as exc:
        plan.check()
    msg = str(exc.value)
    assert "\n" not in msg and "choice 'bogus'" in msg and "controller.kind" in msg and "one of" in msg


def test_a_choice_valid_only_with_a_grid_value_is_accepted(base):
    # m2 = 31 needs n2 < 31: invalid against the base's n2 = 33, valid on the n2 = 29 grid point.
    vary = [sweep.parse_vary("controller.m2=choice(31,35)", base)]
    grid = [sweep.parse_grid("controller.n2=29", base)]
    plan = sweep.plan_samples(base, vary, grid, 4, 0)
    plan.check()
    assert {s.values["controller.m2"] for s in plan} <= {31, 35}


def test_bad_options_are_refused_before_anything_is_written(tmp_path, capsys, no_simulation):
    scn = str(SCENARIOS / "paper_case1.toml")
    out = tmp_path / "sweep"
    cases = [
        (["--samples", "2", "--vary", "controller.kind=choice(nfftsm,bogus)"], "bogus"),
        (["--samples", "2", "--workers", "0"], "--workers 0"),
        (["--samples", "200000"], "--samples 200000: more than the limit of 100000"),
        (["--grid", "controller.lambda4=linspace(1,3,1e9)"], "n = 1000000000"),
        (
            ["--grid", "controller.lambda4=linspace(1,3,400)", "--grid", "controller.lambda6=linspace(1,3,300)"],
            "120000 samples (400 x 300 grid values x 1 draws)",
        ),
        (["--samples", "6", "--max-samples", "5"], "limit of 5"),
        (["--samples", "2", "--max-samples", "0"], "--max-samples 0"),
    ]
    for extra, words in cases:
        assert cli.main(["sweep", scn, *extra, "--out", str(out)]) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and words in err, (extra, err)
        assert no_simulation == []  # refused up front: nothing was made or simulated
        assert not out.exists(), extra
    out.write_text("a file")
    assert cli.main(["sweep", scn, "--samples", "1", "--out", str(out)]) == 2
    assert "is a file" in capsys.readouterr().err


# ------------------------------------------------------------------- guards
def test_a_huge_grid_is_refused_before_it_is_allocated(base):
    tracemalloc.start()
    try:
        with pytest.raises(SweepSpecError, match=r"linspace: n = 1000000000 .*limit.*--max-samples"):
            sweep.parse_grid("controller.lambda4=linspace(1,3,1e9)", base)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000  # bytes; the grid itself would be 8 GB
    with pytest.raises(SweepSpecError, match="logspace: n = 100001"):
        sweep.parse_grid("controller.lambda4=logspace(1,3,100001)", base)
    g = sweep.parse_grid("controller.lambda4=linspace(1,3,1000)", base)
    with pytest.raises(SweepSpecError, match=r"^100000000 samples \(1000 grid values x 100000 draws\) .* of 100000"):
        sweep.plan_samples(base, [], [g], 100_000)


def test_a_large_sweep_is_planned_without_making_its_samples(base, monkeypatch):
    made: list[int] = []  # what sample() resolved (counted, not timed: a loaded machine is no failure)
    real = SamplePlan.sample
    monkeypatch.setattr(SamplePlan, "sample", lambda self, j: made.append(j) or real(self, j))
    vary = [sweep.parse_vary("controller.lambda4=uniform(1,3)", base)]
    plan = sweep.plan_samples(base, vary, [], sweep.MAX_SAMPLES, 0)
    assert len(plan) == 100_000 and made == []  # nothing made or resolved yet
    s = plan[99_999]
    assert made == [99_999]
    assert s.name == "paper_case1_s99999" and 1 <= s.values["controller.lambda4"] < 3
    # Sample j is the same whatever the sweep's size (it is made from j alone).
    assert sweep.plan_samples(base, vary, [], 5, 0)[3] == plan[3]


def test_sample_files_are_written_as_samples_finish(base, tmp_path):
    """Before sample j runs, exactly the files of samples 0..j-1 exist (serial backend, one at a time)."""
    seen = []

    def run_one(scn):
        seen.append((scn["scenario"]["name"], sorted(p.name for p in (tmp_path / "samples").iterdir())))
        return {"diverged": False, "diverged_t": None, "diverged_vehicle": None, "error": False, "message": None}

    sweep.sweep(
        base,
        ["controller.lambda4=uniform(1,3)"],
        [],
        4,
        0,
        tmp_path,
        execution=sweep.Execution("serial", run_one=run_one, engine="single"),
    )
    names = [f"paper_case1_s{j:05d}" for j in range(4)]
    assert seen == [(names[j], [f"{n}.toml" for n in names[:j]]) for j in range(4)]


def test_the_limit_and_exit_statuses_are_in_the_help(capsys):
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"default {sweep.MAX_SAMPLES}" in text
    assert "1 some sample diverged" in text and "5 some sample has no result" in text and "130 interrupted" in text
