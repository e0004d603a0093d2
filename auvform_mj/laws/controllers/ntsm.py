"""Baseline ``ntsm``: nonsingular terminal sliding mode (Feng, Yu, Man, Automatica 2002; docs/model.md §13).

``s = x1 + (1/beta) sig^g(x2)`` with ``g = p/q`` in (1, 2), and
``u = F + eta_d'' - d_hat - (beta/g) sig^(2-g)(x2) - k sat(s / eps)``;
``2 - g`` in (0, 1) keeps it finite at ``x2 = 0``. Gains from the fair protocol
(``auvform tune-baselines``): one rate ``beta = k``, tuned on paper case 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvform_mj.core import kernels as kn
from auvform_mj.core.jit import jit
from auvform_mj.core.primitives import sig
from auvform_mj.laws.gains import gain, odd, positive
from auvform_mj.laws.kernel import Kernel, columns, controller_kernel
from auvform_mj.laws.protocols import ControlOutput, LawContext, LawSpec


@dataclass(frozen=True)
class NTSMParams:
    """Gains of the NTSM baseline."""

    beta: float = gain(2.741568, positive)
    p: int = gain(5, odd)
    q: int = gain(3, odd)
    k: float = gain(2.741568, positive, doc="reaching gain, m/s^2")
    eps: float = gain(0.05, positive, doc="boundary layer")

    def check(self) -> list[tuple[str, str]]:
        return [] if 1.0 < self.p / self.q < 2.0 else [("p", f"p/q must lie in (1, 2) (q = {self.q})")]


def ntsm_control(p: NTSMParams, x1, x2, d_hat, F, eta_d_ddot) -> tuple[np.ndarray, np.ndarray]:
    """``(u, s)`` of the NTSM baseline; every array ``(n, 3)``, earth frame."""
    g = p.p / p.q
    s = x1 + sig(x2, g) / p.beta
    return F + eta_d_ddot - d_hat - (p.beta / g) * sig(x2, 2.0 - g) - p.k * np.clip(s / p.eps, -1.0, 1.0), s


class NTSM:
    """NTSM as a :class:`~auvform_mj.laws.protocols.Controller`."""

    def __init__(self, gains: NTSMParams):
        self.gains = gains

    def reset(self, context: LawContext) -> None:
        pass

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot) -> ControlOutput:
        return ControlOutput(*ntsm_control(self.gains, x1, x2, d_hat, F, eta_d_ddot))

    def kernel(self, context: LawContext) -> Kernel:
        """The compiled form (:mod:`auvform_mj.laws.kernel`): :func:`ntsm_kernel` and its gains."""
        return Kernel.of(ntsm_kernel, ntsm_params(self.gains, len(context.names)))


# ------------------------------------------------------------ compiled form (auvform_mj.laws.kernel)
@jit
def _ntsm(P, i, x1, x2, dh, F, edd):
    """One component of :func:`ntsm_control`; ``P[i] = (g, beta, beta/g, 2-g, k, eps)``."""
    s = x1 + kn.sig(x2, P[i, 0]) / P[i, 1]
    return F + edd - dh - P[i, 2] * kn.sig(x2, P[i, 3]) - P[i, 4] * kn.clip1(s / P[i, 5]), s


@controller_kernel
def ntsm_kernel(P, S, t, x, u, s):
    """Every vehicle and axis of the NTSM law: the law's compiled form, ``P`` from :func:`ntsm_params`."""
    for i in range(u.shape[0]):
        for c in range(3):
            u[i, c], s[i, c] = _ntsm(P, i, x.x1[i, c], x.x2[i, c], x.d_hat[i, c], x.F[i, c], x.eta_d_ddot[i, c])


def ntsm_params(p, n: int) -> np.ndarray:
    """The gains as ntsm_kernel's ``P`` ``(n, k)`` (g, beta, beta/g, 2-g, k, eps), g = p/q."""
    g = p.p / p.q
    return columns(n, g, p.beta, p.beta / g, 2.0 - g, p.k, p.eps)


SPEC = LawSpec("ntsm", "controller", NTSM, NTSMParams, summary="nonsingular terminal sliding mode (baseline)")
