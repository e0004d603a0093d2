"""Sweep requests judged by what they mean: a resume by the sweep's content (model files
included) and not the path it was spelled by, varied keys that no sample reads, a study's
``--only`` names, and a large sweep checked without resolving every sample.

Nothing here simulates: the sweeps use a stand-in engine on the serial backend.
"""

import json
import os
import re
import shutil
import subprocess
import sys

import pytest
from conftest import HANG_S, SCENARIOS, short

from auvform_mj import cli
from auvform_mj.config import scenario
from auvform_mj.config.resources import models_dir
from auvform_mj.sweeps import samples as samples_mod
from auvform_mj.sweeps import study, sweep
from auvform_mj.sweeps.sweep import SweepSpecError

VARY = ["vehicles[0].eta0[0]=uniform(-5,-3)"]


#: Set while a test wants the stand-in engine to Ctrl-C the sweep on its third sample.
STOP: list = []


def _row(scn):
    """A stand-in engine (one engine, so that an interrupted sweep and its resume are the same sweep)."""
    if STOP and scn["scenario"]["name"].endswith("2"):
        raise KeyboardInterrupt
    return {"diverged": False, "diverged_t": None, "diverged_vehicle": None, "error": False, "message": None}


def _sweep(base, out, vary=VARY, **kw):
    return sweep.sweep(
        base, vary, [], 4, 1, out, execution=sweep.Execution("serial", run_one=_row, engine="single"), **kw
    )


@pytest.fixture
def own_model(tmp_path):
    """Paper case 1 (1 s) flying a copy of the default AUV from files of its own: ``(scenario file, its MJCF)``."""
    folder = tmp_path / "case"
    folder.mkdir()
    for name in ("default_auv.toml", "default_auv.xml"):
        shutil.copy(models_dir() / name, folder / name)
    scn = short("paper_case1", 1.0)
    for v in scn["vehicles"]:
        v["model"] = str(folder / "default_auv.toml")
    path = folder / "case.toml"
    path.write_text(scenario.dumps(scn))
    return path, folder / "default_auv.xml"


def _interrupted(path, out):
    """An unfinished sweep of ``path`` in ``out``: rows 0 and 1 kept, 2 and 3 to do."""
    STOP.append(True)
    try:
        with pytest.raises(sweep.SweepInterrupted):
            _sweep(sweep.Base.load(path), out)
    finally:
        STOP.clear()


def test_resume_after_a_model_file_changed_is_refused_naming_it(own_model, tmp_path):
    path, xml = own_model
    out = tmp_path / "out"
    _interrupted(path, out)
    xml.write_text(xml.read_text().replace('mass="185"', 'mass="250"'))
    with pytest.raises(SweepSpecError, match=rf"^--resume: .*different sweep: the model file {xml} has changed"):
        _sweep(sweep.Base.load(path), out, resume=True)
    # The same refusal once the sweep is complete: --resume never mixes two physics in one folder.
    done = tmp_path / "done"
    _sweep(sweep.Base.load(path), done)
    xml.write_text(xml.read_text().replace('mass="250"', 'mass="300"'))
    with pytest.raises(SweepSpecError, match=r"the model file .*default_auv\.xml has changed"):
        _sweep(sweep.Base.load(path), done, resume=True)


def test_the_same_sweep_spelled_otherwise_resumes(own_model, tmp_path, monkeypatch):
    path, _ = own_model
    out = tmp_path / "out"
    _interrupted(path, out)
    # Another spelling of the file, and of the option: the same content, so the same sweep.
    monkeypatch.chdir(path.parent)
    other = os.path.join(".", "..", path.parent.name, path.name)
    _, summary = _sweep(sweep.Base.load(other), out, vary=["vehicles[0].eta0[0] = uniform(-5, -3)"], resume=True)
    assert summary["complete"] and summary["throughput"]["runs"] == 2  # only the two missing samples ran
    # A shipped scenario by name and by path, with and without detours.
    shipped = tmp_path / "shipped"
    spellings = ["paper_case1", str(SCENARIOS / "paper_case1.toml"), f"{SCENARIOS}/../scenarios/paper_case1.toml"]
    _interrupted(spellings[0], shipped)
    for spec in spellings[1:]:
        _, summary = _sweep(sweep.Base.load(spec), shipped, resume=True)
        assert summary["complete"]


def test_resume_with_other_options_says_so(own_model, tmp_path):
    path, _ = own_model
    out = tmp_path / "out"
    _interrupted(path, out)
    with pytest.raises(SweepSpecError, match="different sweep: other --vary/--grid/--samples/--seed options"):
        _sweep(sweep.Base.load(path), out, vary=["vehicles[0].eta0[0]=uniform(-5,-2)"], resume=True)


# ------------------------------------------------------------ unread keys
@pytest.mark.parametrize(
    ("option", "words"),
    [
        (["--grid", "controller.pd.kp=1,2"], "controller.pd.kp is read only by controller.kind = 'pd'"),
        (["--vary", "controller.smc.k=uniform(1,2)"], "controller.smc.k is read only by controller.kind = 'smc'"),
        (["--grid", "observer.accel_free.k1=1,2"], "read only by observer.kind = 'accel_free'"),
        (
            ["--grid", "controller.lambda4=1,2", "--grid", "controller.kind=pd,smc"],
            "controller.lambda4 is read only by controller.kind = 'nfftsm', but every sample runs "
            "controller.kind = 'pd' or 'smc'",
        ),
        (["--grid", "observer.gamma1=1,2", "--grid", "observer.kind=none"], "read only by observer.kind = 'paper'"),
        (["--grid", "actuation.limit_scale=0.5,1"], "changes only thrusters and fins, and every sample flies"),
    ],
)
def test_a_key_no_sample_reads_is_refused_before_anything_runs(tmp_path, capsys, no_simulation, option, words):
    out = tmp_path / "out"
    assert cli.main(["sweep", "paper_case1", "--samples", "2", *option, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and words in err, err
    assert no_simulation == [] and not out.exists()


def test_a_key_some_sample_reads_is_accepted(tmp_path):
    grid = ["controller.pd.kp=10,20", "controller.kind=nfftsm,pd"]
    base = sweep.Base.load("paper_case1")
    plan = sweep._prepare(base, [], grid, None, 0, tmp_path, "e", sweep.MAX_SAMPLES, None).plan
    assert [s.scenario["controller"]["kind"] for s in plan] == ["nfftsm", "pd", "nfftsm", "pd"]
    # A choice of the law reads its keys too, and keys that every law reads are never refused.
    vary = ["controller.pd.kp=uniform(10,20)", "controller.kind=choice(pd,smc)", "formation.b=uniform(2,3)"]
    assert len(sweep._prepare(base, vary, [], 3, 0, tmp_path, "e", sweep.MAX_SAMPLES, None).plan) == 3
    # [actuation] is read once some sample flies a vehicle with thrusters.
    grid = ["actuation.limit_scale=0.5,1", "vehicles[0].model=default_auv,default_auv_thrusters"]
    assert len(sweep._prepare(base, [], grid, None, 0, tmp_path, "e", sweep.MAX_SAMPLES, None).plan) == 4


# ------------------------------------------------------------------ study
def test_study_only_names_a_sweep_of_the_study(capsys, no_simulation):
    assert cli.main(["study", "fixed_time", "--only", "initial_eror"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--only initial_eror: no such sweep" in err
    assert "did you mean 'initial_error'?" in err and "initial_error_thrust_limited" in err
    with pytest.raises(study.StudyError, match="no such sweep"):
        study.run("fixed_time", only=["nosuchsweep"])
    assert no_simulation == []


def test_study_help_lists_every_shipped_study():
    shipped = sorted(p.stem for p in (SCENARIOS / "studies").glob("*.toml"))
    assert "communication" in shipped
    done = subprocess.run(
        [sys.executable, "-m", "auvform_mj.cli", "study", "--help"], capture_output=True, text=True, timeout=HANG_S
    )
    assert done.returncode == 0
    assert f"({', '.join(shipped)})" in " ".join(done.stdout.split())
    # --help draws no figures: matplotlib is not imported to list the studies.
    probe = "import sys, auvform_mj.cli as c; c.build_parser(); print('matplotlib' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=HANG_S)
    assert done.stdout.strip() == "False", done.stderr


# ------------------------------------------------------- checking samples
@pytest.fixture
def resolves(monkeypatch):
    """How many samples the check resolves."""
    calls = []
    real = samples_mod.resolve

    def counting(raw, base_dir):
        calls.append(raw["scenario"]["name"])
        return real(raw, base_dir)

    monkeypatch.setattr(samples_mod, "resolve", counting)
    return calls


def test_a_large_sweep_is_checked_without_resolving_every_sample(resolves):
    base = sweep.Base.load("paper_case1")
    n = 5000
    vary = [sweep.parse_vary(t, base) for t in ("controller.lambda4=uniform(1,3)", "formation.b=uniform(2,3)")]
    shown = []
    sweep.plan_samples(base, vary, [], n, 0).check(progress=lambda *a: shown.append(a))
    # One sample per distinct choice/grid set (one here), each key's two extremes, and the spread ones.
    assert len(resolves) <= 1 + 2 * 2 + samples_mod.CHECK_SPREAD + 1
    # Progress as it goes (a terminal shows it: sweep.check_progress), each phase to its end.
    assert shown[-1] == ("resolve", len(resolves) - 1, len(resolves) - 1)
    assert ("values", n, n) in shown and len(shown) > 2
    # A sweep of grid values alone resolves each distinct set once, however many draws repeat it.
    resolves.clear()
    grid = [sweep.parse_grid("controller.kind=nfftsm,pd", base)]
    sweep.plan_samples(base, [], grid, 3000, 0).check()
    assert len(resolves) == 2


def test_the_check_still_finds_a_rare_invalid_draw(resolves):
    """``normal(3.3, 1)`` goes below 0 about once in 2000 draws: an extreme the check resolves."""
    base = sweep.Base.load("paper_case1")
    vary = [sweep.parse_vary("sensors.pose_noise[0]=normal(3.3,1)", base)]
    plan = sweep.plan_samples(base, vary, [], 5000, 0)
    low = min(range(len(plan)), key=lambda j: plan.values_of(j)["sensors.pose_noise[0]"])
    assert plan.values_of(low)["sensors.pose_noise[0]"] < 0  # the sweep does hold an invalid sample
    with pytest.raises(SweepSpecError, match=r"sample paper_case1_s\d{5} \(sensors\.pose_noise\[0\] = -"):
        plan.check()


# ------------------------------------------------------------------ report
def _report_folder(folder, kind):
    """Six synthetic rows of two followers against ``sensors.noise``, varied by ``kind`` (grid or uniform)."""
    from auvform_mj.sweeps import rows as rows_mod

    rows = []
    for j in range(6):
        noise = 1.0 + 0.5 * j if kind == "grid" else [1.3, 2.9, 1.1, 3.4, 2.2, 1.8][j]
        r = {"index": j, "name": f"s{j}", "seed": j, "sensors.noise": noise, "bound_T_s": 191.4, "diverged": False}
        for v, scale in (("auv1", 1.0), ("auv2", 1.01)):
            r.update({f"{v}.{c}": scale * (1.0 + j) for c in rows_mod.FOLLOWER_COLUMNS})
            r.update({f"{v}.observer_rms_{a}": scale * 1.7e-4 * (1 + 0.01 * j) for a in ("x", "y", "psi")})
        rows.append({**r, "error": False, "message": None})
    sweep.write_parquet(folder / sweep.PARQUET, rows)
    varied = {"sensors.noise": {"kind": "grid", "values": [r["sensors.noise"] for r in rows]}}
    if kind == "uniform":
        varied = {"sensors.noise": {"kind": "uniform", "args": [1.0, 3.5]}}
    summary = {"scenario": "x", "duration_s": 20.0, "vehicles": ["auv1", "auv2", "auv3"], "spec": {"varied": varied}}
    (folder / sweep.SUMMARY).write_text(json.dumps(summary))
    return folder


@pytest.fixture
def figures(monkeypatch):
    """The figures the report draws, by file stem, open (not written)."""
    from auvform_mj.sweeps import report

    drawn = {}

    def keep(fig, path):
        drawn[path.stem] = fig
        return path

    monkeypatch.setattr(report, "_save", keep)
    return drawn


@pytest.mark.parametrize("kind", ["grid", "uniform"])
def test_report_lines_only_along_a_grid_colours_per_vehicle_tidy_ticks(tmp_path, figures, kind):
    from matplotlib.colors import to_hex
    from matplotlib.ticker import ScalarFormatter

    from auvform_mj.outputs.style import VEHICLE_COLOURS
    from auvform_mj.sweeps import report

    report.report(_report_folder(tmp_path, kind))
    fig = figures["observer_rms_vs_sensors_noise"]
    ax = fig.axes[0]
    joined = [ln for ln in ax.get_lines() if len(ln.get_xdata()) > 1]
    if kind == "grid":  # each follower a function of the grid value: joined, in its own dash
        assert sorted(ln.get_linestyle() for ln in joined) == ["-", "--"]
        colours = [to_hex(ln.get_color()) for ln in joined]
    else:  # random draws are points, never a line through them
        assert joined == []
        colours = [to_hex(c.get_facecolor()[0]) for c in ax.collections]
    # auv1 and auv2 in their run-figure colours (blue and orange), not one colour for both.
    assert sorted(colours) == sorted(VEHICLE_COLOURS[:2])
    # Ticks: a few digits and a shared power of ten, not 0.000171700.
    fig.canvas.draw()
    fmt = ax.yaxis.get_major_formatter()
    assert isinstance(fmt, ScalarFormatter) and fmt.get_useMathText()
    assert re.search(r"10\^\{[-\u2212]4\}", ax.yaxis.get_offset_text().get_text())  # x10^-4 above the axis
    # One x label under the row of panels, not one per panel running into the next.
    assert "sensors.noise" in fig.get_supxlabel() and all(a.get_xlabel() == "" for a in fig.axes)
    thrust = figures["thrust_vs_init_error_planar_m"]
    assert thrust.get_supxlabel() and all(a.get_xlabel() == "" for a in thrust.axes)


def test_the_check_shows_progress_on_a_terminal_only():
    import io

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    assert sweep.check_progress("s", io.StringIO()) is None
    screen = Terminal()
    show = sweep.check_progress("s", screen)
    show("values", 5000, 100000)
    show("resolve", 261, 261)
    assert screen.getvalue() == (
        "\rs: checking samples: drawing their values 5000/100000   \rs: checking samples: resolving 261/261   \n"
    )


@pytest.mark.parametrize("backend", ["serial", pytest.param("process", marks=pytest.mark.slow)])
def test_a_sample_the_check_missed_becomes_an_error_row(tmp_path, monkeypatch, backend):
    """Should a sample that the check did not resolve turn out invalid when the sweep makes it, it is
    an error row naming its value (exit 5) and the other samples run; it is not a crash mid-sweep."""
    monkeypatch.setattr(samples_mod.SamplePlan, "check", lambda self, note=None, progress=None: None)
    base = sweep.Base.load("paper_case1")
    out, summary = sweep.sweep(
        base,
        ["controller.lambda4=normal(0.5,1)"],
        [],
        6,
        1,
        tmp_path,
        execution=sweep.Execution(backend, run_one=_row, engine="single"),
    )
    rows = sweep.read_rows(out)
    bad = [r for r in rows if r["error"]]
    assert bad and len(bad) < len(rows)  # this seed draws both
    assert all(r["controller.lambda4"] <= 0 and "controller.lambda4 = -" in r["message"] for r in bad)
    assert all(r["batch_size"] == 0 and r["batch_wall_s"] is None for r in bad)
    assert summary["counts"]["errors"] == len(bad) and sweep.exit_status(summary) == sweep.EXIT_NO_RESULT
    files = sorted(p.stem for p in (out / sweep.SAMPLES).iterdir())
    assert files == [r["name"] for r in rows if not r["error"]]  # no file for a sample that does not resolve
