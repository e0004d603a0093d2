"""Where a sweep's samples run: the engines (one run per sample, or many
formations per vectorised loop) and the backends (this process, a local
process pool, a Dask cluster). Every backend gives the same rows in sample
order; rows are handed to ``on_rows`` as each task finishes, so that the
caller can keep them before the sweep ends.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from auvform_mj.sweeps.options import SweepSpecError
from auvform_mj.sweeps.rows import error_row, failed, result_row
from auvform_mj.sweeps.samples import Sample

BACKENDS = ("serial", "process", "dask")
#: The values of :attr:`Execution.engine` (``auvform sweep --engine``).
ENGINES = ("batched", "single")

#: The series :func:`result_row` and the run's plausibility warnings (``nu``: a leader swimming backwards,
#: ``thrust_cmd``: thrusters at a limit) read; a batched sweep records only these (the link ones only over
#: a link, ``thrust_cmd`` only with thrusters).
ROW_SERIES = (
    "eta",
    "nu",
    "x1",
    "d_hat",
    "d_true",
    "tau_cmd",
    "tau_applied",
    "thrust_cmd",
    "link_age",
    "link_lost",
    "formation_error",
)

#: Most formations in one batched loop, and so the most samples per task. The
#: compiled loop's cost per vehicle-step is lowest at 16-32 formations and grows
#: beyond, as a batch's MuJoCo data outgrows the caches (paper case 1, 60 s,
#: measured in one session: 1.25 us at 4, 1.19 at 16, 1.20 at 32, 1.23 at 64,
#: 1.32 at 128). Smaller tasks also keep the rows flowing to disk and the
#: workers evenly loaded; each holds every sample of :data:`ROW_SERIES` for
#: each of its vehicles (a 60 s run at 100 Hz is ~0.9 MB per vehicle).
MAX_BATCH = 32

RunOne = Callable[[dict], dict]
RunMany = Callable[[list[dict]], list[dict]]


# ------------------------------------------------------------------- engines
def run_scenario(scn: dict) -> dict:
    """The default ``run_one``: simulate one resolved scenario and return its :func:`result_row`."""
    from auvform_mj.sim.simulate import simulate

    run = simulate(scn)
    return result_row(run.arrays(), scn, run.bounds, run.diverged, run.metrics)


def run_batched(scns: list[dict], extra: Callable[[Any], dict] | None = None) -> list[dict]:
    """The batched engine as a ``run_many``: one :func:`~auvform_mj.sim.loop.simulate_many`
    loop per group of compatible scenarios (:func:`~auvform_mj.sim.loop.batch_key`),
    at most :data:`MAX_BATCH` formations each; follower-repulsion scenarios run alone.
    ``extra(run) -> columns`` adds columns of each :class:`~auvform_mj.sim.run.Run` to its row
    (a falsification's, :func:`auvform_mj.sweeps.falsify.extra_columns`).

    Rows equal :func:`run_scenario`'s: the batched and single loops are the same
    code (``tests/test_batch.py`` holds them to 1e-9).
    """
    from auvform_mj.config.scenario import as_scenario
    from auvform_mj.sim.setup import batch_key
    from auvform_mj.sim.simulate import simulate_many

    rows: list[dict | None] = [None] * len(scns)
    typed = [as_scenario(scn) for scn in scns]  # validated once: simulate_many takes them as they are
    groups: dict[tuple, list[int]] = {}
    for i, scn in enumerate(typed):
        key = batch_key(scn)
        groups.setdefault(key + ((i,) if scn.formation.follower_repulsion else ()), []).append(i)
    for members in groups.values():
        for a in range(0, len(members), MAX_BATCH):
            part = members[a : a + MAX_BATCH]
            t0 = time.perf_counter()
            runs = simulate_many([typed[i] for i in part], series=ROW_SERIES)
            batch = batch_columns(time.perf_counter() - t0, len(part), part[0])
            for i, run in zip(part, runs):
                row = result_row(run.arrays(), scns[i], run.bounds, run.diverged, run.metrics)
                rows[i] = {**row, **(extra(run) if extra is not None else {}), **batch}
    return rows  # type: ignore[return-value]


def batch_columns(wall_s: float | None, size: int, first: int) -> dict:
    """The :data:`~auvform_mj.sweeps.rows.BATCH_COLUMNS` of the rows of one timed call of ``size`` samples
    whose first is ``first`` (a ``run_many`` gives it as a position in its list; :func:`run_chunk` makes
    that the sample index)."""
    return {"batch_wall_s": wall_s, "batch_size": size, "batch_id": first}


def run_chunk(
    chunk: list[tuple[int, dict]], run_one: RunOne, run_many: RunMany | None, quiet: bool
) -> list[tuple[int, dict]]:
    """Run one task's samples; the same code on every backend. Returns ``(index, row)`` pairs.

    An exception becomes that sample's error row (for ``run_many``: every row
    of the chunk, since a batch cannot say which sample raised).
    """
    if quiet:  # a worker process of ours: keep MuJoCo from writing MUJOCO_LOG.TXT into its folder
        from auvform_mj.sim.plant import silence_mujoco_warnings

        silence_mujoco_warnings()
    if run_many is not None:
        t0 = time.perf_counter()
        try:
            rows = [dict(r) for r in run_many([scn for _, scn in chunk])]
            if len(rows) != len(chunk):
                raise RuntimeError(f"run_many returned {len(rows)} rows for {len(chunk)} scenarios")
        except Exception as exc:  # noqa: BLE001 - a failure is a result, never a lost row
            msg = f"batch of {len(chunk)} failed: {type(exc).__name__}: {exc}"
            return [(j, {**error_row(msg), **batch_columns(None, len(chunk), chunk[0][0])}) for j, _ in chunk]
        whole = batch_columns(time.perf_counter() - t0, len(chunk), 0)
        out = []
        for (j, _), r in zip(chunk, rows):  # a run_many that timed its own batches says so; else the call is one
            own = r.get("batch_id") if r.get("batch_wall_s") is not None else None
            batch = whole if own is None else batch_columns(r["batch_wall_s"], r.get("batch_size", 1), own)
            out.append((j, {**r, **batch, "batch_id": chunk[batch["batch_id"]][0]}))
        return out
    out = []
    for j, scn in chunk:
        t0 = time.perf_counter()
        try:
            row = dict(run_one(scn))
        except Exception as exc:  # noqa: BLE001 - a failure is a result, never a lost row
            row = error_row(f"{type(exc).__name__}: {exc}")
        row.update(batch_columns(time.perf_counter() - t0, 1, j))
        out.append((j, row))
    return out


def _payload(samples: list[Sample]) -> list[tuple[int, dict]]:
    return [(s.index, s.scenario) for s in samples]


def _lost(samples: list[Sample], why: str) -> list[tuple[int, dict]]:
    # The worker itself died (killed, out of memory, a crash in native code):
    # its samples are still rows, flagged with what happened.
    return [(s.index, {**error_row(why), **batch_columns(None, len(samples), samples[0].index)}) for s in samples]


# ------------------------------------------------------------------ backends
def connect(address: str):
    """A ``distributed.Client`` for a scheduler address; a one-line :class:`SweepSpecError` if there is none."""
    try:
        from distributed import Client
    except ImportError:
        raise SweepSpecError("--backend dask needs Dask distributed: pip install 'auvform_mj[cluster]'") from None
    try:
        return Client(address)
    except (OSError, ValueError, TypeError) as exc:  # unreachable, timed out, or not an address
        raise SweepSpecError(f"--cluster {address}: cannot connect to a Dask scheduler: {exc}") from None


def default_workers() -> int:
    """Cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def check_backend(backend: str, cluster: Any, workers: int | None) -> None:
    """Refuse a bad backend request before anything runs or is written."""
    if backend not in BACKENDS:
        raise SweepSpecError(f"--backend {backend}: expected one of " + ", ".join(BACKENDS))
    if backend == "dask" and cluster is None:
        raise SweepSpecError("--backend dask needs --cluster ADDRESS (a Dask scheduler, e.g. tcp://host:8786)")
    if cluster is not None and backend != "dask":
        raise SweepSpecError(f"--cluster is for --backend dask, not {backend}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise SweepSpecError(f"--workers {workers}: must be >= 1")


Stream = Iterator[tuple[list[Sample], list[tuple[int, dict]]]]


def _serial(tasks: Iterable[list[Sample]], run_one: RunOne, run_many: RunMany | None) -> Stream:
    for samples in tasks:
        yield samples, run_chunk(_payload(samples), run_one, run_many, False)


def process_pool(n: int, run_one: RunOne, run_many: RunMany | None):
    """The local worker pool of a ``process`` sweep: ``n`` workers running :func:`run_chunk`."""
    from auvform_mj.sweeps.workers import WorkerPool

    return WorkerPool(n, run_chunk, (run_one, run_many, True), _payload, _lost, init=worker_init)


def _process(tasks: Iterable[list[Sample]], n: int, run_one: RunOne, run_many: RunMany | None, pool=None) -> Stream:
    if pool is None:
        pool = process_pool(n, run_one, run_many)
    else:
        pool.shrink(n)
    yield from pool.run(tasks)


def worker_init() -> None:
    """What a sweep worker process does once: switch MuJoCo's profiling timers off (a worker is this
    package's own process, and no result reads them; :func:`~auvform_mj.sim.compiled.mjcall.timers_off`)."""
    try:
        from auvform_mj.sim.compiled import mjcall
    except ImportError:  # no numba: the NumPy loop, whose cost is elsewhere
        return
    mjcall.timers_off()


def _dask(tasks: Iterable[list[Sample]], client: Any, run_one: RunOne, run_many: RunMany | None) -> Stream:
    """Tasks on a Dask cluster, at most two per worker thread in flight (the rest not yet made)."""
    from distributed import as_completed

    source, owner = iter(tasks), {}
    pending = as_completed()

    def submit() -> None:
        samples = next(source, None)
        if samples is not None:
            fut = client.submit(run_chunk, _payload(samples), run_one, run_many, True, pure=False)
            owner[fut.key] = (fut, samples)
            pending.add(fut)

    for _ in range(2 * dask_threads(client)):
        submit()
    try:
        for fut in pending:
            _, samples = owner.pop(fut.key)
            try:
                pairs = fut.result()
            except Exception as exc:  # noqa: BLE001 - a lost worker or a task that could not run
                pairs = _lost(samples, f"worker lost: {type(exc).__name__}: {exc}")
            yield samples, pairs
            submit()
    finally:
        client.cancel([f for f, _ in owner.values()])


def dask_threads(client: Any) -> int:
    return sum(w["nthreads"] for w in client.scheduler_info()["workers"].values()) or 1


# --------------------------------------------------------------------- sweep
@dataclass(frozen=True)
class Execution:
    """Where and by which engine a sweep's samples run: the ``execution`` of
    :func:`~auvform_mj.sweeps.sweep.sweep` (``auvform sweep --backend --workers --cluster --engine``).

    Attributes:
        backend: ``serial``, ``process`` or ``dask``; ``None``: ``dask`` when ``cluster`` is given,
            else ``process``.
        workers: processes for ``process`` (default: all cores).
        cluster: for ``dask``: a scheduler address (``tcp://host:8786``) or a ``distributed.Client``.
        chunk_size: samples per task (default as :func:`run_sweep`).
        engine: ``batched`` (:func:`run_batched`, many formations per loop) or ``single``
            (one ``run_one`` per sample); ignored when ``run_many`` is given.
        run_one, run_many: the engine hooks, as :func:`run_sweep`.
    """

    backend: str | None = None
    workers: int | None = None
    cluster: Any = None
    chunk_size: int | None = None
    engine: str = "batched"
    run_one: RunOne = run_scenario
    run_many: RunMany | None = None


#: The default :class:`Execution`: the batched engine on a local process pool of all cores.
DEFAULT_EXECUTION = Execution()


@dataclass
class SweepRun:
    """What :func:`run_sweep` returns: rows in sample order and how they were made.

    ``ran`` counts the rows run by this call (a resumed sweep's earlier rows
    are in ``rows`` but not in ``ran``, nor in the throughput).
    """

    rows: list[dict]
    backend: str
    workers: int
    wall_s: float
    ran: int | None = None

    def __post_init__(self) -> None:
        if self.ran is None:
            self.ran = len(self.rows)

    @property
    def runs_per_min(self) -> float:
        ran = len(self.rows) if self.ran is None else self.ran
        return 60.0 * ran / self.wall_s if self.wall_s > 0 else float("inf")


def _chunks(todo: list[int], size: int) -> list[list[int]]:
    return [todo[i : i + size] for i in range(0, len(todo), size)]


def _stream(backend: str, tasks: Iterable[list[Sample]], n: int, client: Any, run_one, run_many, pool=None) -> Stream:
    if backend == "serial":
        return _serial(tasks, run_one, run_many)
    if backend == "process":
        return _process(tasks, n, run_one, run_many, pool)
    return _dask(tasks, client, run_one, run_many)


def run_sweep(
    samples: Sequence[Sample],
    backend: str = "process",
    workers: int | None = None,
    run_one: RunOne = run_scenario,
    run_many: RunMany | None = None,
    chunk_size: int | None = None,
    cluster: Any = None,
    progress: Callable[[int, int], None] | None = None,
    done: dict[int, dict] | None = None,
    on_rows: Callable[[list[tuple[Sample, dict]]], None] | None = None,
    pool: Any = None,
) -> SweepRun:
    """Run every sample not yet ``done``; rows come back in sample order whatever the backend.

    Args:
        samples: from :func:`~auvform_mj.sweeps.samples.make_samples` or
            :func:`~auvform_mj.sweeps.samples.plan_samples` (sample ``j`` at
            position ``j``; a plan makes each sample only when it is sent).
        backend: ``serial``, ``process`` or ``dask``.
        workers: processes for ``process`` (default: all cores); ignored by
            ``serial`` and ``dask`` (the cluster has its workers).
        run_one: ``run_one(resolved_scenario) -> row`` (module docstring of
            :mod:`auvform_mj.sweeps.sweep`).
        run_many: ``run_many(list_of_resolved_scenarios) -> list_of_rows``;
            when given it is used instead of ``run_one``.
        chunk_size: samples per task; default 1 for ``run_one`` and the
            samples split evenly over the workers for ``run_many``, at most
            :data:`MAX_BATCH`.
        cluster: for ``dask``: a scheduler address (``tcp://host:8786``) or a
            ``distributed.Client``.
        progress: called as ``progress(done, failed)`` after each task.
        done: rows already run, by sample index (a resumed sweep); skipped.
        on_rows: called with ``(sample, row)`` pairs as each task finishes,
            before they count as done.
        pool: for ``process``, a :func:`process_pool` already started (its workers
            boot while the caller prepares); it is closed when the sweep ends.

    Returns:
        A :class:`SweepRun`; each row is ``index, name, seed``, the varied
        values, then the result columns and the batch columns (:data:`~auvform_mj.sweeps.rows.BATCH_COLUMNS`).
    """
    check_backend(backend, cluster if backend == "dask" else None, workers)
    n_workers = 1 if backend == "serial" else (workers or default_workers())
    results = dict(done or {})
    todo = [j for j in range(len(samples)) if j not in results]
    if chunk_size is None:
        chunk_size = 1 if run_many is None else min(MAX_BATCH, max(1, math.ceil(len(todo) / n_workers)))
    chunks = _chunks(todo, chunk_size)
    n_failed = sum(failed(r) for r in results.values())
    client = None
    if backend == "dask":
        from distributed import Client

        client = cluster if isinstance(cluster, Client) else connect(cluster)
        n_workers = dask_threads(client)
    elif backend == "process":
        n_workers = max(1, min(n_workers, len(chunks)))  # no idle processes for a short sweep

    def keep(task: list[Sample], pairs: list[tuple[int, dict]]) -> None:
        nonlocal n_failed
        by_index = dict(pairs)
        rows = [(s, {"index": s.index, "name": s.name, "seed": s.seed, **s.values, **by_index[s.index]}) for s in task]
        if on_rows is not None:
            on_rows(rows)
        results.update((s.index, row) for s, row in rows)
        n_failed += sum(failed(row) for _, row in rows)
        if progress is not None:
            progress(len(results), n_failed)

    make = getattr(samples, "made", samples.__getitem__)

    def tasks() -> Iterator[list[Sample]]:
        """Each chunk's samples, made as the backend asks for them; one that does not resolve is
        kept as an error row here and not sent."""
        for c in chunks:
            made = [make(j) for j in c]
            bad = [s for s in made if s.error is not None]
            if bad:
                keep(bad, [(s.index, {**error_row(str(s.error)), **batch_columns(None, 0, s.index)}) for s in bad])
            if len(bad) < len(made):
                yield [s for s in made if s.error is None]

    t0 = time.perf_counter()
    try:
        for task, pairs in _stream(backend, tasks(), n_workers, client, run_one, run_many, pool):
            keep(task, pairs)
    finally:
        if client is not None and client is not cluster:
            client.close()
    wall = time.perf_counter() - t0
    return SweepRun([results[j] for j in range(len(samples))], backend, n_workers, wall, len(todo))
