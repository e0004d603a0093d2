"""Baseline ``ntsm``: nonsingular terminal sliding mode (Feng, Yu, Man, Automatica 2002; docs/model.md §13).

``s = x1 + (1/beta) sig^g(x2)`` with ``g = p/q`` in (1, 2), and
``u = F + eta_d'' - d_hat - (beta/g) sig^(2-g)(x2) - k sat(s / eps)``;
``2 - g`` in (0, 1) keeps it finite at ``x2 = 0``. Gains from the fair protocol
(``auvform tune-baselines``): one rate ``beta = k``, tuned on paper case 1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvform_mj.core.primitives import sig
from auvform_mj.laws.gains import gain, odd, positive
from auvform_mj.laws.protocols import ControlOutput, LawContext
from auvform_mj.laws.registry import LawSpec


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


SPEC = LawSpec("ntsm", "controller", NTSM, NTSMParams, summary="nonsingular terminal sliding mode (baseline)")
