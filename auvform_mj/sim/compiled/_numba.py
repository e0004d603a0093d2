"""numba for the compiled loop: where its machine code is cached, and the decorators the kernels use.

Compiling the loop costs several seconds (about 9 s once per source version;
a variant with thrusters, fins or a link, compiled where one is first used,
10-25 s more); numba's cache keeps the machine code on disk, so the next process
(and every sweep worker) loads it in a fraction of a second. Only the entry
point (:func:`~.steps.run_steps`) is cached, with every kernel it calls
compiled into it. numba checks a cached function against its own source file
only, so the cache folder is named after a hash of all this package's
sources: editing any kernel starts a fresh cache.

The folder is ``__pycache__/numba-<hash>`` beside these sources when that is
writable, else ``$NUMBA_CACHE_DIR/auvform_mj-<hash>`` if that variable is set,
else ``~/.cache/auvform_mj/numba-<hash>`` (``$XDG_CACHE_HOME`` honoured).
Where none is writable the loop is compiled in every process, and
:data:`CACHE_NOTE` says so in one line.

Both decorators use ``error_model="numpy"`` (a division by zero gives
``inf``/``nan`` as NumPy does, never an exception) and no ``fastmath``: the
compiled code must not reassociate or fuse the reference's floating-point
operations.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numba

HERE = Path(__file__).resolve().parent


def source_hash() -> str:
    """Hash of this package's sources, numba's and Python's versions."""
    h = hashlib.sha1(f"{numba.__version__} {sys.version}".encode())
    for path in sorted(HERE.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _writable(folder: Path) -> bool:
    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
        return True
    except OSError:
        return False


def _candidates(tag: str) -> list[tuple[Path, str]]:
    """``(parent, name)`` of each cache folder to try, in order."""
    out = [(HERE / "__pycache__", f"numba-{tag}")]
    if os.environ.get("NUMBA_CACHE_DIR"):
        out.append((Path(os.environ["NUMBA_CACHE_DIR"]), f"auvform_mj-{tag}"))
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    out.append((Path(base) / "auvform_mj", f"numba-{tag}"))
    return out


def _prune(parent: Path, keep: str) -> None:
    """Remove this package's caches of older sources beside ``keep``."""
    prefix = keep.rsplit("-", 1)[0] + "-"
    for old in parent.glob(prefix + "*"):
        if old.name != keep and old.is_dir() and len(old.name) == len(keep):
            shutil.rmtree(old, ignore_errors=True)


def _choose_cache() -> tuple[bool, str, str | None]:
    """``(cache on, folder, note)``; points ``numba.config.CACHE_DIR`` at the folder."""
    tag = source_hash()
    tried = []
    for parent, name in _candidates(tag):
        folder = parent / name
        if _writable(folder):
            _prune(parent, name)
            numba.config.CACHE_DIR = str(folder)  # type: ignore[attr-defined]
            return True, str(folder), None
        tried.append(str(parent))
    return (
        False,
        "",
        (
            "auvform_mj: no writable numba cache folder (" + ", ".join(tried) + "): the compiled loop "
            "is compiled again in each process (several seconds)"
        ),
    )


CACHE, CACHE_DIR, CACHE_NOTE = _choose_cache()


def jit(fn):
    """``numba.njit`` for a kernel called from compiled code (compiled into its caller)."""
    return numba.njit(nogil=True, error_model="numpy")(fn)


def entry(fn):
    """``numba.njit`` for the entry point Python calls: cached on disk (module docstring)."""
    return numba.njit(cache=CACHE, nogil=True, error_model="numpy")(fn)
