"""The paper's figures from run folders (auvform_mj.outputs.plots, ``auvform plot``).

Three short runs (2 s of each paper case) stand in for the paper's set-up:
the figure code reads only the run folders, so the run length changes what
the curves show, not which files are written.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from auvform_mj import cli
from auvform_mj.sim import metrics
from auvform_mj.outputs import plots
from auvform_mj.outputs import runfolder
from auvform_mj.config import scenario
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


def test_plot_one_run_writes_every_figure(runs, capsys, tmp_path):
    assert cli.main(["plot", str(runs[0])]) == 0
    _assert_pngs(runs[0] / plots.FIGURES, PER_RUN)
    out = capsys.readouterr().out
    assert f"{runs[0] / plots.FIGURES}/ (7 PNG)" in out and "comparison" not in out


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


def test_fault_onsets_are_the_scenario_event_times():
    scn = scenario.load("paper_case1").to_dict()
    onsets = plots.fault_onsets(scn)
    # Every vehicle has the paper's events; they appear once per time.
    assert onsets == [(20.0, "yaw e=0.9"), (28.0, "sway e=1.15"), (30.0, "surge e=1.2")]


def test_zoom_window_follows_the_settling(runs):
    """The transient panels end at twice the time the followers' error last exceeds the tolerance, >= 5 s."""
    loaded = [plots.load_run(r) for r in runs]
    t_zoom = plots._zoom_window(loaded)
    # The runs last 2 s, shorter than the 5 s floor: the window is the whole run.
    assert t_zoom == pytest.approx(DURATION)


def test_plots_module_does_not_import_mujoco():
    """plots reads run folders only; the renderer and the plant are the MuJoCo doors."""
    import subprocess

    code = "import sys, auvform_mj.outputs.plots; sys.exit('mujoco' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_vehicle_colours_are_distinct():
    rgb = np.array([plots.vehicle_rgb(i) for i in range(len(plots.VEHICLE_COLOURS))])
    d = np.linalg.norm(rgb[:, None] - rgb[None], axis=2) + np.eye(len(rgb))
    assert d.min() > 0.15
