"""Monte-Carlo and grid sweeps over scenario keys: ``auvform sweep``.

A sweep starts from one resolved scenario (the *base*) and makes samples, each
a full resolved scenario with its own name ``<base>_s00012`` and its own
``scenario.seed``. Each sample is saved as ``<out>/samples/<name>.toml``
before anything runs, so ``auvform run <out>/samples/<name>.toml`` reruns any
row alone and gives the identical result. Results go to ``<out>/sweep.parquet``
(one row per sample, failures included) and ``<out>/summary.json``.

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
differ only in their seed. After setting its values, each sample goes through
:func:`auvform_mj.config.scenario.resolve` again, so an invalid value is rejected
before anything runs, with its key path. The base is resolved first: keys
whose default derives from another (``vehicles[i].eta0`` from the leader path
and offset) keep the base's value when that other key is varied.

Seeds: sample ``j`` of ``--seed S`` draws its values from
``numpy.random.SeedSequence(S, spawn_key=(j, 0))`` and gets
``scenario.seed`` from ``SeedSequence(S, spawn_key=(j, 1))``: the same sample
index gives the same sample whatever ``--samples`` is.

Where it runs
-------------
:func:`run_sweep` runs the samples on one of three backends, and every backend
returns the same rows in sample order:

- ``serial``: one after another in this process;
- ``process``: a pool of worker processes (``spawn``), all cores by default;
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

The engine hook
---------------
Each sample runs through ``run_one(scenario) -> row`` (default
:func:`run_scenario`: :func:`auvform_mj.sim.loop.simulate`, then
:func:`result_row`). A batched engine plugs in as
``run_many(scenarios) -> rows``: it takes a list of resolved scenarios and
returns one row dict per scenario, in the same order, with the same columns as
:func:`result_row` (a diverged sample is a row with ``diverged = True``, not an
exception). :func:`run_sweep` hands it chunks of ``chunk_size`` samples (default:
the samples split evenly over the workers), one chunk per task, on any
backend. Both callables must be module-level functions so that worker
processes can unpickle them. ``wall_s`` is measured around each call
(a chunk's time is shared equally among its rows unless a row sets it).
"""

from __future__ import annotations

import copy
import difflib
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import numpy as np

from auvform_mj.config import scenario as scenario_mod
from auvform_mj.outputs.runfolder import atomic_write
from auvform_mj.config.scenario import AXES, CHANNELS

PARQUET, SUMMARY, SAMPLES, BASE = "sweep.parquet", "summary.json", "samples", "base.toml"
BACKENDS = ("serial", "process", "dask")

#: Per-follower result columns, each prefixed ``<vehicle>.``: suffix -> meaning and unit.
FOLLOWER_COLUMNS = {
    "settling_time_s": "first time after which max |x1| < output.settle_tol to the end, s; null if never or diverged",
    "max_abs_x1_after_settling": "max |x1| over (x, y, psi) after settling, m or rad; null if never or diverged",
    **{
        f"{series}_{stat}_{ch}": f"{stat.upper()} |{series}| in {ch} over the recorded run, {unit}"
        for series in ("tau_cmd", "tau_applied")
        for stat in ("rms", "peak")
        for ch, unit in zip(CHANNELS, ("N", "N", "N m"))
    },
    **{
        f"observer_rms_{ax}": f"RMS of d_hat - d_true in {ax} for t >= 10 s, {unit}; null if the run is shorter"
        for ax, unit in zip(AXES, ("m/s^2", "m/s^2", "rad/s^2"))
    },
    "init_error_planar_m": "|x1(0)| in the plane, sqrt(x^2 + y^2), m",
    "init_error_norm": "|x1(0)| over (x, y, psi), Euclidean (m and rad mixed)",
}

#: Sample-level columns besides the varied key paths and the per-follower ones.
ROW_COLUMNS = {
    "index": "sample index",
    "name": "sample name, also its scenario file samples/<name>.toml",
    "seed": "scenario.seed of the sample",
    "bound_T_s": "fixed-time settling bound T = max(T0, T1) + T2 of the sample's gains, s",
    "diverged": "the state became non-finite and the run stopped",
    "diverged_t": "time of divergence, s",
    "diverged_vehicle": "vehicle named by the divergence check",
    "error": "the sample raised an exception (message holds it)",
    "message": "divergence or error message; null for a clean run",
    "wall_s": "wall time of the sample's run, s",
}


class SweepSpecError(ValueError):
    """A bad ``--vary``/``--grid``/sample request; ``str()`` is one line naming it."""


# ---------------------------------------------------------------- key paths
_PATH_RE = re.compile(r"^[A-Za-z_]\w*(\[\d+\])*(\.[A-Za-z_]\w*(\[\d+\])*)*$")
_TOKEN_RE = re.compile(r"([A-Za-z_]\w*)|\[(\d+)\]")
_RESERVED = {"scenario.name": "the sweep names every sample", "scenario.seed": "the sweep seeds every sample"}


def parse_path(path: str) -> list[str | int]:
    """``"vehicles[0].eta0[1]"`` -> ``["vehicles", 0, "eta0", 1]``.

    Raises:
        SweepSpecError: if ``path`` is not in key-path syntax.
    """
    if not _PATH_RE.match(path):
        raise SweepSpecError(f"{path!r}: not a key path (write it like controller.lambda4 or vehicles[0].eta0[0])")
    return [m.group(1) if m.group(1) is not None else int(m.group(2)) for m in _TOKEN_RE.finditer(path)]


def _walk(scn: dict, path: str) -> tuple[Any, str | int]:
    """The container holding ``path``'s leaf and the leaf's key; raises with what exists instead."""
    tokens = parse_path(path)
    node: Any = scn
    here = ""
    for i, tok in enumerate(tokens):
        last = i == len(tokens) - 1
        if isinstance(tok, int):
            if not isinstance(node, list):
                raise SweepSpecError(f"{path}: {here} is not a list, so [{tok}] does not exist")
            if tok >= len(node):
                raise SweepSpecError(f"{path}: unknown key; {here} has {len(node)} entries ([0]..[{len(node) - 1}])")
            nxt = f"{here}[{tok}]"
        else:
            if not isinstance(node, dict):
                raise SweepSpecError(f"{path}: unknown key; {here or 'the scenario'} is not a table")
            if tok not in node:
                close = difflib.get_close_matches(tok, list(node), 1)
                hint = f"did you mean {here + '.' if here else ''}{close[0]}? " if close else ""
                raise SweepSpecError(f"{path}: unknown key; {hint}{here or 'the scenario'} has " + ", ".join(node))
            nxt = f"{here}.{tok}" if here else tok
        if last:
            return node, tok
        node, here = node[tok], nxt
    raise SweepSpecError(f"{path}: empty key path")  # unreachable: the regex needs one token


def get_value(scn: dict, path: str) -> Any:
    """The value at key path ``path`` of a resolved scenario."""
    parent, key = _walk(scn, path)
    return parent[key]


def set_value(scn: dict, path: str, value: Any) -> None:
    """Set the value at key path ``path`` in place (the path must exist)."""
    parent, key = _walk(scn, path)
    parent[key] = value


def check_leaf(base: dict, path: str) -> Any:
    """Check that ``path`` names one scalar value of ``base`` that a sweep may set; returns it."""
    if path in _RESERVED:
        raise SweepSpecError(f"{path}: cannot be varied; {_RESERVED[path]}")
    value = get_value(base, path)
    if isinstance(value, dict):
        raise SweepSpecError(f"{path}: is a table; vary one of its keys: " + ", ".join(f"{path}.{k}" for k in value))
    if isinstance(value, list):
        raise SweepSpecError(f"{path}: is a list of {len(value)}; vary one entry, e.g. {path}[0]")
    return value


# ------------------------------------------------------------ literal values
_NUMBER_RE = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
_BARE_RE = re.compile(r"^[A-Za-z_][\w.\-]*$")


def _split_args(text: str) -> list[str]:
    """Split on commas outside single or double quotes."""
    parts, cur, quote = [], "", None
    for ch in text:
        if quote:
            cur += ch
            if ch == quote:
                quote = None
        elif ch in "'\"":
            quote = ch
            cur += ch
        elif ch == ",":
            parts.append(cur.strip())
            cur = ""
        else:
            cur += ch
    if quote:
        raise ValueError(f"unclosed quote {quote}")
    parts.append(cur.strip())
    return parts


def _literal(tok: str) -> Any:
    """One literal: int, float, bool, quoted or bare string."""
    if not tok:
        raise ValueError("empty value")
    if len(tok) >= 2 and tok[0] == tok[-1] and tok[0] in "'\"":
        return tok[1:-1]
    if _NUMBER_RE.match(tok):
        if re.match(r"^[+-]?\d+$", tok):
            return int(tok)
        return float(tok)
    if tok in ("true", "false"):
        return tok == "true"
    if _BARE_RE.match(tok):
        return tok
    raise ValueError(f"{tok!r} is not a number, true/false or a string (quote strings with spaces or commas)")


def _literals(text: str) -> list[Any]:
    values = [_literal(t) for t in _split_args(text)]
    kinds = {"string" if isinstance(v, str) else "boolean" if isinstance(v, bool) else "number" for v in values}
    if len(kinds) > 1:
        raise ValueError("mixes " + " and ".join(sorted(kinds)) + " values; one column holds one type")
    return values


def _numbers(name: str, text: str, count: int, names: str) -> list[float]:
    try:
        args = _split_args(text)
    except ValueError as exc:
        raise ValueError(f"{name}: {exc}") from None
    if len(args) != count or not all(args):
        raise ValueError(f"{name} takes {count} arguments ({names}), got {len([a for a in args if a])}")
    out = []
    for a in args:
        if not _NUMBER_RE.match(a):
            raise ValueError(f"{name}({text}): {a!r} is not a number")
        out.append(float(a))
    if not all(math.isfinite(x) for x in out):
        raise ValueError(f"{name}({text}): arguments must be finite")
    return out


# ----------------------------------------------------------- distributions
_CALL_RE = re.compile(r"^\s*([A-Za-z_]\w*)\s*\((.*)\)\s*$", re.S)
DISTRIBUTIONS = "uniform(lo,hi), normal(mu,sigma), loguniform(lo,hi) or choice(a,b,...)"


@dataclass(frozen=True)
class Dist:
    """One random distribution of a ``--vary`` key.

    Attributes:
        kind: ``uniform``, ``normal``, ``loguniform`` or ``choice``.
        args: ``(lo, hi)``, ``(mu, sigma)``, ``(lo, hi)`` or the choice values.
    """

    kind: str
    args: tuple

    @property
    def continuous(self) -> bool:
        return self.kind != "choice"

    def draw(self, rng: np.random.Generator) -> Any:
        """One value; floats as Python ``float`` so that TOML writes them plainly."""
        if self.kind == "uniform":
            return float(rng.uniform(*self.args))
        if self.kind == "normal":
            return float(rng.normal(*self.args))
        if self.kind == "loguniform":
            lo, hi = self.args
            return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        return self.args[int(rng.integers(len(self.args)))]

    def describe(self) -> dict:
        return {"kind": self.kind, "args": list(self.args)}


def parse_dist(text: str) -> Dist:
    """Parse ``uniform(lo,hi)``, ``normal(mu,sigma)``, ``loguniform(lo,hi)`` or ``choice(a,b,...)``.

    Raises:
        ValueError: a one-line reason (the caller adds the option text).
    """
    m = _CALL_RE.match(text)
    if not m:
        raise ValueError(f"expected {DISTRIBUTIONS}")
    name, inner = m.group(1), m.group(2)
    if name in ("uniform", "loguniform"):
        lo, hi = _numbers(name, inner, 2, "lo, hi")
        if not lo < hi:
            raise ValueError(f"{name} needs lo < hi, got lo = {lo:g}, hi = {hi:g}")
        if name == "loguniform" and not lo > 0:
            raise ValueError(f"loguniform needs 0 < lo < hi, got lo = {lo:g}")
        return Dist(name, (lo, hi))
    if name == "normal":
        mu, sigma = _numbers(name, inner, 2, "mu, sigma")
        if not sigma > 0:
            raise ValueError(f"normal needs sigma > 0, got sigma = {sigma:g}")
        return Dist(name, (mu, sigma))
    if name == "choice":
        if not inner.strip():
            raise ValueError("choice needs at least one value")
        return Dist(name, tuple(_literals(inner)))
    raise ValueError(f"unknown distribution {name!r}; expected {DISTRIBUTIONS}")


def parse_grid_values(text: str) -> list[Any]:
    """``v1,v2,...``, ``linspace(a,b,n)`` or ``logspace(a,b,n)`` (endpoints in real units) -> values."""
    m = _CALL_RE.match(text)
    if m and m.group(1) in ("linspace", "logspace"):
        name = m.group(1)
        a, b, n = _numbers(name, m.group(2), 3, "a, b, n")
        if n != int(n) or n < 1:
            raise ValueError(f"{name}: n must be a positive integer, got {n:g}")
        if name == "logspace":
            if not (a > 0 and b > 0):
                raise ValueError(f"logspace takes endpoints in real units, both > 0; got a = {a:g}, b = {b:g}")
            return [float(x) for x in np.geomspace(a, b, int(n))]
        return [float(x) for x in np.linspace(a, b, int(n))]
    if m:
        raise ValueError(f"unknown grid form {m.group(1)!r}; expected v1,v2,..., linspace(a,b,n) or logspace(a,b,n)")
    return _literals(text)


@dataclass(frozen=True)
class Vary:
    """A ``--vary KEY=DIST``: the key path, its distribution and the option text."""

    key: str
    dist: Dist
    text: str


@dataclass(frozen=True)
class Grid:
    """A ``--grid KEY=VALUES``: the key path, its values and the option text."""

    key: str
    values: tuple
    text: str


def _split_option(option: str, text: str) -> tuple[str, str]:
    key, eq, rhs = text.partition("=")
    key, rhs = key.strip(), rhs.strip()
    if not eq or not key or not rhs:
        form = "KEY=DIST" if option == "--vary" else "KEY=VALUES"
        raise SweepSpecError(f"{option} {text}: expected {form}")
    return key, rhs


def _type_name(v: Any) -> str:
    return "true/false" if isinstance(v, bool) else "an integer" if isinstance(v, int) else (
        "a number" if isinstance(v, float) else "a string"
    )


def linked(key: str) -> list[str]:
    """The key paths of a (possibly linked) key: ``K1+K2+...`` sets every one to the same value."""
    return [k.strip() for k in key.split("+")]


def _check_linked(base: dict, key: str) -> Any:
    values = [check_leaf(base, k) for k in linked(key)]
    return values[0]


def parse_vary(text: str, base: dict) -> Vary:
    """Parse one ``--vary KEY=DIST`` against the resolved base scenario.

    ``KEY`` may link several key paths with ``+`` (``sensors.velocity_noise[0]+
    sensors.velocity_noise[1]``): all get the same draw; the column is named by
    the whole text.

    Raises:
        SweepSpecError: naming the option, for an unknown key, a key that is not
            one scalar, or a bad distribution.
    """
    key, rhs = _split_option("--vary", text)
    try:
        current = _check_linked(base, key)
    except SweepSpecError as exc:
        raise SweepSpecError(f"--vary {text}: {exc}") from None
    try:
        dist = parse_dist(rhs)
    except ValueError as exc:
        raise SweepSpecError(f"--vary {text}: {exc}") from None
    # A continuous draw can only land on a real-valued key; say so now rather than
    # per sample (integers, strings and booleans need choice or --grid).
    if dist.continuous and not isinstance(current, float):
        raise SweepSpecError(
            f"--vary {text}: {key} is {_type_name(current)} (now {current!r}); {dist.kind} draws real numbers, "
            "use choice(...) or --grid"
        )
    return Vary(key, dist, text)


def parse_grid(text: str, base: dict) -> Grid:
    """Parse one ``--grid KEY=VALUES`` against the resolved base scenario."""
    key, rhs = _split_option("--grid", text)
    try:
        _check_linked(base, key)
        values = parse_grid_values(rhs)
    except (SweepSpecError, ValueError) as exc:
        raise SweepSpecError(f"--grid {text}: {exc}") from None
    return Grid(key, tuple(values), text)


# ------------------------------------------------------------------ samples
@dataclass(frozen=True)
class Sample:
    """One sample of a sweep.

    Attributes:
        index: position in the sweep, from 0.
        name: ``<base name>_s00012``, also ``scenario.name``.
        seed: its ``scenario.seed``.
        values: key path -> value as resolved (the varied values).
        scenario: the resolved scenario.
    """

    index: int
    name: str
    seed: int
    values: dict
    scenario: dict


def sample_name(base_name: str, index: int, total: int) -> str:
    return f"{base_name}_s{index:0{max(5, len(str(total - 1)))}d}"


def make_samples(
    base: dict,
    vary: Sequence[Vary] = (),
    grid: Sequence[Grid] = (),
    samples: Optional[int] = None,
    seed: int = 0,
) -> list[Sample]:
    """The samples of a sweep (rules in the module docstring).

    Args:
        base: the resolved base scenario (not modified).
        vary: random keys, drawn in this order for every sample.
        grid: grid keys; their cartesian product, the first varying slowest.
        samples: random draws per grid point (``N``).
        seed: the sweep seed ``S`` (>= 0).

    Raises:
        SweepSpecError: a bad request, or a sample that does not resolve
            (naming the sample, its values and the scenario's message).
    """
    keys = [v.key for v in grid] + [v.key for v in vary]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    if dup:
        raise SweepSpecError(f"{dup[0]}: given more than once in --vary/--grid")
    if vary and samples is None:
        raise SweepSpecError("--vary needs --samples N (random draws per grid point)")
    if samples is None:
        if not grid:
            raise SweepSpecError("nothing to sweep: give --samples N, --vary KEY=DIST or --grid KEY=VALUES")
        samples = 1
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise SweepSpecError(f"--samples {samples}: must be a positive integer")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise SweepSpecError(f"--seed {seed}: must be an integer >= 0")
    points = [()]
    for g in grid:
        points = [p + (v,) for p in points for v in g.values]
    total = len(points) * samples
    base_name = base["scenario"]["name"]
    out = []
    for g_idx, point in enumerate(points):
        for r in range(samples):
            j = g_idx * samples + r
            rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(j, 0)))
            own_seed = int(np.random.SeedSequence(seed, spawn_key=(j, 1)).generate_state(1, np.uint32)[0])
            scn = copy.deepcopy(base)
            name = sample_name(base_name, j, total)
            scn["scenario"]["name"] = name
            scn["scenario"]["seed"] = own_seed
            set_to = {g.key: v for g, v in zip(grid, point)}
            set_to.update({v.key: v.dist.draw(rng) for v in vary})
            for k, v in set_to.items():
                for sub in linked(k):
                    set_value(scn, sub, v)
            try:
                resolved = scenario_mod.resolve(scn)
            except scenario_mod.ScenarioError as exc:
                vals = ", ".join(f"{k} = {v!r}" for k, v in set_to.items())
                raise SweepSpecError(f"sample {name} ({vals}): {exc}") from None
            values = {k: get_value(resolved, linked(k)[0]) for k in keys}
            out.append(Sample(j, name, own_seed, values, resolved))
    return out


# -------------------------------------------------------------------- rows
def result_row(arrays: dict, scn: dict, bounds: dict, diverged: Optional[dict]) -> dict:
    """The result columns of one run (everything but index, name, seed, varied values, wall time).

    Args:
        arrays: the run's recorded series (:meth:`Recording.arrays` or a run
            folder's ``timeseries.npz``): ``t`` ``(T,)``, ``names``, ``roles``
            ``(N,)`` and ``x1``, ``tau_cmd``, ``tau_applied``, ``d_hat``,
            ``d_true``, ... ``(T, N, 3)``.
        scn: the resolved scenario of the run.
        bounds: ``T0, T1, T2, T`` in s.
        diverged: ``None`` or the run's divergence record ``{t, vehicle, message}``.

    Returns:
        ``<follower>.<column>`` for every :data:`FOLLOWER_COLUMNS` suffix and
        each follower, ``bound_T_s`` and the status columns. Settling time and
        max error after settling are those of ``metrics.json``
        (:func:`auvform_mj.sim.metrics.compute`), except that a diverged run has
        none: the record stops at the divergence, so whatever it shows before
        is not settling.
    """
    from auvform_mj.sim import metrics as metrics_mod

    met = metrics_mod.compute(arrays, scn, bounds, diverged)
    t = arrays["t"]
    row: dict[str, Any] = {}
    for i, (name, role) in enumerate(zip([str(x) for x in arrays["names"]], [str(x) for x in arrays["roles"]])):
        if role != "follower":
            continue
        v, p = met["vehicles"][name], f"{name}."
        row[p + "settling_time_s"] = None if diverged else v["settling_time_s"]
        row[p + "max_abs_x1_after_settling"] = None if diverged else v["max_abs_x1_after_settling"]
        for series in ("tau_cmd", "tau_applied"):
            x = arrays[series][:, i]
            rms = np.sqrt(np.mean(x**2, axis=0)) if len(t) else [None] * 3
            peak = np.max(np.abs(x), axis=0) if len(t) else [None] * 3
            for c, ch in enumerate(CHANNELS):
                row[f"{p}{series}_rms_{ch}"] = None if rms[c] is None else float(rms[c])
                row[f"{p}{series}_peak_{ch}"] = None if peak[c] is None else float(peak[c])
        obs = v["observer_rms"]
        for c, ax in enumerate(AXES):
            row[f"{p}observer_rms_{ax}"] = None if obs is None else float(obs[c])
        x10 = arrays["x1"][0, i] if len(t) else None
        row[p + "init_error_planar_m"] = None if x10 is None else float(math.hypot(x10[0], x10[1]))
        row[p + "init_error_norm"] = None if x10 is None else float(np.linalg.norm(x10))
    row["bound_T_s"] = float(bounds["T"])
    row["diverged"] = diverged is not None
    row["diverged_t"] = None if diverged is None else float(diverged["t"])
    row["diverged_vehicle"] = None if diverged is None else str(diverged["vehicle"])
    row["error"] = False
    row["message"] = None if diverged is None else str(diverged["message"])
    return row


def run_scenario(scn: dict) -> dict:
    """The default ``run_one``: simulate one resolved scenario and return its :func:`result_row`."""
    from auvform_mj.sim.simulate import simulate

    run = simulate(scn)
    return result_row(run.arrays(), scn, run.bounds, run.diverged)


#: The series :func:`result_row` reads; a batched sweep records only these.
ROW_SERIES = ("eta", "x1", "d_hat", "d_true", "tau_cmd", "tau_applied")

#: Most formations in one batched loop. Its recording holds every sample of
#: :data:`ROW_SERIES` for every vehicle (a 60 s run at 100 Hz is ~0.9 MB per
#: vehicle), and the cost per vehicle-step has nearly flattened out by here
#: (4.0 us at 128 formations against 4.7 us at 48, measured).
MAX_BATCH = 128


def run_batched(scns: list[dict]) -> list[dict]:
    """The batched engine as a ``run_many``: one :func:`~auvform_mj.sim.loop.simulate_many`
    loop per group of compatible scenarios (:func:`~auvform_mj.sim.loop.batch_key`),
    at most :data:`MAX_BATCH` formations each; follower-repulsion scenarios run alone.

    Rows equal :func:`run_scenario`'s: the batched and single loops are the same
    code (``tests/test_batch.py`` holds them to 1e-9).
    """
    from auvform_mj.config.scenario import as_scenario
    from auvform_mj.sim.setup import batch_key
    from auvform_mj.sim.simulate import simulate_many

    rows: list[Optional[dict]] = [None] * len(scns)
    groups: dict[tuple, list[int]] = {}
    for i, scn in enumerate(scns):
        key = batch_key(as_scenario(scn))
        groups.setdefault(key + ((i,) if scn["formation"]["follower_repulsion"] else ()), []).append(i)
    for members in groups.values():
        for a in range(0, len(members), MAX_BATCH):
            part = members[a : a + MAX_BATCH]
            t0 = time.perf_counter()
            runs = simulate_many([scns[i] for i in part], series=ROW_SERIES)
            share = (time.perf_counter() - t0) / len(part)
            for i, run in zip(part, runs):
                rows[i] = {**result_row(run.arrays(), scns[i], run.bounds, run.diverged), "wall_s": share}
    return rows  # type: ignore[return-value]


def _error_row(message: str) -> dict:
    return {"diverged": False, "diverged_t": None, "diverged_vehicle": None, "error": True, "message": message}


def _run_chunk(
    chunk: list[tuple[int, dict]],
    run_one: Callable[[dict], dict],
    run_many: Optional[Callable[[list[dict]], list[dict]]],
    quiet: bool,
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
            return [(j, {**_error_row(msg), "wall_s": 0.0}) for j, _ in chunk]
        share = (time.perf_counter() - t0) / len(chunk)
        return [(j, {**r, "wall_s": r.get("wall_s", share)}) for (j, _), r in zip(chunk, rows)]
    out = []
    for j, scn in chunk:
        t0 = time.perf_counter()
        try:
            row = dict(run_one(scn))
        except Exception as exc:  # noqa: BLE001 - a failure is a result, never a lost row
            row = _error_row(f"{type(exc).__name__}: {exc}")
        row["wall_s"] = time.perf_counter() - t0
        out.append((j, row))
    return out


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


@dataclass
class SweepRun:
    """What :func:`run_sweep` returns: rows in sample order and how they were made."""

    rows: list[dict]
    backend: str
    workers: int
    wall_s: float

    @property
    def runs_per_min(self) -> float:
        return 60.0 * len(self.rows) / self.wall_s if self.wall_s > 0 else float("inf")


def run_sweep(
    samples: Sequence[Sample],
    backend: str = "process",
    workers: Optional[int] = None,
    run_one: Callable[[dict], dict] = run_scenario,
    run_many: Optional[Callable[[list[dict]], list[dict]]] = None,
    chunk_size: Optional[int] = None,
    cluster: Any = None,
    progress: Optional[Callable[[int, int], None]] = None,
) -> SweepRun:
    """Run every sample; rows come back in sample order whatever the backend.

    Args:
        samples: from :func:`make_samples`.
        backend: ``serial``, ``process`` or ``dask``.
        workers: processes for ``process`` (default: all cores); ignored by
            ``serial`` and ``dask`` (the cluster has its workers).
        run_one: ``run_one(resolved_scenario) -> row`` (module docstring).
        run_many: ``run_many(list_of_resolved_scenarios) -> list_of_rows``;
            when given it is used instead of ``run_one``.
        chunk_size: samples per task; default 1 for ``run_one`` and the
            samples split evenly over the workers for ``run_many``.
        cluster: for ``dask``: a scheduler address (``tcp://host:8786``) or a
            ``distributed.Client``.
        progress: called as ``progress(done, failed)`` after each task.

    Returns:
        A :class:`SweepRun`; each row is ``index, name, seed``, the varied
        values, then the result columns and ``wall_s``.
    """
    if backend not in BACKENDS:
        raise SweepSpecError(f"--backend {backend}: expected one of " + ", ".join(BACKENDS))
    if backend == "dask" and cluster is None:
        raise SweepSpecError("--backend dask needs --cluster ADDRESS (a Dask scheduler, e.g. tcp://host:8786)")
    if workers is not None and workers < 1:
        raise SweepSpecError(f"--workers {workers}: must be >= 1")
    n_workers = 1 if backend == "serial" else (workers or default_workers())
    items = [(s.index, s.scenario) for s in samples]
    if chunk_size is None:
        chunk_size = 1 if run_many is None else max(1, math.ceil(len(items) / n_workers))
    chunks = [items[i : i + chunk_size] for i in range(0, len(items), chunk_size)]
    results: dict[int, dict] = {}
    failed = 0

    def collect(pairs: list[tuple[int, dict]]) -> None:
        nonlocal failed
        for j, row in pairs:
            results[j] = row
            failed += bool(row.get("diverged") or row.get("error"))
        if progress is not None:
            progress(len(results), failed)

    def lost(chunk: list[tuple[int, dict]], exc: BaseException) -> list[tuple[int, dict]]:
        # The worker itself died (killed, out of memory, a crash in native code):
        # its samples are still rows, flagged with what happened.
        return [(j, {**_error_row(f"worker lost: {type(exc).__name__}: {exc}"), "wall_s": 0.0}) for j, _ in chunk]

    t0 = time.perf_counter()
    if backend == "serial":
        for chunk in chunks:
            collect(_run_chunk(chunk, run_one, run_many, False))
    elif backend == "process":
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        # spawn, not fork: a forked MuJoCo/threaded parent can deadlock, and
        # spawn behaves the same on every platform.
        ctx = multiprocessing.get_context("spawn")
        n_workers = max(1, min(n_workers, len(chunks)))  # no idle processes for a short sweep
        with ProcessPoolExecutor(max_workers=n_workers, mp_context=ctx) as pool:
            futs = {pool.submit(_run_chunk, c, run_one, run_many, True): c for c in chunks}
            for fut in as_completed(futs):
                try:
                    collect(fut.result())
                except Exception as exc:  # noqa: BLE001 - BrokenProcessPool and the like
                    collect(lost(futs[fut], exc))
    else:
        from distributed import Client, as_completed

        client = cluster if isinstance(cluster, Client) else connect(cluster)
        try:
            n_workers = sum(w["nthreads"] for w in client.scheduler_info()["workers"].values()) or 1
            futs = [client.submit(_run_chunk, c, run_one, run_many, True, pure=False) for c in chunks]
            owner = {f.key: c for f, c in zip(futs, chunks)}
            for fut in as_completed(futs):
                try:
                    collect(fut.result())
                except Exception as exc:  # noqa: BLE001 - a lost worker or a task that could not run
                    collect(lost(owner[fut.key], exc))
        finally:
            if client is not cluster:
                client.close()
    wall = time.perf_counter() - t0
    rows = []
    for s in samples:
        rows.append({"index": s.index, "name": s.name, "seed": s.seed, **s.values, **results[s.index]})
    return SweepRun(rows, backend, n_workers, wall)


# ------------------------------------------------------------------ outputs
def columns(rows: Sequence[dict]) -> list[str]:
    """Column order: index, name, seed, varied keys, follower columns, then status and wall time."""
    seen: dict[str, None] = {}
    for r in rows:
        seen.update(dict.fromkeys(r))
    head = ["index", "name", "seed"]
    tail = [c for c in ROW_COLUMNS if c not in head]
    return head + [c for c in seen if c not in head and c not in tail] + [c for c in tail if c in seen]


def write_parquet(path: Path, rows: Sequence[dict]) -> Path:
    """Write rows as a Parquet table (missing entries null), atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = columns(rows)
    table = pa.table({c: [r.get(c) for r in rows] for c in cols})
    atomic_write(Path(path), lambda f: pq.write_table(table, f), binary=True)
    return Path(path)


def read_rows(sweep_dir: Path) -> list[dict]:
    """The rows of ``<sweep_dir>/sweep.parquet`` as dicts, in sample order."""
    import pyarrow.parquet as pq

    return pq.read_table(Path(sweep_dir) / PARQUET).to_pylist()


def _stats(values: list) -> dict:
    v = [x for x in values if x is not None]
    if not v:
        return {"n": 0, "min": None, "median": None, "max": None}
    return {"n": len(v), "min": float(min(v)), "median": float(np.median(v)), "max": float(max(v))}


def summarise(base: dict, run: SweepRun, spec: dict) -> dict:
    """The ``summary.json`` document: counts, failures, settling-time ranges, throughput."""
    rows = run.rows
    fails = []
    for r in rows:
        if r.get("diverged") or r.get("error"):
            fails.append(
                {"index": r["index"], "name": r["name"], "kind": "diverged" if r.get("diverged") else "error",
                 "message": r.get("message")}
            )
    settle_cols = [c for c in columns(rows) if c.endswith(".settling_time_s")]
    not_settled = sum(
        1 for r in rows if not (r.get("diverged") or r.get("error")) and any(r.get(c) is None for c in settle_cols)
    )
    n_div = sum(bool(r.get("diverged")) for r in rows)
    n_err = sum(bool(r.get("error")) for r in rows)
    # A one-value grid on scenario.duration sets every sample's length.
    lengths = {r["scenario.duration"] for r in rows if "scenario.duration" in r}
    duration = lengths.pop() if len(lengths) == 1 else (None if lengths else base["scenario"]["duration"])
    return {
        "scenario": base["scenario"]["name"],
        "duration_s": duration,
        "settle_tol": base["output"]["settle_tol"],
        "spec": spec,
        "counts": {
            "samples": len(rows),
            "completed": len(rows) - n_div - n_err,
            "diverged": n_div,
            "errors": n_err,
            "completed_not_settled": not_settled,
        },
        "failures": fails,
        "settling_time_s": {c: _stats([r.get(c) for r in rows]) for c in settle_cols},
        "throughput": {
            "runs": len(rows),
            "wall_s": run.wall_s,
            "runs_per_min": run.runs_per_min,
            "backend": run.backend,
            "workers": run.workers,
        },
    }


def prepare_folder(out: Path, base: dict, samples: Sequence[Sample]) -> None:
    """Write ``base.toml`` and every ``samples/<name>.toml`` (before running, so any can be rerun)."""
    out = Path(out)
    folder = out / SAMPLES
    folder.mkdir(parents=True, exist_ok=True)
    keep = {f"{s.name}.toml" for s in samples}
    # Sample files of an earlier, larger sweep of the same base would read as rows of this one.
    own = re.compile(rf"^{re.escape(base['scenario']['name'])}_s\d+\.toml$")
    for p in folder.glob("*.toml"):
        if own.match(p.name) and p.name not in keep:
            p.unlink()
    atomic_write(out / BASE, lambda f: f.write(scenario_mod.dumps(base)))
    for s in samples:
        atomic_write(folder / f"{s.name}.toml", lambda f, s=s: f.write(scenario_mod.dumps(s.scenario)))


def write_results(out: Path, base: dict, run: SweepRun, spec: dict) -> dict:
    """Write ``sweep.parquet`` and ``summary.json``; returns the summary."""
    out = Path(out)
    write_parquet(out / PARQUET, run.rows)
    summary = summarise(base, run, spec)
    atomic_write(out / SUMMARY, lambda f: json.dump(summary, f, indent=2))
    return summary


def spec_of(vary: Sequence[Vary], grid: Sequence[Grid], samples: Optional[int], seed: int) -> dict:
    """The sweep request as recorded in ``summary.json`` (the report reads ``varied``)."""
    varied = {g.key: {"kind": "grid", "values": list(g.values)} for g in grid}
    varied.update({v.key: v.dist.describe() for v in vary})
    return {
        "seed": seed,
        "samples": samples,
        "vary": [v.text for v in vary],
        "grid": [g.text for g in grid],
        "varied": varied,
    }


def summary_text(summary: dict, out: Path) -> str:
    """What ``auvform sweep`` prints: counts, failures, settling ranges, throughput, files."""
    c, tp = summary["counts"], summary["throughput"]
    lines = [
        f"{c['samples']} samples of {summary['scenario']}: {c['completed']} completed "
        f"({c['completed_not_settled']} without settling), {c['diverged']} diverged, {c['errors']} raised an error"
    ]
    for f in summary["failures"][:10]:
        lines.append(f"  {f['name']}: {f['kind']}: {f['message']}")
    if len(summary["failures"]) > 10:
        lines.append(f"  ... {len(summary['failures']) - 10} more in summary.json")
    for col, st in summary["settling_time_s"].items():
        if st["n"]:
            lines.append(
                f"{col}: min {st['min']:.4g} s, median {st['median']:.4g} s, max {st['max']:.4g} s ({st['n']} settled)"
            )
        else:
            lines.append(f"{col}: no sample settled")
    lines.append(
        f"{tp['runs']} runs of {'various lengths' if summary['duration_s'] is None else format(summary['duration_s'], 'g') + ' s'}"
        f" in {tp['wall_s']:.1f} s: {tp['runs_per_min']:.1f} runs/min "
        f"({tp['backend']}, {tp['workers']} workers)"
    )
    lines.append(f"wrote {Path(out) / PARQUET}, {Path(out) / SUMMARY} and {Path(out) / SAMPLES}/<name>.toml")
    return "\n".join(lines)


class SweepProgress:
    """``name: 12/100 runs, 1 failed, 8.1 runs/min, ~11 min left`` on a terminal; silent otherwise."""

    def __init__(self, label: str, total: int, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self.label, self.total, self.t0 = label, total, time.perf_counter()

    def __call__(self, done: int, failed: int) -> None:
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        rate = 60.0 * done / el if el > 0 else 0.0
        left = (self.total - done) / rate if rate > 0 else float("nan")
        eta = ""
        if done < self.total and math.isfinite(left):
            eta = f", ~{left * 60:.0f} s left" if left < 1 else f", ~{left:.1f} min left"
        self.stream.write(f"\r{self.label}: {done}/{self.total} runs, {failed} failed, {rate:.1f} runs/min{eta}   ")
        if done >= self.total:
            self.stream.write("\n")
        self.stream.flush()


def sweep(
    base: dict,
    vary: Sequence[str] = (),
    grid: Sequence[str] = (),
    samples: Optional[int] = None,
    seed: int = 0,
    out: Optional[Path] = None,
    backend: Optional[str] = None,
    workers: Optional[int] = None,
    cluster: Any = None,
    run_one: Callable[[dict], dict] = run_scenario,
    run_many: Optional[Callable[[list[dict]], list[dict]]] = None,
    chunk_size: Optional[int] = None,
    progress: bool = False,
    engine: str = "batched",
) -> tuple[Path, dict]:
    """Parse, make, save, run and write a whole sweep (what ``auvform sweep`` does).

    Args:
        base: the resolved base scenario.
        vary, grid: option texts ``KEY=DIST`` / ``KEY=VALUES``.
        samples, seed: ``--samples`` and ``--seed``.
        out: the sweep folder (default ``renders/sweeps/<base name>/``).
        backend: default ``dask`` when ``cluster`` is given, else ``process``.
        workers, cluster, run_one, run_many, chunk_size: as :func:`run_sweep`.
        progress: show a progress line on stderr when it is a terminal.
        engine: ``batched`` (default: :func:`run_batched`, many formations per
            loop) or ``single`` (one :func:`run_scenario` per sample); ignored
            when ``run_many`` is given.

    Returns:
        ``(out, summary)``.

    Raises:
        SweepSpecError: a bad request (nothing has run).
    """
    backend = backend or ("dask" if cluster is not None else "process")
    if cluster is not None and backend != "dask":
        raise SweepSpecError(f"--cluster is for --backend dask, not {backend}")
    if backend not in BACKENDS:
        raise SweepSpecError(f"--backend {backend}: expected one of " + ", ".join(BACKENDS))
    if backend == "dask" and cluster is None:
        raise SweepSpecError("--backend dask needs --cluster ADDRESS (a Dask scheduler, e.g. tcp://host:8786)")
    if engine not in ("batched", "single"):
        raise SweepSpecError(f"--engine {engine}: expected batched or single")
    if run_many is None and engine == "batched":
        run_many = run_batched
    vs = [parse_vary(t, base) for t in vary]
    gs = [parse_grid(t, base) for t in grid]
    made = make_samples(base, vs, gs, samples, seed)
    # Connect before writing anything, so a wrong address leaves no half-made folder.
    client = connect(cluster) if isinstance(cluster, str) else cluster
    try:
        out = Path(out) if out else Path("renders") / "sweeps" / base["scenario"]["name"]
        prepare_folder(out, base, made)
        bar = SweepProgress(base["scenario"]["name"], len(made)) if progress else None
        run = run_sweep(made, backend, workers, run_one, run_many, chunk_size, client, bar)
    finally:
        if client is not None and client is not cluster:
            client.close()
    summary = write_results(out, base, run, spec_of(vs, gs, samples, seed))
    return out, summary
