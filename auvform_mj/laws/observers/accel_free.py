"""Observer ``accel_free``: a homogeneous fixed-time observer that needs no acceleration (docs/model.md §12).

An extension beyond the paper: it uses only the velocity error ``x2``, no
differentiation of measurements.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from auvform_mj.core import kernels as kn
from auvform_mj.core.jit import jit
from auvform_mj.core.primitives import sig
from auvform_mj.laws.gains import above_one, gain, half_open_unit, positive
from auvform_mj.laws.kernel import Kernel, columns, observer_kernel
from auvform_mj.laws.protocols import LawContext, LawSpec

# Defaults (docs/model.md §12): critically damped at omega = 10 rad/s for |e| = e_s = 0.02.
_OMEGA, _ES, _ALPHA, _BETA = 10.0, 0.02, 0.6, 1.2


@dataclass(frozen=True)
class AccelFreeParams:
    """Gains of the homogeneous fixed-time observer family (Menard, Moulay,
    Perruquetti, Automatica 2017), per component of ``e = x2 - x2_hat``:

        x2_hat' = g + d_hat + k1 sig^alpha(e) + k1b sig^beta(e)
        d_hat'  = k2 sig^(2 alpha - 1)(e) + k2b sig^(2 beta - 1)(e)

    with ``alpha`` in (1/2, 1) and ``beta > 1``.
    """

    alpha: float = gain(_ALPHA, half_open_unit, doc="exponent a1 in (1/2, 1)")
    beta: float = gain(_BETA, above_one, doc="exponent b1 > 1")
    k1: float = gain(2 * _OMEGA * _ES ** (1 - _ALPHA), positive)
    k1b: float = gain(2 * _OMEGA * _ES ** (1 - _BETA), positive)
    k2: float = gain(_OMEGA * _OMEGA * _ES ** (2 - 2 * _ALPHA), positive)
    k2b: float = gain(_OMEGA * _OMEGA * _ES ** (2 - 2 * _BETA), positive)

    @classmethod
    def critically_damped(cls, omega: float = 10.0, e_s: float = 0.02, alpha: float = 0.6, beta: float = 1.2):
        """Gains that act like a critically damped linear observer of bandwidth
        ``omega`` (rad/s) at ``|e| = e_s`` (docs/model.md §12 defaults: 4.18, 43.7, 4.37, 478)."""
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
    ``(n, 3)``."""

    x2_hat: np.ndarray
    d_hat: np.ndarray
    e: np.ndarray


def accel_free_init(x2: np.ndarray) -> AccelFreeState:
    """``x2_hat(0)`` = the measured ``x2(0)``, ``d_hat(0) = 0`` (docs/model.md §12)."""
    zero = np.zeros_like(x2)
    return AccelFreeState(x2.copy(), zero, zero.copy())


def accel_free_update(
    p: AccelFreeParams, st: AccelFreeState, x2: np.ndarray, g_prev: np.ndarray, h: float
) -> tuple[np.ndarray, AccelFreeState]:
    """One control step, forward Euler: predict ``x2_hat`` over the last period with
    the input applied in it, then correct ``d_hat`` with the new innovation.

    Uses only the velocity error ``x2`` (no differentiation of measurements).
    """
    x2_hat = st.x2_hat + h * (g_prev + st.d_hat + p.k1 * sig(st.e, p.alpha) + p.k1b * sig(st.e, p.beta))
    e = x2 - x2_hat
    d_hat = st.d_hat + h * (p.k2 * sig(e, 2.0 * p.alpha - 1.0) + p.k2b * sig(e, 2.0 * p.beta - 1.0))
    return d_hat, AccelFreeState(x2_hat, d_hat, e)


class AccelFreeObserver:
    """The acceleration-free observer as an :class:`~auvform_mj.laws.protocols.Observer`."""

    def __init__(self, gains: AccelFreeParams):
        self.gains = gains
        self.state: AccelFreeState | None = None

    def reset(self, context: LawContext, x2: np.ndarray) -> None:
        self.state = accel_free_init(x2)

    def update(self, x2: np.ndarray, g_prev: np.ndarray, dt: float) -> np.ndarray:
        assert self.state is not None, "reset() first"
        d_hat, self.state = accel_free_update(self.gains, self.state, x2, g_prev, dt)
        return d_hat

    def kernel(self, context: LawContext) -> Kernel:
        """The compiled form (:mod:`auvform_mj.laws.kernel`): :func:`accel_free_kernel`, its gains and state."""
        n = len(context.names)
        return Kernel.of(accel_free_kernel, accel_free_params(self.gains, n), np.zeros((3, n, 3)))


# ------------------------------------------------------------ compiled form (auvform_mj.laws.kernel)
@jit
def _accel_free(P, i, x2h, dh, e, x2, gp, h):
    """One step of the acceleration-free observer (one component of :func:`accel_free_update`).

    Returns ``(d_hat, x2_hat, e)``; ``P[i]``: the row of :func:`accel_free_params`.
    """
    sa, sb = P[i, 8] != 0.0, P[i, 9] != 0.0
    ae, se = abs(e), kn.sgn(e)
    x2h = x2h + h * (gp + dh + P[i, 2] * (kn.xpow(ae, P[i, 0], sa) * se) + P[i, 3] * (kn.xpow(ae, P[i, 1], sb) * se))
    e = x2 - x2h
    ae, se = abs(e), kn.sgn(e)
    dh = dh + h * (P[i, 4] * (kn.xpow(ae, P[i, 6], sa) * se) + P[i, 5] * (kn.xpow(ae, P[i, 7], sb) * se))
    return dh, x2h, e


@observer_kernel
def accel_free_kernel(P, S, first, x2, gp, h, d_hat):
    """Every vehicle and axis of the observer; its state ``S`` ``(3, n, 3)``: ``x2_hat``, ``d_hat``, ``e``
    (:class:`AccelFreeState`)."""
    for i in range(x2.shape[0]):
        for c in range(3):
            if first:  # accel_free_init; d_hat = 0 at the first control step
                S[0, i, c], S[1, i, c], S[2, i, c] = x2[i, c], 0.0, 0.0
                d_hat[i, c] = 0.0
                continue
            dh, S[0, i, c], S[2, i, c] = _accel_free(P, i, S[0, i, c], S[1, i, c], S[2, i, c], x2[i, c], gp[i, c], h)
            S[1, i, c] = dh
            d_hat[i, c] = dh


def accel_free_params(p: AccelFreeParams, n: int) -> np.ndarray:
    """The gains as :func:`accel_free_kernel`'s ``P`` ``(n, 10)``: a scalar exponent takes NumPy's shortcuts
    (alpha = 0.75 gives sqrt, beta = 1.5 a square), a per-vehicle one goes to pow, as in the NumPy update."""
    return columns(
        n,
        p.alpha,
        p.beta,
        p.k1,
        p.k1b,
        p.k2,
        p.k2b,
        2.0 * p.alpha - 1.0,
        2.0 * p.beta - 1.0,
        float(np.ndim(p.alpha) == 0),
        float(np.ndim(p.beta) == 0),
    )


SPEC = LawSpec(
    "accel_free",
    "observer",
    AccelFreeObserver,
    AccelFreeParams,
    summary="homogeneous fixed-time observer from the velocity error only (extension)",
)
