"""Monte-Carlo and grid sweeps over scenario keys: ``auvform sweep``.

A sweep starts from one scenario (the *base*) and makes samples, each a full
resolved scenario with its own name ``<base>_s00012`` and its own
``scenario.seed``. As each sample finishes, its scenario is saved as
``<out>/samples/<name>.toml`` (``auvform run`` on it reruns that row alone and
gives the identical result) and its row is appended to ``<out>/rows.jsonl``.
At the end the rows go to ``<out>/sweep.parquet`` (one row per sample,
failures included) and ``<out>/summary.json``, and ``rows.jsonl`` is removed.

What varies
-----------
``--vary KEY=DIST`` draws ``KEY`` at random for every sample; ``KEY`` is a key
path of the resolved scenario, written as the validation messages write it
(``controller.lambda4``, ``vehicles[0].eta0[0]``, ``disturbance.current[1]``,
``leader_path.x[0].c1``), and must name one scalar value there. ``DIST`` is

=========================  ==================================================
``uniform(lo, hi)``        uniform on ``[lo, hi)``, ``lo < hi``
``normal(mu, sigma)``      Gaussian, ``sigma > 0``
``loguniform(lo, hi)``     ``exp(uniform(ln lo, ln hi))``, ``0 < lo < hi``
``choice(a, b, ...)``      one of the values, equally likely; numbers,
                           ``true``/``false``, or strings (bare or quoted)
=========================  ==================================================

``--grid KEY=VALUES`` steps ``KEY`` through fixed values: ``v1,v2,...``
(literals as in ``choice``), ``linspace(a, b, n)`` (``n`` evenly spaced values
from ``a`` to ``b``) or ``logspace(a, b, n)`` (``n`` values from ``a`` to
``b``, evenly spaced in log: the *endpoints are values in real units*, like
``numpy.geomspace``, not base-10 exponents as in ``numpy.logspace``). A
one-value grid (``--grid scenario.duration=60``) sets a key for every sample.
A key may link several paths with ``+`` to give them one value
(``--grid 'sensors.velocity_noise[0]+sensors.velocity_noise[1]=...'``).

The samples are the cartesian product of all grid keys (the first ``--grid``
varies slowest), each grid point crossed with ``--samples N`` random draws of
the ``--vary`` keys: ``G x N`` samples, index ``g N + r`` for grid point ``g``
and draw ``r``. With grids only, ``N`` defaults to 1; with ``--vary`` it must be
given; with neither, the sweep is ``N`` replicates of the base scenario that
differ only in their seed. A sweep has at most :data:`MAX_SAMPLES` samples
(``--max-samples`` raises it); a larger request, or one grid of more values,
is refused before any value is made.

Each sample's values are set on the base scenario *as written*, before it is
resolved, so that a default copied from the varied key follows it: varying
``faults.effectiveness[0]`` changes every vehicle that has no ``faults`` of its
own, and varying the leader path moves every ``eta0`` left to its default. A
table or list the file leaves out is filled from the resolved base first
(varying ``vehicles[0].eta0[0]`` keeps that vehicle's resolved ``eta0[1:]``).
Every sample is then resolved through the same validation as a file, and
every ``choice(...)`` value is checked whether or not a draw lands on it, so an
invalid value is refused with its key path before anything is written (a
large sweep resolves each distinct set of values once, and of its random draws
each key's extremes and a spread: :meth:`SamplePlan.check`; a progress line
shows on a terminal; a sample that still turns out invalid when it is made is
an error row naming its value). A key that no sample's law or stage reads
(``controller.pd.kp`` while every sample runs ``nfftsm``, ``actuation.*`` on
vehicles with ideal actuation) is refused too, unless the sweep also varies
that law's ``kind`` or a vehicle's ``model`` (:mod:`~auvform_mj.sweeps.reads`).

Seeds: sample ``j`` of ``--seed S`` draws its values from
``numpy.random.SeedSequence(S, spawn_key=(j, 0))`` and gets
``scenario.seed`` from ``SeedSequence(S, spawn_key=(j, 1))``: the same sample
index gives the same sample whatever ``--samples`` is.

Interruption and resuming
-------------------------
Every finished row is on disk (``rows.jsonl``, synced) before it counts as
done. Ctrl-C or SIGTERM stops the workers, writes ``sweep.parquet`` and
``summary.json`` of the rows done so far (``"complete": false``), prints how to
resume and exits 130; after SIGKILL the rows are in ``rows.jsonl`` alone.
``--resume`` (the same scenario and options) runs only the samples not done
and gives the same ``sweep.parquet`` as an uninterrupted sweep (the batch
columns aside: :data:`BATCH_COLUMNS`). A folder holding an unfinished sweep is
refused without ``--resume``.
"The same" is judged by content, never by the path a file was spelled by: the
scenario as written and resolved, the bytes of every vehicle model file it
uses (``.toml``, MJCF and what the MJCF includes), the option values, the
engine and the package version (:mod:`~auvform_mj.sweeps.identity`); a resume
of anything else is refused with one line saying what differs.

Where it runs
-------------
:func:`run_sweep` runs the samples on one of three backends, and every backend
returns the same rows in sample order:

- ``serial``: one after another in this process;
- ``process``: a pool of worker processes (``spawn``), all cores by default
  (:mod:`auvform_mj.sweeps.workers`: workers die with the parent whatever
  killed it; a dead worker's samples are retried once, each alone, on a
  worker started after the death, and become error rows if that dies too);
- ``dask``: a Dask distributed cluster at ``--cluster ADDRESS``
  (``tcp://host:8786``; start one with ``dask scheduler`` and ``dask worker
  ADDRESS`` on machines that have this package installed; custom vehicle
  models must sit at the same path on every machine).

Why Dask distributed rather than Ray: it is pure Python from PyPI (no
separate runtime or wheels per platform), runs plain picklable functions as
tasks, and ``distributed.LocalCluster`` gives tests and laptops the same
scheduler/worker protocol as a real cluster in one line. Ray would add a
large binary runtime for a workload that is independent tasks with small
inputs and outputs, which both handle equally well.

Exit status of ``auvform sweep`` (:func:`exit_status`): 0 every sample ran
clean; 1 some diverged; 2 bad input or usage (nothing was written); 4 the sweep
folder could not be written; 5 some samples have no result (a worker died twice
on them, the cluster lost them, or they raised an error: their ``error`` and
``message`` columns say which), or the workers could not be kept alive;
130 interrupted.

The engine hook
---------------
Each sample runs through ``run_one(scenario) -> row`` (default
:func:`run_scenario`: :func:`auvform_mj.sim.loop.simulate`, then
:func:`result_row`). A batched engine plugs in as
``run_many(scenarios) -> rows``: it takes a list of resolved scenarios and
returns one row dict per scenario, in the same order, with the same columns as
:func:`result_row` (a diverged sample is a row with ``diverged = True``, not an
exception). :func:`run_sweep` hands it chunks of ``chunk_size`` samples (default:
the samples split evenly over the workers, at most :data:`MAX_BATCH`), one
chunk per task, on any backend. Both callables must be module-level functions
so that worker processes can unpickle them. Each row says how it was run:
``batch_wall_s`` (the wall time of the call or loop it ran in, not its own),
``batch_size`` and ``batch_id`` (the index of that batch's first sample). They
are measured around each call; a ``run_many`` that runs several loops per call
sets them per loop itself (``batch_id`` the position of the loop's first
scenario in its list), as :func:`run_batched` does. :func:`sweep` takes the hooks,
with the backend, in one :class:`Execution`, e.g.
``sweep(base, vary, out=out, execution=Execution(backend="serial", run_many=my_engine))``.

The pieces live in :mod:`~auvform_mj.sweeps.options` (the option language),
:mod:`~auvform_mj.sweeps.samples`, :mod:`~auvform_mj.sweeps.executors`
(engines and backends) and :mod:`~auvform_mj.sweeps.rows`; this module puts
them together and re-exports their public names.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from auvform_mj.outputs.runfolder import RunFolderError, claim_sweep
from auvform_mj.sweeps import identity
from auvform_mj.sweeps.executors import (
    BACKENDS,
    DEFAULT_EXECUTION,
    ENGINES,
    MAX_BATCH,
    ROW_SERIES,
    Execution,
    RunMany,
    RunOne,
    SweepRun,
    check_backend,
    connect,
    default_workers,
    process_pool,
    run_batched,
    run_chunk,
    run_scenario,
    run_sweep,
)
from auvform_mj.sweeps.options import (
    DISTRIBUTIONS,
    MAX_SAMPLES,
    Dist,
    Grid,
    SweepSpecError,
    Vary,
    check_leaf,
    get_value,
    linked,
    parse_dist,
    parse_grid,
    parse_grid_values,
    parse_path,
    parse_vary,
    set_value,
)
from auvform_mj.sweeps.reads import check_read
from auvform_mj.sweeps.rows import (
    BASE,
    BATCH_COLUMNS,
    FOLLOWER_COLUMNS,
    JOURNAL,
    LINK_COLUMNS,
    PARQUET,
    ROW_COLUMNS,
    SAMPLES,
    SCHEMA_VERSION,
    SUMMARY,
    Journal,
    SweepIOError,
    columns,
    error_row,
    read_rows,
    result_row,
    spec_of,
    summarise,
    summary_text,
    write_parquet,
    write_text,
)
from auvform_mj.sweeps.samples import (
    Base,
    Sample,
    SamplePlan,
    as_base,
    make_samples,
    plan_samples,
    read_raw,
    sample_name,
    set_raw,
)
from auvform_mj.sweeps.workers import WorkerPoolError

__all__ = [
    "BACKENDS",
    "BASE",
    "BATCH_COLUMNS",
    "DEFAULT_EXECUTION",
    "DISTRIBUTIONS",
    "ENGINES",
    "FOLLOWER_COLUMNS",
    "JOURNAL",
    "LINK_COLUMNS",
    "MAX_BATCH",
    "MAX_SAMPLES",
    "PARQUET",
    "ROW_COLUMNS",
    "ROW_SERIES",
    "SAMPLES",
    "SCHEMA_VERSION",
    "SUMMARY",
    "Base",
    "Dist",
    "Execution",
    "Grid",
    "Journal",
    "Sample",
    "SamplePlan",
    "SweepIOError",
    "SweepInterrupted",
    "SweepProgress",
    "SweepRun",
    "SweepSpecError",
    "Vary",
    "WorkerPoolError",
    "as_base",
    "check_backend",
    "check_leaf",
    "columns",
    "connect",
    "default_workers",
    "error_row",
    "exit_status",
    "get_value",
    "linked",
    "make_samples",
    "parse_dist",
    "parse_grid",
    "parse_grid_values",
    "parse_path",
    "parse_vary",
    "plan_samples",
    "read_raw",
    "read_rows",
    "result_row",
    "run_batched",
    "run_chunk",
    "run_scenario",
    "run_sweep",
    "sample_name",
    "set_raw",
    "set_value",
    "spec_of",
    "summarise",
    "summary_text",
    "sweep",
    "write_parquet",
]

#: Exit statuses of ``auvform sweep`` and ``auvform study`` (module docstring).
EXIT_OK, EXIT_DIVERGED, EXIT_BAD_INPUT, EXIT_IO, EXIT_NO_RESULT, EXIT_INTERRUPTED = 0, 1, 2, 4, 5, 130


class SweepInterrupted(Exception):
    """Ctrl-C or SIGTERM stopped a sweep; the rows done are kept. ``str()`` is one line."""

    def __init__(self, out: Path, done: int, total: int):
        self.out, self.done, self.total = Path(out), done, total
        super().__init__(
            f"interrupted: {done} of {total} samples done, kept in {self.out / PARQUET} and {self.out / JOURNAL}"
        )


def exit_status(summary: dict) -> int:
    """0 clean, 1 some sample diverged, 5 some sample has no result (which outranks 1)."""
    c = summary["counts"]
    return EXIT_NO_RESULT if c["errors"] else EXIT_DIVERGED if c["diverged"] else EXIT_OK


class SweepProgress:
    """``name: 12/100 runs, 1 failed, 8.1 runs/min, ~11 min left`` on a terminal; silent otherwise."""

    def __init__(self, label: str, total: int, stream=None, start: int = 0):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self.label, self.total, self.start, self.t0 = label, total, start, time.perf_counter()

    def __call__(self, done: int, failed: int) -> None:
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        rate = 60.0 * (done - self.start) / el if el > 0 else 0.0
        left = (self.total - done) / rate if rate > 0 else float("nan")
        eta = ""
        if done < self.total and math.isfinite(left):
            eta = f", ~{left * 60:.0f} s left" if left < 1 else f", ~{left:.1f} min left"
        self.stream.write(f"\r{self.label}: {done}/{self.total} runs, {failed} failed, {rate:.1f} runs/min{eta}   ")
        if done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def check_progress(label: str, stream=None) -> Callable[[str, int, int], None] | None:
    """``name: checking samples: values 40000/100000`` on a terminal while a sweep is checked; ``None`` otherwise."""
    stream = stream or sys.stderr
    if not stream.isatty():
        return None
    words = {"values": "drawing their values", "resolve": "resolving"}

    def show(phase: str, done: int, total: int) -> None:
        stream.write(f"\r{label}: checking samples: {words.get(phase, phase)} {done}/{total}   ")
        if phase == "resolve" and done >= total:
            stream.write("\n")
        stream.flush()

    return show


# --------------------------------------------------------------- the folder
def fingerprint(
    base: Base, vary: Sequence[Vary], grid: Sequence[Grid], samples: int | None, seed: int, engine: str
) -> str:
    """What makes two sweeps the same sweep (so that one may resume the other): :mod:`~auvform_mj.sweeps.identity`."""
    pieces = identity.parts(base.raw, base.resolved, base.base_dir, vary, grid, samples, seed, engine)
    return identity.fingerprint(pieces)


def _engine_id(run_one: RunOne, run_many: RunMany | None) -> str:
    fn = run_many if run_many is not None else run_one
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', repr(fn))}"


def check_out(out: Path) -> Path:
    """The sweep folder, made if needed; refused (one line) if it is a file or cannot be written."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SweepSpecError(f"--out {out}: is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise SweepSpecError(f"--out {out}: cannot write there: {exc.strerror or exc}") from None
    return out


def _clear(out: Path, base_name: str) -> None:
    """A new sweep: remove the results and sample files an earlier sweep of this base left."""
    own = re.compile(rf"^{re.escape(base_name)}_s\d+\.toml$")
    folder = out / SAMPLES
    for p in folder.glob("*.toml") if folder.is_dir() else ():
        if own.match(p.name):
            p.unlink()
    for name in (PARQUET, SUMMARY):
        (out / name).unlink(missing_ok=True)


def _refuse_other(out: Path, recorded: dict, fp: str, pieces: dict | None) -> None:
    """Refuse (one line naming what changed) to resume a sweep of ``out`` that is not this one."""
    if recorded.get("fingerprint") != fp:
        why = identity.what_changed(recorded.get("parts"), pieces) if pieces else "another scenario or other options"
        raise SweepSpecError(f"--resume: {out} holds a different sweep: {why}; give the same ones, or another --out")


def open_journal(
    out: Path, base: Base, total: int, fp: str, resume: bool, pieces: dict | None = None
) -> tuple[Journal, dict[int, dict]]:
    """The journal to append to and the rows already done (``--resume``), after checking the folder.

    ``pieces``: the sweep's :func:`~auvform_mj.sweeps.identity.parts`, kept in the journal's header so
    that a later ``--resume`` of another sweep can say what differs."""
    path = out / JOURNAL
    header, done = Journal.read(path)
    if header is not None and not resume:
        raise SweepSpecError(
            f"{out}: holds an unfinished sweep ({len(done)} of {header.get('total')} rows in {JOURNAL}); "
            "add --resume to finish it, or give another --out"
        )
    if header is not None:
        _refuse_other(out, header, fp, pieces)
    try:
        for tmp in [*out.glob(".*.tmp"), *(out / SAMPLES).glob(".*.tmp")]:
            tmp.unlink()  # left by a write that a kill cut short (atomic_write's temporary names)
        if header is not None:
            return Journal(path), done
        _clear(out, base.name)
        (out / SAMPLES).mkdir(exist_ok=True)
        write_text(out / BASE, base.scenario.to_toml())
    except OSError as exc:
        raise SweepIOError(f"{out}: cannot write: {exc.strerror or exc}") from None
    return Journal(path, {"fingerprint": fp, "total": total, "scenario": base.name, "parts": pieces}), {}


def _finished(out: Path, fp: str, pieces: dict | None = None) -> dict | None:
    """The summary of a sweep already complete in ``out`` with this fingerprint, else ``None``;
    refused (one line) if ``out`` holds another sweep, complete or not."""
    try:
        summary = json.loads((out / SUMMARY).read_text())
    except (OSError, ValueError):
        return None
    if not (out / JOURNAL).is_file() and summary.get("fingerprint") is not None:
        _refuse_other(out, summary, fp, pieces)  # with a journal, open_journal checks its header
    ok = summary.get("fingerprint") == fp and summary.get("complete") and (out / PARQUET).is_file()
    return summary if ok else None


def _keeper(out: Path, journal: Journal, ran: list[int]) -> Callable[[list[tuple[Sample, dict]]], None]:
    """``on_rows``: each sample's scenario file, then its row in the journal."""

    def keep(pairs: list[tuple[Sample, dict]]) -> None:
        for s, _ in pairs:
            if s.error is not None:
                continue  # it does not resolve: its row says why, and there is no file to rerun
            try:
                write_text(out / SAMPLES / f"{s.name}.toml", s.to_toml())
            except OSError as exc:
                raise SweepIOError(f"{out / SAMPLES}: cannot write: {exc.strerror or exc}") from None
        journal.append([row for _, row in pairs])
        ran[0] += len(pairs)

    return keep


def write_results(
    out: Path,
    base: dict,
    run: SweepRun,
    spec: dict,
    total: int | None = None,
    fp: str | None = None,
    pieces: dict | None = None,
) -> dict:
    """Write ``sweep.parquet`` and ``summary.json`` (with the sweep's fingerprint ``fp`` and its
    ``parts``); returns the summary."""
    out = Path(out)
    summary = summarise(base, run, spec, total)
    if fp is not None:
        summary["fingerprint"], summary["parts"] = fp, pieces
    try:
        write_parquet(out / PARQUET, run.rows)
        write_text(out / SUMMARY, json.dumps(summary, indent=2))
    except OSError as exc:
        raise SweepIOError(f"{out}: cannot write the results: {exc.strerror or exc}") from None
    return summary


@contextlib.contextmanager
def _terminate_as_interrupt():
    """SIGTERM and SIGHUP stop the sweep the way Ctrl-C does (rows kept, exit 130)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt(signal.Signals(signum).name)

    old = {s: signal.signal(s, interrupt) for s in (signal.SIGTERM, getattr(signal, "SIGHUP", signal.SIGTERM))}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# ---------------------------------------------------------------- the sweep
@dataclass
class _Job:
    """One sweep, checked and ready to run."""

    base: Base
    plan: SamplePlan
    spec: dict
    fp: str
    out: Path
    parts: dict


def _prepare(
    base: Any,
    vary: Sequence[str],
    grid: Sequence[str],
    samples: int | None,
    seed: int,
    out: Path | None,
    engine_id: str,
    max_samples: int,
    base_dir: Path | None,
) -> _Job:
    """Parse and check the whole request; nothing is written but the (empty) ``out`` folder."""
    base = as_base(base, base_dir)
    if isinstance(max_samples, bool) or not isinstance(max_samples, int) or max_samples < 1:
        raise SweepSpecError(f"--max-samples {max_samples}: must be a positive integer")
    vs = [parse_vary(t, base) for t in vary]
    gs = [parse_grid(t, base, max_samples) for t in grid]
    check_read(base.resolved, vs, gs, base.base_dir)
    plan = plan_samples(base, vs, gs, samples, seed, max_samples)
    plan.check(note=lambda line: print(line, file=sys.stderr), progress=check_progress(base.name))
    pieces = identity.parts(base.raw, base.resolved, base.base_dir, vs, gs, samples, seed, engine_id)
    spec = {**spec_of(vs, gs, samples, seed), "max_samples": max_samples}
    out = Path(out) if out else Path("renders") / "sweeps" / base.name
    return _Job(base, plan, spec, identity.fingerprint(pieces), out, pieces)


def _execute(job: _Job, client: Any, resume: bool, progress: bool, run_kw: dict) -> dict:
    """Run the samples not done, keeping each row as it finishes; write the results."""
    journal, done = open_journal(job.out, job.base, len(job.plan), job.fp, resume, job.parts)
    ran, t0 = [0], time.perf_counter()
    bar = SweepProgress(job.base.name, len(job.plan), start=len(done)) if progress else None
    try:
        with _terminate_as_interrupt():
            run = run_sweep(
                job.plan, cluster=client, progress=bar, done=done, on_rows=_keeper(job.out, journal, ran), **run_kw
            )
    except KeyboardInterrupt:
        journal.close()
        _, rows = Journal.read(job.out / JOURNAL)
        partial = SweepRun([rows[j] for j in sorted(rows)], run_kw["backend"], 0, time.perf_counter() - t0, ran[0])
        write_results(job.out, job.base.resolved, partial, job.spec, len(job.plan), job.fp, job.parts)
        raise SweepInterrupted(job.out, len(rows), len(job.plan)) from None
    finally:
        journal.close()
    _, rows = Journal.read(job.out / JOURNAL)  # the rows as kept: a resumed sweep gives the same table
    run.rows = [rows[j] for j in range(len(job.plan))]
    summary = write_results(job.out, job.base.resolved, run, job.spec, len(job.plan), job.fp, job.parts)
    (job.out / JOURNAL).unlink()
    return summary


def sweep(
    base: Any,
    vary: Sequence[str] = (),
    grid: Sequence[str] = (),
    samples: int | None = None,
    seed: int = 0,
    out: Path | None = None,
    *,
    execution: Execution = DEFAULT_EXECUTION,
    progress: bool = False,
    resume: bool = False,
    max_samples: int = MAX_SAMPLES,
    base_dir: Path | None = None,
) -> tuple[Path, dict]:
    """Parse, check, run and write a whole sweep (what ``auvform sweep`` does).

    Args:
        base: a :class:`Base` (``Base.load(spec)``), or a raw scenario dict
            (parsed TOML; a resolved scenario is one, with every default
            written out) with ``base_dir`` for its relative model paths.
        vary, grid: option texts ``KEY=DIST`` / ``KEY=VALUES``.
        samples, seed: ``--samples`` and ``--seed``.
        out: the sweep folder (default ``renders/sweeps/<base name>/``).
        execution: backend, workers, cluster, task size and engine (:class:`Execution`;
            default :data:`DEFAULT_EXECUTION`: the batched engine on a local process pool of all cores).
        progress: show a progress line on stderr when it is a terminal.
        resume: finish the unfinished sweep in ``out`` (same base and options).
        max_samples: the most samples (grid points x draws) to accept.

    Returns:
        ``(out, summary)``.

    Raises:
        SweepSpecError: a bad request, or another sweep is writing ``out`` (nothing has been written).
        SweepInterrupted: Ctrl-C or SIGTERM; the rows done are kept.
        SweepIOError: the sweep folder could not be written.
        WorkerPoolError: the worker processes die before taking any task.
    """
    workers, cluster, run_one, run_many = execution.workers, execution.cluster, execution.run_one, execution.run_many
    backend = execution.backend or ("dask" if cluster is not None else "process")
    check_backend(backend, cluster, workers)
    if execution.engine not in ENGINES:
        raise SweepSpecError(f"--engine {execution.engine}: expected " + " or ".join(ENGINES))
    if run_many is None and execution.engine == "batched":
        run_many = run_batched
    # Local workers start first: they boot (imports, the compiled loop's cache) while the request is checked.
    pool = process_pool(workers or default_workers(), run_one, run_many) if backend == "process" else None
    if pool is not None:
        pool.prestart()
    ran = False
    try:
        job = _prepare(base, vary, grid, samples, seed, out, _engine_id(run_one, run_many), max_samples, base_dir)
        # Connect before writing anything, so a wrong address leaves no half-made folder.
        client = connect(cluster) if isinstance(cluster, str) else cluster
        try:
            check_out(job.out)
            try:
                claim = claim_sweep(job.out)  # one sweep writes a folder at a time
            except RunFolderError as exc:
                raise SweepSpecError(str(exc)) from None
            with claim:
                done = _finished(job.out, job.fp, job.parts) if resume else None
                if done is not None:
                    return job.out, done
                run_kw = dict(
                    backend=backend,
                    workers=workers,
                    run_one=run_one,
                    run_many=run_many,
                    chunk_size=execution.chunk_size,
                    pool=pool,
                )
                ran = True
                return job.out, _execute(job, client, resume, progress, run_kw)
        finally:
            if client is not None and client is not cluster:
                client.close()
    finally:
        if pool is not None:
            pool.close(now=not ran)
