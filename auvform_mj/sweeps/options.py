"""The ``--vary`` and ``--grid`` option language of a sweep: key paths, literals,
distributions and grid values (the rules are in :mod:`auvform_mj.sweeps.sweep`).

Everything here is checked against the *resolved* base scenario, whose key
paths are the documented ones (``controller.lambda4``, ``vehicles[0].eta0[0]``);
nothing here runs or writes anything.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Most samples one sweep may have (grid points x draws), and so also the most
#: values one ``--grid`` may list: each sample is a run, a row and a scenario
#: file, and 100,000 runs of 60 s take about nine hours on two cores at the
#: measured batched throughput. ``--max-samples`` raises it.
MAX_SAMPLES = 100_000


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


def parse_grid_values(text: str, limit: int = MAX_SAMPLES) -> list[Any]:
    """``v1,v2,...``, ``linspace(a,b,n)`` or ``logspace(a,b,n)`` (endpoints in real units) -> values.

    ``n`` is checked against ``limit`` (the most samples of a sweep) before any
    value is made, so ``linspace(1, 3, 1e9)`` is refused without allocating it.
    """
    m = _CALL_RE.match(text)
    if m and m.group(1) in ("linspace", "logspace"):
        name = m.group(1)
        a, b, n = _numbers(name, m.group(2), 3, "a, b, n")
        if n != int(n) or n < 1:
            raise ValueError(f"{name}: n must be a positive integer, got {n:g}")
        _check_count(f"{name}: n = {n:.0f}", int(n), limit)
        if name == "logspace":
            if not (a > 0 and b > 0):
                raise ValueError(f"logspace takes endpoints in real units, both > 0; got a = {a:g}, b = {b:g}")
            return [float(x) for x in np.geomspace(a, b, int(n))]
        return [float(x) for x in np.linspace(a, b, int(n))]
    if m:
        raise ValueError(f"unknown grid form {m.group(1)!r}; expected v1,v2,..., linspace(a,b,n) or logspace(a,b,n)")
    values = _literals(text)
    _check_count(f"{len(values)} values", len(values), limit)
    return values


def _check_count(what: str, n: int, limit: int) -> None:
    if n > limit:
        raise ValueError(
            f"{what} is more than the {limit} samples a sweep may have; use fewer values, "
            "or raise the limit with --max-samples"
        )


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
    return (
        "true/false"
        if isinstance(v, bool)
        else "an integer"
        if isinstance(v, int)
        else ("a number" if isinstance(v, float) else "a string")
    )


def linked(key: str) -> list[str]:
    """The key paths of a (possibly linked) key: ``K1+K2+...`` sets every one to the same value."""
    return [k.strip() for k in key.split("+")]


def _check_linked(base: dict, key: str) -> Any:
    values = [check_leaf(base, k) for k in linked(key)]
    return values[0]


def _resolved(base: Any) -> dict:
    """The resolved scenario of a :class:`~auvform_mj.sweeps.samples.Base`, or ``base`` itself."""
    return getattr(base, "resolved", base)


def parse_vary(text: str, base: Any) -> Vary:
    """Parse one ``--vary KEY=DIST`` against the resolved base scenario (a dict or a ``Base``).

    ``KEY`` may link several key paths with ``+`` (``sensors.velocity_noise[0]+
    sensors.velocity_noise[1]``): all get the same draw; the column is named by
    the whole text.

    Raises:
        SweepSpecError: naming the option, for an unknown key, a key that is not
            one scalar, or a bad distribution.
    """
    key, rhs = _split_option("--vary", text)
    try:
        current = _check_linked(_resolved(base), key)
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


def parse_grid(text: str, base: Any, limit: int = MAX_SAMPLES) -> Grid:
    """Parse one ``--grid KEY=VALUES`` against the resolved base scenario (a dict or a ``Base``);
    at most ``limit`` values."""
    key, rhs = _split_option("--grid", text)
    try:
        _check_linked(_resolved(base), key)
        values = parse_grid_values(rhs, limit)
    except (SweepSpecError, ValueError) as exc:
        raise SweepSpecError(f"--grid {text}: {exc}") from None
    return Grid(key, tuple(values), text)
