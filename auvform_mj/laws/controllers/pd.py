"""Baseline ``pd``: PD with model compensation (docs/model.md §13, an extension).

``u = F + eta_d'' - d_hat - kp x1 - kd x2``; its error variable ``s = x2 + (kp/kd) x1``.
Gains from the fair protocol (``auvform tune-baselines``, paper case 1, 10 s):
tuned once so that it settles (0.01) in the paper controller's 1.12 s, then held fixed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvform_mj.laws.gains import gain, positive
from auvform_mj.laws.protocols import ControlOutput, LawContext
from auvform_mj.laws.registry import LawSpec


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


SPEC = LawSpec("pd", "controller", PD, PDParams, summary="PD with model compensation (baseline)")
