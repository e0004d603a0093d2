"""The paper's observer, ``paper``: fixed-time disturbance observer, eqs. (20)-(29), discrete form of docs/model.md §6.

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
from typing import NamedTuple, Optional  # noqa: F401

import numpy as np

from auvform_mj.core import kernels as kn
from auvform_mj.core.jit import jit
from auvform_mj.core.primitives import fast_gain, sig, switch_exponent
from auvform_mj.laws.gains import even, fast_gain_rules, gain, odd, positive, unit_open
from auvform_mj.laws.kernel import Kernel, columns, observer_kernel
from auvform_mj.laws.protocols import LawContext, LawSpec


@dataclass(frozen=True)
class ObserverParams:
    """Gains of eqs. (20)-(23); ``N1, k1`` use ``a1, b1, c1, m1, n1``; ``k2 = p1/q1``."""

    gamma1: float = gain(2.0, positive)
    gamma2: float = gain(6.0, positive)
    gamma3: float = gain(6.0, positive)
    lambda1: float = gain(0.01, positive)
    lambda2: float = gain(2.0, positive)
    a1: float = gain(0.8, unit_open, doc="N1: a in (0, 1)")
    b1: float = gain(10.0, positive, doc="N1: b > 0")
    c1: int = gain(2, even, doc="N1: even integer c")
    m1: int = gain(35, odd, doc="k1: odd m > n")
    n1: int = gain(33, odd, doc="k1: odd n")
    p1: int = gain(9, odd, doc="k2: odd p < q")
    q1: int = gain(15, odd, doc="k2: odd q")

    def check(self) -> list[tuple[str, str]]:
        return fast_gain_rules(self, 1)


class ObserverState(NamedTuple):
    """Observer memory between control steps, each array ``(n, 3)``.

    Attributes:
        z: auxiliary integrator of eq. (20).
        xh: estimate ``xh_f`` of eq. (23).
        x2_prev: velocity error at the previous control step.
    """

    z: np.ndarray
    xh: np.ndarray
    x2_prev: np.ndarray


def observer_init(x2: np.ndarray) -> ObserverState:
    """State at the first control step: ``z(0) = 0``, ``xh_f(0) = 0``."""
    zero = np.zeros_like(x2)
    return ObserverState(zero, zero.copy(), x2.copy())


def observer_update(
    p: ObserverParams, st: ObserverState, x2: np.ndarray, g_prev: np.ndarray, h: float
) -> tuple[np.ndarray, ObserverState]:
    """One control step of the discrete observer (docs/model.md §6).

    Args:
        p: gains.
        st: memory from the previous step (:func:`observer_init` at step 0,
            where ``d_hat = 0``).
        x2: velocity error now, earth frame, shape ``(n, 3)``.
        g_prev: known input ``u - F - eta_d''`` held over the last period, ``(n, 3)``.
        h: control period, s.

    Returns:
        ``(d_hat_k, state)``.
    """
    a_k = (x2 - st.x2_prev) / h  # measured x2'
    x_f = st.z - p.gamma1 * st.x2_prev
    zdot = p.gamma1 * (g_prev - x_f)
    xfdot = zdot - p.gamma1 * a_k  # = y1'/gamma2
    xt = x_f - st.xh
    d_hat = -xfdot / p.gamma1 - st.xh  # (29)
    k1 = switch_exponent(xt, p.m1, p.n1)
    corr = (p.lambda1 * sig(xt, k1) + p.lambda2 * sig(xt, p.p1 / p.q1)) / fast_gain(xt, p.a1, p.b1, p.c1)
    g32 = p.gamma3 * p.gamma2
    xh = st.xh + h * (-g32 * st.xh + xfdot + g32 * x_f + corr)  # (23)
    z = st.z + h * zdot
    return d_hat, ObserverState(z, xh, x2.copy())


class PaperObserver:
    """The paper's observer as an :class:`~auvform_mj.laws.protocols.Observer`."""

    def __init__(self, gains: ObserverParams):
        self.gains = gains
        self.state: ObserverState | None = None

    def reset(self, context: LawContext, x2: np.ndarray) -> None:
        self.state = observer_init(x2)

    def update(self, x2: np.ndarray, g_prev: np.ndarray, dt: float) -> np.ndarray:
        assert self.state is not None, "reset() first"
        d_hat, self.state = observer_update(self.gains, self.state, x2, g_prev, dt)
        return d_hat

    def kernel(self, context: LawContext) -> Kernel:
        """The compiled form (:mod:`auvform_mj.laws.kernel`): :func:`paper_kernel`, its gains and state."""
        n = len(context.names)
        return Kernel.of(paper_kernel, paper_params(self.gains, n), np.zeros((3, n, 3)))


# ------------------------------------------------------------ compiled form (auvform_mj.laws.kernel)
@jit
def _paper(P, i, z, xh, x2p, x2, gp, h):
    """One step of eqs. (20)-(29) (one component of :func:`observer_update`).

    Returns ``(d_hat, z, xh)``; ``P[i]``: the row of :func:`paper_params`.
    """
    g1, g32 = P[i, 0], P[i, 1]
    a_k = (x2 - x2p) / h
    x_f = z - g1 * x2p
    zdot = g1 * (gp - x_f)
    xfdot = zdot - g1 * a_k
    xt = x_f - xh
    d_hat = -xfdot / g1 - xh
    k1 = kn.switch_exponent(xt, P[i, 5])
    corr = (P[i, 2] * kn.sig(xt, k1) + P[i, 3] * kn.sig(xt, P[i, 4])) / kn.fast_gain(
        xt, P[i, 6], P[i, 7], P[i, 8], P[i, 9]
    )
    xh_new = xh + h * (-g32 * xh + xfdot + g32 * x_f + corr)
    return d_hat, z + h * zdot, xh_new


@observer_kernel
def paper_kernel(P, S, first, x2, gp, h, d_hat):
    """Every vehicle and axis of the observer; its state ``S`` ``(3, n, 3)``: ``z``, ``xh``, ``x2_prev``
    (:class:`ObserverState`)."""
    for i in range(x2.shape[0]):
        for c in range(3):
            if first:  # observer_init; d_hat = 0 at the first control step
                S[0, i, c], S[1, i, c], S[2, i, c] = 0.0, 0.0, x2[i, c]
                d_hat[i, c] = 0.0
                continue
            d_hat[i, c], S[0, i, c], S[1, i, c] = _paper(
                P, i, S[0, i, c], S[1, i, c], S[2, i, c], x2[i, c], gp[i, c], h
            )
            S[2, i, c] = x2[i, c]


def paper_params(p: ObserverParams, n: int) -> np.ndarray:
    """The gains as :func:`paper_kernel`'s ``P`` ``(n, 10)``, derived ones by the NumPy update's expressions."""
    return columns(
        n,
        p.gamma1,
        p.gamma3 * p.gamma2,
        p.lambda1,
        p.lambda2,
        p.p1 / p.q1,
        p.m1 / (2.0 * p.n1),
        p.a1,
        1.0 - p.a1,
        -p.b1,
        p.c1,
    )


SPEC = LawSpec(
    "paper",
    "observer",
    PaperObserver,
    ObserverParams,
    inline=True,
    summary="the paper's fixed-time disturbance observer (eqs. 20-29)",
)
