"""Gains of a law: a frozen dataclass whose fields carry their default, checks and doc.

A law declares its gains once, as a frozen dataclass; the scenario schema is
derived from it (``auvform_mj.config``), so a third-party law gets the same
validation and the same one-line errors as a built-in one::

    @dataclass(frozen=True)
    class MyGains:
        k: float = gain(2.0, positive, doc="reaching gain, m/s^2")

A check takes the value and returns ``None`` when it is fine, or the reason it
is not (``"must be > 0"``); the error then reads ``controller.mylaw.k = -1.0:
must be > 0``. Cross-field rules go in a ``check(self) -> list[tuple[str, str]]``
method returning ``(key, reason)`` pairs (``{table}`` in a reason becomes the
table's key path). Types come from the annotations:
``float``, ``int``, ``bool``, ``str``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

Check = Callable[[Any], str | None]


def gain(default: Any, *checks: Check, doc: str = "") -> Any:
    """A gains-dataclass field with its default, value checks and documentation."""
    return dataclasses.field(default=default, metadata={"checks": checks, "doc": doc})


def positive(v: float) -> str | None:
    return None if v > 0 else "must be > 0"


def nonnegative(v: float) -> str | None:
    return None if v >= 0 else "must be >= 0"


def unit_open(v: float) -> str | None:
    return None if 0.0 < v < 1.0 else "must lie in (0, 1)"


def half_open_unit(v: float) -> str | None:
    return None if 0.5 < v < 1.0 else "must lie in (0.5, 1)"


def above_one(v: float) -> str | None:
    return None if v > 1.0 else "must be > 1"


def odd(v: int) -> str | None:
    return None if v > 0 and v % 2 == 1 else "must be a positive odd integer"


def even(v: int) -> str | None:
    return None if v > 0 and v % 2 == 0 else "must be a positive even integer"


def fast_gain_rules(g: Any, idx: int) -> list[tuple[str, str]]:
    """Cross-field rules of one fast-gain set: ``m > n`` and ``p < q`` (docs/model.md §6-7)."""
    out = []
    m, n, p, q = (getattr(g, f"{k}{idx}") for k in "mnpq")
    if not m > n:
        out.append((f"m{idx}", f"must be > {{table}}.n{idx} = {n}"))
    if not p < q:
        out.append((f"p{idx}", f"must be < {{table}}.q{idx} = {q}"))
    return out


def defaults(cls: type) -> Any:
    """An instance of a gains dataclass with every default."""
    return cls()
