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
    """

    index: int
    name: str
    seed: int
    values: dict
    scenario: dict
    typed: scenario_mod.Scenario | None = field(default=None, compare=False, repr=False)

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
            vals = ", ".join(f"{k} = {v!r}" for k, v in set_to.items())
            raise SweepSpecError(f"sample {name} ({vals}): {exc}") from None
        resolved = typed.to_dict()
        values = {k: get_value(resolved, linked(k)[0]) for k in self.keys}
        return Sample(j, name, seed, values, resolved, typed)

    def check(self, note: Callable[[str], None] | None = None) -> None:
        """Refuse the sweep now if any sample, or any ``choice(...)`` value even
        if no draw lands on it, does not resolve. Holds one sample at a time."""
        self.check_choices()
        if note is not None and self.total >= 2000:
            note(f"checking {self.total} samples before running any")
        for j in range(self.total):
            self.sample(j)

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
