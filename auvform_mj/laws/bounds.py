"""Fixed-time convergence bounds, eqs. (24), (38), (39)."""

from __future__ import annotations

import math
from typing import Any

from auvform_mj.laws.controllers.nfftsm import ControllerParams
from auvform_mj.laws.observers.paper import ObserverParams


def fixed_time_bound(lam_odd: float, lam_even: float, m: int, n: int, p: int, q: int) -> float:
    """``T < 1/(l_o mu) + ln(1 + l_o / (2^((omega-1)/2) l_e)) / (l_o (1 - omega))`` (eq. 24).

    ``mu = m/n``, ``omega = p/q``; ``(l_o, l_e)`` is the odd/even lambda pair.
    """
    mu, om = m / n, p / q
    return 1.0 / (lam_odd * mu) + math.log1p(lam_odd / (2.0 ** ((om - 1.0) / 2.0) * lam_even)) / (lam_odd * (1.0 - om))


def settling_bounds(obs: ObserverParams, ctl: ControllerParams) -> dict[str, float]:
    """``T0`` (observer, eq. 24), ``T1`` (reaching, eq. 38), ``T2`` (sliding, eq. 39)
    and the settling bound ``T = max(T0, T1) + T2``, in seconds."""
    t0 = fixed_time_bound(obs.lambda1, obs.lambda2, obs.m1, obs.n1, obs.p1, obs.q1)
    t1 = fixed_time_bound(ctl.lambda5, ctl.lambda6, ctl.m3, ctl.n3, ctl.p3, ctl.q3)
    t2 = fixed_time_bound(ctl.lambda3, ctl.lambda4, ctl.m2, ctl.n2, ctl.p2, ctl.q2)
    return {"T0": t0, "T1": t1, "T2": t2, "T": max(t0, t1) + t2}


#: The laws each bound is a property of (docs/model.md §8): ``T0`` the paper's observer (eq. 24),
#: ``T1`` and ``T2`` the paper's controller (eqs. 38, 39), ``T`` (Theorem 1) the two together.
#: A run of any other law has no such bound: the key is ``None``.
BOUND_LAWS: dict[str, dict[str, str]] = {
    "T0": {"observer": "paper"},
    "T1": {"controller": "nfftsm"},
    "T2": {"controller": "nfftsm"},
    "T": {"observer": "paper", "controller": "nfftsm"},
}


def scenario_bounds(scn: Any, controller: str | None = None, observer: str | None = None) -> dict[str, float | None]:
    """Bounds of a :class:`~auvform_mj.config.scenario.Scenario`'s run, from its paper observer and
    controller gains, for the laws it runs: a bound whose law (:data:`BOUND_LAWS`) it does not run is ``None``.

    Args:
        controller, observer: the kind of law the run flies instead of the scenario's own
            (``""``: a law object, which has no bound); ``None``: the scenario's.
    """
    if isinstance(scn, dict):  # transitional: a resolved dict from an older caller
        from auvform_mj.config.scenario import as_scenario

        scn = as_scenario(scn)
    kinds = {
        "controller": scn.controller.kind if controller is None else controller,
        "observer": scn.observer.kind if observer is None else observer,
    }
    b = settling_bounds(scn.observer.tables["paper"], scn.controller.tables["nfftsm"])
    return {k: (v if all(kinds[r] == law for r, law in BOUND_LAWS[k].items()) else None) for k, v in b.items()}
