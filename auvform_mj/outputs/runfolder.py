"""The run folder: ``scenario.toml``, ``timeseries.npz``, ``metrics.json``.

Every file is written whole or not at all: to a temporary name in the same
folder, then renamed over the target.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from auvform_mj.config import scenario as scenario_mod

SCENARIO, TIMESERIES, METRICS = "scenario.toml", "timeseries.npz", "metrics.json"


@contextlib.contextmanager
def atomic_path(path: Path, suffix: str = ".tmp") -> Iterator[str]:
    """A temporary file name beside ``path``; renamed onto ``path`` if the block
    succeeds, removed if it raises. For writers that want a file name (ffmpeg,
    Rerun); :func:`atomic_write` is the file-object form."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    # mkstemp makes the file 0600; give it the permissions an ordinary open() would.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write(path: Path, write: Callable[[object], None], binary: bool = False) -> None:
    """Write ``path`` through ``write(fileobj)`` into a temp file, then rename it into place."""
    with atomic_path(path) as tmp, open(tmp, "wb" if binary else "w") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())


def write_run(folder: Path, resolved: Any, arrays: dict, metrics: dict) -> Path:
    """Write the three files of a run folder; returns the folder."""
    folder = Path(folder)
    atomic_write(folder / SCENARIO, lambda f: f.write(scenario_mod.dumps(resolved)))
    atomic_write(folder / TIMESERIES, lambda f: np.savez(f, **arrays), binary=True)
    atomic_write(folder / METRICS, lambda f: json.dump(metrics, f, indent=2))
    return folder


def read_timeseries(folder: Path) -> dict[str, np.ndarray]:
    """Load ``timeseries.npz`` of a run folder into a dict of arrays."""
    with np.load(Path(folder) / TIMESERIES, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def read_metrics(folder: Path) -> dict:
    return json.loads((Path(folder) / METRICS).read_text())
