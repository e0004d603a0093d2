"""The local process pool of a sweep.

Unlike ``concurrent.futures.ProcessPoolExecutor``, it knows which task each
worker holds, so that

- a worker that dies (killed, out of memory, a crash in native code) costs only
  its own task: that task's samples are retried once, each alone, on a worker
  started after the death; a sample whose retry dies too becomes an error row;
- every worker dies with the parent, whatever signal killed the parent: on
  Linux through ``prctl(PR_SET_PDEATHSIG, SIGKILL)``, and on every platform
  through a watchdog thread that exits when the parent's pid changes;
- workers ignore SIGINT: a Ctrl-C reaches the parent, which keeps the rows it
  has and stops its workers itself.

Workers are ``spawn``-ed, not forked: a forked MuJoCo/threaded parent can
deadlock, and spawn behaves the same on every platform.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from typing import Any

from auvform_mj.procs import die_with_parent

#: Exit status of a worker whose parent has gone.
EXIT_ORPHAN = 75
#: Tests only: ``"<sample name>"`` makes the worker that is given that sample
#: exit at once (``os._exit(EXIT_TEST_CRASH)``), every time; ``"<sample
#: name>@<file>"`` only the first time (the file records that it happened).
CRASH_ENV = "AUVFORM_SWEEP_TEST_CRASH"
EXIT_TEST_CRASH = 86
_WATCH_PERIOD_S = 0.5
#: Environment a worker starts with, where the caller has not set these: one single-threaded process
#: per core, so that a BLAS or OpenMP thread pool in a worker only competes with the other workers
#: (OpenBLAS's idle threads spin after each call: 2.3 % of perf's CPU samples of a batched run).
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class WorkerPoolError(RuntimeError):
    """The pool cannot keep workers alive at all (they die before taking any task)."""


# ---------------------------------------------------------------- the worker
def _die_with_parent(parent_pid: int) -> None:
    die_with_parent()  # where it cannot be asked, the watchdog below still works
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(EXIT_ORPHAN)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True, name="parent-watchdog").start()


def _watch_parent(parent_pid: int) -> None:
    while True:
        time.sleep(_WATCH_PERIOD_S)
        if os.getppid() != parent_pid:
            os._exit(EXIT_ORPHAN)


def _test_crash(chunk: list) -> None:
    spec = os.environ.get(CRASH_ENV)
    if not spec:
        return
    name, _, marker = spec.partition("@")
    if not any(scn["scenario"]["name"] == name for _, scn in chunk):
        return
    if marker:
        try:
            os.close(os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
        except FileExistsError:
            return  # crashed on it once already
    os._exit(EXIT_TEST_CRASH)


def _worker_main(conn, parent_pid: int, fn: Callable, args: tuple, init: Callable[[], None] | None = None) -> None:
    """A worker: ``init()``, then ``fn(task, *args)`` for each task received, until ``None`` or the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    if init is not None:
        init()
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return
        if task is None:
            _exit_now()
        _test_crash(task)
        conn.send(fn(task, *args))


def _exit_now() -> None:
    """End a worker that was told to: its results are all sent and it holds nothing to write, so it
    skips the interpreter's teardown (about 0.25 s with numba and MuJoCo loaded, at the end of every sweep)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(0)


@contextlib.contextmanager
def _worker_env():
    """:data:`WORKER_ENV` in ``os.environ`` while a worker is spawned (it copies the environment)."""
    added = {k: v for k, v in WORKER_ENV.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


@contextlib.contextmanager
def _sigint_ignored():
    """Start children with SIGINT ignored from their first instruction (they inherit it)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def describe_exit(code: int | None) -> str:
    if code is None:
        return "the worker stopped answering"
    if code < 0:
        try:
            return f"the worker was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"the worker was killed by signal {-code}"
    return f"the worker exited with code {code}"


# ------------------------------------------------------------------ the pool
@dataclass
class _Task:
    items: list
    attempt: int = 0
    after: int = 0  # only workers of this generation or later may take it (retries: fresh workers)
    first_death: str = ""


@dataclass
class _Worker:
    proc: Any
    conn: Any
    generation: int
    task: _Task | None = field(default=None)


class WorkerPool:
    """Up to ``n`` spawned workers running ``fn(payload(items), *args)`` per task.

    Args:
        n: most worker processes.
        fn: a module-level function (workers unpickle it).
        args: further arguments of ``fn``, sent once per worker.
        payload: what a task's items become on the wire.
        on_lost: ``on_lost(items, why) -> result`` for a task whose retry died too.
        init: a module-level function each worker calls once, before its first task.
    """

    def __init__(
        self,
        n: int,
        fn: Callable,
        args: tuple,
        payload: Callable[[list], Any],
        on_lost: Callable,
        init: Callable[[], None] | None = None,
    ):
        self.n, self.fn, self.args, self.payload, self.on_lost = max(1, n), fn, args, payload, on_lost
        self.init = init
        self.ctx = multiprocessing.get_context("spawn")
        self.workers: list[_Worker] = []
        self.todo: deque[_Task] = deque()
        self.generation = 0
        self.boot_deaths = 0
        self._source: Iterator[list] = iter(())

    def run(self, tasks: Iterable[list], close: bool = True) -> Iterator[tuple[list, Any]]:
        """``(items, result)`` per task as each finishes; tasks are taken from ``tasks`` only when a worker is free.

        ``close=False`` leaves the workers up when the tasks are done (a search's next generation reuses
        them; :meth:`close` ends them). An interruption or an error closes the pool either way.
        """
        self._source = iter(tasks)
        finished = False
        try:
            while True:
                self._fill()
                busy = [w for w in self.workers if w.task is not None]
                if not busy and not self.todo:
                    finished = True
                    return
                if not busy:  # only retries are left and no worker is new enough: make room for one
                    self._retire(next(w for w in self.workers if w.task is None))
                    continue
                ready = set(wait([w.conn for w in busy] + [w.proc.sentinel for w in busy]))
                for w in busy:
                    if w.conn in ready or w.proc.sentinel in ready:
                        yield from self._collect(w)
        finally:
            if close or not finished:
                self.close()

    def prestart(self) -> None:
        """Start every worker now, before any task exists: they boot (imports, the compiled loop's cache)
        while the caller prepares the tasks; :meth:`run` gives them their tasks as it would to new ones."""
        while len(self.workers) < self.n:
            self.workers.append(self._start())

    def shrink(self, n: int) -> None:
        """At most ``n`` workers from now on (idle ones beyond are told to exit): no idle process for a
        sweep with fewer tasks than workers."""
        self.n = max(1, n)
        for w in [w for w in self.workers if w.task is None][: max(0, len(self.workers) - self.n)]:
            self._retire(w)

    def _available(self, k: int) -> bool:
        """At least ``k`` tasks are waiting (taking more from the source if needed)."""
        while len(self.todo) < k:
            items = next(self._source, None)
            if items is None:
                return False
            self.todo.append(_Task(list(items)))
        return True

    def _take(self, w: _Worker) -> _Task | None:
        for i, t in enumerate(self.todo):
            if w.generation >= t.after:
                del self.todo[i]
                return t
        if self._available(len(self.todo) + 1):
            return self.todo.pop()
        return None

    def _fill(self) -> None:
        for w in list(self.workers):
            if w.task is None and (t := self._take(w)) is not None:
                self._send(w, t)
        starting: list[_Worker] = []
        while len(self.workers) + len(starting) < self.n and self._available(len(starting) + 1):
            starting.append(self._start())  # all start before any is sent to: they boot in parallel
        for w in starting:
            self.workers.append(w)
            if (t := self._take(w)) is not None:
                self._send(w, t)

    def _start(self) -> _Worker:
        parent, child = self.ctx.Pipe()
        proc = self.ctx.Process(
            target=_worker_main,
            args=(child, os.getpid(), self.fn, self.args, self.init),
            daemon=True,
            name="auvform-sweep",
        )
        with _sigint_ignored(), _worker_env():
            proc.start()
        child.close()
        return _Worker(proc, parent, self.generation)

    def _send(self, w: _Worker, t: _Task) -> None:
        w.task = t
        try:
            w.conn.send(self.payload(t.items))
        except OSError:  # it died before taking the task: not the task's fault
            w.task = None
            self.todo.appendleft(t)
            self._remove(w)
            self.boot_deaths += 1
            if self.boot_deaths > 2 * self.n + 2:
                raise WorkerPoolError(
                    f"sweep workers die before taking any task ({describe_exit(w.proc.exitcode)})"
                ) from None

    def _retire(self, w: _Worker) -> None:
        with contextlib.suppress(OSError):
            w.conn.send(None)
        self._remove(w)

    def _remove(self, w: _Worker) -> None:
        w.proc.join(5)
        if w.proc.is_alive():
            w.proc.kill()
            w.proc.join()
        w.conn.close()
        self.workers.remove(w)

    def _collect(self, w: _Worker) -> Iterator[tuple[list, Any]]:
        try:
            if w.conn.poll():
                result = w.conn.recv()
                task, w.task = w.task, None
                assert task is not None  # only busy workers are collected
                yield task.items, result
                return
        except (EOFError, OSError):
            pass
        if w.proc.is_alive() and not w.conn.closed:
            return  # woken for nothing; wait again
        yield from self._bury(w)

    def _bury(self, w: _Worker) -> Iterator[tuple[list, Any]]:
        task = w.task
        assert task is not None
        self._remove(w)
        why = describe_exit(w.proc.exitcode)
        self.generation += 1  # the retries go to workers started from now on
        if task.attempt == 0:
            for item in reversed(task.items):  # each alone, so a second death names its sample
                self.todo.appendleft(_Task([item], 1, self.generation, why))
            return
        yield task.items, self.on_lost(task.items, f"worker lost twice: {task.first_death}, then on the retry {why}")

    def close(self, now: bool = False) -> None:
        """Stop every worker: idle ones are told to exit, busy ones terminated, stragglers killed;
        ``now``: every one terminated at once (the sweep will not run)."""
        for w in self.workers:
            with contextlib.suppress(OSError):
                if w.task is None and not now:
                    w.conn.send(None)
                else:
                    w.proc.terminate()
        deadline = time.monotonic() + 5.0
        for w in self.workers:
            w.proc.join(max(0.0, deadline - time.monotonic()))
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join()
            w.conn.close()
        self.workers = []
