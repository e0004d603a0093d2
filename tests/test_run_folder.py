"""Run folder contract, determinism, divergence handling and the CLI's plain commands."""

import contextlib
import errno
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import HANG_S, SCENARIOS, default_sigint, short

from auvform_mj import cli
from auvform_mj.config import scenario
from auvform_mj.config.scenario import as_scenario
from auvform_mj.outputs import runfolder
from auvform_mj.sim import metrics, plausibility
from auvform_mj.sim.recording import SERIES
from auvform_mj.sim.setup import build
from auvform_mj.sim.simulate import simulate


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "auvform_mj.cli", *args], capture_output=True, text=True, cwd=cwd)


def write_short(tmp_path, name="paper_case2", duration=2.0, **edits):
    text = (SCENARIOS / f"{name}.toml").read_text().replace("duration = 100.0", f"duration = {duration}")
    for old, new in edits.items():
        text = text.replace(old, new)
    p = tmp_path / f"{name}_short.toml"
    p.write_text(text)
    return p


@pytest.mark.slow
def test_run_writes_the_contract(tmp_path):
    scn_file = write_short(tmp_path)
    proc = run_cli("run", str(scn_file), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    folder = tmp_path / "renders" / "paper_case2"  # default: renders/<scenario name>/
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.json", "scenario.toml", "timeseries.npz"]
    ts = runfolder.read_timeseries(folder)
    T = 201  # 2 s at 100 Hz, t = 0 included
    assert ts["t"].shape == (T,) and ts["t"][0] == 0.0 and ts["t"][-1] == pytest.approx(2.0)
    assert list(ts["names"]) == ["auv1", "auv2", "auv3"] and list(ts["roles"]) == ["follower", "follower", "leader"]
    for key in SERIES:
        assert ts[key].shape == (T, 3, 3) and ts[key].dtype == np.float64, key
    # x1 = eta - eta_d with the heading wrapped; eta_dot = R nu.
    d = ts["eta"] - ts["eta_d"]
    np.testing.assert_allclose(ts["x1"][..., :2], d[..., :2], atol=1e-12)
    np.testing.assert_allclose(np.cos(ts["x1"][..., 2]), np.cos(d[..., 2]), atol=1e-12)
    c, s = np.cos(ts["eta"][..., 2]), np.sin(ts["eta"][..., 2])
    np.testing.assert_allclose(ts["eta_dot"][..., 0], c * ts["nu"][..., 0] - s * ts["nu"][..., 1], atol=1e-12)
    met = json.loads((folder / "metrics.json").read_text())
    assert set(met) >= {"scenario", "duration_s", "timestep_s", "bounds_s", "min_pairwise_distance_m", "vehicles"}
    assert set(met["bounds_s"]) == {"T0", "T1", "T2", "T"}
    assert set(met["vehicles"]["auv1"]) == {
        "role",
        "settling_time_s",
        "spacing_settling_time_s",
        "final_distance_to_leader_m",
        "max_abs_x1_after_settling",
        "max_abs_x1_late",
        "observer_rms",
        "peak_acceleration_m_s2",
        "peak_acceleration_t_s",
    }
    # Hulls (sim/hulls.py): every pair's surface clearance per sample, contact events, peak accelerations.
    assert ts["hull_pairs"].tolist() == [[0, 1], [0, 2], [1, 2]] and ts["hull_clearance"].shape == (T, 3)
    assert ts["contacts"].shape == (0, 7) and ts["peak_acceleration"].shape == (3, 2)
    assert met["contacts"] == [] and met["min_hull_clearance_m"] == pytest.approx(ts["hull_clearance"].min())
    assert {w["code"] for w in met["warnings"]} <= set(plausibility.CODES)
    assert met["vehicles"]["auv3"]["final_distance_to_leader_m"] is None
    # The resolved scenario re-runs the same thing.
    again = tmp_path / "again"
    assert run_cli("run", str(folder / "scenario.toml"), "--out", str(again)).returncode == 0
    ts2 = runfolder.read_timeseries(again)
    for key in ts:
        np.testing.assert_array_equal(ts[key], ts2[key])
    assert not list(folder.glob(".*tmp"))  # no temporaries left behind


def test_same_scenario_twice_is_bit_identical(tmp_path):
    outs = []
    for i in range(2):
        scn = short("paper_case3", 3.0)
        run = simulate(scn)
        met = metrics.compute(run.arrays(), scn, run.bounds)
        folder = runfolder.write_run(tmp_path / str(i), scn, run.arrays(), met)
        outs.append(runfolder.read_timeseries(folder))
    for key in outs[0]:
        assert outs[0][key].tobytes() == outs[1][key].tobytes(), key


def test_divergence_stops_with_a_message_and_keeps_the_record(tmp_path):
    # A 0.2 s physics step is far beyond what the terminal gains allow.
    scn_file = write_short(tmp_path, "paper_case1", 20.0, **{"timestep = 0.001": "timestep = 0.2"})
    text = scn_file.read_text().replace("[scenario]", "[output]\nlog_every = 1\n\n[scenario]", 1)
    scn_file.write_text(text)
    proc = run_cli("run", str(scn_file), "--out", str(tmp_path / "div"))
    assert proc.returncode == 1
    assert "diverged at t = " in proc.stderr and "vehicle auv" in proc.stderr and "Traceback" not in proc.stderr
    met = json.loads((tmp_path / "div" / "metrics.json").read_text())
    ts = runfolder.read_timeseries(tmp_path / "div")
    assert 0 < len(ts["t"]) < 101 and ts["t"][-1] < met["diverged"]["t"] + 1e-12
    assert np.isfinite(ts["eta"]).all()


def test_list_bounds_check_from_any_folder(tmp_path):
    proc = run_cli("list", cwd=tmp_path)
    assert proc.returncode == 0
    names = [line.split()[0] for line in proc.stdout.splitlines()]
    assert {"paper_case1", "paper_case2", "paper_case3", "five_circle"} <= set(names)
    proc = run_cli("bounds", "paper_case1", cwd=tmp_path)
    assert proc.returncode == 0 and "T  = 191.43" in proc.stdout and "T0 = 95.71" in proc.stdout
    proc = run_cli("check", "five_circle", cwd=tmp_path)
    assert proc.returncode == 0 and "5 vehicles" in proc.stdout


def test_five_vehicles_on_a_circle_in_a_current():
    scn = short("five_circle", 6.0)
    run = simulate(scn)
    ts = run.arrays()
    assert len(ts["names"]) == 5 and run.diverged is None
    setup = build(as_scenario(scn))
    assert setup.plant.model.nu == 15
    m = metrics.compute(ts, scn, run.bounds)
    for name, v in m["vehicles"].items():
        assert v["settling_time_s"] is not None and v["settling_time_s"] < 4.0, name
    assert np.max(np.abs(ts["x1"][-1])) < 1e-3
    # The REMUS model is in use (m22 = 30.48 + 35.5 kg) and the current is felt as disturbance.
    np.testing.assert_allclose(setup.plant.hydro.mass[0, 1], 65.98, rtol=1e-12)
    assert np.max(np.abs(ts["d_true"][-100:])) > 0.01


def test_thrust_limits_clip_the_delivered_wrench():
    scn = short("paper_case2", 1.0)
    limit = [400.0, 300.0, 100.0]
    for v in scn["vehicles"]:
        v["thrust_limit"] = limit
    scn = scenario.resolve(scn)
    run = simulate(scn)
    ts = run.arrays()
    setup = build(as_scenario(scn))
    np.testing.assert_array_equal(setup.plant.model.actuator_ctrlrange[:3], [[-400, 400], [-300, 300], [-100, 100]])
    assert np.all(np.abs(ts["tau_applied"]) <= np.array(limit) + 1e-12)
    # The unlimited command asks for more than the limit early on, so the clip is active.
    assert np.any(np.abs(ts["tau_cmd"][:, :2, 1]) > 300.0)
    assert np.any(np.isclose(np.abs(ts["tau_applied"][:, :2, 1]), 300.0))


# --------------------------------------------------------- the run folder as a set
# A run folder holds one run's three files, never a mix: the signal, disk-full and
# concurrency cases below each end with the previous set or the new one whole.
# Old and new sets differ in duration (0.5 s against 0.3 s), so which one a folder
# holds is read off the length of its time series and its metrics.

OLD_S, NEW_S = 0.5, 0.3  # s; 51 and 31 samples at 100 Hz


def which_set(folder: Path) -> float:
    """The duration of the one run a folder holds, after checking that its three files agree."""
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.json", "scenario.toml", "timeseries.npz"]
    dur = scenario.load(folder / "scenario.toml").scenario.duration
    met = runfolder.read_metrics(folder)
    ts = runfolder.read_timeseries(folder)
    assert met["duration_s"] == dur and ts["t"][-1] == pytest.approx(dur) and len(ts["t"]) == round(dur * 100) + 1
    return dur


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.parent.iterdir() if p.name.startswith(f".{folder.name}."))


@pytest.fixture
def old_run(tmp_path):
    """A run folder holding a 0.5 s run of paper case 2, and a 0.3 s scenario to run over it."""
    folder = tmp_path / "out"
    assert cli.main(["run", str(write_short(tmp_path, duration=OLD_S)), "--out", str(folder)]) == 0
    new = tmp_path / "new"
    new.mkdir()
    return folder, write_short(new, duration=NEW_S)


# Holds a run inside its final write: after timeseries.npz, the hook writes a marker
# and waits for a release file (or forever). It is set in this driver process only.
DRIVER = """
import pathlib, sys, time
from auvform_mj.outputs import runfolder
marker, release = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
def hold(name):
    if name == runfolder.TIMESERIES:
        marker.write_text("in the write")
        while not release.exists():
            time.sleep(0.02)
runfolder._after_file = hold
from auvform_mj.cli import main
sys.exit(main(sys.argv[3:]))
"""


def start_held(tmp_path, *args):
    marker, release = tmp_path / "marker", tmp_path / "release"
    proc = subprocess.Popen(
        [sys.executable, "-c", DRIVER, str(marker), str(release), *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # These tests are about the writer, not the engine: the NumPy loop keeps numba's
        # import and cache out of the timing.
        env={**os.environ, "AUVFORM_ENGINE": "python"},
        preexec_fn=default_sigint,
    )
    t0 = time.monotonic()
    while not marker.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < HANG_S, "the held run never reached its final write"
        time.sleep(0.02)
    return proc, release


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 130), (signal.SIGKILL, -9)])
def test_a_signal_in_the_final_write_leaves_the_old_set(old_run, tmp_path, sig, code):
    import psutil

    folder, new_scn = old_run
    proc, _ = start_held(tmp_path, "run", str(new_scn), "--out", str(folder))
    children = psutil.Process(proc.pid).children(recursive=True)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=HANG_S)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert which_set(folder) == OLD_S
    assert not [c for c in children if c.is_running()]  # no stray process
    if sig == signal.SIGKILL:  # nothing ran on the way out: the new set lies hidden beside the folder,
        # with the lock file (its flock went with the process)
        assert leftovers(folder) == [".out.lock", f".out.new-{proc.pid}"]
    else:
        assert leftovers(folder) == []
        last = err.strip().splitlines()[-1]
        assert last == ("auvform: interrupted" if sig == signal.SIGINT else "auvform: terminated")
    # The next run into the folder removes what a killed one left, and its own set replaces the old one.
    assert cli.main(["run", str(new_scn), "--out", str(folder)]) == 0
    assert which_set(folder) == NEW_S and leftovers(folder) == []


def test_a_second_run_into_a_held_folder_exits_2_naming_the_holder(old_run, tmp_path, capsys, no_simulation):
    folder, new_scn = old_run
    proc, release = start_held(tmp_path, "run", str(new_scn), "--out", str(folder))
    try:
        rc = cli.main(["run", "paper_case1", "--out", str(folder)])
        err = capsys.readouterr().err
    finally:
        release.write_text("go")
    assert proc.wait(timeout=HANG_S) == 0
    assert rc == 2 and no_simulation == []  # refused before simulating
    line = err.strip()
    assert "\n" not in line and f"pid {proc.pid} on {socket.gethostname()}, started " in line, err
    assert which_set(folder) == NEW_S  # the holder's set, whole


def test_two_concurrent_runs_never_mix_the_folder(tmp_path):
    folder = tmp_path / "out"
    files = []
    for sub, dur in (("a", OLD_S), ("b", NEW_S)):
        (tmp_path / sub).mkdir()
        files.append(write_short(tmp_path / sub, duration=dur))
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "auvform_mj", "run", str(f), "--out", str(folder)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for f in files
    ]
    results = [(p.wait(timeout=HANG_S), p.communicate()[1]) for p in procs]
    codes = sorted(rc for rc, _ in results)
    assert codes in ([0, 0], [0, 2]), results  # in turn, or the second refused
    for rc, err in results:
        assert rc == 0 or "another auvform run is writing it (pid " in err
    assert which_set(folder) in (OLD_S, NEW_S) and leftovers(folder) == []


def _hold_unnamed(folder):
    """Take a folder's lock as a holder that has not yet written who it is; the fd."""
    import fcntl

    lock = runfolder.lock_path(folder)
    lock.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # flock conflicts across open files, in one process too
    return fd


def test_a_claimer_between_the_holders_lock_and_its_pid_waits_for_the_pid(tmp_path):
    # The race CI hit: the second of two runs took the first's lock file in the microseconds
    # between the first's flock and its pid write, and said "has not yet said who it is".
    import threading

    folder = tmp_path / "out"
    fd = _hold_unnamed(folder)
    info = {"pid": 4242, "host": "elsewhere", "started": "2026-12-15T20:00:00+00:00"}
    writer = threading.Timer(0.2, lambda: os.pwrite(fd, json.dumps(info).encode(), 0))
    writer.start()
    try:
        with pytest.raises(runfolder.FolderBusy, match=r"\(pid 4242 on elsewhere, started 2026-12-15T20:00:00"):
            runfolder.claim(folder)
    finally:
        writer.join()
        os.close(fd)
    runfolder.claim(folder).release()  # the lock went with the fd


def test_a_holder_that_never_says_who_it_is_is_named_as_such(tmp_path, monkeypatch):
    monkeypatch.setattr(runfolder, "HOLDER_WAIT_S", 0.05)
    folder = tmp_path / "out"
    fd = _hold_unnamed(folder)
    try:
        with pytest.raises(runfolder.FolderBusy, match="a process that has not yet said who it is"):
            runfolder.claim_sweep(folder)
    finally:
        os.close(fd)


def test_a_full_disk_in_the_write_keeps_the_old_set_and_exits_4(old_run, monkeypatch, capsys):
    folder, new_scn = old_run

    def full(name):
        if name == runfolder.SCENARIO:  # the disk fills up after the first file of the new set
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(runfolder, "_after_file", full)
    assert cli.main(["run", str(new_scn), "--out", str(folder)]) == 4
    err = capsys.readouterr().err.strip()
    assert err == f"auvform: error: writing {folder}: No space left on device; the previous run folder is unchanged"
    assert which_set(folder) == OLD_S and leftovers(folder) == []


def _can_mount() -> bool:
    return os.geteuid() == 0 and shutil.which("mount") is not None


@pytest.fixture
def tiny_disk(tmp_path):
    """A 4 MiB tmpfs (root only): a real full disk."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    if not _can_mount() or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)]).returncode:
        pytest.skip("mounting a tmpfs needs root (the injected-ENOSPC test covers the same path)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_a_really_full_disk_keeps_the_old_set(tiny_disk, tmp_path, monkeypatch, capsys):
    folder = tiny_disk / "out"
    assert cli.main(["run", str(write_short(tmp_path, duration=OLD_S)), "--out", str(folder)]) == 0

    def fill(name):  # after the new scenario.toml, fill the disk: the time series then fails for real
        if name == runfolder.SCENARIO:
            with open(tiny_disk / "filler", "wb") as f, contextlib.suppress(OSError):
                while True:
                    f.write(b"\0" * 65536)
                    f.flush()

    monkeypatch.setattr(runfolder, "_after_file", fill)
    (tmp_path / "n").mkdir()
    assert cli.main(["run", str(write_short(tmp_path / "n", duration=NEW_S)), "--out", str(folder)]) == 4
    assert "No space left on device; the previous run folder is unchanged" in capsys.readouterr().err
    assert which_set(folder) == OLD_S and leftovers(folder) == []


def test_out_is_checked_before_simulating(tmp_path, capsys, no_simulation):
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    for out, needle in (
        (a_file, "is a file, not a folder"),
        (a_file / "sub", "is a file, not a folder"),
        (mine, "is not a run folder (no scenario.toml)"),
    ):
        assert cli.main(["run", "paper_case1", "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and needle in err, err
    assert (mine / "notes.txt").read_text() == "keep me"


def test_out_with_no_room_exits_4_before_simulating(tmp_path, monkeypatch, capsys, no_simulation):
    # paper case 1 records 10001 samples x (3 vehicles x 16 series x 3 + 1 for t + 3 hull pairs) x 8 bytes
    # = 11.29 MiB, plus 1 MiB for the other files: 12.29 MiB
    free = 5 << 20
    monkeypatch.setattr(runfolder.shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(1 << 30, 0, free))
    assert cli.main(["run", "paper_case1", "--out", str(tmp_path / "out")]) == 4
    err = capsys.readouterr().err.strip()
    assert "needs about 12.3 MiB, only 5.0 MiB is free there" in err, err
    assert not (tmp_path / "out").exists() and leftovers(tmp_path / "out") == []


def test_a_read_only_out_exits_2_before_simulating(tmp_path, capsys, no_simulation):
    ro = tmp_path / "ro"
    ro.mkdir()
    mount = ["mount", "-t", "tmpfs", "-o", "ro,size=1m", "tmpfs", str(ro)]
    mounted = _can_mount() and not subprocess.run(mount).returncode
    if not mounted:
        if os.geteuid() == 0:
            pytest.skip("root ignores permissions and cannot mount here")
        ro.chmod(0o555)
    try:
        assert cli.main(["run", "paper_case1", "--out", str(ro / "out")]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and ("cannot create its parent folder" in err or "not writable" in err), err
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(ro)], check=False)
        else:
            ro.chmod(0o755)


def test_write_run_replaces_a_run_folder_whole(tmp_path):
    run = simulate(short("paper_case2", 0.1))
    scn, arrays, met = run.scenario, run.arrays(), run.metrics
    folder = runfolder.write_run(tmp_path / "run", scn, arrays, met)
    (folder / "video.mp4").write_bytes(b"the previous run's video")
    runfolder.write_run(folder, scn, arrays, met)
    # The video belonged to the previous run: it goes with it. No lock file or hidden folder stays.
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.json", "scenario.toml", "timeseries.npz"]
    assert leftovers(folder) == []
    # The fallback swap (two renames) where renameat2 is not offered gives the same result.
    runfolder._exchange, exchange = (lambda a, b: False), runfolder._exchange
    try:
        (folder / "video.mp4").write_bytes(b"x")
        runfolder.write_run(folder, scn, arrays, met)
    finally:
        runfolder._exchange = exchange
    assert sorted(p.name for p in folder.iterdir()) == ["metrics.json", "scenario.toml", "timeseries.npz"]
    assert leftovers(folder) == []
    # A kill between the fallback's two renames leaves the folder under its .old name: the next claim restores it.
    os.rename(folder, folder.parent / ".run.old-123")
    runfolder.claim(folder).release()
    assert which_set(folder) == pytest.approx(0.1) and leftovers(folder) == []


# ------------------------------------------------- what a run owns in its folder
def test_a_rerun_never_deletes_the_users_files_unless_forced(old_run, tmp_path, capsys):
    folder, new_scn = old_run
    mine = {"analysis_notes.txt": b"keep me", "figures/my_sketch.pdf": b"mine too"}
    theirs = {"video.mp4": b"the previous run's video", "run.rrd": b"rrd", "figures/fig02_trajectories.png": b"png"}
    for name, data in {**mine, **theirs}.items():
        (folder / name).parent.mkdir(exist_ok=True)
        (folder / name).write_bytes(data)
    capsys.readouterr()
    # Refused before simulating, naming them, and nothing is touched.
    assert cli.main(["run", str(new_scn), "--out", str(folder)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "holds analysis_notes.txt, figures/my_sketch.pdf, which no run wrote" in err, err
    assert "--force" in err and runfolder.read_metrics(folder)["duration_s"] == OLD_S
    assert all((folder / n).read_bytes() == d for n, d in {**mine, **theirs}.items())
    # Without them, the previous run's video, figures and recording go with it, named in one line.
    (folder / "analysis_notes.txt").unlink()
    (folder / "figures/my_sketch.pdf").unlink()
    assert cli.main(["run", str(new_scn), "--out", str(folder)]) == 0
    out = capsys.readouterr().out.splitlines()
    said = [line for line in out if line.startswith("run folder: ")]
    assert said == [
        "run folder: removed the previous run's figures/, run.rrd, video.mp4 (made from the run this one replaces)"
    ]
    assert which_set(folder) == NEW_S
    # --force deletes the user's files with the previous run, and says so.
    (folder / "analysis_notes.txt").write_bytes(b"again")
    assert cli.main(["run", str(new_scn), "--out", str(folder), "--force"]) == 0
    assert "run folder: deleted analysis_notes.txt (--force)" in capsys.readouterr().out
    assert which_set(folder) == NEW_S


def test_files_that_come_in_while_it_runs_are_kept_too(old_run, monkeypatch, capsys):
    folder, new_scn = old_run

    def add_notes(name):  # the user saves notes into the folder while the new set is being written
        if name == runfolder.METRICS:
            (folder / "late_notes.txt").write_text("written during the run")

    monkeypatch.setattr(runfolder, "_after_file", add_notes)
    assert cli.main(["run", str(new_scn), "--out", str(folder)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "holds late_notes.txt, which no run wrote" in err, err
    assert (folder / "late_notes.txt").read_text() == "written during the run"
    assert runfolder.read_metrics(folder)["duration_s"] == OLD_S and leftovers(folder) == []


def test_the_owned_names_are_the_writers_names():
    from auvform_mj.outputs import plots
    from auvform_mj.outputs.render import VIDEO, video_name
    from auvform_mj.outputs.render.options import RenderOptions
    from auvform_mj.outputs.rerun import RRD

    for name in (VIDEO, video_name(RenderOptions(camera="chase"), 10.0), RRD):
        (kind,) = {k for n, k in _ownership_of({name: b"", runfolder.SCENARIO: b""}) if n == name}
        assert kind == "derived", name
    assert runfolder.DERIVED_FOLDERS == {plots.FIGURES: "*.png"}


def _ownership_of(files: dict) -> list:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        for name, data in files.items():
            (Path(d) / name).write_bytes(data)
        return runfolder.ownership(Path(d))


# ------------------------------------------------------------ stale lock files
KILLED = """
import os, signal, sys
from auvform_mj.outputs import runfolder
folder = sys.argv[1]
runfolder.claim(folder)
os.mkdir(os.path.join(os.path.dirname(folder), f".{os.path.basename(folder)}.new-{os.getpid()}"))
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_a_killed_writers_lock_is_swept_by_the_next_claim_beside_it(tmp_path):
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", KILLED, str(killed)])
    assert proc.wait(timeout=120) == -signal.SIGKILL
    assert leftovers(killed) == [".killed.lock", f".killed.new-{proc.pid}"]
    other = tmp_path / ".other.lock"  # another program's lock file: not auvform's to remove
    other.write_text("locked by someone else")
    with runfolder.claim(tmp_path / "held"):  # a live holder's lock stays
        runfolder.claim(tmp_path / "next").release()
        assert leftovers(killed) == [] and leftovers(tmp_path / "held") == [".held.lock"]
    assert leftovers(tmp_path / "held") == [] and leftovers(tmp_path / "next") == [] and other.exists()


CLAIMER = """
import json, os, sys
from auvform_mj.outputs import runfolder
parent, me, rounds = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
won = 0
for k in range(rounds):
    name = f"f{k % 2}"
    # a stale lock of a killed writer for the others to sweep meanwhile
    with open(os.path.join(parent, f".stale{me}_{k}.lock"), "w") as f:
        json.dump({"pid": 1, "host": "x", "started": "then"}, f)
    try:
        c = runfolder.claim(os.path.join(parent, name))
    except runfolder.FolderBusy:
        continue
    try:  # inside: nobody else may be
        fd = os.open(os.path.join(parent, name + ".inside"), os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        os.close(fd)
        os.unlink(os.path.join(parent, name + ".inside"))
        won += 1
    finally:
        c.release()
print(won)
"""


def test_sweeping_stale_locks_never_lets_two_writers_in(tmp_path):
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", CLAIMER, str(tmp_path), str(i), "150"], stdout=subprocess.PIPE, text=True
        )
        for i in range(4)
    ]
    results = [(p.wait(timeout=300), p.communicate()[0]) for p in procs]
    assert all(rc == 0 for rc, _ in results), results  # a FileExistsError of .inside would be a second writer
    assert sum(int(out) for _, out in results) > 0
    runfolder.claim(tmp_path / "last").release()  # sweeps what the last rounds left
    assert sorted(p.name for p in tmp_path.iterdir()) == []


# ----------------------------------------------------------- interrupts after the write
@pytest.mark.parametrize(
    "during, said", [("_render", "the video and the figures were not"), ("_run_figures", "the figures were not")]
)
def test_an_interrupt_after_the_write_says_what_was_not_made(tmp_path, monkeypatch, capsys, during, said):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_video_preflight", lambda args: None)
    monkeypatch.setattr(cli, "_render", lambda *args, **kwargs: None)
    monkeypatch.setattr(cli, "_run_figures", lambda *args, **kwargs: None)
    monkeypatch.setattr(cli, during, interrupted)
    out = tmp_path / "out"
    assert cli.main(["run", str(write_short(tmp_path, duration=NEW_S)), "--out", str(out), "--video", "--plots"]) == 130
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-2:] == [f"auvform: the run folder {out}/ was written; {said}", "auvform: interrupted"]
    assert which_set(out) == NEW_S
