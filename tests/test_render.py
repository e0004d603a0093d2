"""Offscreen video of a recorded run (auvform_mj.outputs.render, ``auvform render``).

The run is 2 s of paper case 2, where the followers start 4 m behind their
desired poses and visibly move. Rendering runs on the headless GL backend the
machine has (Mesa's EGL; ``.ci/run`` installs it), so these tests do not skip.
"""

from __future__ import annotations

import ctypes.util
import json
import os
import subprocess
import sys
from functools import partial
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest
from conftest import HANG_S

from auvform_mj import cli
from auvform_mj.config import scenario
from auvform_mj.core.faults import FaultSchedule, fault_events
from auvform_mj.outputs import render, runfolder, style
from auvform_mj.outputs.render import decorations, overlay
from auvform_mj.sim import metrics
from auvform_mj.sim import simulate as simulation

FPS, W, H, DURATION = 10, 320, 240, 2.0
#: What ``auvform render RUN`` names the video of the options the fixture uses.
NAMED = f"video_top_{W}x{H}_0-{DURATION:g}s.mp4"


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
    path = run_dir / NAMED
    with imageio.get_reader(path) as reader:
        frames = [np.asarray(f) for f in reader]
    return path, frames


def test_video_decodes_to_the_expected_frames(video, run_dir):
    path, frames = video
    # Frames sit at k / fps for k = 0 .. duration * fps - 1.
    assert len(frames) == round(DURATION * FPS)
    assert all(f.shape == (H, W, 3) for f in frames)
    # Written under a temporary name, then renamed: nothing else is left behind.
    assert [p.name for p in run_dir.iterdir() if "video" in p.name] == [NAMED]


@pytest.mark.slow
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


def _fails_to_encode(run_dir: Path) -> tuple[str, list[str]]:
    """Render half a second to ``failed.mp4``; the EncoderError's message and what is left in the folder."""
    from auvform_mj.outputs.render import encoder

    out = run_dir / "failed.mp4"
    with pytest.raises(encoder.EncoderError) as err:
        render.render_video(run_dir, render.RenderOptions(fps=FPS, width=W, height=H, end=0.5), out=out)
    return str(err.value), [p.name for p in run_dir.iterdir() if "failed" in p.name]


def test_an_encoder_that_refuses_its_options_is_an_error_and_leaves_no_video(run_dir, monkeypatch):
    """ffmpeg exits at once (an unknown x264 preset) while frames are being written:
    the writer thread's broken pipe surfaces as EncoderError with ffmpeg's own message,
    and the temporary file is removed, so nothing stands at the target."""
    from auvform_mj.outputs.render import encoder

    monkeypatch.setattr(encoder, "X264_PARAMS", ("-preset", "no-such-preset", "-crf", "27"))
    message, left = _fails_to_encode(run_dir)
    assert "exit status" in message and "no-such-preset" in message.lower()
    assert left == []


def test_an_encoder_failing_at_the_end_is_an_error_not_a_renamed_broken_file(run_dir, monkeypatch, tmp_path):
    """An ffmpeg that reads every frame and then exits 1 (as on a full disk while it finishes
    the file): its exit status is checked, so the render fails instead of renaming the file into place."""
    import imageio_ffmpeg

    fake = tmp_path / "ffmpeg"
    fake.write_text("#!/bin/sh\ncat > /dev/null\necho 'No space left on device (fake)' >&2\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setattr(imageio_ffmpeg, "get_ffmpeg_exe", lambda: str(fake))
    message, left = _fails_to_encode(run_dir)
    assert "exit status 1" in message and "No space left on device (fake)" in message
    assert left == []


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
        timeout=HANG_S,
    )
    assert proc.returncode == cli.EXIT_BAD_INPUT
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "no OpenGL backend" in lines[0]
    assert "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0" in lines[0]


def test_active_faults_follow_the_event_times():
    scn = scenario.load("paper_case1")
    h, vehicles = scn.scenario.timestep, scn.vehicles
    # Every line names its vehicles (all three share these faults) and the bias its units.
    bias = ["auv1, auv2, auv3:", "  bias 0.3 N, 0.4 N, 0.2 N m"]
    assert render.active_faults(vehicles, h, 0.0) == bias
    # "after t0" applies from the first step k with k h > t0 (docs/model.md §4): 20.001 s for 20 s.
    assert render.active_faults(vehicles, h, 20.0) == bias
    assert render.active_faults(vehicles, h, 20.0009) == bias
    assert render.active_faults(vehicles, h, 20.001) == [bias[0], "  yaw x0.9 from 20.001 s", bias[1]]
    lines = render.active_faults(vehicles, h, 30.5)
    assert lines == [
        bias[0],
        "  surge x1.2 from 30.001 s",
        "  sway x1.15 from 28.001 s",
        "  yaw x0.9 from 20.001 s",
        bias[1],
    ]
    terse = render.active_faults(vehicles, h, 30.5, terse=True)
    assert terse == ["auv1,auv2,auv3: surge x1.2 sway x1.15 yaw x0.9 bias"]


def test_fault_lines_group_vehicles_by_their_faults():
    scn = scenario.load("paper_case1").replace(
        "vehicles[0].faults.events", [{"after": 0.0, "channel": "sway", "effectiveness": 0.5}]
    )
    lines = render.active_faults(scn.vehicles, scn.scenario.timestep, 0.5)
    assert lines == [
        "auv1:",
        "  sway x0.5 from 0.001 s",
        "  bias 0.3 N, 0.4 N, 0.2 N m",
        "auv2, auv3:",
        "  bias 0.3 N, 0.4 N, 0.2 N m",
    ]


def test_overlay_faults_switch_at_the_loops_step():
    """The overlay's fault stretch at t is the loop's schedule entry of the step holding t, for
    every onset, at the onset step time k h and one step before it (follower-only events here)."""
    scn = scenario.load("paper_case1").replace(
        "vehicles[0].faults.events",
        [{"after": 0.3, "channel": "sway", "bias": 5.0}, {"after": 0.0305, "channel": "yaw", "effectiveness": 0.5}],
    )
    h = scn.scenario.timestep
    assert h == 0.001
    ft = render.FaultText(scn.vehicles, h)
    sched = FaultSchedule.from_vehicles(scn.vehicles, h)
    events = fault_events(scn.vehicles, h)
    assert [e.step for e in events if e.name == "auv1"] == [31, 301]  # 0.3 / 0.001 lands a hair under 300
    for e in events:
        for k in (e.step - 1, e.step, e.step + 1):
            assert ft.entry_at(k * h) == sched.index(k), (e, k)
    assert "  bias 0.3 N, 5 N, 0.2 N m" not in ft.lines(ft.entry_at(0.3))  # step 300 still runs without it
    assert "  bias 0.3 N, 5 N, 0.2 N m" in ft.lines(ft.entry_at(0.301))


def test_frame_times_cover_the_range():
    t = render.frame_times(render.RenderOptions(fps=10, start=0.5, end=2.0), t_end=2.0)
    np.testing.assert_allclose(t, 0.5 + np.arange(15) / 10)


@pytest.mark.slow  # a run, a video and eight figures: about 7 s
def test_run_with_video_and_plots(tmp_path, capsys):
    """``auvform run SCENARIO --video --plots`` ends with a run folder holding the video and the figures."""
    text = (Path(scenario.locate("paper_case1"))).read_text().replace("duration = 100.0", "duration = 1.0")
    assert "duration = 1.0" in text
    scn_file = tmp_path / "short.toml"
    scn_file.write_text(text)
    out = tmp_path / "run"
    argv = ["run", str(scn_file), "--out", str(out), "--video", "--plots", "--fps", "10", "--size", f"{W}x{H}"]
    assert cli.main(argv) == 0
    with imageio.get_reader(out / render.VIDEO) as reader:  # run --video keeps writing video.mp4
        assert sum(1 for _ in reader) == 10
    assert len(list((out / "figures").glob("fig*.png"))) == 8
    printed = capsys.readouterr().out
    assert "video:" in printed and "figures:" in printed


def test_run_video_rejects_bad_options_before_simulating(tmp_path, capsys):
    out = tmp_path / "never"
    assert cli.main(["run", "paper_case1", "--out", str(out), "--video", "--camera", "sideways"]) == cli.EXIT_BAD_INPUT
    assert "camera 'sideways'" in capsys.readouterr().err
    assert not out.exists()


# ------------------------------------------------------------ render never destroys a result (issue 13.1)
def _mtime_and_bytes(path: Path) -> tuple[int, bytes]:
    return path.stat().st_mtime_ns, path.read_bytes()


def test_render_writes_a_new_name_and_never_overwrites_without_force(run_dir, capsys):
    """``render`` leaves the run's video.mp4 alone, names its file after camera, size and range,
    refuses (exit 2, one line) to replace an existing video, and replaces it with --force."""
    run_video = run_dir / render.VIDEO
    run_video.write_bytes(b"the run's own 100 s video")
    argv = [
        "render",
        str(run_dir),
        "--fps",
        "5",
        "--size",
        "64x48",
        "--camera",
        "chase",
        "--start",
        "0.2",
        "--end",
        "0.6",
    ]
    assert cli.main(argv) == 0
    named = run_dir / "video_chase_64x48_0.2-0.6s.mp4"
    assert named.is_file() and run_video.read_bytes() == b"the run's own 100 s video"
    before = _mtime_and_bytes(named)
    capsys.readouterr()
    assert cli.main(argv) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(named) in err[0] and "--force" in err[0]
    assert _mtime_and_bytes(named) == before
    # --out onto an existing video is refused the same way; --force replaces it.
    assert cli.main([*argv[:2], "--out", str(run_video), *argv[2:]]) == cli.EXIT_BAD_INPUT
    assert run_video.read_bytes() == b"the run's own 100 s video"
    assert cli.main([*argv, "--out", str(run_video), "--force"]) == 0
    with imageio.get_reader(run_video) as reader:
        assert sum(1 for _ in reader) == 2  # 0.2 s and 0.4 s at 5 fps
    run_video.unlink()
    named.unlink()


def test_video_name_is_camera_size_and_range():
    opts = render.RenderOptions(width=640, height=480, camera="chase", start=0.0, end=10.0)
    assert render.video_name(opts, t_end=100.0) == "video_chase_640x480_0-10s.mp4"
    # An open end is the run's end.
    assert render.video_name(render.RenderOptions(camera="top_fixed"), 100.0) == "video_top_fixed_1280x720_0-100s.mp4"


# ------------------------------------------------------------ what a frame shows (issue 13.11)
def _overlaps(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])


@pytest.mark.parametrize("camera", ["top", "chase"])
def test_hull_labels_never_cover_a_hull(run_dir, camera):
    """At the end of the run (the formation settled and tight) every label box lies clear of
    every hull's screen box and of the other labels."""
    with render.Replay(run_dir, render.RenderOptions(width=640, height=480, camera=camera)) as rp:
        t = rp.t_end
        rp.frame(t)
        eta = rp.state_at(t).eta
        pos, boxes, _ = rp.label_layout(eta, np.zeros((0, 4)))
        labels = [np.array([x, y, x + sp.size[0], y + sp.size[1]], float) for (x, y), sp in zip(pos, rp._label_sprites)]
    for i, lb in enumerate(labels):
        for j, hb in enumerate(boxes):
            assert not _overlaps(lb, hb), (camera, rp.names[i], rp.names[j])
        for k in range(i):
            assert not _overlaps(lb, labels[k])
        if i != rp.leader:  # and beside its own hull: within the 5 px gap (+1 px rounding), not just anywhere
            gap_x = max(boxes[i, 0] - lb[2], lb[0] - boxes[i, 2], 0.0)
            gap_y = max(boxes[i, 1] - lb[3], lb[1] - boxes[i, 3], 0.0)
            assert max(gap_x, gap_y) <= 6.0, (camera, rp.names[i], gap_x, gap_y)


def test_label_placement_moves_off_an_obstacle():
    """The first candidate (above the hull) is taken when free, the next one when an obstacle covers it."""
    anchors = np.array([[100.0, 100.0, 140.0, 110.0]])
    free = overlay.place_labels([(30, 10)], anchors, np.zeros((0, 4)), 640, 480)
    np.testing.assert_array_equal(free, [[105, 85]])  # centred above, 5 px gap
    blocked = overlay.place_labels([(30, 10)], anchors, np.array([[90.0, 70.0, 150.0, 99.0]]), 640, 480)
    assert blocked[0, 1] >= 110  # below the hull, not over the obstacle


def test_top_fixed_camera_holds_still_and_frames_the_whole_run(run_dir):
    with render.Replay(run_dir, render.RenderOptions(width=160, height=120, camera="top_fixed")) as rp:
        poses = [rp.camera_path.at(t) for t in (0.0, 0.7, rp.t_end)]
        for p in poses[1:]:
            np.testing.assert_array_equal(p.lookat, poses[0].lookat)
            assert p.distance == poses[0].distance
        rp.frame(1.0)
        px = rp.project(np.column_stack([rp.eta[:, :, :2].reshape(-1, 2), np.zeros(rp.eta[:, :, 0].size)]))
    assert px[:, 0].min() > 0 and px[:, 0].max() < 160 and px[:, 1].min() > 0 and px[:, 1].max() < 120


def test_scale_bar_matches_the_projection(run_dir):
    """The bar's pixels per metre equal the projection of 1 m in the vehicles' plane (top view).
    Tolerance 1e-6 relative: both are exact pinhole geometry, in float64."""
    with render.Replay(run_dir, render.RenderOptions(width=320, height=240, camera="top")) as rp:
        rp.frame(1.0)
        pose = rp.camera_path.at(1.0)
        a, b = rp.project(np.array([[*pose.lookat[:2], 0.0], [pose.lookat[0] + 1.0, pose.lookat[1], 0.0]]))
        assert np.hypot(*(b - a)) == pytest.approx(rp.px_per_m(pose), rel=1e-6)
        length = overlay.scale_bar_length(rp.px_per_m(pose), 320)
        assert length * rp.px_per_m(pose) <= 0.18 * 320 and length in overlay.SCALE_LENGTHS


def test_legend_names_the_edges_and_the_beacon_in_their_drawn_colours(run_dir):
    with render.Replay(run_dir, render.RenderOptions(width=640, height=480)) as rp:
        vehicles, edges = rp.legend_lines()
        r_eq = rp.r_eq
    colours = dict(edges)
    assert colours["follower-follower edge"] == pytest.approx(style.FOLLOWER_EDGE[:3])
    assert colours["edge: follower on its place"] == pytest.approx(tuple(render.edge_rgba(0.0, r_eq)[:3]))
    assert colours["edge: 1 m off its place"] == pytest.approx(tuple(render.edge_rgba(0.25 * r_eq, r_eq)[:3]))
    assert dict(vehicles)["gold beacon: the leader"] == pytest.approx(style.LEADER_BEACON[:3])


def test_shape_error_is_the_distance_from_the_place_around_the_actual_leader():
    # Leader at (1, 2), off its reference (0, 0); the follower's APF offset (-4, 3), 5 m: at the
    # equilibrium radius 4 m its place is the leader's actual position plus (-3.2, 2.4).
    eta = np.array([[1.0 - 4.0, 2.0 + 3.0, 0.3], [1.0, 2.0, 0.1]])
    eta_d = np.array([[-4.0, 3.0, 0.0], [0.0, 0.0, 0.0]])
    err = decorations.shape_errors(eta, eta_d, 1, [0], 4.0)
    assert err == pytest.approx([1.0], abs=1e-12)  # 5 m out along the offset, 4 m wanted
    assert decorations.shape_errors(eta, eta_d, 1, [0], None) == pytest.approx([0.0], abs=1e-12)  # on p_l + d
    on_place = eta.copy()
    on_place[0, :2] = [1.0 - 3.2, 2.0 + 2.4]
    assert decorations.shape_errors(on_place, eta_d, 1, [0], 4.0) == pytest.approx([0.0], abs=1e-12)
    # Green on the place, red from 25 % of the radius (1 m here) off it.
    np.testing.assert_allclose(render.edge_rgba(0.0, 4.0), [0.2, 0.95, 0.3, 1.0], rtol=1e-6)
    np.testing.assert_allclose(render.edge_rgba(1.0, 4.0), [1.0, 0.35, 0.3, 1.0], rtol=1e-6)


def test_overlay_number_and_edge_colours_agree(run_dir):
    """The overlay's formation shape error is the largest of the followers' shape errors, the very
    numbers that colour their edges; the tracking error x1 is a row of its own, labelled so.
    (Paper case 2 at 1 s: the followers' references are still far from the APF radius.)"""
    drawn: list[np.ndarray] = []
    with render.Replay(run_dir, render.RenderOptions(width=640, height=480)) as rp:
        st = rp.state_at(1.0)
        errs = decorations.shape_errors(st.eta, st.eta_d, rp.leader, rp.followers, rp.r_eq)
        dec = rp.decorations
        dec.line = lambda a, b, rgba, width: drawn.append(np.asarray(rgba))
        dec.edges(st.eta, st.eta_d)
        rows = dict(rp.overlay_rows(1.0, st))
    assert st.shape_err == errs.max() and st.shape_err > 0.2  # 0.2 m: 20 % of the red mark
    for e, rgba in zip(errs, drawn):  # the leader-follower edges come first
        np.testing.assert_array_equal(rgba, render.edge_rgba(float(e), rp.r_eq))
    assert rows["formation shape error"] == f"{st.shape_err:.3f} m"
    assert rows["tracking error"].startswith(f"{st.err:.3f} m" if st.err >= 0.1 else f"{st.err * 1000:.1f} mm")
    assert "max formation error" not in rows


def test_overlay_sprites_are_captured_when_first_shown(run_dir):
    """Set-up draws only what every frame shows (a short clip paid for every fault box and all nine
    scale figures, two full-frame readbacks each, in each process of a split render)."""
    with render.Replay(run_dir, render.RenderOptions(width=640, height=480)) as rp:
        assert rp._fault_sprites == {} and rp._scale_sprites == {}
        rp.frame(0.0)
        assert list(rp._fault_sprites) == [rp.faults.entry_at(0.0)] and len(rp._scale_sprites) == 1
        first = rp.frame(0.5).copy()
        assert len(rp._fault_sprites) == 1  # the same stretch: nothing captured again
    with render.Replay(run_dir, render.RenderOptions(width=640, height=480)) as rp:  # captured in another order
        rp.frame(1.9)
        np.testing.assert_array_equal(rp.frame(0.5), first)
        # A capture read back as a band of rows is the whole-frame capture, placed the same.
        H, px = 480, rp.font_px
        for draw, rows in ((rp._draw_camera_name, (H - 3 * px, H)), (partial(rp._draw_faults, ["x"]), (0, 4 * px))):
            whole, band = rp._capture(draw), rp._capture(draw, rows)
            assert (band.x0, band.y0) == (whole.x0, whole.y0) and band.size == whole.size
            np.testing.assert_array_equal(band.rgb, whole.rgb)
            np.testing.assert_array_equal(band.alpha, whole.alpha)


def test_sea_floor_is_one_depth_in_video_scene_and_rerun(run_dir):
    """models/scene.xml's floor (z = -4) is what the video and the Rerun scene both draw."""
    from auvform_mj.outputs import rerun as rerun_out

    scn = scenario.load(run_dir / runfolder.SCENARIO)
    with render.Replay(run_dir, render.RenderOptions(width=64, height=48)) as rp:
        video_z = rp._floor_z
    scene = rerun_out.Scene.from_scenario(scn, scenario.dumps(scn))
    assert video_z == scene.floor_z == -style.SEAFLOOR_DEPTH == -4.0
    assert scene.floor_center[2] + scene.floor_half[2] == pytest.approx(-4.0, abs=1e-12)


def test_a_render_split_over_two_processes_is_the_single_render(run_dir, video, tmp_path):
    """Two halves drawn at once (the second by a child process) and joined without re-encoding: the first
    half decodes to the single render's very frames; the second, whose encoder starts afresh at the join,
    to those of a single render that starts there. Nothing but the video is left behind."""
    _, single = video
    out = tmp_path / "split.mp4"
    opts = render.RenderOptions(fps=FPS, width=W, height=H, end=DURATION)
    res = render.render_video(run_dir, opts, out=out, parts=2)
    half = res.frames // 2
    later = render.render_video(
        run_dir,
        render.RenderOptions(fps=FPS, width=W, height=H, start=half / FPS, end=DURATION),
        out=tmp_path / "later.mp4",
        parts=1,
    )

    def frames(path):
        with imageio.get_reader(path) as reader:
            return [np.asarray(f) for f in reader]

    split, second = frames(out), frames(later.path)
    assert res.frames == len(split) == len(single) == round(DURATION * FPS) and len(second) == len(split) - half
    assert all(np.array_equal(a, b) for a, b in zip(split[:half], single[:half]))
    assert all(np.array_equal(a, b) for a, b in zip(split[half:], second))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["later.mp4", "split.mp4"]


def test_the_second_half_starts_first_and_goes_when_this_process_cannot_render(run_dir, tmp_path, monkeypatch):
    """The child is started from the frame count alone, before this process sets up its own Replay; when
    that setup fails, the child is killed and nothing of the render is left."""
    from auvform_mj.outputs.render import replay

    started = []
    enter = replay._Part.__enter__

    def spy(self):
        started.append(enter(self))
        return started[-1]

    def broken(self, folder, options=None):
        assert started and started[0].child.poll() is None  # the child already runs
        raise render.RenderError("this process's GL context failed")

    monkeypatch.setattr(replay._Part, "__enter__", spy)
    monkeypatch.setattr(replay.Replay, "__init__", broken)
    out = tmp_path / "videos" / "v.mp4"
    with pytest.raises(render.RenderError, match="GL context failed"):
        render.render_video(run_dir, render.RenderOptions(fps=FPS, width=W, height=H, end=DURATION), out=out, parts=2)
    assert started[0].child.returncode is not None  # ended (killed), not left running
    assert list((tmp_path / "videos").iterdir()) == []


def test_joining_parts_that_are_not_videos_is_an_encoder_error(tmp_path):
    bad = tmp_path / "1.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(render.encoder.EncoderError, match="concat"):
        render.encoder.concat([bad, bad], tmp_path / "out.mp4")


def test_a_failing_second_half_is_the_same_error_in_the_parent(tmp_path, capsys):
    from auvform_mj.outputs.render import part, replay

    json_options = json.dumps(vars(render.RenderOptions()))
    assert part.main([str(tmp_path / "missing"), json_options, "0", "1", str(tmp_path / "2.mp4")]) == part.USER_ERROR
    line = capsys.readouterr().err.strip()
    assert "\n" not in line and line.startswith("FileNotFoundError: ")
    assert isinstance(replay._part_failure(part.USER_ERROR, "RenderError: size 1x1: bad"), render.RenderError)
    err = replay._part_failure(part.USER_ERROR, "EncoderError: ffmpeg (libx264) failed")
    assert isinstance(err, render.encoder.EncoderError) and str(err) == "ffmpeg (libx264) failed"
    bug = replay._part_failure(1, "Traceback (most recent call last):\n  ...\nZeroDivisionError: division by zero")
    assert isinstance(bug, RuntimeError) and "ZeroDivisionError" in str(bug) and "Traceback" in str(bug)


@pytest.mark.parametrize("parts", [1, 2])
def test_render_progress_is_the_fraction_of_frames_done(run_dir, tmp_path, parts):
    seen: list[float] = []
    opts = render.RenderOptions(fps=FPS, width=W, height=H, end=DURATION)
    render.render_video(run_dir, opts, out=tmp_path / "v.mp4", progress=seen.append, parts=parts)
    assert seen and all(0.0 < f <= 1.0 for f in seen) and seen[-1] == 1.0
    assert seen == sorted(seen)  # it only goes forward
