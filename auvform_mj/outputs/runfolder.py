"""The run folder: ``scenario.toml``, ``timeseries.npz``, ``metrics.json``, written as a set.

A run folder always holds one run's files, never a mix of two:

- **A set, swapped in whole.** :func:`write_run` writes the three files into a
  hidden sibling ``.<name>.new-<pid>/`` and then swaps it with the target by
  one atomic ``renameat2(RENAME_EXCHANGE)`` (Linux); the previous folder,
  now under the hidden name, is removed. Where the exchange is not offered, two
  renames do it (``<name>`` -> ``.<name>.old-<pid>``, new -> ``<name>``); a
  reader may then briefly find no folder, never a mixed one. The previous run's
  other files (``run.rrd``, videos, ``figures/``) go with it: they belong to it.
- **One writer.** A target is claimed through an ``fcntl.flock`` on the
  sibling ``.<name>.lock`` (:func:`claim`); a second writer gets
  :class:`FolderBusy` naming the holder's pid, host and start time. The kernel
  drops the lock when its process dies, whatever killed it.
- **Leftovers.** Hidden ``.<name>.new-*``/``.<name>.old-*`` siblings are only
  made under the lock, so the next claim of the same target removes them (and
  puts back a previous folder that a kill left between the two renames).
- **Failures.** A failed write (full disk, I/O error) removes the new folder
  and raises :class:`WriteFailed`; the previous folder is untouched.

Files added to a run folder later (video, figures, ``run.rrd``) are written
one by one through :func:`atomic_path` / :func:`atomic_write`: each whole or
not at all.
"""

from __future__ import annotations

import contextlib
import ctypes
import datetime
import errno
import json
import os
import shutil
import signal
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from auvform_mj.config import scenario as scenario_mod

SCENARIO, TIMESERIES, METRICS = "scenario.toml", "timeseries.npz", "metrics.json"

#: Test hook: called with each file name just after that file of a run folder
#: is written (before the swap). Nothing in the package sets it; the signal
#: tests set it in a driver process to hold a run inside its final write.
_after_file: Callable[[str], None] | None = None


class RunFolderError(ValueError):
    """``--out`` cannot be a run folder (a file, not writable, not a run folder); one line."""


class FolderBusy(RunFolderError):
    """Another process is writing the same run folder; ``str()`` names it."""


class WriteFailed(OSError):
    """Writing a run folder failed (full disk, I/O error); the previous folder is unchanged."""


# ------------------------------------------------------------ single files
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
    os.chmod(tmp, 0o666 & ~_umask())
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


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


# ------------------------------------------------------------------ the lock
def _sibling(folder: Path, tag: str) -> Path:
    return folder.parent / f".{folder.name}.{tag}"


def lock_path(folder: Path) -> Path:
    """The lock file of a run folder: ``.<name>.lock`` beside it."""
    return _sibling(Path(folder).absolute(), "lock")


class Claim:
    """This process's exclusive claim on a run folder (see :func:`claim`); ``release()`` ends it."""

    def __init__(self, folder: Path, fd: int, lock: Path):
        self.folder, self._fd, self._lock, self.depth = folder, fd, lock, 1

    def release(self) -> None:
        self.depth -= 1
        if self.depth > 0 or self._fd < 0:
            return
        with _held_guard:
            _held.pop(self.folder, None)
        with contextlib.suppress(OSError):
            os.unlink(self._lock)  # unlinked while still locked: the next claimer re-checks the inode
        os.close(self._fd)
        self._fd = -1

    def __enter__(self) -> Claim:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


_held: dict[Path, Claim] = {}
_held_guard = threading.Lock()


def _key(folder: Path) -> Path:
    """The absolute path a claim is kept under; a symlink to a folder is followed, so that
    the swap replaces the folder it points to and the link stays."""
    folder = Path(os.path.abspath(folder))
    return folder.resolve() if folder.is_symlink() and folder.is_dir() else folder


HOLDER_WAIT_S = 1.0
"""How long a refused claimer waits for the holder to write who it is: the holder writes
its pid just after taking the lock, so a claimer that comes in between finds the file
empty (or, between truncate and write, partly written) for a few microseconds, longer
on a loaded machine."""


def _holder(fd: int) -> str:
    """Who holds the lock on ``fd``'s file, as written by :func:`_lock`; waits up to
    :data:`HOLDER_WAIT_S` for a holder that has just taken it."""
    deadline = time.monotonic() + HOLDER_WAIT_S
    while True:
        try:
            info = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
            return f"pid {info['pid']} on {info['host']}, started {info['started']}"
        except (OSError, ValueError, KeyError, UnicodeDecodeError):
            if time.monotonic() >= deadline:
                return "a process that has not yet said who it is"
            time.sleep(0.01)


def claim(folder: Path, need_bytes: int = 0) -> Claim:
    """Check ``folder`` as a run-folder target and claim it, before anything is computed.

    Checks, in order: the path is not a file; it is not the working folder (or
    one holding it); an existing non-empty folder is a run folder (holds
    ``scenario.toml``), since a run replaces it whole; its parent can be made
    and written (the lock file is created there); no other process holds it;
    the disk has ``need_bytes`` free. Then removes leftovers of killed writers.

    Claims are re-entrant within a process: :func:`write_run` under a claim
    of the caller's uses it.

    Raises:
        RunFolderError: the target cannot be a run folder (one line).
        FolderBusy: another process holds the claim.
        WriteFailed: no room for ``need_bytes``.
    """
    shown, folder = Path(folder), _key(folder)
    with _held_guard:
        held = _held.get(folder)
        if held is not None:
            held.depth += 1
            return held
    _check_target(folder, shown)
    fd, lock = _lock(folder, shown, "run")
    c = Claim(folder, fd, lock)
    try:
        _clean_leftovers(folder)
        if need_bytes:
            free = shutil.disk_usage(folder.parent).free
            if free < need_bytes:
                from auvform_mj.sim.budget import human

                raise WriteFailed(
                    errno.ENOSPC,
                    f"{shown}: the run folder needs about {human(need_bytes)}, only {human(free)} is free there",
                )
    except BaseException:
        c.release()
        raise
    with _held_guard:
        _held[folder] = c
    return c


def _lock(folder: Path, shown: Path, what: str) -> tuple[int, Path]:
    """Take the flock on ``folder``'s lock file and write who holds it; ``(fd, lock path)``."""
    lock = lock_path(folder)
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise RunFolderError(f"{shown}: a parent of it is a file, not a folder") from None
    except OSError as exc:
        raise RunFolderError(f"{shown}: cannot create its parent folder: {exc.strerror}") from None
    import fcntl

    while True:
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
        except OSError as exc:
            raise RunFolderError(f"{shown}: its folder {folder.parent} is not writable ({exc.strerror})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                os.close(fd)
                raise
            who = _holder(fd)
            os.close(fd)
            raise FolderBusy(
                f"{shown}: another auvform {what} is writing it ({who}); wait for it, or choose another --out"
            ) from None
        try:  # the holder before us may have unlinked the file we opened: lock the one at the path
            same = os.path.samestat(os.fstat(fd), os.stat(lock))
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    info = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    }
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(info).encode(), 0)
    return fd, lock


def claim_sweep(folder: Path) -> Claim:
    """This process's exclusive claim on a sweep folder (the same ``.<name>.lock`` beside it as a run's):
    two sweeps never write one folder at once, whatever ``--resume`` says.

    Raises:
        RunFolderError: its parent cannot be made or written (one line).
        FolderBusy: another process holds the claim.
    """
    shown, folder = Path(folder), _key(folder)
    fd, lock = _lock(folder, shown, "sweep")
    return Claim(folder, fd, lock)


def _check_target(folder: Path, shown: Path) -> None:
    if folder.exists() and not folder.is_dir():
        raise RunFolderError(f"{shown}: is a file, not a folder")
    for p in folder.parents:
        if p.exists() and not p.is_dir():
            raise RunFolderError(f"{shown}: {p} is a file, not a folder")
    cwd = Path.cwd().resolve()
    real = folder.resolve()
    if real == cwd or real in cwd.parents:
        raise RunFolderError(f"{shown}: is the working folder or holds it; a run replaces its folder whole")
    if folder.is_dir():
        try:
            entries = os.listdir(folder)
        except OSError as exc:
            raise RunFolderError(f"{shown}: cannot list it: {exc.strerror}") from None
        if entries and SCENARIO not in entries:
            raise RunFolderError(
                f"{shown}: holds files but is not a run folder (no {SCENARIO}); a run replaces its folder whole, "
                "so give a new or empty folder"
            )


def _clean_leftovers(folder: Path) -> None:
    """Remove hidden new/old siblings of killed writers (we hold the lock, so none is live)."""
    olds = sorted(folder.parent.glob(f".{_glob_escape(folder.name)}.old-*"))
    if not folder.exists() and olds:
        os.rename(olds[-1], folder)  # killed between the two renames of the fallback swap
        olds = olds[:-1]
    for p in [*olds, *folder.parent.glob(f".{_glob_escape(folder.name)}.new-*")]:
        shutil.rmtree(p, ignore_errors=True)


def _glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


# --------------------------------------------------------------- the set
def write_run(folder: Path, resolved: Any, arrays: dict, metrics: dict) -> Path:
    """Write the three files of a run folder as one set; returns the folder.

    The files go into a hidden sibling folder that then replaces ``folder``
    whole (see the module docstring). ``folder`` is claimed for the write
    unless this process already holds it (:func:`claim`).

    Raises:
        RunFolderError, FolderBusy: as :func:`claim`.
        WriteFailed: a write failed; ``folder`` holds what it held before.
    """
    shown, folder = Path(folder), _key(folder)
    with claim(folder):
        new = _sibling(folder, f"new-{os.getpid()}")
        shutil.rmtree(new, ignore_errors=True)
        try:
            new.mkdir()
            _write_file(new / SCENARIO, lambda f: f.write(scenario_mod.dumps(resolved).encode()))
            _write_file(new / TIMESERIES, lambda f: np.savez(f, **arrays))
            _write_file(new / METRICS, lambda f: f.write(json.dumps(metrics, indent=2).encode()))
            _fsync_dir(new)
            _swap(new, folder)
        except OSError as exc:
            shutil.rmtree(new, ignore_errors=True)
            raise WriteFailed(
                exc.errno, f"writing {shown}: {exc.strerror or exc}; the previous run folder is unchanged"
            ) from exc
        except BaseException:
            shutil.rmtree(new, ignore_errors=True)
            raise
    return shown


def _write_file(path: Path, write: Callable) -> None:
    with open(path, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    if _after_file is not None:
        _after_file(path.name)


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _swap(new: Path, target: Path) -> None:
    """Put ``new`` at ``target``; the previous ``target`` folder is removed. Signals wait until it is done."""
    blocked = threading.current_thread() is threading.main_thread()
    if blocked:
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        if not target.exists():
            os.rename(new, target)
            gone = None
        elif _exchange(new, target):
            gone = new  # now holds the previous set
        else:
            gone = _sibling(target, f"old-{os.getpid()}")
            os.rename(target, gone)
            os.rename(new, target)
        _fsync_dir(target.parent)
    finally:
        if blocked:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
    if gone is not None:
        shutil.rmtree(gone, ignore_errors=True)


_AT_FDCWD, _RENAME_EXCHANGE = -100, 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2``); False where that is not offered."""
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


# -------------------------------------------------------------------- reading
def read_timeseries(folder: Path) -> dict[str, np.ndarray]:
    """Load ``timeseries.npz`` of a run folder into a dict of arrays."""
    with np.load(Path(folder) / TIMESERIES, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def read_metrics(folder: Path) -> dict:
    return json.loads((Path(folder) / METRICS).read_text())
