"""The actuator-fault timeline of eq. (12), one source for the loop and every output.

``tau = E(t) tau_A + tau_bar(t)`` with ``E`` and ``tau_bar`` diagonal and
piecewise constant (docs/model.md §4). An event "after t0" takes effect from
the first physics step ``k`` with ``k h > t0``: the loop applies it there, and
figures, video and Rerun show its onset at that same step time ``k h`` (never
at ``t0`` itself), so all of them agree on when a fault starts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Actuator channels in body-frame order (surge X, sway Y, yaw N).
CHANNELS = ("surge", "sway", "yaw")


def first_step_after(t0: float, h: float) -> int:
    """Smallest ``k`` with ``k h > t0``, robust to ``t0/h`` landing a hair off an integer.

    ``t0 / h`` within 1e-9 (relative) of an integer counts as that integer, so
    ``after = 0.3`` with ``h = 0.1`` switches at ``k = 4`` although
    ``0.3 / 0.1 = 2.9999999999999996`` in floating point.
    """
    q = t0 / h
    if abs(q - round(q)) <= 1e-9 * max(1.0, abs(q)):
        q = round(q)
    return int(math.floor(q)) + 1


@dataclass(frozen=True)
class FaultEvent:
    """One change of one vehicle's actuator channel.

    Attributes:
        step: first physics step it applies at.
        t: ``step * h``, s: its onset as the loop sees it.
        vehicle: vehicle row (index into the scenario's vehicles).
        name: vehicle name.
        channel: ``"surge"``, ``"sway"`` or ``"yaw"``.
        effectiveness: new ``e_i``, or ``None`` where unchanged.
        bias: new bias (N or N m), or ``None`` where unchanged.
    """

    step: int
    t: float
    vehicle: int
    name: str
    channel: str
    effectiveness: float | None
    bias: float | None

    @property
    def label(self) -> str:
        """Short text, e.g. ``"yaw e=0.9"`` or ``"sway bias=5"``."""
        parts = []
        if self.effectiveness is not None:
            parts.append(f"e={self.effectiveness:g}")
        if self.bias is not None:
            parts.append(f"bias={self.bias:g}")
        return f"{self.channel} {' '.join(parts)}"


def _get(obj: Any, key: str, default: Any = None) -> Any:
    """``obj[key]`` for a mapping, ``obj.key`` for a typed record."""
    if isinstance(obj, Mapping):
        return obj.get(key, default)
    return getattr(obj, key, default)


def fault_events(vehicles: Sequence[Any], h: float) -> list[FaultEvent]:
    """Every fault event of a scenario's vehicles, sorted by step, then vehicle.

    Args:
        vehicles: the resolved vehicles (each with ``name`` and ``faults``).
        h: physics timestep, s.
    """
    out = []
    for i, v in enumerate(vehicles):
        for e in _get(_get(v, "faults"), "events"):
            k = first_step_after(float(_get(e, "after")), h)
            out.append(
                FaultEvent(
                    k,
                    k * h,
                    i,
                    str(_get(v, "name")),
                    str(_get(e, "channel")),
                    _get(e, "effectiveness"),
                    _get(e, "bias"),
                )
            )
    out.sort(key=lambda e: (e.step, e.vehicle, CHANNELS.index(e.channel)))
    return out


def fault_onsets(vehicles: Sequence[Any], h: float, vehicle: str | None = None) -> list[tuple[float, str]]:
    """Distinct onset times with their labels, for marking figures and timelines.

    Args:
        vehicles: the resolved vehicles.
        h: physics timestep, s.
        vehicle: only this vehicle's events (``None``: all vehicles'; events
            that several vehicles share at one time appear once).

    Returns:
        ``[(t, "yaw e=0.9"), ...]`` sorted by time, ``t = k h`` the step time.
    """
    by_time: dict[float, list[str]] = {}
    for e in fault_events(vehicles, h):
        if vehicle is not None and e.name != vehicle:
            continue
        labels = by_time.setdefault(e.t, [])
        if e.label not in labels:
            labels.append(e.label)
    return [(t, ", ".join(lbls)) for t, lbls in sorted(by_time.items())]


@dataclass(frozen=True)
class FaultSchedule:
    """Eq. (12)'s ``E`` and ``tau_bar`` for every vehicle, piecewise constant in the step index.

    Attributes:
        steps: sorted step indices where something changes, ``(K,)``.
        effectiveness, bias: values from each change on, ``(K + 1, n, 3)``
            (entry 0 holds the values at step 0).
    """

    steps: np.ndarray
    effectiveness: np.ndarray
    bias: np.ndarray

    @classmethod
    def from_vehicles(cls, vehicles: Sequence[Any], h: float) -> FaultSchedule:
        """The schedule of the given vehicles (rows in their order)."""
        events = fault_events(vehicles, h)
        steps = sorted({e.step for e in events})
        n = len(vehicles)
        eff = np.zeros((len(steps) + 1, n, 3))
        bias = np.zeros_like(eff)
        eff[0] = [list(_get(_get(v, "faults"), "effectiveness")) for v in vehicles] if n else eff[0]
        bias[0] = [list(_get(_get(v, "faults"), "bias")) for v in vehicles] if n else bias[0]
        # Events at one step apply in file order within a vehicle and channel.
        for j, s in enumerate(steps, start=1):
            eff[j], bias[j] = eff[j - 1], bias[j - 1]
            for i, v in enumerate(vehicles):
                for e in _get(_get(v, "faults"), "events"):
                    if first_step_after(float(_get(e, "after")), h) != s:
                        continue
                    c = CHANNELS.index(_get(e, "channel"))
                    if _get(e, "effectiveness") is not None:
                        eff[j, i, c] = _get(e, "effectiveness")
                    if _get(e, "bias") is not None:
                        bias[j, i, c] = _get(e, "bias")
        return cls(np.array(steps, dtype=np.int64), eff, bias)

    def index(self, k: int) -> int:
        """Which entry is active at step ``k``."""
        return int(np.searchsorted(self.steps, k, side="right"))

    def at(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """``(E, tau_bar)`` diagonals active at step ``k``, each ``(n, 3)``."""
        j = self.index(k)
        return self.effectiveness[j], self.bias[j]
