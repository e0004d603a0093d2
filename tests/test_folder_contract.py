"""The run folder's contract on reading (runfolder.read_run): every reader refuses a broken folder in one line.

One good folder (0.2 s of paper case 1) is copied and broken in one way per case;
each reader (the API's ``Run.load``, ``auvform plot``, ``auvform render``,
``auvform view --no-spawn``) must then exit 2 with one line naming the folder,
and never a traceback. ``render`` must refuse before it opens OpenGL.
"""

from __future__ import annotations

import io
import json
import shutil
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from conftest import SCENARIOS, short

import auvform_mj as af
from auvform_mj import cli
from auvform_mj.outputs import runfolder
from auvform_mj.outputs.render import gl
from auvform_mj.sim.simulate import simulate


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    run = simulate(short("paper_case1", 0.2))
    return run.save(tmp_path_factory.mktemp("contract") / "good")


def arrays_of(folder: Path) -> dict[str, np.ndarray]:
    with np.load(folder / runfolder.TIMESERIES) as z:
        return {k: z[k] for k in z.files}


def write_npz(folder: Path, arrays: dict, raw: dict[str, bytes] | None = None) -> None:
    """``timeseries.npz`` of ``arrays``, uncompressed as np.savez writes it; ``raw``: members given as bytes."""
    with zipfile.ZipFile(folder / runfolder.TIMESERIES, "w", zipfile.ZIP_STORED) as zf:
        for key, value in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(value), allow_pickle=True)
            zf.writestr(f"{key}.npy", buf.getvalue())
        for key, data in (raw or {}).items():
            zf.writestr(f"{key}.npy", data)


def edit(**changes) -> Callable[[Path], None]:
    """A corruption: ``timeseries.npz`` with arrays replaced (a function of the old array) or removed (None)."""

    def apply(folder: Path) -> None:
        a = arrays_of(folder)
        for key, change in changes.items():
            if change is None:
                del a[key]
            else:
                a[key] = change(a[key])
        write_npz(folder, a)

    return apply


def huge_header(folder: Path) -> None:
    """``eta``'s header claims 1e9 rows (72 GB) in front of its real 21 rows of data."""
    a = arrays_of(folder)
    eta = a.pop("eta")
    head = io.BytesIO()
    np.lib.format.write_array_header_1_0(head, {"descr": "<f8", "fortran_order": False, "shape": (10**9, 3, 3)})
    write_npz(folder, a, {"eta": head.getvalue() + eta.tobytes()})


def with_nan(key: str, index: tuple) -> Callable[[np.ndarray], np.ndarray]:
    def put(x: np.ndarray) -> np.ndarray:
        x = x.copy()
        x[index] = np.nan
        return x

    return put


def write(name: str, data: bytes | Callable[[bytes], bytes]) -> Callable[[Path], None]:
    """A corruption: file ``name`` replaced by ``data`` (or by ``data(old bytes)``)."""

    def apply(folder: Path) -> None:
        p = folder / name
        p.write_bytes(data(p.read_bytes()) if callable(data) else data)

    return apply


def metrics_edit(**changes) -> Callable[[Path], None]:
    def apply(folder: Path) -> None:
        p = folder / runfolder.METRICS
        met = json.loads(p.read_text())
        met.update(changes)
        p.write_text(json.dumps(met))

    return apply


#: (case, corruption, what the one line must say)
CORRUPTIONS = [
    ("truncated npz", write(runfolder.TIMESERIES, lambda b: b[: len(b) // 2]), "truncated or damaged"),
    ("npz not a zip", write(runfolder.TIMESERIES, b"just some text"), "not a readable npz archive"),
    ("missing array", edit(eta=None), "no array eta"),
    ("wrong dtype", edit(eta=lambda x: x.astype(np.float32)), "eta has dtype float32, expected float64"),
    ("object array", edit(x1=lambda x: np.array([None, 1], dtype=object)), "x1 has dtype object"),
    ("wrong shape", edit(eta=lambda x: x[..., :2]), "eta has shape (21, 3, 2), expected (T, N, 3) = (21, 3, 3)"),
    # The issue's own example: t of 10 rows against eta of 21 (201 there).
    ("T mismatch", edit(t=lambda t: t[:10]), "eta has shape (21, 3, 3), expected (T, N, 3) = (10, 3, 3)"),
    ("t not increasing", edit(t=lambda t: t[::-1].copy()), "t is not strictly increasing"),
    ("names mismatch", edit(names=lambda n: np.array(["a", "b", "c"])), "names ['a', 'b', 'c'] differ from scenario"),
    ("roles mismatch", edit(roles=lambda r: r[::-1].copy()), "roles ['leader', 'follower', 'follower'] differ"),
    ("NaN in eta", edit(eta=with_nan("eta", (7, 1, 0))), "eta holds 1 non-finite value(s), the first in row 7"),
    ("inf in t", edit(t=lambda t: np.where(np.arange(len(t)) == 20, np.inf, t)), "t holds 1 non-finite"),
    ("contact of no vehicle", edit(contacts=lambda c: np.array([[0.0, 0.1, 0, 9, 1.0, 1.0, 0.0]])), "contacts names"),
    ("huge header", huge_header, "its header says shape (1000000000, 3, 3)"),
    ("metrics garbage", write(runfolder.METRICS, b"{not json"), "metrics.json: not JSON"),
    ("metrics nested deep", write(runfolder.METRICS, b"[" * 100_000 + b"]" * 100_000), "nested too deep"),
    ("metrics a list", write(runfolder.METRICS, b"[1, 2]"), "expected a JSON object, found list"),
    ("metrics of another run", metrics_edit(scenario="paper_case2"), "scenario 'paper_case2' differs"),
    ("metrics bounds garbage", metrics_edit(bounds_s="soon"), "bounds_s 'soon' is not a table of numbers"),
    ("scenario garbage", write(runfolder.SCENARIO, b"[scenario\nname = "), "scenario.toml"),
    (
        "scenario of another formation",
        write(runfolder.SCENARIO, (SCENARIOS / "five_circle.toml").read_bytes()),
        "differ",
    ),
    ("missing metrics", lambda f: (f / runfolder.METRICS).unlink(), "not a run folder (no metrics.json)"),
]

READERS = ["Run.load", "plot", "render", "view"]


def read_with(reader: str, folder: Path, capsys, monkeypatch) -> str:
    """Read ``folder`` with ``reader``; its one line of refusal (asserting exit 2 and no traceback)."""
    if reader == "Run.load":
        with pytest.raises((runfolder.RunFolderError, FileNotFoundError)) as info:
            af.Run.load(folder)
        return str(info.value)

    def no_gl(*args, **kwargs):
        raise AssertionError("render opened OpenGL for a folder it must refuse")

    monkeypatch.setattr(gl, "open_gl", no_gl)
    argv = {
        "plot": ["plot", str(folder)],
        "render": ["render", str(folder)],
        "view": ["view", str(folder), "--no-spawn"],
    }
    rc = cli.main(argv[reader])
    err = capsys.readouterr().err
    assert rc == cli.EXIT_BAD_INPUT and "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("auvform: error: "), err
    return lines[0]


@pytest.mark.parametrize("reader", READERS)
@pytest.mark.parametrize("case, corrupt, says", CORRUPTIONS, ids=[c[0] for c in CORRUPTIONS])
def test_every_reader_refuses_a_broken_folder_in_one_line(
    good, tmp_path, capsys, monkeypatch, reader, case, corrupt, says
):
    folder = tmp_path / "bad"
    shutil.copytree(good, folder)
    corrupt(folder)
    line = read_with(reader, folder, capsys, monkeypatch)
    assert "\n" not in line and str(folder) in line and says in line, line


def test_a_run_that_diverged_at_t0_is_one_line_for_the_figures_and_the_video(tmp_path, capsys, monkeypatch):
    scn = short("paper_case1", 1.0)
    scn["vehicles"][0]["eta0"] = [1e7, 0.0, 0.0]  # a thrust command beyond any limit at the first step
    run = simulate(scn)
    assert run.diverged is not None and run.diverged["t"] == 0.0 and len(run.t) == 0
    folder = run.save(tmp_path / "div0")
    back = af.Run.load(folder)  # the folder auvform wrote is a valid one: nothing recorded
    assert len(back.t) == 0 and back.series["eta"].shape == (0, 3, 3) and back.diverged == run.diverged
    for reader, need in (("plot", "a figure"), ("render", "a video")):
        line = read_with(reader, folder, capsys, monkeypatch)
        assert f"{folder}: the run recorded 0 samples (it diverged at t = 0 s); {need} needs at least 2" in line


def test_what_the_contract_allows(good, tmp_path):
    # NaN where a vehicle has no such actuator (recording.ACTUATION_SERIES), a compressed npz, arrays it does not know.
    folder = tmp_path / "ok"
    shutil.copytree(good, folder)
    a = arrays_of(folder)
    T, N = a["eta"].shape[:2]
    pad = np.full((T, N, 2), np.nan)
    pad[:, 0] = 1.0
    a.update(thrust_cmd=pad, thrust=pad, actuator_force=pad, notes=np.arange(3))
    np.savez_compressed(folder / runfolder.TIMESERIES, **a)
    run = af.Run.load(folder)
    assert np.isnan(run.series["thrust"][:, 1:]).all() and run.series["eta"].tobytes() == a["eta"].tobytes()
    # but not infinity there, nor the series one at a time
    for changes, says in (
        ({"thrust": np.where(np.isnan(pad), np.inf, pad)}, "thrust holds"),
        ({"thrust": np.zeros((T, N, 3)), "thrust_cmd": None}, "thrust_cmd"),
    ):
        b = {**a, **changes}
        np.savez(folder / runfolder.TIMESERIES, **{k: v for k, v in b.items() if v is not None})
        with pytest.raises(runfolder.RunFolderError, match=says):
            af.Run.load(folder)
