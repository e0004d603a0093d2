"""Typed value checks and table resolution for scenario files.

A table's keys are :class:`Field` s: a type check, a default and value checks.
Every failure raises :class:`ScenarioError` whose message is one line naming the
key path and the offending value, e.g. ``controller.pd.kp = -1.0: must be > 0``.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import re
import typing
from collections.abc import Callable
from typing import Any

REQUIRED = object()
NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


class ScenarioError(ValueError):
    """Invalid scenario input; ``str()`` is the one-line message for users."""


#: Integers of at least this many digits are shown by their size (Python refuses to print one of over 4300).
_LONG_INT_DIGITS = 25
#: An integer key (a count, a seed, an exponent) must fit in a signed 64-bit integer: the loops use int64.
INT64 = 2**63


def fmt(v: Any) -> str:
    """A value for a one-line message: tables as ``{...}``, long arrays as ``[...]``, huge integers by size."""
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, dict):
        return "{...}"
    if isinstance(v, list):
        return "[...]" if len(v) > 6 else "[" + ", ".join(map(fmt, v)) + "]"
    if isinstance(v, int) and not isinstance(v, bool) and abs(v) >= 10 ** (_LONG_INT_DIGITS - 1):
        return f"{'-' if v < 0 else ''}<an integer of {int(math.log10(abs(v))) + 1} digits>"
    return repr(v)


def fail(path: str, value: Any, why: str) -> typing.NoReturn:
    raise ScenarioError(f"{path} = {fmt(value)}: {why}")


# ----------------------------------------------------------------- value checks
def number(path: str, v: Any) -> float:
    """A finite float (an integer is converted, where it fits in one)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        fail(path, v, "expected a number")
    try:
        x = float(v)
    except OverflowError:  # an integer beyond float range (about 1.8e308)
        fail(path, v, "too large for a floating-point number (at most about 1.8e308)")
    if not math.isfinite(x):
        fail(path, v, "must be finite")
    return x


def integer(path: str, v: Any) -> int:
    """An integer within the signed 64-bit range."""
    if isinstance(v, bool) or not isinstance(v, int):
        fail(path, v, "expected an integer")
    if not -INT64 <= v < INT64:
        fail(path, v, "beyond the 64-bit integer range (|n| < 2**63)")
    return int(v)


def string(path: str, v: Any) -> str:
    if not isinstance(v, str):
        fail(path, v, "expected a string")
    return v


def boolean(path: str, v: Any) -> bool:
    if not isinstance(v, bool):
        fail(path, v, "expected true or false")
    return v


def vector(n: int) -> Callable[[str, Any], list[float]]:
    def check(path: str, v: Any) -> list[float]:
        if not isinstance(v, list) or len(v) != n:
            fail(path, v, f"expected a list of {n} numbers")
        return [number(f"{path}[{i}]", x) for i, x in enumerate(v)]

    return check


def positive(path: str, v: float) -> None:
    if not v > 0:
        fail(path, v, "must be > 0")


def nonneg(path: str, v: float) -> None:
    if v < 0:
        fail(path, v, "must be >= 0")


def one_of(*options: str) -> Callable[[str, str], None]:
    def check(path: str, v: str) -> None:
        if v not in options:
            fail(path, v, "must be one of " + ", ".join(repr(o) for o in options))

    return check


class Field:
    """One scalar or vector key: a type check, a default and value checks."""

    def __init__(self, kind: Callable[[str, Any], Any], default: Any = REQUIRED, *checks: Callable, doc: str = ""):
        self.kind, self.default, self.checks, self.doc = kind, default, checks, doc

    def resolve(self, path: str, v: Any) -> Any:
        val = self.kind(path, v)
        for c in self.checks:
            c(path, val)
        return val


def sub(fields: dict[str, Field]) -> Callable[[str, Any], dict]:
    """A nested table as one field (``[controller.pd]``)."""
    return lambda path, v: table(path, v, fields)


def table(path: str, data: Any, fields: dict[str, Field]) -> dict:
    if not isinstance(data, dict):
        fail(path, data, "expected a table")
    for k, v in data.items():
        if k not in fields:
            fail(f"{path}.{k}" if path else k, v, "unknown key; expected one of " + ", ".join(fields))
    out = {}
    for k, f in fields.items():
        kp = f"{path}.{k}" if path else k
        if k in data:
            out[k] = f.resolve(kp, data[k])
        elif f.default is REQUIRED:
            raise ScenarioError(f"{kp}: missing required key")
        else:
            out[k] = copy.deepcopy(f.default)
    return out


_KINDS: dict[Any, Callable[[str, Any], Any]] = {float: number, int: integer, bool: boolean, str: string}


def _wrap(check: Callable[[Any], Any]) -> Callable[[str, Any], None]:
    def run(path: str, v: Any) -> None:
        why = check(v)
        if why:
            fail(path, v, why)

    return run


@functools.cache
def gains_fields(cls: type) -> dict[str, Field]:
    """The :class:`Field` table of a law's gains dataclass (see :mod:`auvform_mj.laws.gains`), made once
    per class (``typing.get_type_hints`` is slow); callers must not change it."""
    hints = typing.get_type_hints(cls)
    out = {}
    for f in dataclasses.fields(cls):
        kind = _KINDS.get(hints[f.name])
        if kind is None:
            raise TypeError(f"{cls.__name__}.{f.name}: gains must be float, int, bool or str, not {hints[f.name]}")
        default = f.default if f.default is not dataclasses.MISSING else REQUIRED
        checks = [_wrap(c) for c in f.metadata.get("checks", ())]
        out[f.name] = Field(kind, default, *checks, doc=f.metadata.get("doc", ""))
    return out


def resolve_gains(path: str, data: Any, cls: type) -> dict:
    """Validate a gains table against its dataclass: fields, then the class's own ``check()``.

    A default the table leaves out passes the same checks as a given value: the
    run folder's ``scenario.toml`` writes it out, and must load again. A bad one
    (a plug-in's) is named as the dataclass's default.
    """
    try:
        fields = gains_fields(cls)
    except (TypeError, NameError) as exc:  # a (plug-in's) gains dataclass the schema cannot read
        raise ScenarioError(f"{path}: gains dataclass {cls.__module__}.{cls.__qualname__}: {exc}") from None
    out = table(path, data, fields)
    for k, f in fields.items():
        if k not in data:
            try:
                out[k] = f.resolve(f"{path}.{k}", out[k])
            except ScenarioError as exc:
                raise ScenarioError(f"{exc} (the default of {cls.__module__}.{cls.__qualname__}.{k})") from None
    check = getattr(cls, "check", None)
    if check is not None:
        for key, why in check(cls(**out)):
            fail(f"{path}.{key}", out.get(key), why.format(table=path))
    return out
