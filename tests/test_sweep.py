"""Sweeps: sample making, every backend giving the same rows, reruns, failures kept, the report.

The sweeps run paper case 1 shortened to 2 s (one base file written to a
temporary folder); one grid value of ``controller.lambda6`` is so large that
the thrust command blows up within milliseconds, so every sweep holds
diverged rows that must be kept and must agree across backends too.
"""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import short

from auvform_mj import cli
from auvform_mj.config import scenario
from auvform_mj.outputs import runfolder
from auvform_mj.sweeps import report, sweep
from auvform_mj.sweeps.sweep import SweepSpecError

VARY = ["vehicles[0].eta0[0]=uniform(-5.5,-2.5)", "uncertainty.nominal_scale=uniform(0.7,1.0)"]
GRID = ["controller.lambda6=1.5,2.5,1e6"]  # 1e6: diverges at t = 2 ms
N_PER_POINT = 2


def _args(base_file, out, *extra):
    args = ["sweep", str(base_file), "--samples", str(N_PER_POINT), "--seed", "5", "--out", str(out)]
    for v in VARY:
        args += ["--vary", v]
    for g in GRID:
        args += ["--grid", g]
    return args + list(extra)


def _without_batch(rows):
    return [{k: v for k, v in r.items() if k not in sweep.BATCH_COLUMNS} for r in rows]


def assert_same_rows(a, b):
    """Rows equal column by column; floats to 1e-9 relative, the batched engine's
    agreement with single runs (tests/test_batch.py), everything else exactly."""
    a, b = _without_batch(a), _without_batch(b)
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            if isinstance(ra[k], float) and isinstance(rb[k], float):
                assert ra[k] == pytest.approx(rb[k], rel=1e-9, abs=1e-12), k
            else:
                assert ra[k] == rb[k], k


@pytest.fixture(scope="module")
def base_file(tmp_path_factory):
    scn = short("paper_case1", 2.0)
    path = tmp_path_factory.mktemp("base") / "paper_case1_short.toml"
    path.write_text(scenario.dumps(scn))
    return path


@pytest.fixture(scope="module")
def serial_dir(base_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    # The reference: one single-run loop per sample; every other sweep below uses
    # the default batched engine and must give the same rows.
    # Exit 1: the lambda6 = 1e6 samples diverge (tests/test_sweep_signals.py holds the other statuses).
    assert cli.main(_args(base_file, out, "--backend", "serial", "--engine", "single")) == 1
    return out


def test_serial_sweep_rows_and_summary(serial_dir):
    rows = sweep.read_rows(serial_dir)
    assert [r["index"] for r in rows] == list(range(3 * N_PER_POINT))
    assert [r["name"] for r in rows] == [f"paper_case1_s{j:05d}" for j in range(6)]
    assert len({r["seed"] for r in rows}) == 6
    # The grid varies slowest: lambda6 = 1.5, 1.5, 2.5, 2.5, 1e6, 1e6.
    assert [r["controller.lambda6"] for r in rows] == [1.5, 1.5, 2.5, 2.5, 1e6, 1e6]
    for r in rows:
        assert -5.5 <= r["vehicles[0].eta0[0]"] < -2.5 and 0.7 <= r["uncertainty.nominal_scale"] < 1.0
    ok, bad = rows[:4], rows[4:]
    for r in ok:
        assert not r["diverged"] and not r["error"] and r["message"] is None
        assert 0 < r["auv1.settling_time_s"] < 2.0 and r["auv1.max_abs_x1_after_settling"] < 0.01
        # auv1 starts eta0[0] - (-4) m off its desired x, auv2 on its desired position.
        assert r["auv1.init_error_planar_m"] == pytest.approx(abs(r["vehicles[0].eta0[0]"] + 4.0), abs=1e-12)
        assert r["auv2.init_error_planar_m"] == pytest.approx(0.0, abs=1e-12)
        assert r["auv1.tau_cmd_peak_surge"] >= r["auv1.tau_cmd_rms_surge"] > 0
        assert r["auv1.observer_rms_x"] is None  # the run is shorter than the 10 s window
    for r in bad:  # failures are rows, never dropped
        assert r["diverged"] and not r["error"]
        assert r["diverged_t"] < 0.01 and r["diverged_vehicle"] in ("auv1", "auv2")
        assert "diverged at t" in r["message"] and r["auv1.settling_time_s"] is None
    summ = json.loads((serial_dir / sweep.SUMMARY).read_text())
    assert summ["counts"] == {
        "samples": 6,
        "completed": 4,
        "diverged": 2,
        "errors": 0,
        "completed_not_settled": 0,
        "pending": 0,
    }
    assert summ["complete"] and not (serial_dir / sweep.JOURNAL).exists()  # merged into the parquet, then removed
    assert [f["name"] for f in summ["failures"]] == ["paper_case1_s00004", "paper_case1_s00005"]
    settled = [r["auv1.settling_time_s"] for r in ok]
    assert summ["settling_time_s"]["auv1.settling_time_s"]["min"] == min(settled)
    assert summ["settling_time_s"]["auv1.settling_time_s"]["max"] == max(settled)
    assert summ["throughput"]["backend"] == "serial" and summ["throughput"]["runs_per_min"] > 0
    assert sorted(p.name for p in (serial_dir / "samples").iterdir()) == [f"{r['name']}.toml" for r in rows]


@pytest.mark.slow
def test_process_pool_gives_the_same_rows(serial_dir, base_file, tmp_path):
    assert cli.main(_args(base_file, tmp_path, "--backend", "process", "--workers", "2")) == 1
    assert_same_rows(sweep.read_rows(tmp_path), sweep.read_rows(serial_dir))
    assert json.loads((tmp_path / sweep.SUMMARY).read_text())["throughput"]["workers"] == 2


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_rows(serial_dir, base_file, tmp_path):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        assert cli.main(_args(base_file, tmp_path, "--cluster", cluster.scheduler_address)) == 1
    assert_same_rows(sweep.read_rows(tmp_path), sweep.read_rows(serial_dir))
    tp = json.loads((tmp_path / sweep.SUMMARY).read_text())["throughput"]
    assert tp["backend"] == "dask" and tp["workers"] == 2


def run_many_reference(scenarios):
    """A stand-in batched engine: the single-run engine over the list."""
    return [sweep.run_scenario(s) for s in scenarios]


def batches(rows):
    """``{batch_id: [rows]}``, after checking that each batch says the same of itself in every row."""
    out = {}
    for r in rows:
        out.setdefault(r["batch_id"], []).append(r)
    for first, members in out.items():
        assert first == min(r["index"] for r in members)  # a batch is named by its first sample
        assert {(r["batch_size"], r["batch_wall_s"]) for r in members} == {(len(members), members[0]["batch_wall_s"])}
    return out


def test_batched_serial_sweep_gives_the_same_rows(serial_dir, base_file, tmp_path):
    assert cli.main(_args(base_file, tmp_path, "--backend", "serial")) == 1
    rows = sweep.read_rows(tmp_path)
    assert_same_rows(rows, sweep.read_rows(serial_dir))
    # The time is the batch's, named so: one loop ran every sample (one chunk, one batch key), and the
    # batches' times add up to no more than the sweep's, which ran them one after another.
    summary = json.loads((tmp_path / sweep.SUMMARY).read_text())
    assert "wall_s" not in rows[0] and summary["schema_version"] == sweep.SCHEMA_VERSION == 2
    loops = batches(rows)
    assert [len(m) for m in loops.values()] == [len(rows)]
    assert 0 < sum(m[0]["batch_wall_s"] for m in loops.values()) <= summary["throughput"]["wall_s"]
    # --engine single: each sample its own batch of one.
    single = sweep.read_rows(serial_dir)
    assert [(r["batch_id"], r["batch_size"]) for r in single] == [(r["index"], 1) for r in single]
    assert all(r["batch_wall_s"] > 0 for r in single)


def test_run_many_hook_gives_the_same_rows(serial_dir, base_file):
    base = scenario.load(base_file).to_dict()
    samples = sweep.make_samples(
        base, [sweep.parse_vary(v, base) for v in VARY], [sweep.parse_grid(g, base) for g in GRID], N_PER_POINT, 5
    )
    run = sweep.run_sweep(samples, backend="serial", run_many=run_many_reference, chunk_size=4)
    assert _without_batch(run.rows) == _without_batch(sweep.read_rows(serial_dir))
    # A run_many that does not time its own loops: each call is one batch.
    assert {first: len(m) for first, m in batches(run.rows).items()} == {0: 4, 4: 2}


def test_saved_sample_reruns_to_its_row(serial_dir, tmp_path):
    rows = sweep.read_rows(serial_dir)
    row = rows[1]
    sample = serial_dir / "samples" / f"{row['name']}.toml"
    assert cli.main(["run", str(sample), "--out", str(tmp_path / "rerun")]) == 0
    met = runfolder.read_metrics(tmp_path / "rerun")
    for v in ("auv1", "auv2"):
        assert met["vehicles"][v]["settling_time_s"] == row[f"{v}.settling_time_s"]
        assert met["vehicles"][v]["max_abs_x1_after_settling"] == row[f"{v}.max_abs_x1_after_settling"]
    arrays = runfolder.read_timeseries(tmp_path / "rerun")
    again = sweep.result_row(arrays, scenario.load(sample), met["bounds_s"], met.get("diverged"))
    assert again == {k: row[k] for k in again}
    # The sample file is the whole resolved scenario: its seed and varied values are in it.
    scn = scenario.load(sample).to_dict()
    assert scn["scenario"]["seed"] == row["seed"] and scn["scenario"]["name"] == row["name"]
    assert scn["vehicles"][0]["eta0"][0] == row["vehicles[0].eta0[0]"]


@pytest.mark.slow
def test_report_writes_pngs(serial_dir):
    paths, notes = report.report(serial_dir)
    names = sorted(p.name for p in paths)
    assert names == ["settling_vs_init_error_planar_m.png", "thrust_vs_init_error_planar_m.png"]
    for p in paths:
        assert p.parent == serial_dir / "figures"
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert any("observer" in n and "10 s" in n for n in notes)  # 2 s runs have no observer window
    # The bound in the rows (Setup.bounds of the run) equals the one the report computes from the sample file.
    rows = sweep.read_rows(serial_dir)
    assert len({r["bound_T_s"] for r in rows}) >= 2  # lambda6 enters T1, so T differs between samples
    for r in rows:
        assert report.bound_of_sample(serial_dir, r["name"]) == r["bound_T_s"]
    rc = cli.main(["report", str(serial_dir), "--x", "uncertainty.nominal_scale"])
    assert rc == 0 and (serial_dir / "figures" / "settling_vs_uncertainty_nominal_scale.png").stat().st_size > 5000


@pytest.mark.slow
def test_report_observer_figure_and_group(tmp_path):
    """Observer RMS against a numeric varied key, grouped by a choice key (synthetic rows: no simulation)."""
    rows = []
    for j in range(6):
        kind = ("paper", "accel_free")[j % 2]
        sigma = 10.0 ** (-4 + j // 2)
        r = {"index": j, "name": f"s{j}", "seed": j, "observer.kind": kind, "sensors.noise": sigma}
        r.update({f"auv1.{c}": 1.0 + j for c in sweep.FOLLOWER_COLUMNS})
        r.update({f"auv1.observer_rms_{a}": sigma * (100 if kind == "paper" else 1) for a in "x y psi".split()})
        r.update(
            bound_T_s=191.4,
            diverged=j == 5,
            diverged_t=0.3 if j == 5 else None,
            diverged_vehicle=None,
            error=False,
            message="diverged" if j == 5 else None,
            batch_wall_s=1.0,
            batch_size=1,
            batch_id=j,
        )
        if j == 5:
            r["auv1.settling_time_s"] = None
        rows.append(r)
    sweep.write_parquet(tmp_path / sweep.PARQUET, rows)
    varied = {
        "observer.kind": {"kind": "choice", "args": ["paper", "accel_free"]},
        "sensors.noise": {"kind": "grid", "values": [1e-4, 1e-3, 1e-2]},
    }
    (tmp_path / sweep.SUMMARY).write_text(json.dumps({"scenario": "x", "duration_s": 60.0, "spec": {"varied": varied}}))
    assert report.default_group(json.loads((tmp_path / sweep.SUMMARY).read_text()), rows) == "observer.kind"
    paths, notes = report.report(tmp_path)
    assert (tmp_path / "figures" / "observer_rms_vs_sensors_noise.png") in paths and not notes
    assert all(p.stat().st_size > 5000 for p in paths)


# ----------------------------------------------------------- parsing, samples
@pytest.fixture(scope="module")
def base():
    return short("paper_case1", 2.0)


@pytest.mark.parametrize(
    "text, names",
    [
        ("controller.lambda4=uniform(1)", ["uniform(1)", "2 arguments"]),
        ("controller.lambda4=gauss(0,1)", ["gauss", "unknown distribution"]),
        ("controller.lambda4=loguniform(-1,2)", ["loguniform", "lo = -1"]),
        ("controller.lambda4=uniform(3,1)", ["lo < hi"]),
        ("controller.lambda4=normal(0,-1)", ["sigma > 0"]),
        ("controller.lambda4=choice(1,a)", ["mixes"]),
        ("controller.lamda4=uniform(1,2)", ["controller.lamda4", "unknown key", "lambda4"]),
        ("vehicles[9].eta0[0]=uniform(1,2)", ["vehicles[9].eta0[0]", "unknown key", "3 entries"]),
        ("vehicles[2].offset[0]=uniform(1,2)", ["vehicles[2].offset[0]", "unknown key"]),  # the leader has none
        ("vehicles[0].eta0=uniform(1,2)", ["vehicles[0].eta0", "list of 3"]),
        ("controller.m2=uniform(30,40)", ["controller.m2", "integer", "choice"]),
        ("scenario.seed=choice(1,2)", ["scenario.seed", "cannot be varied"]),
        ("controller.lambda4", ["KEY=DIST"]),
    ],
)
def test_vary_rejects_with_one_line(base, text, names):
    with pytest.raises(SweepSpecError) as exc:
        sweep.parse_vary(text, base)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"--vary {text}")
    for n in names:
        assert n in msg


@pytest.mark.parametrize(
    "text, names",
    [
        ("controller.lambda4=logspace(-1,2,4)", ["logspace", "real units"]),
        ("controller.lambda4=linspace(1,2)", ["3 arguments"]),
        ("controller.lambda4=linspace(1,2,2.5)", ["positive integer"]),
        ("controller.lambda4=arange(1,2,3)", ["arange"]),
        ("controller.lamda4=1,2", ["controller.lamda4", "unknown key"]),
    ],
)
def test_grid_rejects_with_one_line(base, text, names):
    with pytest.raises(SweepSpecError) as exc:
        sweep.parse_grid(text, base)
    assert "\n" not in str(exc.value)
    for n in names:
        assert n in str(exc.value)


def test_cli_bad_vary_exits_2_without_traceback(base_file, tmp_path):
    for text in ("controller.lambda4=gauss(0,1)", "controller.lamda4=uniform(1,2)"):
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "auvform_mj.cli",
                "sweep",
                str(base_file),
                "--samples",
                "2",
                "--vary",
                text,
                "--out",
                str(tmp_path),
            ],
            capture_output=True,
            text=True,
        )
        assert p.returncode == 2 and "Traceback" not in p.stderr
        assert p.stderr.strip().count("\n") == 0 and text in p.stderr
    assert not any(tmp_path.iterdir())  # rejected before anything is written


def test_invalid_sample_named_with_key_path(base):
    vary = [sweep.parse_vary("controller.lambda4=normal(0,1)", base)]
    bad = r"sample paper_case1_s\d{5} .*controller\.lambda4 = -[\d.e-]+: must be > 0"
    with pytest.raises(SweepSpecError, match=bad):
        sweep.make_samples(base, vary, [], 20, 0)
    with pytest.raises(SweepSpecError, match="controller.m2 = 33: must be > controller.n2 = 33"):
        sweep.make_samples(base, [], [sweep.parse_grid("controller.m2=35,33", base)], None, 0)
    with pytest.raises(SweepSpecError, match="--vary needs --samples"):
        sweep.make_samples(base, vary, [], None, 0)
    with pytest.raises(SweepSpecError, match="nothing to sweep"):
        sweep.make_samples(base, [], [], None, 0)


def test_samples_are_deterministic_and_prefix_stable(base):
    vary = [
        sweep.parse_vary("vehicles[0].eta0[0]=loguniform(0.1,100)", base),
        sweep.parse_vary("disturbance.current[1]=normal(0,0.1)", base),
        sweep.parse_vary("formation.follower_repulsion=choice(true,false)", base),
    ]
    grid = [
        sweep.parse_grid("controller.lambda4=logspace(0.1,10,3)", base),
        sweep.parse_grid("controller.m2=35,37", base),
    ]
    a = sweep.make_samples(base, vary, grid, 4, 11)
    b = sweep.make_samples(base, vary, grid, 4, 11)
    assert len(a) == 3 * 2 * 4 and [s.values for s in a] == [s.values for s in b]
    assert [s.seed for s in a] == [s.seed for s in b] and len({s.seed for s in a}) == len(a)
    # Grid: first key slowest; each point crossed with the 4 draws.
    assert [s.values["controller.lambda4"] for s in a[::8]] == pytest.approx([0.1, 1.0, 10.0])
    assert [s.values["controller.m2"] for s in a[:8:4]] == [35, 37]
    assert all(0.1 <= s.values["vehicles[0].eta0[0]"] < 100 for s in a)
    assert {s.values["formation.follower_repulsion"] for s in a} == {True, False}
    # Sample j does not depend on how many samples follow it (grid-free sweeps).
    short_, long_ = sweep.make_samples(base, vary, [], 3, 11), sweep.make_samples(base, vary, [], 10, 11)
    assert [s.values for s in short_] == [s.values for s in long_[:3]] and [s.seed for s in short_] == [
        s.seed for s in long_[:3]
    ]
    # A replicate sweep: same values, different seeds; the base is untouched.
    reps = sweep.make_samples(base, [], [], 3, 0)
    assert len({s.seed for s in reps}) == 3 and base["scenario"]["name"] == "paper_case1"
    for s in a:
        assert scenario.resolve(s.scenario) == s.scenario  # each sample is a resolved scenario
        assert s.scenario["scenario"]["seed"] == s.seed and s.scenario["scenario"]["name"] == s.name


def test_choice_and_grid_literals(base):
    d = sweep.parse_dist("choice('a, b', c, \"d\")")
    assert d.args == ("a, b", "c", "d")
    assert sweep.parse_dist("choice(1, 2.5, -3e-2)").args == (1, 2.5, -0.03)
    assert sweep.parse_grid_values("linspace(0, 1, 3)") == [0.0, 0.5, 1.0]
    vals = sweep.parse_grid_values("logspace(0.1, 100, 4)")
    assert vals == pytest.approx([0.1, 1.0, 10.0, 100.0]) and all(isinstance(v, float) for v in vals)
    rng = np.random.default_rng(0)
    lu = sweep.parse_dist("loguniform(0.1, 100)")
    x = np.array([lu.draw(rng) for _ in range(4000)])
    # Uniform in log: a quarter of the draws per decade-and-a-bit quarter of [ln 0.1, ln 100].
    frac = np.mean(np.log(x) < math.log(0.1) + 0.25 * math.log(1000))
    assert 0.2 < frac < 0.3


def run_one_failing_second(scn):
    """A stand-in engine whose second sample raises; the others give a fixed row."""
    if scn["scenario"]["name"].endswith("_s00001"):
        raise FloatingPointError("synthetic failure")
    return {
        "auv1.settling_time_s": 1.0,
        "diverged": False,
        "diverged_t": None,
        "diverged_vehicle": None,
        "error": False,
        "message": None,
    }


@pytest.mark.parametrize("backend", ["serial", "process"])
def test_an_exception_is_a_row(base, backend):
    samples = sweep.make_samples(base, [], [], 3, 0)
    run = sweep.run_sweep(samples, backend=backend, workers=2, run_one=run_one_failing_second)
    assert [r["index"] for r in run.rows] == [0, 1, 2]
    bad = run.rows[1]
    assert bad["error"] and not bad["diverged"] and bad["message"] == "FloatingPointError: synthetic failure"
    assert not run.rows[0]["error"] and run.rows[2]["auv1.settling_time_s"] == 1.0
    summ = sweep.summarise(base, run, sweep.spec_of([], [], 3, 0))
    assert summ["counts"]["errors"] == 1 and summ["failures"][0]["name"] == bad["name"]


def test_linked_keys_share_one_value(base):
    g = sweep.parse_grid("vehicles[0].eta0[0]+vehicles[1].eta0[0]=-5.0,-9.0", base)
    made = sweep.make_samples(base, [], [g], None, 0)
    assert [s.values[g.key] for s in made] == [-5.0, -9.0]
    for s, x in zip(made, (-5.0, -9.0)):
        assert s.scenario["vehicles"][0]["eta0"][0] == s.scenario["vehicles"][1]["eta0"][0] == x
    with pytest.raises(SweepSpecError, match="vehicles\\[7\\]"):
        sweep.parse_grid("vehicles[0].eta0[0]+vehicles[7].eta0[0]=1", base)


@pytest.mark.slow
def test_a_study_runs_its_sweeps_and_figures(tmp_path, base_file):
    from auvform_mj.sweeps import study

    text = f"""
[study]
name = "tiny"
[[sweeps]]
name = "two"
scenario = "{base_file}"
set = {{ "scenario.duration" = 1.0, "vehicles[0].thrust_limit" = "model" }}
grid = ["controller.kind=nfftsm,pd"]
report = {{ x = "init_error_planar_m", group = "controller.kind" }}
"""
    spec = tmp_path / "tiny.toml"
    spec.write_text(text)
    out, status = study.run(str(spec), tmp_path / "out", workers=1, log=lambda s: None)
    assert status == 0
    rows = sweep.read_rows(out / "two")
    assert [r["controller.kind"] for r in rows] == ["nfftsm", "pd"]
    saved = scenario.load(out / "two" / "samples" / f"{rows[0]['name']}.toml").to_dict()
    assert saved["vehicles"][0]["thrust_limit"] == [1000.0, 1000.0, 400.0]  # the model file's max_thrust
    assert saved["scenario"]["duration"] == 1.0
    assert any(p.stat().st_size > 1000 for p in (out / "two" / "figures").glob("*.png"))
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('name = "two"', 'name = "two"\nrepot = 1'))
    with pytest.raises(study.StudyError, match=r"sweeps\[0\]\.repot: unknown key"):
        study.load(str(bad))
    for shipped in study.shipped_studies().values():
        st, _ = study.load(str(shipped))
        for sw in st.get("sweeps", []):
            base_ = study.base_scenario(sw, shipped.parent)
            for g in sw.get("grid", []):
                sweep.parse_grid(g, base_)
        study.falsifications(st, shipped)  # each [[falsify]] entry is a well-formed problem


def _step_timer(task):
    """In a worker: step a model and return MuJoCo's step timer and whether mjcb_time is set."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><body><joint type='slide'/><geom size='.1'/></body></worldbody></mujoco>"
    )
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, nstep=100)
    return [(d.timer[int(mujoco.mjtTimer.mjTIMER_STEP)].duration, mujoco.get_mjcb_time() is not None)]


def test_sweep_workers_switch_mujocos_profiling_timers_off_and_the_parent_keeps_them():
    pytest.importorskip("numba")
    import mujoco

    from auvform_mj.sweeps import executors
    from auvform_mj.sweeps.workers import WorkerPool

    pool = WorkerPool(1, _step_timer, (), lambda items: items, lambda items, why: why, init=executors.worker_init)
    ((_, [(duration, set_there)]),) = list(pool.run([[0]]))
    assert set_there and duration == 0.0  # the worker's clock reads 0: no time spent reading it
    assert mujoco.get_mjcb_time() is None  # this process is untouched


def _thread_env(task):
    """In a worker: the thread-count variables it was started with."""
    return [{k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}]


def test_workers_start_single_threaded_unless_told_otherwise_and_exit_0_when_done(monkeypatch, closed_workers):
    from auvform_mj.sweeps.workers import WorkerPool

    for k in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("OMP_NUM_THREADS", "3")  # the caller's own choice stands
    pool = WorkerPool(1, _thread_env, (), lambda items: items, lambda items, why: why)
    ((_, [env]),) = list(pool.run([[0]]))  # run() closes the pool when its tasks are done
    assert env == {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "3", "MKL_NUM_THREADS": "1"}
    assert "OPENBLAS_NUM_THREADS" not in os.environ and "MKL_NUM_THREADS" not in os.environ  # only the worker's
    assert [p.exitcode for p in closed_workers] == [0]  # told to exit, it skips the teardown, with status 0


def test_a_row_says_whether_its_run_is_plausible():
    """The row carries the run's warning codes, hull contact count and least clearance from its metrics."""
    from auvform_mj.sweeps.executors import run_batched, run_scenario

    crash = scenario.resolve(
        {
            "scenario": {"name": "crash", "duration": 3.0},
            "vehicles": [
                {"name": "lead", "role": "leader"},
                {"name": "f", "role": "follower", "offset": [-4.0, 0.0], "eta0": [3.0, 0.0, 2.5]},
            ],
        }
    )
    calm = scenario.resolve(short("paper_case2", 0.5))
    rows = run_batched([crash, calm])
    assert rows[0]["hull_contacts"] >= 1 and rows[0]["min_hull_clearance_m"] < 0
    assert {"hull_contact", "hull_clearance"} <= set(rows[0]["warnings"].split(","))
    assert rows[1]["hull_contacts"] == 0 and rows[1]["min_hull_clearance_m"] > 1.0
    assert "hull_contact" not in rows[1]["warnings"].split(",")
    single = run_scenario(crash)  # the single engine gives the same columns
    for key in ("warnings", "hull_contacts"):
        assert single[key] == rows[0][key], key
