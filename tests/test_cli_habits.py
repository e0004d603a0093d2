"""Command-line habits: one-line usage errors from the command that was meant, closest-name hints, ``--set``,
refused empty paths and durations, and a closed standard output (issue 22, items "Options" and 7, 14)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import ROOT

from auvform_mj import cli


def main(capsys, *argv) -> tuple[int, str, str]:
    """``auvform ARGV`` in this process: (exit status, stdout, stderr); argparse's exits are caught too."""
    try:
        status = cli.main(list(argv))
    except SystemExit as exc:
        status = exc.code if isinstance(exc.code, int) else 1
    out, err = capsys.readouterr()
    return status, out, err


def one_line(err: str) -> str:
    lines = err.strip("\n").split("\n")
    assert len(lines) == 1, f"expected one line, got {len(lines)}:\n{err}"
    assert "Traceback" not in err
    return lines[0]


@pytest.mark.parametrize(
    "argv, prog, says",
    [
        (["run", "paper_case1", "--vidoe"], "auvform run", "did you mean --video?"),
        (["run"], "auvform run", "required: scenario"),
        (["check", "paper_case1", "--max-memory"], "auvform check", "--max-memory"),
        (["render", "x", "--fps", "fast"], "auvform render", "--fps"),
        (["sweep", "paper_case1", "--engine", "warp"], "auvform sweep", "--engine"),
        ([], "auvform", "required: command"),
        (["nosuchcommand"], "auvform", "nosuchcommand"),
    ],
)
def test_usage_errors_are_one_line_from_the_command_meant(capsys, argv, prog, says):
    # Before: argparse's 2-6 line usage block, and an unknown option of `run` was refused by the top-level
    # parser, with the top-level usage.
    status, _, err = main(capsys, *argv)
    line = one_line(err)
    assert status == cli.EXIT_BAD_INPUT
    assert line.startswith(f"{prog}: error: "), line
    assert says in line and f"(see '{prog} --help')" in line, line


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "paper_case1", "--out", ""],
        ["render", "renders/x", "--out", " "],
        ["plot", "renders/x", "--out", ""],
        ["sweep", "paper_case1", "--out", ""],
        ["study", "fixed_time", "--out", ""],
    ],
)
def test_an_empty_out_is_refused_not_taken_for_the_default(capsys, argv, no_simulation):
    status, _, err = main(capsys, *argv)
    line = one_line(err)
    assert status == cli.EXIT_BAD_INPUT and "--out" in line and "expected a path" in line, line
    assert no_simulation == []


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "ten"])
def test_tune_baselines_refuses_a_duration_that_is_not_a_positive_time(capsys, value):
    status, _, err = main(capsys, "tune-baselines", "--duration", value)
    line = one_line(err)
    assert status == cli.EXIT_BAD_INPUT and "--duration" in line and value in line, line


def test_a_misspelt_scenario_name_gets_the_closest_shipped_one(capsys):
    status, _, err = main(capsys, "run", "paper_cse1")
    line = one_line(err)
    assert status == cli.EXIT_BAD_INPUT and "did you mean paper_case1?" in line, line
    status, _, err = main(capsys, "check", "zzzz_nothing_like_it")  # no close name: no guess
    assert status == cli.EXIT_BAD_INPUT and "did you mean" not in one_line(err)


def test_set_overrides_keys_for_check(capsys):
    # 20 s at the paper's 1 ms step is 20,000 steps (the file's 100 s would be 100,000).
    argv = ("check", "paper_case1", "--set", "scenario.duration=20", "--set", "controller.kind=pd")
    status, out, _ = main(capsys, *argv)
    assert status == 0 and "20000 steps" in out, out


def test_set_overrides_reach_the_run_and_its_scenario_file(capsys, tmp_path):
    out_dir = tmp_path / "short"
    status, _, err = main(
        capsys, "run", "paper_case1", "--out", str(out_dir), "--set", "scenario.duration=0.05",
        "--set", "vehicles[0].eta0[0]=-7.5",
    )  # fmt: skip
    assert status == 0, err
    import tomllib

    written = tomllib.loads((out_dir / "scenario.toml").read_text())
    assert written["scenario"]["duration"] == 0.05
    assert written["vehicles"][0]["eta0"][0] == -7.5
    metrics = json.loads((out_dir / "metrics.json").read_text())
    assert metrics  # the run folder is whole


@pytest.mark.parametrize(
    "setting, says",
    [
        ("scenario.duration=-1", "scenario.duration"),
        ("scenario.duraton=1", "scenario.duraton"),
        ("noequals", "expected KEY=VALUE"),
        ("=3", "expected KEY=VALUE"),
        ("scenario.duration=", "expected KEY=VALUE"),
    ],
)
def test_a_bad_set_is_one_line_naming_it(capsys, setting, says, no_simulation):
    status, _, err = main(capsys, "run", "paper_case1", "--set", setting)
    line = one_line(err)
    assert status == cli.EXIT_BAD_INPUT and says in line, line
    assert no_simulation == []


class _ClosedPipe:
    """A standard output whose reader has gone."""

    def write(self, text):
        raise BrokenPipeError(32, "Broken pipe")

    def flush(self):
        raise BrokenPipeError(32, "Broken pipe")

    def fileno(self):
        raise ValueError("no descriptor")


def test_a_closed_stdout_ends_quietly_with_the_pipe_status(capsys, monkeypatch):
    monkeypatch.setattr(sys, "stdout", _ClosedPipe())
    status = cli.main(["list"])
    assert status == cli.EXIT_BROKEN_PIPE == 141
    assert capsys.readouterr().err == ""  # no traceback, no "internal error"


def test_list_into_a_pipe_already_closed(tmp_path):
    # `auvform list | head -1`, without the race: the read end is closed before the process writes.
    r, w = os.pipe()
    os.close(r)
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "auvform_mj", "list"], stdout=w, stderr=subprocess.PIPE, text=True, cwd=tmp_path,
            timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)},
        )  # fmt: skip
    finally:
        os.close(w)
    assert proc.returncode == cli.EXIT_BROKEN_PIPE, proc.stderr
    assert proc.stderr == "", proc.stderr
