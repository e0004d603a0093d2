"""The paper's controller, ``nfftsm``: nonsingular fast fixed-time terminal sliding mode, eqs. (32)-(37).

All functions act element by element on earth-frame arrays of shape
``(n, 3)``; the control ``u`` is in acceleration units (m/s^2, m/s^2, rad/s^2)
and becomes the body-frame thrust ``tau_A = M_hat R^T u``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from auvform_mj.core import kernels as kn
from auvform_mj.core.jit import jit
from auvform_mj.core.primitives import fast_gain, sig, switch_exponent, terminal_coefficients, terminal_smooth
from auvform_mj.laws.gains import even, fast_gain_rules, gain, odd, positive, unit_open
from auvform_mj.laws.kernel import Kernel, columns, controller_kernel
from auvform_mj.laws.protocols import ControlOutput, LawContext, LawSpec


@dataclass(frozen=True)
class ControllerParams:
    """Gains of eqs. (32)-(37).

    ``N2, k3`` use ``a2, b2, c2, m2, n2`` and ``k4 = p2/q2`` (surface);
    ``N3, k5`` use ``a3, b3, c3, m3, n3`` and ``k6 = p3/q3`` (reaching law).
    """

    lambda3: float = gain(0.01, positive)
    lambda4: float = gain(2.0, positive)
    lambda5: float = gain(0.01, positive)
    lambda6: float = gain(2.0, positive)
    phi: float = gain(0.001, positive, doc="smoothing width of Sc (eq. 33)")
    a2: float = gain(0.8, unit_open, doc="N2: a in (0, 1)")
    b2: float = gain(10.0, positive, doc="N2: b > 0")
    c2: int = gain(2, even, doc="N2: even integer c")
    m2: int = gain(35, odd, doc="k3: odd m > n")
    n2: int = gain(33, odd, doc="k3: odd n")
    p2: int = gain(9, odd, doc="k4: odd p < q")
    q2: int = gain(15, odd, doc="k4: odd q")
    a3: float = gain(0.8, unit_open, doc="N3: a in (0, 1)")
    b3: float = gain(10.0, positive, doc="N3: b > 0")
    c3: int = gain(2, even, doc="N3: even integer c")
    m3: int = gain(35, odd, doc="k5: odd m > n")
    n3: int = gain(33, odd, doc="k5: odd n")
    p3: int = gain(9, odd, doc="k6: odd p < q")
    q3: int = gain(15, odd, doc="k6: odd q")

    def check(self) -> list[tuple[str, str]]:
        out = fast_gain_rules(self, 2) + fast_gain_rules(self, 3)
        try:  # phi^(k4 - 2) with k4 < 1 overflows for a tiny phi: the run would fail at its first step
            finite = all(map(math.isfinite, terminal_coefficients(self.p2 / self.q2, self.phi)))
        except (OverflowError, ZeroDivisionError):
            finite = False
        if not finite:
            out.append(("phi", "too small: sigma1, sigma2 of eq. (33) (phi^(k4-1), phi^(k4-2)) overflow"))
        return out


def sliding_surface(p: ControllerParams, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """``S = x2 + (lambda3 sig^k3(x1) + lambda4 Sc(x1)) / N2(x1)`` (eq. 32)."""
    k3 = switch_exponent(x1, p.m2, p.n2)
    sc, _ = terminal_smooth(x1, p.p2 / p.q2, p.phi)
    return x2 + (p.lambda3 * sig(x1, k3) + p.lambda4 * sc) / fast_gain(x1, p.a2, p.b2, p.c2)


def nfftsm_control(
    p: ControllerParams, x1: np.ndarray, x2: np.ndarray, d_hat: np.ndarray, F: np.ndarray, eta_d_ddot: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Control law ``u = u1 + u2`` (eqs. 36-37).

    ``u1`` cancels the known dynamics and the exact time derivative of the
    surface's second term, so that ``S' = d - d_hat + u2`` (eq. 40):

        u1 = -(d_hat - F - eta_d'' + [N2 (l3 P1 + l4 P2) x2 - N2' (l3 sig^k3 + l4 Sc)] / N2^2)
        u2 = -(l5 sig^k5(S) + l6 sig^k6(S)) / N3(S)

    Args:
        x1, x2: position and velocity errors (eq. 19), heading wrapped, ``(n, 3)``.
        d_hat: observer estimate (eq. 29), ``(n, 3)``.
        F: ``M_eta^-1 (C_eta + D_eta) eta'`` of the nominal model, ``(n, 3)``.
        eta_d_ddot: desired acceleration, ``(n, 3)``.

    Returns:
        ``(u, S)``, each ``(n, 3)``.
    """
    ax1, sg1 = np.abs(x1), np.sign(x1)
    # Shared pieces of N2 (Lemma 1), its slope, k3 and sig^k3.
    big = ax1 >= 1.0
    cp = np.where(big, p.c2, 1.0)
    ex = np.exp(-p.b2 * ax1**cp)
    n2 = p.a2 + (1.0 - p.a2) * ex
    n2_dot = -(1.0 - p.a2) * p.b2 * cp * ax1 ** (cp - 1.0) * sg1 * ex * x2
    k3 = switch_exponent(x1, p.m2, p.n2)
    pw = ax1 ** (k3 - 1.0)
    sc, p2 = terminal_smooth(x1, p.p2 / p.q2, p.phi)
    g = p.lambda3 * pw * ax1 * sg1 + p.lambda4 * sc
    s = x2 + g / n2  # (32)
    u1 = -(d_hat - F - eta_d_ddot + (n2 * (p.lambda3 * k3 * pw + p.lambda4 * p2) * x2 - n2_dot * g) / (n2 * n2))
    k5 = switch_exponent(s, p.m3, p.n3)
    u2 = -(p.lambda5 * sig(s, k5) + p.lambda6 * sig(s, p.p3 / p.q3)) / fast_gain(s, p.a3, p.b3, p.c3)
    return u1 + u2, s


class NFFTSM:
    """The paper's law as a :class:`~auvform_mj.laws.protocols.Controller` (stateless)."""

    def __init__(self, gains: ControllerParams):
        self.gains = gains

    def reset(self, context: LawContext) -> None:
        pass

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot) -> ControlOutput:
        return ControlOutput(*nfftsm_control(self.gains, x1, x2, d_hat, F, eta_d_ddot))

    def kernel(self, context: LawContext) -> Kernel:
        """The compiled form (:mod:`auvform_mj.laws.kernel`): :func:`nfftsm_kernel` and its gains."""
        return Kernel.of(nfftsm_kernel, nfftsm_params(self.gains, len(context.names)))


# ------------------------------------------------------------ compiled form (auvform_mj.laws.kernel)
@jit
def _nfftsm(P, i, x1, x2, dh, F, edd):
    """``(u, S)`` of eqs. (32)-(37) (one component of :func:`nfftsm_control`).

    ``P[i]``: the row of :func:`nfftsm_params`.
    """
    l3, l4, l5, l6 = P[i, 0], P[i, 1], P[i, 2], P[i, 3]
    ax1, sg1 = abs(x1), kn.sgn(x1)
    cp = P[i, 14] if ax1 >= 1.0 else 1.0
    ex = math.exp(P[i, 12] * kn.apow(ax1, cp))
    n2 = P[i, 10] + P[i, 11] * ex
    n2_dot = P[i, 13] * cp * kn.apow(ax1, cp - 1.0) * sg1 * ex * x2
    k3 = kn.switch_exponent(x1, P[i, 9])
    pw = kn.apow(ax1, k3 - 1.0)
    sc, p2 = kn.terminal_smooth(x1, P[i, 5], P[i, 6], P[i, 4], P[i, 7], P[i, 8])
    g = l3 * pw * ax1 * sg1 + l4 * sc
    s = x2 + g / n2
    u1 = -(dh - F - edd + (n2 * (l3 * k3 * pw + l4 * p2) * x2 - n2_dot * g) / (n2 * n2))
    k5 = kn.switch_exponent(s, P[i, 15])
    u2 = -(l5 * kn.sig(s, k5) + l6 * kn.sig(s, P[i, 16])) / kn.fast_gain(s, P[i, 17], P[i, 18], P[i, 19], P[i, 20])
    return u1 + u2, s


@controller_kernel
def nfftsm_kernel(P, S, t, x, u, s):
    """Every vehicle and axis of the paper's law (eqs. 32-37), ``P`` from :func:`nfftsm_params`."""
    for i in range(u.shape[0]):
        for c in range(3):
            u[i, c], s[i, c] = _nfftsm(P, i, x.x1[i, c], x.x2[i, c], x.d_hat[i, c], x.F[i, c], x.eta_d_ddot[i, c])


def nfftsm_params(p, n: int) -> np.ndarray:
    """The gains as :func:`nfftsm_kernel`'s ``P`` ``(n, 21)``; each derived constant by the NumPy law's own
    expression, so that both start from the same bits."""
    k4 = p.p2 / p.q2
    s1, s2 = terminal_coefficients(k4, p.phi)
    return columns(
        n,
        p.lambda3,
        p.lambda4,
        p.lambda5,
        p.lambda6,
        p.phi,
        k4,
        k4 - 1.0,
        s1,
        s2,
        p.m2 / (2.0 * p.n2),
        p.a2,
        1.0 - p.a2,
        -p.b2,
        -(1.0 - p.a2) * p.b2,
        p.c2,
        p.m3 / (2.0 * p.n3),
        p.p3 / p.q3,
        p.a3,
        1.0 - p.a3,
        -p.b3,
        p.c3,
    )


SPEC = LawSpec(
    "nfftsm",
    "controller",
    NFFTSM,
    ControllerParams,
    inline=True,
    summary="the paper's nonsingular fast fixed-time terminal sliding mode (eqs. 32-37)",
)
