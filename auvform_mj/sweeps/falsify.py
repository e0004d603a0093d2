"""Falsification: search a scenario's admissible set for the worst case of a control claim (``auvform falsify``).

A sampled maximum is not a worst case: random draws over a 6- to 20-dimensional
set miss narrow bad regions (a disturbance frequency meeting the observer's
bandwidth, a fault onset timed against the reaching phase). This module searches
for them with an optimiser, and runs random sampling at the same budget beside
it as the baseline, as falsification tools for cyber-physical systems
(S-TaLiRo, Breach) do.

The problem
-----------
- **The admissible set** is a box of scenario key paths (the sweep's key
  syntax, ``+`` linking paths to one value), each with a range, a linear or log
  scale and the assumption of the paper it encodes (:class:`Bound`). It comes
  from a ``[bounds]`` table (a file given by ``--space``, or a study's
  ``[[falsify]]`` entry) or from ``--bound KEY=uniform(lo,hi)`` /
  ``loguniform(lo,hi)``.
- **Assumption checks** (:data:`ASSUMPTIONS`): before it is simulated, every
  candidate's resolved scenario is checked against the set-up the paper's
  claim rests on (ideal sensing and link, control at every physics step,
  unbounded ideal actuation, effectiveness > 0, a nominal model that is
  positive, a disturbance slow against the control rate; ``docs/model.md``
  §4 and §8). A candidate outside one of them is not simulated: its row says
  which (``violations``) and the search sees it as worse than any admissible
  one. An assumption the base scenario itself breaks on purpose (the thruster
  plant's limits) is *waived* by name, and the report says so.
- **The objective** (:data:`OBJECTIVES`) is a metric of the run, the worst over
  the followers, maximised or minimised, or its margin to a fixed-time bound
  (``settling_time_s - T``). A time that never comes (a follower that never
  settles, a run that diverges) counts as the run's duration: as bad as the
  run can show, and flagged ``censored``.

The search
----------
CMA-ES, by pycma (``cma``, N. Hansen's reference implementation, pure Python on
NumPy). Why it: the objectives are non-smooth (settling is read on the
recording's 100 Hz grid) and their scale is unknown, and CMA-ES uses only the
ranking of the candidates, adapts its step and its search directions, and
needs no gradient; it also evaluates a whole generation at once, which is what
the batched engine wants. Scipy's differential evolution was the alternative;
it needs more evaluations on the 6-12 dimensional boxes here. The search runs
on the unit cube (each bound mapped linearly or in log), with pycma's own
boundary handling, and draws its normal deviates from this module's own
``numpy.random.Generator`` (``SeedSequence(seed)``), never from NumPy's global
state. ``method = "random"`` draws the same number of candidates uniformly on the
same cube.

Scale, determinism, resuming
----------------------------
Every generation goes through the sweep engine (:func:`~auvform_mj.sweeps.executors.run_sweep`,
the batched loop, on the ``serial``, ``process`` or ``dask`` backend, the
process pool kept for the whole search). Every candidate's row is in
``rows.jsonl`` (synced) before the search is told about it, so that a search
stopped by Ctrl-C, SIGTERM or a dead worker resumes (``--resume``) from the same
seeds: the optimiser asks again, each candidate already run is checked to be
the same point bit for bit and answered from the journal, and the search goes
on as if it had never stopped.

The falsification folder
------------------------
``candidates.parquet`` (every evaluated candidate, the sweep's row schema plus
``search``, ``search_seed``, ``evaluation``, ``objective``, ``censored``,
``admissible``, ``violations``), ``falsify.json`` (the problem, each search's
best, the verdict), ``worst.toml`` (the worst admissible candidate as a
scenario: ``auvform run worst.toml`` replays it to the reported value bit for
bit, because that value is taken from such a replay, :func:`replay`),
``worst/`` (that replay's run folder), ``figures/convergence.png`` (best so
far against evaluations, search against random, median and range over the
seeds) and ``figures/worst_case.png`` (the worst case's paths and errors).
"""

from __future__ import annotations

import copy
import functools
import hashlib
import json
import math
import time
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from auvform_mj.sweeps import sweep as sweep_mod
from auvform_mj.sweeps.options import SweepSpecError
from auvform_mj.sweeps.samples import resolve

METHODS = ("cma", "random")
MARGINS = ("T0", "T1", "T2", "T")
#: Default evaluations per search, and searches per method (the convergence figure's spread).
BUDGET, SEEDS = 200, 3
FOLDER_FILES = ("candidates.parquet", "falsify.json", "worst.toml")
_PENALTY = 1e300  # the loss of a candidate outside the assumptions: worse than any run


class FalsifyError(SweepSpecError):
    """A bad falsification request: one line naming the key or option, before any simulation."""


# ---------------------------------------------------------------- objectives
@dataclass(frozen=True)
class Metric:
    """An objective's source: a per-follower row column (the worst follower counts) or a row-level one."""

    column: str
    goal: str  # the default direction: "max" or "min"
    unit: str
    per_follower: bool = True
    is_time: bool = False  # a time that may never come: censored to the run's duration
    doc: str = ""


OBJECTIVES = {
    "settling_time_s": Metric(
        "settling_time_s", "max", "s", is_time=True, doc="first time after which max |x1| < settle_tol"
    ),
    "spacing_settling_time_s": Metric(
        "spacing_settling_time_s",
        "max",
        "s",
        is_time=True,
        doc="first time after which the distance to the leader stays within 1 % of the APF spacing",
    ),
    "planar_error_rms_m": Metric(
        "planar_error_rms_m", "max", "m", doc="RMS of the planar tracking error |x1| for t >= 10 s"
    ),
    **{
        f"tau_cmd_peak_{ch}": Metric(f"tau_cmd_peak_{ch}", "max", unit, doc=f"peak commanded {ch} |tau|")
        for ch, unit in (("surge", "N"), ("sway", "N"), ("yaw", "N m"))
    },
    "min_hull_clearance_m": Metric(
        "min_hull_clearance_m", "min", "m", per_follower=False, doc="least hull surface-to-surface distance"
    ),
}


@dataclass(frozen=True)
class Objective:
    """What the search drives to its worst: ``metric`` (:data:`OBJECTIVES`), its direction, and an
    optional fixed-time bound to take it as a margin to (``settling_time_s - T``)."""

    metric: str
    goal: str
    margin: str | None = None

    @classmethod
    def of(cls, metric: str, goal: str | None = None, margin: str | None = None) -> Objective:
        if metric not in OBJECTIVES:
            import difflib

            close = difflib.get_close_matches(metric, OBJECTIVES, 1)
            hint = f"did you mean {close[0]}? " if close else ""
            raise FalsifyError(f"objective {metric!r}: not a metric ({hint}expected one of {', '.join(OBJECTIVES)})")
        goal = goal or OBJECTIVES[metric].goal
        if goal not in ("max", "min"):
            raise FalsifyError(f"goal {goal!r}: expected max or min")
        if margin is not None and (margin not in MARGINS or not OBJECTIVES[metric].is_time):
            raise FalsifyError(f"margin {margin!r}: expected one of {', '.join(MARGINS)}, for a time objective")
        return cls(metric, goal, margin)

    @property
    def label(self) -> str:
        return f"{self.metric} - {self.margin}" if self.margin else self.metric

    def value(self, row: dict, duration: float) -> tuple[float | None, bool]:
        """``(value, censored)`` of a row: the worst follower's metric, a never-reached time as the duration,
        minus the bound for a margin; ``(None, False)`` for a row without results (an error)."""
        m = OBJECTIVES[self.metric]
        if row.get("error") or not row.get("admissible", True):
            return None, False
        if m.per_follower:
            vals = [v for k, v in row.items() if k.endswith("." + m.column)]
        else:
            vals = [row.get(m.column)]
        censored = bool(row.get("diverged")) or any(v is None for v in vals)
        if m.is_time:
            vals = [duration if (v is None or row.get("diverged")) else v for v in vals]
        vals = [float(v) for v in vals if v is not None]
        if not vals:  # a run that diverged on a metric with no censored value: the worst there is
            return (math.inf if self.goal == "max" else -math.inf), True
        worst = max(vals) if self.goal == "max" else min(vals)
        if self.margin:
            worst -= float(row[f"bound_{self.margin}_s"])
        return worst, censored

    def loss(self, value: float | None) -> float:
        """What the optimiser minimises: a larger loss is a better case for the controller."""
        if value is None:
            return _PENALTY
        loss = -value if self.goal == "max" else value
        return max(-_PENALTY / 2, min(_PENALTY / 2, loss))  # finite, ordered, for the optimiser's arithmetic

    def worse(self, a: float, b: float) -> bool:
        return a > b if self.goal == "max" else a < b


# ---------------------------------------------------------------- the box
@dataclass(frozen=True)
class Bound:
    """One dimension of the admissible set.

    Attributes:
        key: a key path of the scenario, or several joined by ``+`` (one value for all).
        lo, hi: the range, ``lo < hi`` (``0 < lo`` on a log scale).
        log: sampled and searched in log.
        assumption: the assumption of the paper this range encodes, in words (reported).
    """

    key: str
    lo: float
    hi: float
    log: bool = False
    assumption: str = ""

    def at(self, z: float) -> float:
        """The value at ``z`` in [0, 1]."""
        z = min(1.0, max(0.0, float(z)))
        if self.log:
            return float(math.exp(math.log(self.lo) + z * (math.log(self.hi) - math.log(self.lo))))
        return float(self.lo + z * (self.hi - self.lo))


def _bound_of(key: str, lo: Any, hi: Any, log: bool, assumption: str, base: Any) -> Bound:
    for x, name in ((lo, "lo"), (hi, "hi")):
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise FalsifyError(f"bounds.{key}: {name} = {x!r}: expected a finite number")
    if not lo < hi:
        raise FalsifyError(f"bounds.{key}: range [{lo:g}, {hi:g}]: needs min < max")
    if log and not lo > 0:
        raise FalsifyError(f"bounds.{key}: a log range needs 0 < min, got {lo:g}")
    for path in sweep_mod.linked(key):
        current = sweep_mod.check_leaf(base.resolved, path)  # one line for an unknown path
        if isinstance(current, bool) or not isinstance(current, int | float):
            raise FalsifyError(f"bounds.{key}: {path} is {type(current).__name__}, not a number")
    return Bound(key, float(lo), float(hi), bool(log), str(assumption))


def parse_bound(text: str, base: Any) -> Bound:
    """``--bound KEY=uniform(lo,hi)`` or ``KEY=loguniform(lo,hi)`` (the sweep's syntax)."""
    key, sep, dist = text.partition("=")
    if not sep or not key.strip():
        raise FalsifyError(f"--bound {text}: expected KEY=uniform(lo,hi) or KEY=loguniform(lo,hi)")
    try:
        d = sweep_mod.parse_dist(dist.strip())
    except ValueError as exc:
        raise FalsifyError(f"--bound {text}: {exc}") from None
    if d.kind not in ("uniform", "loguniform"):
        raise FalsifyError(f"--bound {text}: a bound is uniform(lo,hi) or loguniform(lo,hi), not {d.kind}")
    lo, hi = d.args
    return _bound_of(key.strip(), lo, hi, d.kind == "loguniform", "given on the command line", base)


def bounds_table(table: Any, base: Any, where: str) -> list[Bound]:
    """A ``[bounds]`` table: ``"KEY" = { range = [lo, hi], log = false, assumption = "..." }``."""
    if not isinstance(table, Mapping):
        raise FalsifyError(f"{where}: expected a table of key paths")
    out = []
    for key, spec in table.items():
        if not isinstance(spec, Mapping) or set(spec) - {"range", "log", "assumption"}:
            raise FalsifyError(f"{where}.{key}: expected {{ range = [min, max], log = false, assumption = '...' }}")
        rng = spec.get("range")
        if not isinstance(rng, list) or len(rng) != 2:
            raise FalsifyError(f"{where}.{key}.range = {rng!r}: expected [min, max]")
        out.append(_bound_of(key, rng[0], rng[1], bool(spec.get("log", False)), spec.get("assumption", ""), base))
    return out


# ---------------------------------------------------------------- assumptions
def _ideal_sensing(scn: Any) -> str | None:
    s = scn.sensors
    noisy = any(x > 0 for x in (*s.pose_noise, *s.velocity_noise)) or s.velocity_rate > 0
    return "sensor noise or a sampled velocity" if noisy else None


def _ideal_link(scn: Any) -> str | None:
    return "a [communication] link" if getattr(scn, "communication", None) is not None else None


def _continuous_control(scn: Any) -> str | None:
    return f"control every {scn.scenario.control_every} steps" if scn.scenario.control_every != 1 else None


@functools.lru_cache(maxsize=64)
def _model_is_ideal(model: str) -> bool:
    """Whether a vehicle model (a shipped name or a path) has ideal actuation; read once per search's process."""
    from auvform_mj.config.resources import load_vehicle_model, resolve_model_path

    return load_vehicle_model(resolve_model_path(model)).ideal


def _ideal_actuation(scn: Any) -> str | None:
    for v in scn.vehicles:
        if v.thrust_limit is not None:
            return f"{v.name}: thrust limits"
        if not _model_is_ideal(v.model):
            return f"{v.name}: actuators ({v.model})"
    return None


def _effective_actuators(scn: Any) -> str | None:
    for v in scn.vehicles:
        values = [*v.faults.effectiveness, *(e.effectiveness for e in v.faults.events)]
        if any(not e > 0 for e in values):
            return f"{v.name}: effectiveness {min(values):g}"
    return None


def _positive_model(scn: Any) -> str | None:
    s = scn.uncertainty.nominal_scale
    return f"nominal_scale {s:g}" if not s > 0 else None


def _slow_disturbance(scn: Any) -> str | None:
    """Each disturbance term's frequency at most a tenth of the control rate's Nyquist frequency."""
    h = scn.scenario.timestep * scn.scenario.control_every
    limit = math.pi / (10.0 * h)
    for axis in ("x", "y", "psi"):
        for term in getattr(scn.disturbance, axis):
            if abs(term.omega) > limit and (term.sin or term.cos):
                return f"disturbance.{axis} omega {term.omega:g} rad/s > {limit:g}"
    return None


#: name -> (the assumption in words, where it comes from; the check: a reason it is broken, or None).
ASSUMPTIONS: dict[str, tuple[str, Callable[[Any], str | None]]] = {
    "ideal_sensing": ("exact pose and velocity (docs/model.md §8: the paper's set-up has no sensors)", _ideal_sensing),
    "ideal_link": ("the leader's state known at once (§8; no [communication] link)", _ideal_link),
    "continuous_control": ("control at every physics step (§8, the continuous-time proofs)", _continuous_control),
    "ideal_actuation": (
        "any commanded wrench is applied: no thrust limits, ideal actuators (§8, Theorem 1)",
        _ideal_actuation,
    ),  # fmt: skip
    "effective_actuators": (
        "actuator effectiveness e_j > 0: a fault scales a channel, never removes it (eq. 12)",
        _effective_actuators,
    ),  # fmt: skip
    "positive_model": ("a positive nominal model, s > 0 (eqs. 14-16: the laws invert M_hat)", _positive_model),
    "slow_disturbance": (
        "each w(t) frequency <= a tenth of the control Nyquist frequency (§6: the observer "
        "differentiates x2 over one control period)",
        _slow_disturbance,
    ),  # fmt: skip
}


def _no_contact(row: dict) -> str | None:
    n = row.get("hull_contacts") or 0
    return f"{n} hull contact(s)" if n else None


#: Assumptions on a candidate's *run*, checked after it (``require``): name -> (in words; the check of its row).
#: A run that breaks one is recorded, then treated as outside the admissible set.
OUTCOME_ASSUMPTIONS: dict[str, tuple[str, Callable[[dict], str | None]]] = {
    "no_contact": ("no hull touches another: the paper's vehicles are points (docs/model.md §10)", _no_contact),
}


def violations(scn: Any, waived: Sequence[str] = ()) -> list[str]:
    """``name: reason`` of each assumption the resolved scenario ``scn`` breaks, the waived ones aside."""
    return [f"{name}: {why}" for name, (_, check) in ASSUMPTIONS.items() if name not in waived and (why := check(scn))]


# ---------------------------------------------------------------- the problem
@dataclass(frozen=True)
class Problem:
    """A falsification problem: the base, the box, the objective, the assumptions checked."""

    base: Any  # a sweeps Base
    bounds: tuple[Bound, ...]
    objective: Objective
    waived: tuple[str, ...] = ()
    popsize: int | None = None
    require: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.bounds:
            raise FalsifyError("the admissible set is empty: give --bound KEY=uniform(lo,hi) or a [bounds] table")
        keys = [p for b in self.bounds for p in sweep_mod.linked(b.key)]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise FalsifyError(f"bounds: {dup[0]} is bounded more than once")
        unknown = sorted(set(self.waived) - set(ASSUMPTIONS))
        if unknown:
            raise FalsifyError(f"waive {unknown[0]!r}: no such assumption; expected one of {', '.join(ASSUMPTIONS)}")
        unknown = sorted(set(self.require) - set(OUTCOME_ASSUMPTIONS))
        if unknown:
            names = ", ".join(OUTCOME_ASSUMPTIONS)
            raise FalsifyError(f"require {unknown[0]!r}: no such assumption on a run; expected one of {names}")
        if self.popsize is not None and not (isinstance(self.popsize, int) and self.popsize >= 2):
            raise FalsifyError(f"popsize {self.popsize!r}: expected an integer >= 2")
        if self.objective.margin is not None:
            from auvform_mj.laws.bounds import scenario_bounds

            if scenario_bounds(self.base.scenario)[self.objective.margin] is None:
                laws = f"{self.base.scenario.observer.kind} observer, {self.base.scenario.controller.kind} controller"
                raise FalsifyError(f"margin {self.objective.margin}: this scenario's laws ({laws}) have no such bound")

    @property
    def dim(self) -> int:
        return len(self.bounds)

    @property
    def duration(self) -> float:
        return float(self.base.resolved["scenario"]["duration"])

    @property
    def generation(self) -> int:
        """Candidates per generation: ``popsize``, else pycma's default for the dimension (4 + 3 ln dim),
        at least 16 (a batch per worker worth its start-up, whatever the machine: the same on every one)."""
        return self.popsize or max(16, 4 + int(3 * math.log(self.dim)))

    def values(self, z: Sequence[float] | np.ndarray) -> dict[str, float]:
        return {b.key: b.at(zi) for b, zi in zip(self.bounds, z)}

    def sample(self, index: int, z: Sequence[float] | np.ndarray, total: int) -> tuple[Any, list[str]]:
        """Candidate ``z`` (unit cube) as sample ``index``, and the assumptions it breaks."""
        raw = copy.deepcopy(self.base.raw)
        values = self.values(z)
        for key, value in values.items():
            for path in sweep_mod.linked(key):
                sweep_mod.set_raw(raw, self.base.resolved, path, value)
        name = sweep_mod.sample_name(self.base.name, index, total)
        raw["scenario"]["name"] = name
        typed = resolve(raw, self.base.base_dir)
        sample = sweep_mod.Sample(index, name, typed.scenario.seed, values, typed.to_dict(), typed)
        return sample, violations(typed, self.waived)

    def describe(self) -> dict:
        return {
            "scenario": self.base.name,
            "objective": self.objective.metric,
            "goal": self.objective.goal,
            "margin": self.objective.margin,
            "bounds": [
                {"key": b.key, "range": [b.lo, b.hi], "log": b.log, "assumption": b.assumption} for b in self.bounds
            ],
            "assumptions_checked": {k: ASSUMPTIONS[k][0] for k in ASSUMPTIONS if k not in self.waived},
            "assumptions_waived": {k: ASSUMPTIONS[k][0] for k in self.waived},
            "assumptions_required_of_the_run": {k: OUTCOME_ASSUMPTIONS[k][0] for k in self.require},
            "generation": self.generation,
        }


# ---------------------------------------------------------------- searches
class Search:
    """One search: ``ask()`` a generation of points of the unit cube, ``tell()`` their losses.

    pycma needs two dimensions at least; a one-dimensional box is searched with an inert second
    coordinate (asked, never used), which leaves the search in the first one unchanged in law.
    """

    def __init__(self, method: str, seed: int, problem: Problem):
        self.method, self.seed, self.n, self.dim = method, seed, problem.generation, problem.dim
        self.rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(METHODS.index(method),)))
        self.es: Any = self._cma([0.5] * max(2, self.dim)) if method == "cma" else None
        self._asked: list = []

    def _cma(self, x0: list[float]) -> Any:
        import cma

        opts = {
            "seed": np.nan,  # pycma must not seed (or read) NumPy's global generator: ours draws
            "randn": lambda *shape: self.rng.standard_normal(shape),
            "bounds": [0.0, 1.0],
            "popsize": self.n,
            "verbose": -9,
            "tolfun": 0.0,  # the budget ends a search, not a flat objective: a flat one is what it hunts
            "tolflatfitness": 10**9,
        }
        return cma.CMAEvolutionStrategy(x0, 0.3, opts)

    def ask(self) -> list[np.ndarray]:
        if self.es is None:
            return [self.rng.uniform(0.0, 1.0, self.dim) for _ in range(self.n)]
        if self.es.stop():  # converged to a point: restart around the best so far with a fresh step
            self.es = self._cma(list(self.es.result.xbest))
        self._asked = self.es.ask()
        return [np.clip(np.asarray(x[: self.dim], dtype=float), 0.0, 1.0) for x in self._asked]

    def tell(self, losses: list[float]) -> None:
        """The losses of the last generation asked (a generation cut short by the budget is not told)."""
        if self.es is not None and len(losses) == self.n:
            self.es.tell(self._asked, losses)


# ---------------------------------------------------------------- evaluation
def extra_columns(run: Any) -> dict:
    """What a falsification row needs beyond :func:`~auvform_mj.sweeps.rows.result_row`: each follower's
    spacing settling time and the four fixed-time bounds (for margins)."""
    out: dict[str, Any] = {f"bound_{k}_s": None if run.bounds[k] is None else float(run.bounds[k]) for k in MARGINS}
    for name, v in run.metrics["vehicles"].items():
        if v.get("role", "follower") == "follower" and "spacing_settling_time_s" in v:
            out[f"{name}.spacing_settling_time_s"] = None if run.diverged else v["spacing_settling_time_s"]
    return out


def run_candidates(scns: list[dict]) -> list[dict]:
    """The ``run_many`` of a falsification: the sweep's batched engine, with :func:`extra_columns`."""
    from auvform_mj.sweeps.executors import run_batched

    return run_batched(scns, extra=extra_columns)


class _KeptPool:
    """A sweep process pool that outlives one generation: :func:`run_sweep` closes the pools it is
    given, so this one hands it a view whose ``run`` leaves the workers up for the next generation."""

    def __init__(self, pool: Any):
        self.pool = pool

    def shrink(self, n: int) -> None:
        pass  # a generation with fewer tasks than workers leaves them idle, not gone

    def run(self, tasks: Any) -> Any:
        return self.pool.run(tasks, close=False)

    def close(self) -> None:
        self.pool.close()


@dataclass
class _Evaluator:
    """Runs a generation's samples on one backend, the process pool or Dask client kept for the whole search."""

    backend: str
    workers: int | None
    cluster: Any
    run_many: Callable[[list[dict]], list[dict]]
    prestart: bool = True  # boot the workers now, while the first generation is made (not for a search all done)
    pool: Any = None
    client: Any = None

    def __post_init__(self) -> None:
        from auvform_mj.sweeps import executors

        executors.check_backend(self.backend, self.cluster if self.backend == "dask" else None, self.workers)
        if self.backend == "process" and self.prestart:
            self._start_pool()
        elif self.backend == "dask":
            from distributed import Client

            self.client = self.cluster if isinstance(self.cluster, Client) else executors.connect(self.cluster)

    def _start_pool(self) -> None:
        from auvform_mj.sweeps import executors

        n = self.workers or executors.default_workers()
        pool = executors.process_pool(n, executors.run_scenario, self.run_many)
        pool.prestart()
        self.pool = _KeptPool(pool)

    def __call__(self, samples: list[Any], done: dict[int, dict], keep: Callable[[list], None]) -> list[dict]:
        if self.backend == "process" and self.pool is None and len(done) < len(samples):
            self._start_pool()
        run = sweep_mod.run_sweep(
            samples,
            self.backend,
            self.workers,
            run_many=self.run_many,
            cluster=self.client,
            done=done,
            on_rows=keep,
            pool=self.pool,
        )
        return run.rows

    def close(self) -> None:
        if self.pool is not None:
            self.pool.close()
        if self.client is not None and self.client is not self.cluster:
            self.client.close()


@dataclass
class Result:
    """What :func:`falsify` returns: every candidate's row and the summary (``falsify.json``: each search's
    history and best, the worst case, the verdict)."""

    out: Path
    rows: list[dict]
    summary: dict

    @property
    def verdict(self) -> str:
        return self.summary["verdict"]


def searches(method: str, seeds: int, seed: int) -> list[tuple[str, int]]:
    """The searches of a request: ``seeds`` of ``method`` and as many of the random baseline."""
    methods = [method] + (["random"] if method != "random" else [])
    return [(m, seed + k) for m in methods for k in range(seeds)]


def _identity(problem: Problem, method: str, budget: int, seeds: int, seed: int, engine: str) -> dict:
    from auvform_mj.sweeps import identity

    base = problem.base
    pieces = identity.parts(base.raw, base.resolved, base.base_dir, (), (), None, seed, engine)
    request = {"problem": problem.describe(), "method": method, "budget": budget, "seeds": seeds, "seed": seed}
    pieces["options"] = hashlib.sha256(json.dumps(request, sort_keys=True).encode()).hexdigest()
    return pieces


def check_request(method: str, budget: Any, seeds: Any, max_samples: int) -> int:
    """The request's total evaluations, after checking it (one-line :class:`FalsifyError`)."""
    if method not in METHODS:
        raise FalsifyError(f"--method {method}: expected one of {', '.join(METHODS)}")
    for name, v in (("--budget", budget), ("--seeds", seeds)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise FalsifyError(f"{name} {v}: expected a whole number >= 1")
    total = budget * len(searches(method, seeds, 0))
    if total > max_samples:
        raise FalsifyError(
            f"--budget {budget} x {len(searches(method, seeds, 0))} searches = {total} runs: "
            f"more than --max-samples {max_samples}"
        )
    return total


def run_problem(
    problem: Problem,
    out: Path,
    method: str = "cma",
    budget: int = BUDGET,
    seeds: int = SEEDS,
    seed: int = 0,
    backend: str = "process",
    workers: int | None = None,
    cluster: Any = None,
    resume: bool = False,
    max_samples: int = sweep_mod.MAX_SAMPLES,
    run_many: Callable[[list[dict]], list[dict]] = run_candidates,
    progress: Callable[[int, int], None] | None = None,
    replay: bool = True,
) -> Result:
    """Search ``problem``'s admissible set for the worst case (module docstring); write the falsification folder.

    Args:
        method: ``cma`` or ``random``; ``seeds`` searches of it and (for ``cma``) as many of random
            sampling run beside, each of ``budget`` evaluations, from seeds ``seed, seed + 1, ...``.
        backend, workers, cluster: where the runs go (as for sweeps).
        resume: go on with the search an interrupted call left in ``out``.
        run_many: the engine (default: the batched loop with :func:`extra_columns`).
        progress: ``progress(done, total)`` after each generation.
        replay: take the worst case's value from a single run of its ``worst.toml`` (what ``auvform
            run`` gives); ``False`` keeps the search's own value (an engine that is not the simulator).

    Raises:
        FalsifyError: a bad request (before any run). SweepIOError: the folder cannot be written.
    """
    from auvform_mj.outputs import runfolder
    from auvform_mj.sweeps import identity
    from auvform_mj.sweeps.rows import Journal, write_parquet

    total = check_request(method, budget, seeds, max_samples)
    plan = searches(method, seeds, seed)
    out = Path(out)
    try:
        claim = runfolder.claim_sweep(out)
    except runfolder.RunFolderError as exc:
        raise FalsifyError(f"--out {exc}") from None
    try:
        sweep_mod.check_out(out)
        pieces = _identity(problem, method, budget, seeds, seed, getattr(run_many, "__qualname__", "?"))
        fp = identity.fingerprint(pieces)
        journal_path = out / sweep_mod.JOURNAL
        header, done = Journal.read(journal_path)
        if header is not None and not resume:
            raise FalsifyError(f"--out {out}: holds an unfinished falsification; --resume goes on with it")
        if header is None and not resume:
            _clear(out)  # a finished falsification is replaced whole, as a finished sweep is
        elif header is not None or (out / "falsify.json").exists():
            old = header if header is not None else _finished_summary(out)  # both hold fingerprint and identity
            if old.get("fingerprint") != fp:
                why = identity.what_changed(old.get("identity"), pieces).replace(
                    "other --vary/--grid/--samples/--seed options", "another box, objective, assumptions or search"
                )
                raise FalsifyError(f"--out {out}: --resume of a different falsification: {why}")
        elif resume:
            raise FalsifyError(f"--out {out}: nothing to resume")
        journal = (
            Journal(journal_path)
            if header is not None
            else Journal(journal_path, {"falsify": True, "fingerprint": fp, "identity": pieces})
        )
        if header is None and (out / "candidates.parquet").exists():  # a finished one, resumed: its rows
            done = {r["index"]: r for r in _read_parquet(out / "candidates.parquet")}
        evaluator = _Evaluator(backend, workers, cluster, run_many, prestart=len(done) < total)
        t0 = time.perf_counter()
        try:
            rows, hist = _run_searches(problem, plan, budget, total, evaluator, done, journal, progress)
        finally:
            evaluator.close()
            journal.close()
        wall = time.perf_counter() - t0
        write_parquet(out / "candidates.parquet", rows)
        result = _finish(problem, out, rows, hist, plan, budget, wall, replay, {"fingerprint": fp, "identity": pieces})
        journal_path.unlink(missing_ok=True)
        return result
    finally:
        claim.release()


def _clear(out: Path) -> None:
    """Remove what an earlier falsification wrote into ``out`` (its own files only)."""
    import shutil

    for name in (*FOLDER_FILES, "figures/convergence.png", "figures/worst_case.png"):
        (out / name).unlink(missing_ok=True)
    if (out / "worst" / "scenario.toml").is_file():
        shutil.rmtree(out / "worst")


def _finished_summary(out: Path) -> dict:
    """The ``falsify.json`` a finished falsification left in ``out`` (an empty dict where it is unreadable)."""
    try:
        doc = json.loads((out / "falsify.json").read_text())
    except (OSError, ValueError):
        return {}
    return doc if isinstance(doc, dict) else {}


def _read_parquet(path: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


def _run_searches(
    problem: Problem,
    plan: list[tuple[str, int]],
    budget: int,
    total: int,
    evaluate: _Evaluator,
    done: dict[int, dict],
    journal: Any,
    progress: Callable[[int, int], None] | None,
) -> tuple[list[dict], dict[str, list[float | None]]]:
    """Every search of ``plan``, generation by generation; rows in index order and each search's values."""
    rows: dict[int, dict] = {}
    hist: dict[str, list[float | None]] = {}
    duration = problem.duration
    for r, (method, sd) in enumerate(plan):
        search = Search(method, sd, problem)
        values: list[float | None] = []
        e = 0
        while e < budget:
            zs = search.ask()
            k = min(len(zs), budget - e)
            gen = [_candidate(problem, r * budget + e + i, zs[i], total, method, sd, e + i, done) for i in range(k)]
            runnable = [(s, meta) for s, meta, broken in gen if not broken]
            local = [_at(s, j) for j, (s, _) in enumerate(runnable)]
            meta_of = {j: meta for j, (_, meta) in enumerate(runnable)}
            local_done = {j: done[meta["index"]] for j, meta in meta_of.items() if meta["index"] in done}

            def keep(pairs: list, meta_of: dict = meta_of) -> None:
                journal.append([_global(row, meta_of[s.index], problem, duration) for s, row in pairs])

            ran = evaluate(local, local_done, keep) if local else []
            for j, row in enumerate(ran):
                full = _global(row, meta_of[j], problem, duration)
                rows[full["index"]] = full
            refused = [_refused(s, meta, broken) for s, meta, broken in gen if broken]
            journal.append([row for row in refused if row["index"] not in done])
            for row in refused:
                rows[row["index"]] = row
            gen_rows = [rows[meta["index"]] for _, meta, _ in gen]
            values += [row["objective"] for row in gen_rows]
            search.tell([problem.objective.loss(row["objective"]) for row in gen_rows])
            e += k
            if progress is not None:
                progress(len(rows), total)
        hist[f"{method}:{sd}"] = values
    return [rows[j] for j in sorted(rows)], hist


def _candidate(problem: Problem, index: int, z: np.ndarray, total: int, method: str, sd: int, e: int, done: dict):
    sample, broken = problem.sample(index, z, total)
    meta = {"index": index, "search": method, "search_seed": sd, "evaluation": e, "z": [float(x) for x in z]}
    if index in done and done[index].get("z") != meta["z"]:
        raise FalsifyError(
            f"--resume: candidate {index} is not the one the journal holds (another package version or NumPy?)"
        )
    return sample, meta, broken


def _at(sample: Any, position: int) -> Any:
    """``sample`` at ``position`` of one generation's list (the sweep engine indexes samples by position)."""
    return sweep_mod.Sample(position, sample.name, sample.seed, sample.values, sample.scenario, sample.typed)


def _global(row: dict, meta: dict, problem: Problem, duration: float) -> dict:
    broken = [f"{k}: {why}" for k in problem.require if (why := OUTCOME_ASSUMPTIONS[k][1](row))]
    full = {**row, **meta, "admissible": not broken, "violations": "; ".join(broken)}
    value, censored = problem.objective.value(full, duration)
    return {**full, "objective": value, "censored": censored}


def _refused(sample: Any, meta: dict, broken: list[str]) -> dict:
    from auvform_mj.sweeps.rows import error_row

    return {
        "name": sample.name,
        "seed": sample.seed,
        **sample.values,
        **error_row("outside the assumptions: " + "; ".join(broken)),
        **meta,
        "error": False,
        "admissible": False,
        "violations": "; ".join(broken),
        "objective": None,
        "censored": False,
    }


# ---------------------------------------------------------------- results
def worst_row(rows: Sequence[dict], objective: Objective) -> dict | None:
    """The admissible row with the worst objective (the first such in index order); ``None`` if none ran."""
    best: dict | None = None
    for row in rows:
        v = row.get("objective")
        if v is None:
            continue
        if best is None or objective.worse(v, best["objective"]):
            best = row
    return best


def best_so_far(values: Sequence[float | None], objective: Objective) -> list[float]:
    """The worst value found after each evaluation (NaN before the first admissible one)."""
    out, cur = [], math.nan
    for v in values:
        if v is not None and (math.isnan(cur) or objective.worse(v, cur)):
            cur = v
        out.append(cur)
    return out


def replay(problem: Problem, worst_toml: Path) -> tuple[Any, dict]:
    """Run ``worst.toml`` as ``auvform run`` does (one scenario, the default engine): the run and its row."""
    from auvform_mj.config import scenario as scenario_mod
    from auvform_mj.sim.simulate import simulate
    from auvform_mj.sweeps.rows import result_row

    scn = scenario_mod.load(worst_toml)
    run = simulate(scn)
    row = {**result_row(run.arrays(), scn.to_dict(), run.bounds, run.diverged, run.metrics), **extra_columns(run)}
    return run, row


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _label(objective: Objective) -> str:
    m = objective.metric
    return {"settling_time_s": "settling", "spacing_settling_time_s": "spacing settling"}.get(m, m)


def verdict(problem: Problem, worst: dict | None, value: float | None, censored: bool) -> str:
    """One line: the worst case, where it is, and whether the fixed-time bound holds there (a law without one,
    docs/model.md §8, says so)."""
    obj = problem.objective
    if worst is None or value is None:
        return f"no admissible candidate ran: every one broke an assumption ({problem.objective.label})"
    at = ", ".join(f"{b.key}={_fmt(worst[b.key])}" for b in problem.bounds)
    unit = OBJECTIVES[obj.metric].unit
    if not OBJECTIVES[obj.metric].is_time:
        return f"worst {_label(obj)} {_fmt(value)} {unit} at {at}"
    name = obj.margin or "T"
    bound: float | None = worst.get(f"bound_{name}_s")
    time_value = value + bound if (obj.margin and bound is not None) else value
    shown = f"{_label(obj)} - {name} = {_fmt(value)} s" if obj.margin else f"{_label(obj)} {_fmt(time_value)} s"
    if worst.get("diverged"):
        where = f" (t = {_fmt(worst['diverged_t'])} s)" if worst.get("diverged_t") is not None else ""
        tail = f"bound {name} = {bound:.1f} s exceeded" if bound is not None else "the law has no fixed-time bound"
        return f"worst: the run diverged{where} at {at}, so it never settles; {tail}"
    if bound is None:
        kind = problem.base.resolved["controller"]["kind"]
        if censored:
            shown = f"{_label(obj)}: not within the {problem.duration:g} s run"
        return f"worst {shown} at {at}; the {kind} law has no fixed-time bound to hold"
    if censored and time_value < bound:
        return (
            f"worst {_label(obj)}: not within the {problem.duration:g} s run at {at}; bound {name} = {bound:.1f} s "
            "undecided (run longer)"
        )
    holds = time_value < bound
    stages = ", ".join(f"{k} = {worst[f'bound_{k}_s']:.1f} s" for k in ("T0", "T1", "T2") if worst[f"bound_{k}_s"])
    return f"worst {shown} at {at}; bound {name} = {bound:.1f} s {'holds' if holds else 'exceeded'} ({stages})"


def plausibility(worst: dict | None) -> str:
    """What the worst case's own run says of itself (sim/plausibility.py, hull contacts): a clause of the
    verdict, empty where the run raised nothing. A worst case the paper's point-mass model cannot show (hulls
    touching, thrust beyond the vehicle's) is still the worst case, but the reader must know."""
    if worst is None:
        return ""
    said = []
    if worst.get("hull_contacts"):
        said.append(f"{worst['hull_contacts']} hull contact(s)")
    if worst.get("warnings"):
        said.append(f"warnings {worst['warnings']}")
    return f" [its run: {'; '.join(said)}]" if said else ""


def _search_lines(hist: dict[str, list[float | None]], objective: Objective) -> dict:
    by_method: dict[str, list[float]] = {}
    for key, values in hist.items():
        method = key.split(":")[0]
        found = [v for v in values if v is not None]
        if found:
            by_method.setdefault(method, []).append(max(found) if objective.goal == "max" else min(found))
    return {
        m: {"per_seed": v, "worst": (max(v) if objective.goal == "max" else min(v)), "median": float(np.median(v))}
        for m, v in by_method.items()
    }


def _finish(
    problem: Problem,
    out: Path,
    rows: list[dict],
    hist: dict[str, list[float | None]],
    plan: list[tuple[str, int]],
    budget: int,
    wall: float,
    do_replay: bool,
    identity: dict,
) -> Result:
    from auvform_mj.outputs import runfolder
    from auvform_mj.sweeps.rows import write_text

    worst = worst_row(rows, problem.objective)
    value, censored = (None, False) if worst is None else (worst["objective"], bool(worst["censored"]))
    replayed, arrays = None, None
    if worst is not None:
        z = worst["z"]
        sample, _ = problem.sample(worst["index"], z, len(rows))
        write_text(out / "worst.toml", sample.to_toml())
        if do_replay:
            run, row = replay(problem, out / "worst.toml")
            value, censored = problem.objective.value({**row, "admissible": True}, problem.duration)
            replayed, arrays = value, run.arrays()
            try:
                runfolder.write_run(out / "worst", run.scenario, arrays, run.metrics)
            except runfolder.RunFolderError as exc:  # files of the user's in worst/: kept, and said
                raise FalsifyError(f"--out {exc}") from None
            keep = ("hull_contacts", "warnings", "min_hull_clearance_m", "diverged", "diverged_t")
            worst = {**worst, **{k: v for k, v in row.items() if k.startswith("bound_") or k in keep}}
    line = verdict(problem, worst, value, censored) + plausibility(worst)
    summary = {
        "problem": problem.describe(),
        "searches": [f"{m}:{s}" for m, s in plan],
        "budget": budget,
        "evaluations": len(rows),
        "refused": sum(1 for r in rows if not r.get("admissible", True)),
        "failed": sum(1 for r in rows if r.get("error")),
        "wall_s": wall,
        "by_method": _search_lines(hist, problem.objective),
        "worst": None
        if worst is None
        else {
            "index": worst["index"],
            "name": worst["name"],
            "search": worst["search"],
            "values": {b.key: worst[b.key] for b in problem.bounds},
            "value_in_search": worst["objective"],
            "value_replayed": replayed,
            "censored": censored,
            "bounds_s": {k: worst.get(f"bound_{k}_s") for k in MARGINS},
        },
        "verdict": line,
        "history": hist,
        **identity,
    }
    write_text(out / "falsify.json", json.dumps(summary, indent=1, default=str) + "\n")
    result = Result(out, rows, summary)
    from auvform_mj.sweeps import falsify_figures

    falsify_figures.draw(out, problem, summary, arrays)
    return result


def comparison_line(summary: dict, objective: Objective) -> str:
    """Search against random sampling at the same budget, in one line."""
    parts = []
    for method, s in summary["by_method"].items():
        n = len(s["per_seed"])
        parts.append(f"{method}: worst {_fmt(s['worst'])}, median {_fmt(s['median'])} over {n} seed(s)")
    return f"{objective.label} after {summary['budget']} evaluations per search: " + "; ".join(parts)


# ---------------------------------------------------------------- requests from files
FALSIFY_KEYS = {
    "name", "scenario", "description", "set", "bounds", "objective", "goal", "margin", "method", "budget",
    "seeds", "seed", "popsize", "waive", "require",
}  # fmt: skip


def problem_of(entry: Mapping, base: Any, where: str, more: Sequence[Bound] = ()) -> Problem:
    """A :class:`Problem` from a ``[[falsify]]`` entry (or a ``--space`` file) on ``base``, with ``more`` bounds."""
    unknown = sorted(set(entry) - FALSIFY_KEYS)
    if unknown:
        raise FalsifyError(f"{where}.{unknown[0]}: unknown key; expected one of {', '.join(sorted(FALSIFY_KEYS))}")
    objective = Objective.of(entry.get("objective", "settling_time_s"), entry.get("goal"), entry.get("margin"))
    waive = entry.get("waive", [])
    if not isinstance(waive, list) or not all(isinstance(w, str) for w in waive):
        raise FalsifyError(f"{where}.waive = {waive!r}: expected a list of assumption names")
    require = entry.get("require", [])
    if not isinstance(require, list) or not all(isinstance(w, str) for w in require):
        raise FalsifyError(f"{where}.require = {require!r}: expected a list of assumption names")
    bounds = (*bounds_table(entry.get("bounds", {}), base, f"{where}.bounds"), *more)
    return Problem(base, bounds, objective, tuple(waive), entry.get("popsize"), tuple(require))


def run_entry(
    entry: Mapping, base: Any, out: Path, where: str, more: Sequence[Bound] = (), **kw: Any
) -> tuple[Problem, Result]:
    """Check a ``[[falsify]]`` entry (or a ``--space`` file with the command's options) and run it."""
    if "set" in entry:
        if not isinstance(entry["set"], Mapping):
            raise FalsifyError(f"{where}.set: expected a table of key paths")
        base = with_set(base, entry["set"], f"{where}.set")
    problem = problem_of({k: v for k, v in entry.items() if k not in RUN_KEYS}, base, where, more)
    opts = {k: entry[k] for k in ("method", "budget", "seeds", "seed") if k in entry}
    return problem, run_problem(problem, out, **opts, **kw)


def falsify(
    scenario: Any,
    bounds: Mapping[str, Sequence] | Sequence[Bound],
    out: str | Path,
    objective: str = "settling_time_s",
    goal: str | None = None,
    margin: str | None = None,
    waive: Sequence[str] = (),
    overrides: Mapping[str, Any] | None = None,
    popsize: int | None = None,
    require: Sequence[str] = (),
    **kw: Any,
) -> Result:
    """``af.falsify``: the worst case of ``objective`` over the box ``bounds`` of ``scenario``.

    Args:
        scenario: a shipped name, a path, or a scenario dict.
        bounds: key path -> ``(lo, hi)`` or ``(lo, hi, "log")``, or :class:`Bound` objects.
        out: the falsification folder (module docstring).
        objective, goal, margin: see :class:`Objective` (:data:`OBJECTIVES`).
        waive: assumptions (:data:`ASSUMPTIONS`) not checked.
        require: assumptions on each run (:data:`OUTCOME_ASSUMPTIONS`, e.g. ``"no_contact"``): a run that
            breaks one counts as outside the set.
        overrides: key path -> value fixed on the scenario first (as ``--set``).
        kw: :func:`run_problem`'s options: ``method``, ``budget``, ``seeds``, ``seed``, ``backend``,
            ``workers``, ``cluster``, ``resume``, ``progress``.

    Example::

        res = af.falsify("paper_case1", {"vehicles[0].eta0[0]": (-14, 6)}, "renders/falsify/ic",
                         overrides={"scenario.duration": 30.0}, budget=100, seeds=1)
        res.verdict   # 'worst settling 2.9 s at vehicles[0].eta0[0]=-14; bound T = 191.4 s holds (...)'
    """
    base = sweep_mod.as_base(scenario) if isinstance(scenario, Mapping) else sweep_mod.Base.load(scenario)
    if overrides:
        base = with_set(base, overrides, "overrides")
    if isinstance(bounds, Mapping):
        made = []
        for key, spec in bounds.items():
            spec = list(spec)
            log = len(spec) == 3 and spec[2] == "log"
            if len(spec) != (3 if log else 2):
                raise FalsifyError(f"bounds.{key} = {spec!r}: expected (lo, hi) or (lo, hi, 'log')")
            made.append(_bound_of(key, spec[0], spec[1], log, "given from Python", base))
        bounds = made
    problem = Problem(base, tuple(bounds), Objective.of(objective, goal, margin), tuple(waive), popsize, tuple(require))
    return run_problem(problem, Path(out), **kw)


#: The keys of an entry that say how to run it rather than what the problem is.
RUN_KEYS = {"name", "scenario", "description", "set", "method", "budget", "seeds", "seed"}


def read_space(path: Path) -> dict:
    """A ``--space`` file: its ``[bounds]`` table and, optionally, the other ``[[falsify]]`` keys at top level."""
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise FalsifyError(f"--space {path}: {getattr(exc, 'strerror', None) or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise FalsifyError(f"--space {path}: not valid TOML: {exc}") from None
    except RecursionError:
        raise FalsifyError(f"--space {path}: nested too deeply") from None
    return data


def with_set(base: Any, settings: Mapping[str, Any], where: str) -> Any:
    """``base`` with ``settings`` (key path -> value) fixed before resolution, as a study's ``set``."""
    raw = copy.deepcopy(base.raw)
    for key, value in settings.items():
        try:
            sweep_mod.check_leaf(base.resolved, key)
        except SweepSpecError as exc:
            raise FalsifyError(f"{where}: {exc}") from None
        sweep_mod.set_raw(raw, base.resolved, key, value)
    try:
        return sweep_mod.Base.of(raw, base.base_dir)
    except ValueError as exc:
        raise FalsifyError(f"{where}: {exc}") from None


__all__ = [
    "ASSUMPTIONS", "BUDGET", "Bound", "FalsifyError", "METHODS", "OBJECTIVES", "Objective", "Problem", "Result",
    "SEEDS", "Search", "comparison_line", "falsify", "parse_bound", "problem_of", "read_space", "run_entry",
    "run_problem", "verdict",
    "violations", "with_set",
]  # fmt: skip
