"""Baseline ``pd``: PD with model compensation (docs/model.md §13, an extension).

``u = F + eta_d'' - d_hat - kp x1 - kd x2``; its error variable ``s = x2 + (kp/kd) x1``.
Gains from the fair protocol (``auvform tune-baselines``, paper case 1, 10 s):
tuned once so that it settles (0.01) in the paper controller's 1.12 s, then held fixed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvform_mj.core.jit import jit
from auvform_mj.laws.gains import gain, positive
from auvform_mj.laws.kernel import Kernel, columns, controller_kernel
from auvform_mj.laws.protocols import ControlOutput, LawContext, LawSpec


@dataclass(frozen=True)
class PDParams:
    """Gains of the PD baseline."""

    kp: float = gain(27.282334, positive, doc="position gain, 1/s^2")
    kd: float = gain(10.446499, positive, doc="velocity gain, 1/s")


def pd_control(p: PDParams, x1, x2, d_hat, F, eta_d_ddot) -> tuple[np.ndarray, np.ndarray]:
    """``(u, s)`` of the PD baseline; every array ``(n, 3)``, earth frame."""
    return F + eta_d_ddot - d_hat - p.kp * x1 - p.kd * x2, x2 + (p.kp / p.kd) * x1


class PD:
    """PD with model compensation as a :class:`~auvform_mj.laws.protocols.Controller`."""

    def __init__(self, gains: PDParams):
        self.gains = gains

    def reset(self, context: LawContext) -> None:
        pass

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot) -> ControlOutput:
        return ControlOutput(*pd_control(self.gains, x1, x2, d_hat, F, eta_d_ddot))

    def kernel(self, context: LawContext) -> Kernel:
        """The compiled form (:mod:`auvform_mj.laws.kernel`): :func:`pd_kernel` and its gains."""
        return Kernel.of(pd_kernel, pd_params(self.gains, len(context.names)))


# ------------------------------------------------------------ compiled form (auvform_mj.laws.kernel)
@jit
def _pd(P, i, x1, x2, dh, F, edd):
    """One component of :func:`pd_control`; ``P[i] = (kp, kd, kp/kd)``."""
    return F + edd - dh - P[i, 0] * x1 - P[i, 1] * x2, x2 + P[i, 2] * x1


@controller_kernel
def pd_kernel(P, S, t, x, u, s):
    """Every vehicle and axis of the PD law: the law's compiled form, ``P`` from :func:`pd_params`."""
    for i in range(u.shape[0]):
        for c in range(3):
            u[i, c], s[i, c] = _pd(P, i, x.x1[i, c], x.x2[i, c], x.d_hat[i, c], x.F[i, c], x.eta_d_ddot[i, c])


def pd_params(p, n: int) -> np.ndarray:
    """The gains as pd_kernel's ``P`` ``(n, k)`` (kp, kd, kp/kd)."""
    return columns(n, p.kp, p.kd, p.kp / p.kd)


SPEC = LawSpec("pd", "controller", PD, PDParams, summary="PD with model compensation (baseline)")
