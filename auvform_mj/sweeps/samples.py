"""The samples of a sweep: the base, each sample's values and seed, and the
values applied to the *raw* scenario before it is resolved.

Why raw: resolution copies defaults into places the user never wrote (the
top-level ``[faults]`` into every vehicle without its own, a vehicle's
``eta0`` from the leader path and its offset). A value set on the resolved
dict would miss those copies; set on the raw one, resolution carries it to
every place its default reaches, exactly as if the file had said it.

A :class:`SamplePlan` makes sample ``j`` from ``j`` alone, on demand, so a
sweep of 100,000 samples never holds 100,000 scenarios.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Iterator, Sequence
from collections.abc import Sequence as SequenceABC
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from auvform_mj.config import scenario as scenario_mod
from auvform_mj.config.resources import ModelError
from auvform_mj.sweeps.options import (
    MAX_SAMPLES,
    Grid,
    SweepSpecError,
    Vary,
    get_value,
    linked,
    parse_path,
)

_MISSING = object()
#: Grid points tried when checking that a ``choice(...)`` value can run at all.
_CHOICE_TRIES = 64
#: A sweep of at most this many samples has every one resolved by :meth:`SamplePlan.check`
#: (about 3 ms each), and a larger one with random draws this many spread over it besides its extremes.
CHECK_ALL, CHECK_SPREAD = 1000, 256

#: ``progress(phase, done, total)`` of :meth:`SamplePlan.check`.
Progress = Callable[[str, int, int], None]


def resolve(raw: dict, base_dir: Path | None) -> scenario_mod.Scenario:
    """The one door from a raw scenario to a resolved one (raises ``ScenarioError``)."""
    return scenario_mod.Scenario.from_dict(raw, base_dir)


def read_raw(spec: str | Path) -> tuple[dict, Path]:
    """The parsed, unresolved TOML of a scenario file or shipped name, and its folder."""
    try:
        return scenario_mod.read(spec)
    except UnicodeDecodeError as exc:
        raise scenario_mod.ScenarioError(f"{spec}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None


@dataclass(frozen=True)
class Base:
    """The base of a sweep.

    Attributes:
        raw: the scenario as written (parsed TOML); samples vary this.
        base_dir: the folder relative vehicle model paths are taken from.
        scenario: ``raw`` resolved.
        resolved: the same as a nested dict; key paths are checked against it.
    """

    raw: dict
    base_dir: Path | None
    scenario: scenario_mod.Scenario = field(repr=False)
    resolved: dict = field(repr=False)

    @classmethod
    def of(cls, raw: dict, base_dir: Path | None = None) -> Base:
        """A base from a raw (or resolved: that is a raw one with every default written) scenario."""
        scn = resolve(raw, base_dir)
        return cls(copy.deepcopy(raw), base_dir, scn, scn.to_dict())

    @classmethod
    def load(cls, spec: str | Path) -> Base:
        """A base from a scenario file or a shipped scenario name."""
        raw, folder = read_raw(spec)
        return cls.of(raw, folder)

    @property
    def name(self) -> str:
        return self.scenario.name


def as_base(base: Any, base_dir: Path | None = None) -> Base:
    """``base`` itself if it is a :class:`Base`, else ``Base.of(base, base_dir)``."""
    if isinstance(base, Base):
        return base
    try:
        return Base.of(base, base_dir)
    except (scenario_mod.ScenarioError, ModelError) as exc:
        raise SweepSpecError(f"base scenario: {exc}") from None


def _child(node: Any, tok: str | int) -> Any:
    if isinstance(node, dict):
        return node.get(tok, _MISSING)
    return node[tok] if isinstance(tok, int) and tok < len(node) else _MISSING


def set_raw(raw: dict, resolved: dict, path: str, value: Any) -> None:
    """Set key path ``path`` of the raw scenario ``raw`` to ``value``, in place.

    A table or list on the way that ``raw`` leaves to its default (or writes in
    another form, such as ``thrust_limit = "model"``) is first copied from
    ``resolved``, so the other entries keep their resolved values.
    ``path`` must exist in ``resolved`` (:func:`~auvform_mj.sweeps.options.check_leaf`).
    """
    get_value(resolved, path)  # one-line SweepSpecError for an unknown path
    tokens = parse_path(path)
    node, ref = raw, resolved
    for tok in tokens[:-1]:
        want, have = ref[tok], _child(node, tok)
        if type(have) is not type(want) or (isinstance(want, list) and len(have) != len(want)):
            have = copy.deepcopy(want)
            node[tok] = have
        node, ref = have, want
    node[tokens[-1]] = value


@dataclass(frozen=True)
class Sample:
    """One sample of a sweep.

    Attributes:
        index: position in the sweep, from 0.
        name: ``<base name>_s00012``, also ``scenario.name``.
        seed: its ``scenario.seed``.
        values: key path -> value as resolved (the varied values).
        scenario: the resolved scenario as a nested dict (what the engines take).
        typed: the same as a :class:`~auvform_mj.config.scenario.Scenario`.
        error: why the sample does not resolve (:meth:`SamplePlan.made`; then
            ``scenario`` is empty, ``values`` are as set, and it has no file).
    """

    index: int
    name: str
    seed: int
    values: dict
    scenario: dict
    typed: scenario_mod.Scenario | None = field(default=None, compare=False, repr=False)
    error: str | None = None

    def to_toml(self) -> str:
        """The sample's scenario file (``auvform run`` on it reruns this row alone)."""
        return (self.typed or scenario_mod.as_scenario(self.scenario)).to_toml()


def sample_name(base_name: str, index: int, total: int) -> str:
    return f"{base_name}_s{index:0{max(5, len(str(total - 1)))}d}"


def _check_request(vary: Sequence[Vary], grid: Sequence[Grid], samples: int | None, seed: int) -> int:
    """The draws per grid point, after checking the request's shape."""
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
    return samples


def _check_total(grid: Sequence[Grid], per_point: int, limit: int) -> int:
    """Grid points x draws, refused above ``limit`` before any sample exists."""
    total = per_point
    for g in grid:
        total *= len(g.values)
    if total > limit:
        how = "reduce --samples or the grid values, split the sweep, or raise the limit with --max-samples"
        if not grid:
            raise SweepSpecError(f"--samples {per_point}: more than the limit of {limit} samples per sweep; {how}")
        points = " x ".join(str(len(g.values)) for g in grid)
        raise SweepSpecError(
            f"{total} samples ({points} grid values x {per_point} draws) is more than the limit of {limit}; {how}"
        )
    return total


class SamplePlan(SequenceABC):
    """The samples of a sweep as a sequence whose items are made on demand.

    Sample ``j = g N + r`` is grid point ``g`` (the first grid key varying
    slowest) and draw ``r``; its values come from ``SeedSequence(seed,
    spawn_key=(j, 0))`` and its ``scenario.seed`` from ``spawn_key=(j, 1)``,
    so sample ``j`` is the same whatever the number of samples.
    """

    def __init__(self, base: Base, vary: Sequence[Vary], grid: Sequence[Grid], per_point: int, seed: int, total: int):
        self.base, self.vary, self.grid = base, tuple(vary), tuple(grid)
        self.per_point, self.seed, self.total = per_point, seed, total
        self.keys = [g.key for g in self.grid] + [v.key for v in self.vary]

    def __len__(self) -> int:
        return self.total

    def __getitem__(self, j):  # type: ignore[override]
        if isinstance(j, slice):
            return [self[i] for i in range(*j.indices(self.total))]
        if not -self.total <= j < self.total:
            raise IndexError(j)
        return self.sample(j % self.total)

    def __iter__(self) -> Iterator[Sample]:
        return (self.sample(j) for j in range(self.total))

    @property
    def points(self) -> int:
        return self.total // self.per_point

    def values_of(self, j: int) -> dict:
        """Key (as given, linked keys whole) -> the value sample ``j`` sets, grid keys first."""
        g, out = j // self.per_point, {}
        for grid in reversed(self.grid):  # mixed radix, the last grid key fastest
            g, k = divmod(g, len(grid.values))
            out[grid.key] = grid.values[k]
        out = {grid.key: out[grid.key] for grid in self.grid}
        rng = np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(j, 0)))
        out.update({v.key: v.dist.draw(rng) for v in self.vary})
        return out

    def seed_of(self, j: int) -> int:
        return int(np.random.SeedSequence(self.seed, spawn_key=(j, 1)).generate_state(1, np.uint32)[0])

    def _resolved(self, set_to: dict, name: str, seed: int) -> scenario_mod.Scenario:
        raw = copy.deepcopy(self.base.raw)
        raw["scenario"]["name"], raw["scenario"]["seed"] = name, seed
        for key, value in set_to.items():
            for sub in linked(key):
                set_raw(raw, self.base.resolved, sub, value)
        return resolve(raw, self.base.base_dir)

    def sample(self, j: int) -> Sample:
        """Sample ``j``, resolved; a value the scenario rejects is a :class:`SweepSpecError` naming it."""
        set_to, name, seed = self.values_of(j), sample_name(self.base.name, j, self.total), self.seed_of(j)
        try:
            typed = self._resolved(set_to, name, seed)
        except (scenario_mod.ScenarioError, ModelError) as exc:
            raise SweepSpecError(self._refusal(j, set_to, exc)) from None
        resolved = typed.to_dict()
        values = {k: get_value(resolved, linked(k)[0]) for k in self.keys}
        return Sample(j, name, seed, values, resolved, typed)

    def made(self, j: int) -> Sample:
        """Sample ``j`` as a sweep runs it: one that does not resolve is returned with its ``error``
        (it becomes an error row) instead of raised, so a sweep whose check did not resolve it goes on."""
        try:
            return self.sample(j)
        except SweepSpecError as exc:
            name = sample_name(self.base.name, j, self.total)
            return Sample(j, name, self.seed_of(j), self.values_of(j), {}, error=str(exc))

    def check(self, note: Callable[[str], None] | None = None, progress: Progress | None = None) -> None:
        """Refuse the sweep now if a sample, or a ``choice(...)`` value even if no draw lands on it,
        does not resolve. Holds one sample at a time.

        Every distinct set of values is resolved once: a sweep of at most :data:`CHECK_ALL` samples,
        or one whose values are all grid values and choices, is checked whole. A larger sweep with
        random draws resolves, besides one sample per distinct set of grid and choice values, the
        samples holding each drawn key's smallest and largest value (the scenario's rules on a
        number are ranges and orders, so the extremes decide them) and :data:`CHECK_SPREAD` samples
        spread over the sweep. A sample that still fails when the sweep makes it becomes an error
        row with the same line (:meth:`made`).

        ``progress(phase, done, total)`` is called as it goes (phase ``"values"`` or ``"resolve"``).
        """
        self.check_choices()
        if note is not None and self.total >= 2000:
            note(f"checking {self.total} samples before running any")
        picked = self._to_check(progress)
        for n, j in enumerate(picked):
            self._check_sample(j)
            if progress is not None and (n % 200 == 0 or n == len(picked) - 1):
                progress("resolve", n + 1, len(picked))

    def _check_sample(self, j: int) -> None:
        set_to = self.values_of(j)
        try:
            self._resolved(set_to, sample_name(self.base.name, j, self.total), self.seed_of(j))
        except (scenario_mod.ScenarioError, ModelError) as exc:
            raise SweepSpecError(self._refusal(j, set_to, exc)) from None

    def _refusal(self, j: int, set_to: dict, exc: Exception) -> str:
        vals = ", ".join(f"{k} = {v!r}" for k, v in set_to.items())
        return f"sample {sample_name(self.base.name, j, self.total)} ({vals}): {exc}"

    def _to_check(self, progress: Progress | None) -> list[int]:
        """The samples :meth:`check` resolves, in order (see there)."""
        drawn = [v.key for v in self.vary if v.dist.continuous]
        seen: dict[tuple, int] = {}  # a distinct set of grid and choice values -> its first sample
        low: dict[str, tuple[float, int]] = {}
        high: dict[str, tuple[float, int]] = {}
        for j in range(self.total):
            values = self.values_of(j)
            seen.setdefault(tuple(repr(v) for k, v in values.items() if k not in drawn), j)
            for k in drawn:
                x = values[k]
                if k not in low or x < low[k][0]:
                    low[k] = (x, j)
                if k not in high or x > high[k][0]:
                    high[k] = (x, j)
            if progress is not None and (j % 5000 == 0 or j == self.total - 1):
                progress("values", j + 1, self.total)
        if not drawn:
            return sorted(seen.values())
        if self.total <= CHECK_ALL:
            return list(range(self.total))
        spread = (j * (self.total - 1) // (CHECK_SPREAD - 1) for j in range(CHECK_SPREAD))
        extremes = [j for k in drawn for j in (low[k][1], high[k][1])]
        return sorted({*seen.values(), *extremes, *spread})

    def check_choices(self) -> None:
        """Refuse a ``choice(...)`` value that cannot run, drawn or not."""
        for v in self.vary:
            for value in v.dist.args if v.dist.kind == "choice" else ():
                self._check_choice(v, value)

    def _check_choice(self, v: Vary, value: Any) -> None:
        """``value`` must resolve with the base, or with some grid point's first draws."""
        step = max(1, self.points // _CHOICE_TRIES)
        contexts = [{}] + [self.values_of(g * self.per_point) for g in range(0, self.points, step)]
        first = None
        for ctx in contexts:
            try:
                self._resolved({**ctx, v.key: value}, self.base.name, 0)
                return
            except (scenario_mod.ScenarioError, ModelError) as exc:
                first = first or exc
        raise SweepSpecError(f"--vary {v.text}: choice {value!r} can never run: {first}")


def plan_samples(
    base: Any,
    vary: Sequence[Vary] = (),
    grid: Sequence[Grid] = (),
    samples: int | None = None,
    seed: int = 0,
    limit: int = MAX_SAMPLES,
    base_dir: Path | None = None,
) -> SamplePlan:
    """The samples of a sweep, unchecked and unmade (see :meth:`SamplePlan.check`).

    Args:
        base: a :class:`Base`, or a raw scenario dict (with ``base_dir``).
        vary: random keys, drawn in this order for every sample.
        grid: grid keys; their cartesian product, the first varying slowest.
        samples: random draws per grid point (``N``).
        seed: the sweep seed ``S`` (>= 0).
        limit: the most samples (refused above it before anything is made).
    """
    base = as_base(base, base_dir)
    per_point = _check_request(vary, grid, samples, seed)
    total = _check_total(grid, per_point, limit)
    return SamplePlan(base, vary, grid, per_point, seed, total)


def make_samples(
    base: Any,
    vary: Sequence[Vary] = (),
    grid: Sequence[Grid] = (),
    samples: int | None = None,
    seed: int = 0,
    base_dir: Path | None = None,
) -> list[Sample]:
    """Every sample of a small sweep, checked and made, as a list.

    Raises:
        SweepSpecError: a bad request, or a sample that does not resolve
            (naming the sample, its values and the scenario's message).
    """
    plan = plan_samples(base, vary, grid, samples, seed, MAX_SAMPLES, base_dir)
    plan.check_choices()
    return list(plan)
