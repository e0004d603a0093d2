"""Falsification (``auvform falsify``, :mod:`auvform_mj.sweeps.falsify`): the search finds a narrow worst case
that random sampling misses, the folder's worst case replays bit for bit, a search resumes to the same
rows, assumptions are checked, and bad requests are refused before anything runs."""

from __future__ import annotations

import json
import math
import re
import shlex
import signal
import subprocess
import sys
import time

import pyarrow.parquet as pq
import pytest
from conftest import HANG_S, default_sigint

from auvform_mj import cli
from auvform_mj.sweeps import falsify as fz
from auvform_mj.sweeps import sweep as sweep_mod

# ------------------------------------------------------------ a constructed problem
#: The narrow worst case: the disturbance frequencies of x, y and psi, each on [0.01, 1] rad/s, meet a
#: "resonance" at these values, of half-width W = 2 % of the range; there settling doubles.
CENTRE = {"disturbance.x[0].omega": 0.6231, "disturbance.y[0].omega": 0.2718, "disturbance.psi[0].omega": 0.4142}
W = 0.02 * (1.0 - 0.01)
S0 = 2.0  # the settling time away from the resonance, s


def resonant_settling(scns: list[dict]) -> list[dict]:
    """A stand-in engine (a ``run_many``): settling S0 (1 + prod_k 1 / (1 + ((w_k - c_k) / W)^2)), so twice S0 at
    the centre and within 1 % of S0 beyond about 10 W from it in any one axis, like a resonance peak."""
    rows = []
    for scn in scns:
        peak = 1.0
        for key, c in CENTRE.items():
            axis = key.split(".")[1].split("[")[0]
            peak *= 1.0 / (1.0 + ((scn["disturbance"][axis][0]["omega"] - c) / W) ** 2)
        row = {f"{v['name']}.settling_time_s": S0 * (1.0 + peak) for v in scn["vehicles"] if v["role"] == "follower"}
        row.update({f"bound_{k}_s": 95.7 for k in ("T0", "T1", "T2")}, bound_T_s=191.4, diverged=False, error=False)
        rows.append(row)
    return rows


def resonance_problem() -> fz.Problem:
    base = sweep_mod.Base.load("paper_case1")
    bounds = tuple(fz.Bound(k, 0.01, 1.0, assumption="constructed") for k in CENTRE)
    return fz.Problem(base, bounds, fz.Objective.of("settling_time_s"))


@pytest.mark.slow
def test_search_finds_a_narrow_worst_case_that_random_sampling_misses(tmp_path):
    # 5 seeds of each method, 320 evaluations per search (20 generations of 16), on the stand-in engine
    # (serial: no simulation).
    # A random draw lands within 0.2 W of all three centres with probability (0.4 * 0.02)^3 = 5e-7, so random
    # sampling cannot be expected to find the peak in 320 draws; CMA-ES follows the peak's tails, which rank
    # every candidate, to it.
    result = fz.run_problem(
        resonance_problem(), tmp_path / "f", budget=320, seeds=5, backend="serial", run_many=resonant_settling,
        replay=False,
    )  # fmt: skip
    cma_worst = result.summary["by_method"]["cma"]["per_seed"]
    random_worst = result.summary["by_method"]["random"]["per_seed"]
    assert sum(v >= 1.9 * S0 for v in cma_worst) >= 4, cma_worst
    assert not any(v >= 1.9 * S0 for v in random_worst), random_worst
    worst = result.summary["worst"]
    for key, c in CENTRE.items():
        assert abs(worst["values"][key] - c) < 0.2 * W, (key, worst["values"][key], c)
    assert re.match(r"worst settling (3\.99\d|4) s at disturbance\.x\[0\]\.omega=0\.62\d+, ", result.verdict)
    assert result.verdict.endswith("; bound T = 191.4 s holds (T0 = 95.7 s, T1 = 95.7 s, T2 = 95.7 s)")  # no run


def test_the_same_seed_gives_the_same_search_and_another_seed_another(tmp_path):
    run = lambda out, seed: fz.run_problem(  # noqa: E731
        resonance_problem(), out, budget=32, seeds=1, seed=seed, backend="serial", run_many=resonant_settling,
        replay=False,
    )  # fmt: skip
    a, b, c = run(tmp_path / "a", 3), run(tmp_path / "b", 3), run(tmp_path / "c", 4)
    za = [r["z"] for r in a.rows]
    assert za == [r["z"] for r in b.rows]
    assert za != [r["z"] for r in c.rows]
    assert pq.read_table(tmp_path / "a" / "candidates.parquet").num_rows == 64  # cma and random, 32 each


class Interrupting:
    """The stand-in engine, interrupted (as by Ctrl-C) on its ``after``-th call."""

    def __init__(self, after: int):
        self.after, self.calls = after, 0
        self.__qualname__ = "resonant_settling"  # the same engine as far as the folder's identity goes

    def __call__(self, scns):
        self.calls += 1
        if self.calls == self.after:
            raise KeyboardInterrupt
        return resonant_settling(scns)


def test_an_interrupted_search_resumes_to_the_rows_of_an_uninterrupted_one(tmp_path):
    kw = dict(budget=48, seeds=1, backend="serial", replay=False)
    whole = fz.run_problem(resonance_problem(), tmp_path / "whole", run_many=resonant_settling, **kw)
    with pytest.raises(KeyboardInterrupt):
        fz.run_problem(resonance_problem(), tmp_path / "cut", run_many=Interrupting(after=4), **kw)
    kept = (tmp_path / "cut" / sweep_mod.JOURNAL).read_text().count("\n") - 1  # the header line aside
    assert 0 < kept < 96
    with pytest.raises(fz.FalsifyError, match="--resume goes on"):
        fz.run_problem(resonance_problem(), tmp_path / "cut", run_many=resonant_settling, **kw)
    engine = Interrupting(after=10**9)
    resumed = fz.run_problem(resonance_problem(), tmp_path / "cut", run_many=engine, resume=True, **kw)
    drop = sweep_mod.BATCH_COLUMNS  # how each row was batched and timed differs on a resume
    assert [{k: v for k, v in r.items() if k not in drop} for r in resumed.rows] == [
        {k: v for k, v in r.items() if k not in drop} for r in whole.rows
    ]
    assert engine.calls < 96  # the kept rows were not run again
    assert not (tmp_path / "cut" / sweep_mod.JOURNAL).exists()


# ------------------------------------------------------------ the real thing
def test_paper_case1_folder_and_its_worst_case_replays_to_the_reported_value(tmp_path, capsys):
    out = tmp_path / "f"
    argv = [
        "falsify", "paper_case1", "--set", "scenario.duration=4", "--bound", "vehicles[0].eta0[0]=uniform(-9,-2)",
        "--bound", "disturbance.x[0].omega=loguniform(0.02,2)", "--budget", "8", "--seeds", "1", "--popsize", "8",
        "--backend", "serial", "--out", str(out),
    ]  # fmt: skip
    assert cli.main(argv) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("worst settling ") and "holds (T0 = 95.7 s, T1 = 95.7 s, T2 = 95.7 s)" in lines[0]
    assert lines[0].endswith("]") and "[its run: warnings " in lines[0]  # the paper's start-up peaks, for one
    assert lines[1].startswith("settling_time_s after 8 evaluations per search: cma: worst ")
    for name in (
        "candidates.parquet",
        "falsify.json",
        "worst.toml",
        "figures/convergence.png",
        "figures/worst_case.png",
    ):
        assert (out / name).is_file(), name
    summary = json.loads((out / "falsify.json").read_text())
    rows = pq.read_table(out / "candidates.parquet").to_pylist()
    assert len(rows) == 16 and {r["search"] for r in rows} == {"cma", "random"}
    assert all(r["admissible"] for r in rows)
    # `auvform run worst.toml` gives the reported value bit for bit.
    assert cli.main(["run", str(out / "worst.toml"), "--out", str(tmp_path / "replay")]) == 0
    met = json.loads((tmp_path / "replay" / "metrics.json").read_text())
    worst_settling = max(v["settling_time_s"] for v in met["vehicles"].values() if v["role"] == "follower")
    assert worst_settling == summary["worst"]["value_replayed"]
    assert f"worst settling {worst_settling:.4g} s" in lines[0]


def test_candidates_outside_the_assumptions_are_refused_and_named(tmp_path):
    base = sweep_mod.Base.load("paper_case1")
    # Effectiveness drawn on [-0.5, 1]: a third of the draws remove (or reverse) an actuator (eq. 12's e_j > 0).
    bounds = (fz.Bound("faults.effectiveness[0]", -0.5, 1.0),)
    problem = fz.Problem(base, bounds, fz.Objective.of("settling_time_s"))
    result = fz.run_problem(
        problem, tmp_path / "f", budget=16, seeds=1, method="random", backend="serial", run_many=resonant_settling,
        replay=False,
    )  # fmt: skip
    refused = [r for r in result.rows if not r["admissible"]]
    assert refused and all(r["faults.effectiveness[0]"] <= 0 for r in refused)
    assert all(r["violations"].startswith("effective_actuators: auv1: effectiveness") for r in refused)
    assert all(r["objective"] is None for r in refused)
    assert all(r["faults.effectiveness[0]"] > 0 for r in result.rows if r["admissible"])
    # The thruster plant breaks the ideal-actuation assumption by design: refused unless waived.
    thr = sweep_mod.Base.load("paper_case1_thrusters")
    assert fz.violations(thr.scenario) == ["ideal_actuation: auv1: actuators (default_auv_thrusters)"]
    assert fz.violations(thr.scenario, waived=("ideal_actuation",)) == []


@pytest.mark.parametrize(
    "extra, says",
    [
        ([], "the admissible set is empty"),
        (["--bound", "vehicles[0].eta0[0]=uniform(2,-2)"], "lo < hi"),
        (["--bound", "vehicles[0].eta0[0]=normal(0,1)"], "not normal"),
        (["--bound", "vehicles[0].eta0[9]=uniform(0,1)"], "vehicles[0].eta0[9]"),
        (["--bound", "controller.kind=uniform(0,1)"], "not a number"),
        (["--bound", "scenario.duration=uniform(1,2)", "--objective", "settle"], "not a metric"),
        (["--bound", "scenario.duration=uniform(1,2)", "--budget", "0"], "--budget 0"),
        (["--bound", "scenario.duration=uniform(1,2)", "--budget", "600", "--max-samples", "1000"], "--max-samples"),
        (["--bound", "scenario.duration=uniform(1,2)", "--waive", "nothing"], "no such assumption"),
        (["--bound", "scenario.duration=uniform(1,2)", "--bound", "scenario.duration=uniform(1,3)"], "more than once"),
        (["--bound", "a.b=uniform(1,2)"], "a.b"),
    ],
)
def test_bad_requests_are_one_line_before_anything_runs(tmp_path, capsys, monkeypatch, extra, says):
    monkeypatch.setattr(fz, "_Evaluator", None)  # anything that would run a candidate fails loudly
    status = cli.main(["falsify", "paper_case1", "--out", str(tmp_path / "f"), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == cli.EXIT_BAD_INPUT and len(err) == 1 and says in err[0], err


def test_objectives_read_the_worst_follower_and_censor_what_never_comes():
    obj = fz.Objective.of("settling_time_s")
    row = {"auv1.settling_time_s": 2.0, "auv2.settling_time_s": 3.5, "diverged": False, "bound_T_s": 191.4}
    assert obj.value(row, 30.0) == (3.5, False)
    assert obj.value({**row, "auv2.settling_time_s": None}, 30.0) == (30.0, True)  # never settled: the duration
    assert obj.value({**row, "diverged": True}, 30.0) == (30.0, True)
    margin = fz.Objective.of("settling_time_s", margin="T0")
    assert margin.value({**row, "bound_T0_s": 95.7}, 30.0)[0] == pytest.approx(3.5 - 95.7)
    clear = fz.Objective.of("min_hull_clearance_m")
    assert clear.goal == "min" and clear.value({"min_hull_clearance_m": 0.4}, 30.0) == (0.4, False)
    assert obj.loss(None) > obj.loss(-math.inf) > obj.loss(1.0) > obj.loss(5.0)  # refused worst for the search


@pytest.mark.slow
def test_a_terminated_falsification_keeps_its_runs_and_resumes_to_the_same_rows(tmp_path):
    # Real runs (1 s of paper case 1) on two worker processes; SIGTERM (the CLI turns it into Ctrl-C's path)
    # once the first generation is on disk.
    opts = [
        "paper_case1", "--set", "scenario.duration=1", "--bound", "vehicles[0].eta0[0]=uniform(-9,-2)",
        "--bound", "vehicles[1].eta0[1]=uniform(-6,0)", "--budget", "32", "--seeds", "1", "--workers", "2",
    ]  # fmt: skip
    whole = tmp_path / "whole"
    assert cli.main(["falsify", *opts, "--backend", "serial", "--out", str(whole)]) == 0
    out = tmp_path / "cut"
    cmd = [sys.executable, "-m", "auvform_mj", "falsify", *opts, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)
    journal = out / sweep_mod.JOURNAL
    deadline = time.monotonic() + HANG_S
    while not journal.is_file() or journal.read_text().count("\n") < 1 + 16:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"no generation within {HANG_S} s"
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == 130 and "Traceback" not in err, err
    line = err.strip().splitlines()[-1]
    assert "falsification interrupted; the runs done are kept; resume with: auvform falsify" in line, line
    resume = shlex.split(line.split("resume with: ", 1)[1])[1:]
    assert cli.main([a for a in resume if a != "--resume"]) == cli.EXIT_BAD_INPUT  # not overwritten
    done = subprocess.run([sys.executable, "-m", "auvform_mj", *resume], capture_output=True, text=True, timeout=HANG_S)
    assert done.returncode == 0, done.stderr
    drop = [*sweep_mod.BATCH_COLUMNS]
    cut = pq.read_table(out / "candidates.parquet").drop(drop).to_pylist()
    assert cut == pq.read_table(whole / "candidates.parquet").drop(drop).to_pylist()
    assert (
        json.loads((out / "falsify.json").read_text())["verdict"]
        == json.loads((whole / "falsify.json").read_text())["verdict"]
    )


@pytest.mark.slow
def test_a_study_runs_its_falsifications_with_the_shared_bounds(tmp_path, capsys):
    from auvform_mj.sweeps import study

    spec = tmp_path / "audit.toml"
    spec.write_text(
        '[study]\nname = "audit"\n\n[bounds]\n'
        '"vehicles[0].eta0[0]" = { range = [-9.0, -2.0], assumption = "initial conditions: any" }\n\n'
        '[[falsify]]\nname = "ideal"\nscenario = "paper_case1"\nset = { "scenario.duration" = 2.0 }\n'
        "budget = 4\nseeds = 1\npopsize = 4\n\n"
        '[[falsify]]\nname = "bad"\nscenario = "paper_case1"\nbudget = 0\n'
    )
    with pytest.raises(fz.FalsifyError, match="--budget 0"):  # every entry is checked before anything runs
        study.run(str(spec), tmp_path / "out", workers=1)
    assert not (tmp_path / "out").exists()
    spec.write_text(spec.read_text().replace("budget = 0", "budget = 4\nseeds = 1\npopsize = 4"))
    out, status = study.run(str(spec), tmp_path / "out", workers=1, only=["ideal"])
    assert status == 0
    summary = json.loads((out / "ideal" / "falsify.json").read_text())
    assert [b["key"] for b in summary["problem"]["bounds"]] == ["vehicles[0].eta0[0]"]
    assert summary["evaluations"] == 8 and not (out / "bad").exists()
    assert capsys.readouterr().out.startswith("ideal: worst settling")
    # A resumed study finishes what it began and starts what it never did.
    _, status = study.run(str(spec), tmp_path / "out", workers=1, resume=True)
    assert status == 0 and json.loads((out / "bad" / "falsify.json").read_text())["evaluations"] == 8


def test_the_verdict_says_what_the_worst_cases_own_run_says_of_itself():
    assert fz.plausibility({"hull_contacts": 2, "warnings": "hull_contact,peak_acceleration"}) == (
        " [its run: 2 hull contact(s); warnings hull_contact,peak_acceleration]"
    )
    assert fz.plausibility({"hull_contacts": 0, "warnings": ""}) == ""


def touching_when_far(scns: list[dict]) -> list[dict]:
    """The stand-in engine, whose runs touch hulls (and settle late) when auv1 starts beyond x = -5 m."""
    rows = resonant_settling(scns)
    for row, scn in zip(rows, scns):
        far = scn["vehicles"][0]["eta0"][0] > -5.0
        row["hull_contacts"] = 1 if far else 0
        row["auv1.settling_time_s"] += 10.0 if far else 0.0
    return rows


def test_a_run_that_breaks_a_required_assumption_is_outside_the_set(tmp_path):
    base = sweep_mod.Base.load("paper_case1")
    bounds = (fz.Bound("vehicles[0].eta0[0]", -9.0, -1.0),)
    kw = dict(budget=16, seeds=1, method="random", backend="serial", run_many=touching_when_far, replay=False)
    free = fz.Problem(base, bounds, fz.Objective.of("settling_time_s"), require=("no_contact",))
    result = fz.run_problem(free, tmp_path / "free", **kw)
    touching = [r for r in result.rows if r["vehicles[0].eta0[0]"] > -5.0]
    assert touching and all(
        not r["admissible"] and r["violations"] == "no_contact: 1 hull contact(s)" for r in touching
    )
    assert all(r["objective"] is None for r in touching)
    assert result.summary["worst"]["values"]["vehicles[0].eta0[0]"] <= -5.0  # the worst among runs apart
    anyway = fz.run_problem(fz.Problem(base, bounds, fz.Objective.of("settling_time_s")), tmp_path / "any", **kw)
    assert anyway.summary["worst"]["values"]["vehicles[0].eta0[0]"] > -5.0  # without it, a touching run is worst
    with pytest.raises(fz.FalsifyError, match="no such assumption on a run"):
        fz.Problem(base, bounds, fz.Objective.of("settling_time_s"), require=("no_collision",))
