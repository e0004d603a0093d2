"""Sweeps under signals and dead workers: no process left behind, no finished row lost,
``--resume`` giving the table an uninterrupted sweep gives.

The signal tests run ``auvform sweep`` as a subprocess on six 1 s samples of
paper case 1 with the single-run engine on two workers (so rows arrive one or
two at a time), signal the parent as soon as the first row is on disk, and then
resume. The worker tests use a stand-in engine (no simulation) and the test
hook :data:`auvform_mj.sweeps.workers.CRASH_ENV`, which makes a worker
``os._exit`` when it is handed one named sample.
"""

import dataclasses
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from conftest import HANG_S, default_sigint, short

from auvform_mj import cli
from auvform_mj.config import scenario
from auvform_mj.sweeps import sweep
from auvform_mj.sweeps.workers import CRASH_ENV, EXIT_TEST_CRASH

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; PR_SET_PDEATHSIG")

N = 6
OPTS = ["--samples", str(N), "--seed", "3", "--vary", "vehicles[0].eta0[0]=uniform(-5,-3)", "--engine", "single"]


@pytest.fixture(scope="module")
def base_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("base") / "case1_1s.toml"
    path.write_text(scenario.dumps(short("paper_case1", 1.0)))
    return path


@pytest.fixture(scope="module")
def reference(base_file, tmp_path_factory):
    """The parquet table of the same sweep run in one go (serial, in this process)."""
    out = tmp_path_factory.mktemp("reference")
    assert cli.main(["sweep", str(base_file), *OPTS, "--backend", "serial", "--out", str(out)]) == 0
    return pq.read_table(out / sweep.PARQUET).drop(list(sweep.BATCH_COLUMNS))


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (psutil if installed, else a /proc scan)."""
    try:
        import psutil

        return [p.pid for p in psutil.Process(pid).children(recursive=True)]
    except ImportError:
        parent = {}
        for d in Path("/proc").iterdir():
            if d.name.isdigit():
                try:
                    parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
                except (OSError, IndexError, ValueError):
                    pass
        out, todo = [], [pid]
        while todo:
            kids = [c for c, pp in parent.items() if pp == todo.pop()]
            out += kids
            todo += kids
        return out


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for a reaper does not count: it holds no memory and runs nothing)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _journal_rows(out: Path) -> int:
    try:
        return max(0, (out / sweep.JOURNAL).read_bytes().count(b"\n") - 1)  # less the header line
    except OSError:
        return 0


def _start(base_file, out):
    cmd = [sys.executable, "-m", "auvform_mj.cli", "sweep", str(base_file), *OPTS, "--workers", "2", "--out", str(out)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_sigint)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGKILL], ids=["SIGINT", "SIGTERM", "SIGKILL"])
def test_signal_keeps_rows_leaves_no_process_and_resumes(base_file, reference, tmp_path, sig):
    out = tmp_path / "sweep"
    proc = _start(base_file, out)
    deadline = time.monotonic() + HANG_S
    while _journal_rows(out) < 1:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"no row within {HANG_S} s"
        time.sleep(0.01)
    workers = _descendants(proc.pid)
    assert len(workers) >= 2  # the two workers (and multiprocessing's resource tracker)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=HANG_S)
    # Every worker is gone soon after (SIGKILL gives the parent no say: PR_SET_PDEATHSIG does it).
    deadline = time.monotonic() + HANG_S
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not [p for p in workers if _alive(p)]
    kept = _journal_rows(out)
    assert 1 <= kept < N
    if sig == signal.SIGKILL:
        assert proc.returncode == -signal.SIGKILL
        resume = ["sweep", str(base_file), *OPTS, "--out", str(out), "--resume"]
    else:
        assert proc.returncode == 130 and "Traceback" not in err, err
        line = err.strip().splitlines()[-1]
        assert f"interrupted: {kept} of {N} samples done" in line and "resume with: auvform sweep" in line
        # What it had is written: the rows done, in a parquet marked incomplete.
        assert pq.read_table(out / sweep.PARQUET).num_rows == kept
        summary = sweep.json.loads((out / sweep.SUMMARY).read_text())
        assert not summary["complete"] and summary["counts"]["pending"] == N - kept
        resume = shlex.split(line.split("resume with: ", 1)[1])[1:]
    # Without --resume the unfinished sweep is refused, not overwritten.
    assert cli.main([a for a in resume if a != "--resume"]) == 2
    done = subprocess.run(
        [sys.executable, "-m", "auvform_mj.cli", *resume], capture_output=True, text=True, timeout=HANG_S
    )
    assert done.returncode == 0, done.stderr
    assert f"{N - kept} runs of 1 s" in done.stdout  # only the missing samples ran
    assert pq.read_table(out / sweep.PARQUET).drop(list(sweep.BATCH_COLUMNS)).equals(reference)
    assert not (out / sweep.JOURNAL).exists()
    assert sorted(p.name for p in (out / "samples").iterdir()) == [f"paper_case1_s{j:05d}.toml" for j in range(N)]


def test_resume_refuses_another_sweep(base_file, tmp_path):
    (tmp_path / sweep.JOURNAL).write_text('{"fingerprint": "another", "total": 6}\n')
    assert cli.main(["sweep", str(base_file), *OPTS, "--out", str(tmp_path), "--resume"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == [sweep.JOURNAL]  # nothing written


def test_a_second_sweep_into_a_folder_being_written_is_refused(base_file, tmp_path, capsys):
    """Two sweeps never write one folder at once, --resume or not: the second exits 2 in one line naming the
    first (here this process holds the folder's lock, as a running sweep does), and writes nothing."""
    from auvform_mj.outputs import runfolder

    out = tmp_path / "sweep"
    with runfolder.claim_sweep(out):
        for extra in ([], ["--resume"]):
            assert cli.main(["sweep", str(base_file), *OPTS, "--out", str(out), *extra]) == 2
            err = capsys.readouterr().err.strip()
            assert "\n" not in err and "another auvform sweep is writing it (pid " in err, err
        assert not out.exists() or list(out.iterdir()) == []
    assert cli.main(["sweep", str(base_file), *OPTS, "--backend", "serial", "--out", str(out)]) == 0  # lock gone


# ------------------------------------------------------------- dead workers
def stand_in(scn):
    """A stand-in engine: a row from the sample's own values, no simulation."""
    x = scn["vehicles"][0]["eta0"][0]
    return {
        "auv1.settling_time_s": abs(x),
        "diverged": False,
        "diverged_t": None,
        "diverged_vehicle": None,
        "error": False,
        "message": None,
    }


def _sweep(tmp_path, **kw):
    base = short("paper_case1", 1.0)
    return sweep.sweep(
        base,
        ["vehicles[0].eta0[0]=uniform(-5,-3)"],
        [],
        6,
        0,
        tmp_path,
        execution=sweep.Execution("process", 2, run_one=stand_in, engine="single"),
        **kw,
    )


def test_a_dead_worker_is_retried_once_on_a_fresh_worker(tmp_path, monkeypatch):
    marker = tmp_path / "crashed"
    monkeypatch.setenv(CRASH_ENV, f"paper_case1_s00002@{marker}")
    out, summary = _sweep(tmp_path / "sweep")
    assert marker.exists()  # the worker did die on it
    rows = sweep.read_rows(out)
    assert [r["error"] for r in rows] == [False] * 6
    assert rows[2]["auv1.settling_time_s"] == abs(rows[2]["vehicles[0].eta0[0]"])  # its retry's result
    assert sweep.exit_status(summary) == 0


def test_a_sample_that_kills_every_worker_is_an_error_row_and_exit_5(tmp_path, monkeypatch):
    monkeypatch.setenv(CRASH_ENV, "paper_case1_s00004")
    out, summary = _sweep(tmp_path / "sweep")
    rows = sweep.read_rows(out)
    bad = rows[4]
    assert bad["error"] and bad["message"].startswith("worker lost twice")
    assert bad["message"].count(f"exited with code {EXIT_TEST_CRASH}") == 2
    assert [r["index"] for r in rows if r["error"]] == [4]  # the other samples ran
    assert summary["counts"]["errors"] == 1 and sweep.exit_status(summary) == sweep.EXIT_NO_RESULT


def test_workers_die_with_their_parent(tmp_path):
    """The pool's workers exit when their parent is SIGKILLed while they compute (no sweep needed). Each
    task sleeps 10 x HANG_S, so a worker gone within the HANG_S wait below was ended, not done."""
    code = (
        "import sys, time\n"
        "from auvform_mj.sweeps.workers import WorkerPool\n"
        f"pool = WorkerPool(2, time.sleep, (), lambda items: {10 * HANG_S}, None)\n"
        "for _ in pool.run([[0], [1]]): pass\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    workers: list[int] = []
    try:
        deadline = time.monotonic() + HANG_S
        while len(workers := [p for p in _descendants(proc.pid) if _alive(p)]) < 2:
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.05)
        time.sleep(1.0)  # most likely inside their task now (one killed before it exits all the same)
        proc.kill()
        proc.wait(timeout=HANG_S)
        deadline = time.monotonic() + HANG_S
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [p for p in workers if _alive(p)]
    finally:  # a failed run leaves no sleeper behind
        proc.kill()
        for p in (p for p in workers if _alive(p)):
            os.kill(p, signal.SIGKILL)


def test_an_io_failure_exits_4(base_file, tmp_path, monkeypatch, capsys):
    """A full disk while keeping a row: one line naming the file, exit 4 (an injected ENOSPC)."""

    def full(self, items):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(sweep.Journal, "_write", full)
    args = ["sweep", str(base_file), "--samples", "1", "--grid", "scenario.duration=0.1", "--backend", "serial"]
    assert cli.main(args + ["--out", str(tmp_path)]) == 4
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and sweep.JOURNAL in err and "No space left on device" in err


# ------------------------------------------------------ resume, batched engine
_STOP = {"at": None, "calls": 0}


def batched_until_stopped(scns):
    """The batched engine, interrupted (as by Ctrl-C) at call number ``_STOP["at"]``."""
    if _STOP["calls"] == _STOP["at"]:
        raise KeyboardInterrupt
    _STOP["calls"] += 1
    return sweep.run_batched(scns)


def test_an_interrupted_batched_sweep_resumes_to_the_same_table(tmp_path, monkeypatch):
    """Serial backend in this process, tasks of two samples; Ctrl-C arrives in the second task."""
    base = short("paper_case1", 1.0)
    args = (base, ["vehicles[0].eta0[0]=uniform(-5,-3)", "controller.lambda6=uniform(1.5,2.5)"], [], 6, 1)
    serial = sweep.Execution(backend="serial", run_many=batched_until_stopped)
    in_twos = dataclasses.replace(serial, chunk_size=2)
    monkeypatch.setitem(_STOP, "at", None)
    whole, _ = sweep.sweep(*args, out=tmp_path / "whole", execution=in_twos)
    monkeypatch.setitem(_STOP, "calls", 0)
    monkeypatch.setitem(_STOP, "at", 1)
    with pytest.raises(sweep.SweepInterrupted, match="interrupted: 2 of 6 samples done"):
        sweep.sweep(*args, out=tmp_path / "cut", execution=in_twos)
    partial = sweep.json.loads((tmp_path / "cut" / sweep.SUMMARY).read_text())
    assert not partial["complete"] and partial["counts"]["pending"] == 4
    assert sorted(p.name for p in (tmp_path / "cut" / "samples").iterdir()) == [
        "paper_case1_s00000.toml",
        "paper_case1_s00001.toml",
    ]
    monkeypatch.setitem(_STOP, "at", None)
    # Other task sizes on resuming: a batched row does not depend on which samples share its batch.
    out, summary = sweep.sweep(
        *args, out=tmp_path / "cut", resume=True, execution=dataclasses.replace(serial, chunk_size=3)
    )
    assert summary["complete"] and summary["throughput"]["runs"] == 4
    want = pq.read_table(whole / sweep.PARQUET).drop(list(sweep.BATCH_COLUMNS))
    assert pq.read_table(out / sweep.PARQUET).drop(list(sweep.BATCH_COLUMNS)).equals(want)
    again, summary2 = sweep.sweep(*args, out=out, resume=True, execution=serial)  # complete: nothing runs
    assert summary2 == summary


def test_a_refused_request_stops_the_workers_started_for_it_at_once(tmp_path, closed_workers):
    """Workers start before the request is checked (they boot meanwhile); a refused request ends them
    without waiting for them to finish booting, and leaves no process."""
    import multiprocessing

    with pytest.raises(sweep.SweepSpecError):
        sweep.sweep(
            short("paper_case1", 1.0),
            ["vehicles[0].eta0[0]=uniform(3,1)"],
            [],
            4,
            0,
            tmp_path,
            execution=sweep.Execution("process", 2),
        )
    # Terminated, booted or not (a worker told to exit after its boot would end with 0): this, not a
    # wall-clock bound, which a loaded machine could break, shows that nothing waited for a boot.
    assert [p.exitcode for p in closed_workers] == [-signal.SIGTERM] * 2
    assert multiprocessing.active_children() == []
    assert list(tmp_path.iterdir()) == []  # nothing written
