"""Offscreen video of a recorded run (auvform_mj.outputs.render, ``auvform render``).

The run is 2 s of paper case 2, where the followers start 4 m behind their
desired poses and visibly move. Rendering runs on the headless GL backend the
machine has (Mesa's EGL; ``.ci/run`` installs it), so these tests do not skip.
"""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest

from auvform_mj import cli
from auvform_mj.sim import metrics
from auvform_mj.outputs import render
from auvform_mj.outputs import runfolder
from auvform_mj.config import scenario
from auvform_mj.sim import simulate as simulation

FPS, W, H, DURATION = 10, 320, 240, 2.0


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    scn = scenario.load("paper_case2").to_dict()
    scn["scenario"]["duration"] = DURATION
    run = simulation.simulate(scn)
    arrays = run.arrays()
    return runfolder.write_run(
        tmp_path_factory.mktemp("render") / "paper_case2", scn, arrays, metrics.compute(arrays, scn, run.bounds)
    )


@pytest.fixture(scope="module")
def video(run_dir) -> tuple[Path, list[np.ndarray]]:
    rc = cli.main(["render", str(run_dir), "--fps", str(FPS), "--size", f"{W}x{H}", "--end", str(DURATION)])
    assert rc == 0
    path = run_dir / render.VIDEO
    with imageio.get_reader(path) as reader:
        frames = [np.asarray(f) for f in reader]
    return path, frames


def test_video_decodes_to_the_expected_frames(video, run_dir):
    path, frames = video
    # Frames sit at k / fps for k = 0 .. duration * fps - 1.
    assert len(frames) == round(DURATION * FPS)
    assert all(f.shape == (H, W, 3) for f in frames)
    # Written under a temporary name, then renamed: nothing else is left behind.
    assert [p.name for p in run_dir.iterdir() if "video" in p.name] == [render.VIDEO]


def test_frames_are_not_blank(video):
    _, frames = video
    for f in frames:
        # A blank or single-colour frame has a tiny spread; the floor grid,
        # hulls, lines and overlay text give tens of grey levels.
        assert f.reshape(-1, 3).std(axis=0).max() > 10.0
        assert len(np.unique(f.reshape(-1, 3) // 16, axis=0)) > 20


def _patch(img: np.ndarray, px: np.ndarray, r: int = 1) -> np.ndarray:
    c, row = (int(round(v)) for v in px)
    return img[row - r : row + r + 1, c - r : c + r + 1].reshape(-1, 3).astype(float).mean(axis=0)


def test_moving_vehicle_changes_pixels_where_it_moved(video, run_dir):
    """auv1 (blue hull) moves metres in 1.5 s: its new place turns blue, its old one does not stay blue."""
    _, frames = video
    ka, kb = 0, 15
    ta, tb = ka / FPS, kb / FPS
    with render.Replay(run_dir, render.RenderOptions(width=W, height=H)) as rp:
        i = rp.names.index("auv1")
        eta_a, eta_b = rp.state_at(ta).eta, rp.state_at(tb).eta
        assert np.hypot(*(eta_b[i, :2] - eta_a[i, :2])) > 1.5  # it did move (m)
        rp.frame(ta)
        pa = rp.project([[eta_a[i, 0], eta_a[i, 1], 0.1]])[0]
        rp.frame(tb)
        pb = rp.project([[eta_b[i, 0], eta_b[i, 1], 0.1]])[0]
    assert np.hypot(*(pb - pa)) > 8  # pixels: the two places do not overlap
    fa, fb = frames[ka], frames[kb]

    def blue(rgb):  # the hull colour #1f77b4, lit: blue well above red
        return rgb[2] - rgb[0] > 60

    assert blue(_patch(fa, pa)) and blue(_patch(fb, pb))
    assert not blue(_patch(fa, pb))  # where it went was not blue before
    assert np.abs(_patch(fb, pb) - _patch(fa, pb)).max() > 40  # grey levels changed there


def test_render_replays_without_stepping(run_dir):
    """Drawing frames leaves the recorded pose in qpos and time at 0: no mj_step ran."""
    with render.Replay(run_dir, render.RenderOptions(width=64, height=48)) as rp:
        eta = rp.state_at(1.234).eta
        rp.frame(1.234)
        assert rp.data.time == 0.0
        np.testing.assert_allclose(rp.data.qpos[rp._qadr], eta, atol=1e-12)


@pytest.mark.parametrize(
    "opts, match",
    [
        (["--size", "321x240"], "even"),
        (["--size", "big"], "WIDTHxHEIGHT"),
        (["--camera", "sideways"], "camera"),
        (["--end", "99"], "ends at"),
        (["--start", "1.5", "--end", "1.5"], "no frame"),
        (["--fps", "0"], "fps"),
    ],
)
def test_bad_render_options_are_one_line_exit_2(run_dir, capsys, opts, match):
    assert cli.main(["render", str(run_dir), *opts]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("auvform: error:") and match in err[0]
    assert not list(run_dir.glob(".video*"))  # no temporary file left behind


def _no_gl_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env.update(extra)
    return env


@pytest.mark.parametrize(
    "env",
    [
        # A value that is no backend at all.
        {"MUJOCO_GL": "bogus"},
        # EGL present but no vendor library (as without libegl-mesa0): with
        # MUJOCO_GL unset the renderer tries EGL, then OSMesa.
        {"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent/egl_vendor.json"},
    ],
    ids=["bogus", "egl-without-vendor"],
)
def test_no_gl_backend_is_one_clear_line_exit_2(run_dir, env):
    if "MUJOCO_GL" not in env and ctypes.util.find_library("OSMesa"):
        pytest.skip("OSMesa is installed here, so the fallback would render")
    proc = subprocess.run(
        [sys.executable, "-m", "auvform_mj.cli", "render", str(run_dir), "--end", "0.2"],
        env=_no_gl_env(**env),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == cli.EXIT_BAD_INPUT
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "no OpenGL backend" in lines[0] and "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0" in lines[0]


def test_active_faults_follow_the_event_times():
    scn = scenario.load("paper_case1").to_dict()
    assert render.active_faults(scn["vehicles"], 0.0) == ["bias 0.3/0.4/0.2"]
    # "after t0" counts from the first time past t0 (SPEC §4).
    assert render.active_faults(scn["vehicles"], 20.0) == ["bias 0.3/0.4/0.2"]
    lines = render.active_faults(scn["vehicles"], 30.5)
    assert lines == ["surge e=1.2 (t>30 s)", "sway e=1.15 (t>28 s)", "yaw e=0.9 (t>20 s)", "bias 0.3/0.4/0.2"]


def test_frame_times_cover_the_range():
    t = render.frame_times(render.RenderOptions(fps=10, start=0.5, end=2.0), t_end=2.0)
    np.testing.assert_allclose(t, 0.5 + np.arange(15) / 10)


def test_run_with_video_and_plots(tmp_path, capsys):
    """``auvform run SCENARIO --video --plots`` ends with a run folder holding the video and the figures."""
    text = (Path(scenario.locate("paper_case1"))).read_text().replace("duration = 100.0", "duration = 1.0")
    assert "duration = 1.0" in text
    scn_file = tmp_path / "short.toml"
    scn_file.write_text(text)
    out = tmp_path / "run"
    argv = ["run", str(scn_file), "--out", str(out), "--video", "--plots", "--fps", "10", "--size", f"{W}x{H}"]
    assert cli.main(argv) == 0
    with imageio.get_reader(out / render.VIDEO) as reader:
        assert sum(1 for _ in reader) == 10
    assert len(list((out / "figures").glob("fig*.png"))) == 7
    printed = capsys.readouterr().out
    assert "video:" in printed and "figures:" in printed


def test_run_video_rejects_bad_options_before_simulating(tmp_path, capsys):
    out = tmp_path / "never"
    assert cli.main(["run", "paper_case1", "--out", str(out), "--video", "--camera", "sideways"]) == cli.EXIT_BAD_INPUT
    assert "camera 'sideways'" in capsys.readouterr().err
    assert not out.exists()
