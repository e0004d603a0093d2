"""Baseline ``smc``: linear sliding-mode control with a boundary layer (docs/model.md §13).

``s = x2 + c x1``, ``u = F + eta_d'' - d_hat - c x2 - k sat(s / eps)``.
Gains from the fair protocol (``auvform tune-baselines``): one rate ``c = k``,
tuned so that it settles (0.01) on paper case 1 in the paper controller's 1.12 s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvform_mj.core import kernels as kn
from auvform_mj.core.jit import jit
from auvform_mj.laws.gains import gain, positive
from auvform_mj.laws.kernel import Kernel, columns, controller_kernel
from auvform_mj.laws.protocols import ControlOutput, LawContext, LawSpec


@dataclass(frozen=True)
class SMCParams:
    """Gains of the linear SMC baseline."""

    c: float = gain(4.784369, positive, doc="surface slope, 1/s")
    k: float = gain(4.784369, positive, doc="reaching gain, m/s^2")
    eps: float = gain(0.1, positive, doc="boundary layer")


def smc_control(p: SMCParams, x1, x2, d_hat, F, eta_d_ddot) -> tuple[np.ndarray, np.ndarray]:
    """``(u, s)`` of the linear SMC; every array ``(n, 3)``, earth frame."""
    s = x2 + p.c * x1
    return F + eta_d_ddot - d_hat - p.c * x2 - p.k * np.clip(s / p.eps, -1.0, 1.0), s


class SMC:
    """Linear SMC as a :class:`~auvform_mj.laws.protocols.Controller`."""

    def __init__(self, gains: SMCParams):
        self.gains = gains

    def reset(self, context: LawContext) -> None:
        pass

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot) -> ControlOutput:
        return ControlOutput(*smc_control(self.gains, x1, x2, d_hat, F, eta_d_ddot))

    def kernel(self, context: LawContext) -> Kernel:
        """The compiled form (:mod:`auvform_mj.laws.kernel`): :func:`smc_kernel` and its gains."""
        return Kernel.of(smc_kernel, smc_params(self.gains, len(context.names)))


# ------------------------------------------------------------ compiled form (auvform_mj.laws.kernel)
@jit
def _smc(P, i, x1, x2, dh, F, edd):
    """One component of :func:`smc_control`; ``P[i] = (c, k, eps)``."""
    s = x2 + P[i, 0] * x1
    return F + edd - dh - P[i, 0] * x2 - P[i, 1] * kn.clip1(s / P[i, 2]), s


@controller_kernel
def smc_kernel(P, S, t, x, u, s):
    """Every vehicle and axis of the linear SMC: the law's compiled form, ``P`` from :func:`smc_params`."""
    for i in range(u.shape[0]):
        for c in range(3):
            u[i, c], s[i, c] = _smc(P, i, x.x1[i, c], x.x2[i, c], x.d_hat[i, c], x.F[i, c], x.eta_d_ddot[i, c])


def smc_params(p, n: int) -> np.ndarray:
    """The gains as smc_kernel's ``P`` ``(n, k)`` (c, k, eps)."""
    return columns(n, p.c, p.k, p.eps)


SPEC = LawSpec("smc", "controller", SMC, SMCParams, summary="linear sliding mode with a boundary layer (baseline)")
