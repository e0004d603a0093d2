"""Fixed-time disturbance observer, eqs. (20)-(29) in the discrete form of SPEC §6.

The composite disturbance ``d`` enters the error dynamics (19),
``x2' = u + d - F - eta_d''``. With the known input ``g = u - F - eta_d''``:

    z'    = gamma1 (g - x_f),            x_f = z - gamma1 x2       (20), corrected
    x_f'  = -gamma1 x_f - gamma1 d                                  (21)
    y1    = gamma2 x_f                                              (22)
    xh_f' = -gamma3 gamma2 xh_f + y1'/gamma2 + gamma3 y1
            + (lambda1 sig^k1(xt_f) + lambda2 sig^k2(xt_f)) / N1(xt_f)  (23)
    d_hat = -(gamma1 gamma2)^-1 y1' - xh_f                          (29)

``x2'`` is measured as the backward difference over the last control period
and paired with the known input applied during that period; states are
integrated with forward Euler at the control rate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Optional

import numpy as np

from auvform_mj.core.primitives import fast_gain, sig, switch_exponent


@dataclass(frozen=True)
class ObserverParams:
    """Gains of eqs. (20)-(23); ``N1, k1`` use ``a1, b1, c1, m1, n1``; ``k2 = p1/q1``."""

    gamma1: float
    gamma2: float
    gamma3: float
    lambda1: float
    lambda2: float
    a1: float
    b1: float
    c1: int
    m1: int
    n1: int
    p1: int
    q1: int


class ObserverState(NamedTuple):
    """Observer memory between control steps, each array ``(n, 3)``.

    Attributes:
        z: auxiliary integrator of eq. (20).
        xh: estimate ``xh_f`` of eq. (23).
        x2_prev: velocity error at the previous control step.
        g_prev: known input ``u - F - eta_d''`` applied during the last period
            (``None`` until the first control has been computed).
    """

    z: np.ndarray
    xh: np.ndarray
    x2_prev: np.ndarray
    g_prev: Optional[np.ndarray]


def observer_init(x2: np.ndarray) -> ObserverState:
    """State at the first control step: ``z(0) = 0``, ``xh_f(0) = 0``."""
    zero = np.zeros_like(x2)
    return ObserverState(zero, zero.copy(), x2.copy(), None)


def observer_update(p: ObserverParams, st: ObserverState, x2: np.ndarray, h: float) -> tuple[np.ndarray, ObserverState]:
    """One control step of the discrete observer (SPEC §6).

    Args:
        p: gains.
        st: memory from the previous step; ``st.g_prev`` must be set
            (use :func:`observer_init` and ``d_hat = 0`` at step 0).
        x2: velocity error now, earth frame, shape ``(n, 3)``.
        h: control period, s.

    Returns:
        ``(d_hat_k, state)``; the returned state has ``g_prev = None`` until
        the caller records the new known input with ``state._replace(g_prev=...)``.
    """
    a_k = (x2 - st.x2_prev) / h  # measured x2'
    x_f = st.z - p.gamma1 * st.x2_prev
    zdot = p.gamma1 * (st.g_prev - x_f)
    xfdot = zdot - p.gamma1 * a_k  # = y1'/gamma2
    xt = x_f - st.xh
    d_hat = -xfdot / p.gamma1 - st.xh  # (29)
    k1 = switch_exponent(xt, p.m1, p.n1)
    corr = (p.lambda1 * sig(xt, k1) + p.lambda2 * sig(xt, p.p1 / p.q1)) / fast_gain(xt, p.a1, p.b1, p.c1)
    g32 = p.gamma3 * p.gamma2
    xh = st.xh + h * (-g32 * st.xh + xfdot + g32 * x_f + corr)  # (23)
    z = st.z + h * zdot
    return d_hat, ObserverState(z, xh, x2.copy(), None)


# ---------------------------------------------------------------------------
# Acceleration-free fixed-time observer (SPEC §12, an extension beyond the paper)


@dataclass(frozen=True)
class AccelFreeParams:
    """Gains of the homogeneous fixed-time observer family (Menard, Moulay,
    Perruquetti, Automatica 2017), per component of ``e = x2 - x2_hat``:

        x2_hat' = g + d_hat + k1 sig^alpha(e) + k1b sig^beta(e)
        d_hat'  = k2 sig^(2 alpha - 1)(e) + k2b sig^(2 beta - 1)(e)

    with ``alpha`` in (1/2, 1) and ``beta > 1``.
    """

    alpha: float
    beta: float
    k1: float
    k1b: float
    k2: float
    k2b: float

    @classmethod
    def critically_damped(cls, omega: float = 10.0, e_s: float = 0.02, alpha: float = 0.6, beta: float = 1.2):
        """Gains that act like a critically damped linear observer of bandwidth
        ``omega`` (rad/s) at ``|e| = e_s`` (SPEC §12 defaults: 4.18, 43.7, 4.37, 478)."""
        return cls(
            alpha=alpha,
            beta=beta,
            k1=2.0 * omega * e_s ** (1.0 - alpha),
            k1b=2.0 * omega * e_s ** (1.0 - beta),
            k2=omega**2 * e_s ** (1.0 - (2.0 * alpha - 1.0)),
            k2b=omega**2 * e_s ** (1.0 - (2.0 * beta - 1.0)),
        )


class AccelFreeState(NamedTuple):
    """``x2_hat``, ``d_hat`` and the innovation ``e`` at the last control step, each
    ``(n, 3)``; ``g_prev`` as in :class:`ObserverState`."""

    x2_hat: np.ndarray
    d_hat: np.ndarray
    e: np.ndarray
    g_prev: Optional[np.ndarray]


def accel_free_init(x2: np.ndarray) -> AccelFreeState:
    """``x2_hat(0)`` = the measured ``x2(0)``, ``d_hat(0) = 0`` (SPEC §12)."""
    zero = np.zeros_like(x2)
    return AccelFreeState(x2.copy(), zero, zero.copy(), None)


def accel_free_update(p: AccelFreeParams, st: AccelFreeState, x2: np.ndarray, h: float) -> tuple[np.ndarray, AccelFreeState]:
    """One control step, forward Euler: predict ``x2_hat`` over the last period with
    the input applied in it, then correct ``d_hat`` with the new innovation.

    Uses only the velocity error ``x2`` (no differentiation of measurements).
    """
    x2_hat = st.x2_hat + h * (st.g_prev + st.d_hat + p.k1 * sig(st.e, p.alpha) + p.k1b * sig(st.e, p.beta))
    e = x2 - x2_hat
    d_hat = st.d_hat + h * (p.k2 * sig(e, 2.0 * p.alpha - 1.0) + p.k2b * sig(e, 2.0 * p.beta - 1.0))
    return d_hat, AccelFreeState(x2_hat, d_hat, e, None)
