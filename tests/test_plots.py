"""The paper's figures from run folders (auvform_mj.outputs.plots, ``auvform plot``).

Three short runs (2 s of each paper case) stand in for the paper's set-up:
the figure code reads only the run folders, so the run length changes what
the curves show, not which files are written.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from types import SimpleNamespace

import matplotlib.colors
import matplotlib.pyplot as plt
import numpy as np
import pytest

from auvform_mj import cli
from auvform_mj.config import scenario
from auvform_mj.core import faults
from auvform_mj.outputs import plots, runfolder, style
from auvform_mj.sim import metrics
from auvform_mj.sim import simulate as simulation

DURATION = 2.0
PER_RUN = [
    "fig02_trajectories.png",
    "fig03_distances.png",
    "fig08_position_errors.png",
    "fig09_velocity_errors.png",
    "fig10_control_inputs.png",
    "fig11_disturbance_auv1.png",
    "fig12_disturbance_auv2.png",
    "figS_sliding_variable.png",
]
CASES = [
    "fig04_position_errors_auv1_cases.png",
    "fig05_position_errors_auv2_cases.png",
    "fig06_velocity_errors_auv1_cases.png",
    "fig07_velocity_errors_auv2_cases.png",
]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("plots")
    folders = []
    for case in (1, 2, 3):
        scn = scenario.load(f"paper_case{case}").to_dict()
        scn["scenario"]["duration"] = DURATION
        run = simulation.simulate(scn)
        arrays = run.arrays()
        met = metrics.compute(arrays, scn, run.bounds)
        folders.append(runfolder.write_run(root / scn["scenario"]["name"], scn, arrays, met))
    return folders


def _assert_pngs(folder: Path, names: list[str]) -> None:
    written = sorted(p.name for p in folder.iterdir())
    assert written == sorted(names), written  # exactly these, and no temporary files left
    for name in names:
        data = (folder / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000  # a real figure, not an empty canvas


@pytest.mark.slow
def test_plot_one_run_writes_every_figure(runs, capsys, tmp_path):
    assert cli.main(["plot", str(runs[0])]) == 0
    _assert_pngs(runs[0] / plots.FIGURES, PER_RUN)
    out = capsys.readouterr().out
    assert f"{runs[0] / plots.FIGURES}/ (8 PNG)" in out and "comparison" not in out


@pytest.mark.slow  # 25 figures: 15-30 s on two shared cores
def test_plot_three_cases_writes_the_overlays(runs, capsys, tmp_path):
    out = tmp_path / "overlays"
    assert cli.main(["plot", *map(str, runs), "--out", str(out)]) == 0
    for r in runs:
        _assert_pngs(r / plots.FIGURES, PER_RUN)
    _assert_pngs(out, CASES)
    assert f"comparison figures: {out}/ (4 PNG)" in capsys.readouterr().out


def test_default_overlay_folder(runs):
    """Figs. 4-7 of the paper's three cases go to paper_figures/ beside the runs."""
    loaded = [plots.load_run(r) for r in runs]
    assert plots.default_cases_folder(runs, loaded) == runs[0].parent.resolve() / "paper_figures"
    assert plots.default_cases_folder(runs[:2], loaded[:2]) == runs[0].parent.resolve() / "comparison_figures"
    assert plots.comparable(loaded) and not plots.comparable(loaded[:1])


def test_plot_not_a_run_folder_is_one_line_exit_2(tmp_path, capsys):
    assert cli.main(["plot", str(tmp_path)]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a run folder" in err[0]


def _with_events(run: plots.Run, events: dict[str, list[dict]]) -> plots.Run:
    """The run with other fault events (the figures read faults from the scenario only)."""
    doc = run.scenario.to_dict()
    for v in doc["vehicles"]:
        v["faults"]["events"] = events.get(v["name"], [])
    return dataclasses.replace(run, scenario=scenario.Scenario.from_dict(doc))


#: Follower-only and leader faults at distinct times (2 s runs): whose onsets appear where.
EVENTS = {
    "auv1": [{"after": 0.5, "channel": "yaw", "effectiveness": 0.9}],
    "auv2": [{"after": 1.0, "channel": "sway", "bias": 5.0}],
    "auv3": [{"after": 1.5, "channel": "surge", "effectiveness": 1.2}],  # the leader
}


def _fault_lines(fig) -> set[float]:
    """x of every fault-onset mark on the figure's data axes."""
    return {
        round(float(line.get_xdata()[0]), 9)
        for ax in fig.axes
        for line in ax.get_lines()
        if line.get_gid() == plots.FAULT_GID
    }


def _strip_texts(fig) -> list:
    return [t for ax in fig.axes if not ax.axison for t in ax.texts]


def test_fault_markers_are_per_vehicle(runs):
    """A follower's figure marks only its own onsets, at the loop's step times k h (0.501 s for
    "after 0.5"); the followers' figures mark the followers' onsets and never the leader's."""
    run = _with_events(plots.load_run(runs[0]), EVENTS)
    on = {name: faults.fault_onsets(run.scenario.vehicles, run.timestep, vehicle=name)[0][0] for name in EVENTS}
    assert on == {"auv1": pytest.approx(0.501), "auv2": pytest.approx(1.001), "auv3": pytest.approx(1.501)}
    i1, i2 = run.names.index("auv1"), run.names.index("auv2")
    for i, name in ((i1, "auv1"), (i2, "auv2")):
        fig = plots.draw_disturbance(run, i)
        assert _fault_lines(fig) == {round(on[name], 9)}, name
        assert [t.get_text().strip() for t in _strip_texts(fig)] == [
            faults.fault_onsets(run.scenario.vehicles, run.timestep, vehicle=name)[0][1]
        ]
        plt.close(fig)
    for fig in (
        plots.draw_errors(run, "x1"),
        plots.draw_controls(run),
        plots.draw_distances(run),
        plots.draw_sliding(run),
    ):
        assert _fault_lines(fig) == {round(on["auv1"], 9), round(on["auv2"], 9)}
        labels = sorted(t.get_text().strip() for t in _strip_texts(fig))
        assert labels == ["auv1: yaw e=0.9", "auv2: sway bias=5"]  # named: not every shown vehicle has it
        plt.close(fig)
    # The same event on every follower is one grey mark, without names.
    shared = _with_events(run, {"auv1": EVENTS["auv1"], "auv2": EVENTS["auv1"]})
    assert plots.figure_onsets([shared], ["auv1", "auv2"]) == [plots.Onset(pytest.approx(0.501), "yaw e=0.9", "0.35")]
    # Figs. 4-7: one follower's onsets over the runs.
    assert [o.label for o in plots.figure_onsets([run, shared], ["auv2"])] == ["yaw e=0.9", "sway bias=5"]


def test_fault_labels_sit_in_a_strip_clear_of_each_other_and_of_the_curves(runs):
    """Crowded onsets (0.50, 0.55, 0.60 s on a 2 s axis): the labels are in the strip above
    the axes (no label on a data axes) and no two of their boxes overlap."""
    run = _with_events(
        plots.load_run(runs[0]),
        {
            n: [
                {"after": a, "channel": c, "effectiveness": 1.1}
                for a, c in ((0.5, "yaw"), (0.55, "sway"), (0.6, "surge"))
            ]
            for n in ("auv1", "auv2", "auv3")
        },
    )
    fig = plots.draw_errors(run, "x1")
    fig.canvas.draw()
    data_axes = [ax for ax in fig.axes if ax.axison]
    assert all(not ax.texts for ax in data_axes if ax.get_yscale() == "linear")
    labels = [t for t in _strip_texts(fig) if "e=1.1" in t.get_text()]
    assert len(labels) == 3
    boxes = [t.get_window_extent() for t in labels]
    for a in range(3):
        for b in range(a):
            assert not boxes[a].overlaps(boxes[b]), (labels[a].get_text(), labels[b].get_text())
        top = max(ax.get_window_extent().y1 for ax in data_axes)
        assert boxes[a].y0 >= top  # above every data axes
    plt.close(fig)


def _synthetic(t: np.ndarray, x1: np.ndarray, tol: float = 0.01) -> plots.Run:
    """A one-follower run with the given ``x1`` (T, 2, 3), for the window and floor tests."""
    n = len(t)
    series = {k: np.zeros((n, 2, 3)) for k in ("eta", "eta_d", "x2", "s", "d_hat", "d_true", "tau_cmd", "tau_applied")}
    series["x1"] = x1
    # Only what the figures read of a scenario: the tolerance, the timestep and the (empty) fault timeline.
    scn = SimpleNamespace(
        output=SimpleNamespace(settle_tol=tol),
        scenario=SimpleNamespace(timestep=0.001),
        vehicles=[SimpleNamespace(name=n_, faults=SimpleNamespace(events=())) for n_ in ("f", "L")],
    )
    return plots.Run(Path("."), "synthetic", scn, t, series, ["f", "L"], ["follower", "leader"])


def test_zoom_window_follows_the_settling():
    """Twice the time |x1| first stays under settle_tol, floored at 5 s and capped at the run."""
    t = np.linspace(0.0, 40.0, 4001)  # 0.01 s samples

    def run_settling_at(ts: float) -> plots.Run:
        x1 = np.zeros((len(t), 2, 3))
        x1[:, 0, 0] = np.where(t < ts, 0.5, 0.001)  # above tol (0.01 m) until ts, then under it
        return _synthetic(t, x1)

    assert plots._zoom_window([run_settling_at(4.0)]) == pytest.approx(8.0, abs=0.011)  # one sample of slack
    assert plots._zoom_window([run_settling_at(1.0)]) == 5.0  # the floor
    assert plots._zoom_window([run_settling_at(30.0)]) == 40.0  # the run's end
    # Several runs: the slowest one sets the window.
    assert plots._zoom_window([run_settling_at(1.0), run_settling_at(6.0)]) == pytest.approx(12.0, abs=0.011)


def test_log_panels_mark_the_display_floor_only_where_values_hit_it():
    t = np.linspace(0.0, 10.0, 1001)
    x1 = np.zeros((len(t), 2, 3))
    x1[:, 0, 0] = 1e-3 * np.exp(-t)  # never below 1e-9: no floor mark on row 0
    x1[:, 0, 1] = np.where(t < 5.0, 1e-3, 0.0)  # exact zeros from 5 s: drawn at the floor, marked
    x1[:, 0, 2] = 1e-6
    fig = plots.draw_errors(_synthetic(t, x1), "x1")
    log_axes = [ax for ax in fig.axes if ax.axison and ax.get_yscale() == "log"]
    marked = [
        any(line.get_ydata()[0] == plots.LOG_FLOOR for line in ax.get_lines() if len(line.get_ydata()) == 2)
        for ax in log_axes
    ]
    assert marked == [False, True, False]
    assert log_axes[1].get_ylim()[0] < plots.LOG_FLOOR  # the band below the floor is in view
    assert any("display floor" in txt.get_text() for txt in log_axes[1].texts)
    plt.close(fig)


def test_fig02_leader_reference_is_drawn_above_the_leader_path(runs):
    run = plots.load_run(runs[0])
    fig = plots.draw_trajectories(run)
    ax = fig.axes[0]
    lines = {line.get_label(): line for line in ax.get_lines()}
    ref, leader = lines["leader reference"], lines[f"{run.names[run.leader]} (leader)"]
    assert ref.get_zorder() > leader.get_zorder()
    assert ref.get_linestyle() != leader.get_linestyle() and ref.get_color() != leader.get_color()
    plt.close(fig)


def test_fig03_shows_the_follower_follower_distance(runs):
    run = plots.load_run(runs[0])
    fig = plots.draw_distances(run)
    ax = [a for a in fig.axes if a.axison][0]
    line = {ln.get_label(): ln for ln in ax.get_lines()}["auv1 to auv2 (followers)"]
    eta = run.series["eta"]
    i, j = run.names.index("auv1"), run.names.index("auv2")
    np.testing.assert_array_equal(line.get_ydata(), np.linalg.norm(eta[:, i, :2] - eta[:, j, :2], axis=1))
    plt.close(fig)


def test_fig10_transient_is_scaled_past_the_start_up_peak():
    """A start-up peak of 1000 N over signals of 10 N: the transient panel is scaled to the signals
    after it, where a 0.5 N gap between command and applied spans > 1 % of the axis (it would be
    0.03 % at the peak's scale), and an inset keeps the whole transient, peak included."""
    t = np.linspace(0.0, 10.0, 1001)
    run = _synthetic(t, np.zeros((len(t), 2, 3)))  # settled at once: the transient window is 5 s
    cmd = np.zeros((len(t), 2, 3))
    cmd[:, 0, :] = (1000.0 * np.exp(-t / 0.1) + 10.0 * np.sin(t))[:, None]
    run.series["tau_cmd"], run.series["tau_applied"] = cmd, cmd + 0.5
    fig = plots.draw_controls(run)
    grid = [a for a in fig.axes if a.get_subplotspec() is not None and a.axison]
    a0 = max(grid, key=lambda a: (a.get_position().y1, -a.get_position().x0))  # top left
    assert a0.get_xlim() == (0.0, 5.0)
    lo, hi = a0.get_ylim()
    assert 0.5 / (hi - lo) > 0.01
    insets = [a for a in fig.axes if a.get_subplotspec() is None]
    assert len(insets) == 3  # one per transient panel
    assert any(i.get_ylim()[0] <= cmd.min() and i.get_ylim()[1] >= cmd.max() + 0.5 for i in insets)
    plt.close(fig)


def test_plots_module_does_not_import_mujoco():
    """plots reads run folders only; the renderer and the plant are the MuJoCo doors."""
    import subprocess

    code = "import sys, auvform_mj.outputs.plots; sys.exit('mujoco' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_vehicle_colours_are_distinct():
    assert plots.vehicle_rgb is style.vehicle_rgb  # one palette for figures, video and Rerun
    rgb = np.array([style.vehicle_rgb(i) for i in range(len(style.VEHICLE_COLOURS))])
    d = np.linalg.norm(rgb[:, None] - rgb[None], axis=2) + np.eye(len(rgb))
    assert d.min() > 0.15


def _per_run_figures(run: plots.Run):
    """Every per-run figure of ``run`` (a matplotlib Figure each), drawn as plot_run draws them."""
    yield plots.draw_trajectories(run)
    yield plots.draw_distances(run)
    yield plots.draw_errors(run, "x1")
    yield plots.draw_errors(run, "x2")
    yield plots.draw_controls(run)
    for i in run.followers:
        yield plots.draw_disturbance(run, i)
    yield plots.draw_sliding(run)


def _data_lines(ax):
    """The curves of ``ax``: its lines less the fault marks."""
    return [ln for ln in ax.get_lines() if ln.get_gid() != plots.FAULT_GID and len(ln.get_xdata()) > 2]


def _title(fig) -> str:
    return fig._suptitle.get_text() if fig._suptitle is not None else fig.axes[0].get_title()


def _display_path(line):
    return line.get_transform().transform_path(line.get_path())


def _mirror_run(run: plots.Run) -> plots.Run:
    """``run`` with the second follower's series replaced by the first's: every curve of one hides the other's."""
    a, b = run.followers[:2]
    series = {k: v.copy() for k, v in run.series.items()}
    for v in series.values():
        if v.ndim == 3 and v.shape[1] == len(run.names):
            v[:, b] = v[:, a]
    return dataclasses.replace(run, series=series)


def _assert_styles_differ(fig, colours: tuple[str, str]) -> int:
    """Two followers' curves (by colour) never share a line style in any axes; returns the axes checked."""
    checked = 0
    for ax in fig.axes:
        by_colour: dict[str, set] = {c: set() for c in colours}
        for ln in _data_lines(ax):
            c = matplotlib.colors.to_hex(ln.get_color())
            if c in by_colour:
                by_colour[c].add(ln.get_linestyle())
        if all(by_colour.values()):
            checked += 1
            assert by_colour[colours[0]].isdisjoint(by_colour[colours[1]]), (_title(fig), by_colour)
    return checked


def _assert_legends_clear(fig) -> None:
    """A figure-level legend lies outside every data axes; a legend inside one has no curve through it."""
    data_axes = [ax for ax in fig.axes if ax.axison and ax.get_lines()]
    for leg in fig.legends:
        box = leg.get_window_extent()
        for ax in data_axes:
            assert not box.overlaps(ax.get_window_extent()), _title(fig)
    for ax in data_axes:
        leg = ax.get_legend()
        if leg is not None:
            box = leg.get_window_extent()
            for ln in _data_lines(ax):
                assert not _display_path(ln).intersects_bbox(box, filled=False), (_title(fig), ln.get_label())


def _assert_insets_clear(fig) -> int:
    """Each inset sits where no curve of its panel passes, with tick labels of 8 pt; returns the insets."""
    insets = [a for a in fig.axes if a.get_subplotspec() is None]
    for ins in insets:
        parent = next(a for a in fig.axes if a.get_subplotspec() is not None and a.bbox.contains(*ins.bbox.p0))
        box = ins.get_window_extent()
        for ln in _data_lines(parent):
            assert not _display_path(ln).intersects_bbox(box, filled=False), (_title(fig), ln.get_label())
        assert min(lab.get_fontsize() for lab in ins.get_yticklabels()) >= 8
    return len(insets)


@pytest.mark.slow  # nine figures drawn: 5-20 s on two shared cores
def test_run_figures_legible_where_followers_coincide(runs):
    """Every per-run figure of a run whose two followers have the same series (the paper's
    mirror-image pair, made exact): their curves differ in line style wherever both show (fig10's
    inputs hid auv1 under auv2); no legend sits over data (figs. 11-12's covered d_x at 37-45 s);
    fig10's insets cover no curve, the start-up peak included, and have legible ticks."""
    run = _mirror_run(plots.load_run(runs[0]))
    colours = tuple(matplotlib.colors.to_hex(style.vehicle_colour(i)) for i in run.followers[:2])
    checked = insets = 0
    for fig in _per_run_figures(run):
        fig.canvas.draw()
        checked += _assert_styles_differ(fig, colours)
        _assert_legends_clear(fig)
        insets += _assert_insets_clear(fig)
        plt.close(fig)
    assert checked >= 20 and insets >= 1  # figs 2, 3, 8, 9, 10 and S: every panel with both followers


def test_fig10_insets_clear_of_a_dominant_start_up_peak():
    """The start-up peak of test_fig10_transient_is_scaled_past_the_start_up_peak, 100 x the signal:
    the insets avoid the peak's path through the panel."""
    t = np.linspace(0.0, 10.0, 1001)
    run = _synthetic(t, np.zeros((len(t), 2, 3)))
    cmd = np.zeros((len(t), 2, 3))
    cmd[:, 0, :] = (1000.0 * np.exp(-t / 0.1) + 10.0 * np.sin(t))[:, None]
    run.series["tau_cmd"], run.series["tau_applied"] = cmd, cmd + 0.5
    fig = plots.draw_controls(run)
    fig.canvas.draw()
    assert _assert_insets_clear(fig) == 3
    plt.close(fig)
