"""Installing, uninstalling and reinstalling leave a working package: the compiled loop's numba cache
lives in the user's cache folder, never inside the installed package (auvform_mj/core/jit.py).

A cache folder inside site-packages outlives ``pip uninstall`` (pip removes only the files it
installed), and Python then imports the leftover ``auvform_mj/`` as a namespace package that shadows
the next (editable) install: ``No module named 'auvform_mj.sim.budget'``.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import site
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

pytest.importorskip("numba")

from conftest import HANG_S, ROOT  # noqa: E402

import auvform_mj  # noqa: E402
from auvform_mj.core import jit as _numba  # noqa: E402

PACKAGE = Path(auvform_mj.__file__).resolve().parent


def _outside_package(path: str | Path) -> bool:
    return PACKAGE not in Path(path).resolve().parents and Path(path).resolve() != PACKAGE


# ------------------------------------------------------------------ where the cache is
def test_the_cache_is_outside_the_package_and_keyed_by_version():
    from auvform_mj.sim.compiled import clock, steps

    if not _numba.CACHE:
        pytest.skip(_numba.CACHE_NOTE)  # no writable folder here (tested below)
    assert _outside_package(_numba.CACHE_DIR)
    assert Path(_numba.CACHE_DIR).name == f"numba-{auvform_mj.__version__}-{_numba.source_hash()}"
    # Where numba itself will write each cached function (its locator, chosen when decorated).
    for fn in (steps.run_steps, clock.zero_clock):
        where = Path(fn._cache._cache_path)
        assert Path(_numba.CACHE_DIR) in where.parents and _outside_package(where), where
    # Other numba users in the process keep numba's own choice.
    assert os.environ.get("NUMBA_CACHE_DIR", "") == _numba.numba.config.CACHE_DIR


def test_the_cache_key_changes_with_the_version_and_the_sources(monkeypatch, tmp_path):
    key = _numba.cache_key()
    monkeypatch.setattr(_numba, "__version__", "9.9.9")
    assert _numba.cache_key() != key and _numba.cache_key().startswith("numba-9.9.9-")
    before, copy = _numba.cache_key(), tmp_path / "auvform_mj"
    for pattern in _numba.SOURCES:
        for src in _numba.PACKAGE.glob(pattern):
            dst = copy / src.relative_to(_numba.PACKAGE)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_bytes(src.read_bytes())
    monkeypatch.setattr(_numba, "PACKAGE", copy)
    assert _numba.cache_key() == before  # the same sources
    for edited in ("core/kernels.py", "sim/compiled/steps.py", "laws/controllers/pd.py"):
        same = _numba.cache_key()
        (copy / edited).write_bytes((copy / edited).read_bytes() + b"\n# an edit\n")
        assert _numba.cache_key() != same, edited


def test_the_cache_folder_follows_the_environment(monkeypatch, tmp_path):
    for var in (_numba.ENV, "NUMBA_CACHE_DIR"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    user = [tmp_path / "xdg" / "auvform_mj"] if sys.platform.startswith("linux") else [_numba.user_cache_root()]
    assert _numba.cache_parents() == user
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    monkeypatch.setenv(_numba.ENV, str(tmp_path / "ours"))
    assert _numba.cache_parents() == [tmp_path / "ours", tmp_path / "numba" / "auvform_mj", *user]


def test_old_keys_and_in_tree_caches_are_removed(monkeypatch, tmp_path):
    parent = tmp_path / "cache"
    names = [f"numba-0.1.0-{i:016x}" for i in range(7)]
    for age, name in enumerate(names):  # names[0] the newest
        (parent / name / "sub").mkdir(parents=True)
        os.utime(parent / name, (1e9 - age, 1e9 - age))
    (parent / "notes").mkdir()  # not a cache folder of ours: kept
    _numba._prune(parent, names[-1])  # the oldest is the one in use: it stays, with the 3 newest
    assert sorted(p.name for p in parent.iterdir()) == sorted([*names[:3], names[-1], "notes"])
    tree = tmp_path / "sim" / "compiled"
    (tree / "__pycache__" / "numba-28bf8e076faee273" / "x").mkdir(parents=True)  # an old version's
    (tree / "__pycache__" / "kernels.cpython-311.pyc").write_bytes(b"")
    monkeypatch.setattr(_numba, "PACKAGE", tmp_path)
    _numba._remove_in_tree()
    assert [p.name for p in (tree / "__pycache__").iterdir()] == ["kernels.cpython-311.pyc"]


def test_an_unwritable_cache_folder_falls_back_in_one_line(monkeypatch, tmp_path):
    blocked = tmp_path / "file"
    blocked.write_text("")  # a file: no folder can be made below it
    monkeypatch.setattr(_numba, "cache_parents", lambda: [blocked / "a", blocked / "b"])
    on, folder, note = _numba._choose_cache()
    assert not on and folder == "" and note is not None and "\n" not in note
    assert "compiled again in each process" in note and _numba.ENV in note


# ------------------------------------------------------------------ install, uninstall, reinstall
def _venv(tmp_path: Path) -> tuple[Path, list[str]]:
    """A venv that sees this environment's packages, auvform_mj's own left out, and its pip command.

    The packages are links in one folder named in a .pth file (a ``--system-site-packages`` venv made
    from a venv sees the base interpreter's packages, not the venv's). A setuptools that builds a wheel
    by itself (70.1 or later: a 3.11 venv's own 65.5 needs the wheel package) comes first there, from
    pip's cache or PyPI where this environment has none, so that both builds below skip pip's isolated
    build environments.
    """
    venv, deps, build = tmp_path / "venv", tmp_path / "deps", tmp_path / "build"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=HANG_S)
    deps.mkdir()
    for sp in dict.fromkeys(Path(p) for p in [*site.getsitepackages(), site.getusersitepackages()]):
        for entry in sp.iterdir() if sp.is_dir() else ():
            if "auvform" not in entry.name.lower() and not (deps / entry.name).exists():
                (deps / entry.name).symlink_to(entry)
    python = str(venv / "bin" / "python")
    purelib = subprocess.run(
        [python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        check=True,
        capture_output=True,
        text=True,
        timeout=HANG_S,
    ).stdout.strip()
    (Path(purelib) / "zz_deps.pth").write_text(f"{build}\n{deps}\n")
    pip = [python, "-m", "pip", "--disable-pip-version-check", "--no-input", "-q"]
    if not _builds_wheels():
        subprocess.run([*pip, "install", "--target", str(build), "setuptools>=70.1"], check=True, timeout=HANG_S)
    return venv, pip


def _builds_wheels() -> bool:
    """This environment's setuptools builds a wheel without the wheel package (70.1 on), or has it."""
    try:
        major, minor = (int(x) for x in metadata.version("setuptools").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return False
    return (major, minor) >= (70, 1) or importlib.util.find_spec("wheel") is not None


def _source_copy(tmp_path: Path) -> Path:
    """What the build reads, copied (so that the build writes nothing into the checkout)."""
    src = tmp_path / "src"
    for name in ("auvform_mj", "models", "scenarios"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    return src


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the venv layout (bin/) and links")
def test_install_uninstall_reinstall_editable_and_run_elsewhere(tmp_path):
    """The issue's steps: ``pip install .``, a run, ``pip install -e .`` (pip uninstalls the first), a
    command from another folder; and the uninstall leaves nothing of the package behind."""
    venv, pip = _venv(tmp_path)
    python, src = str(venv / "bin" / "python"), _source_copy(tmp_path)
    elsewhere, cache = tmp_path / "cwd", tmp_path / "cache"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR", "VIRTUAL_ENV")}
    env[_numba.ENV] = str(cache)

    def run(*args):
        done = subprocess.run(args, cwd=elsewhere, env=env, capture_output=True, text=True, timeout=HANG_S)
        assert done.returncode == 0, f"{args}: {done.stdout[-2000:]}{done.stderr[-3000:]}"
        return done.stdout.strip()

    quick = ["--no-deps", "--no-build-isolation", "--no-compile"]
    run(*pip, "install", *quick, str(src))
    # The compiled package's import makes numba's cache folders (each cached function's, when decorated)
    # and compiles the zero clock (a cfunc) into its cache: the cache a run leaves, at no run's cost.
    code = "import auvform_mj.sim.compiled.clock as c; print(c.__file__)"
    installed = Path(run(python, "-c", code)).parents[2]
    assert installed.name == "auvform_mj" and installed.parent.name == "site-packages"
    run(*pip, "uninstall", "-y", "auvform_mj")
    assert not installed.exists(), sorted(str(p.relative_to(installed)) for p in installed.rglob("*"))
    assert list(cache.glob("numba-*/compiled_*/clock.zero_clock-*.nbi")), "nothing cached in $AUVFORM_CACHE_DIR"
    run(*pip, "install", *quick, "-e", str(src))
    out = run(str(venv / "bin" / "auvform"), "check", "paper_case1")
    assert "paper_case1" in out and ": ok (" in out, out
    where = run(python, "-c", "import auvform_mj, auvform_mj.sim.budget; print(auvform_mj.__file__)")
    assert Path(where) == src / "auvform_mj" / "__init__.py"
