"""Baseline controllers behind the paper controller's interface (SPEC §13, an extension).

Each law maps ``(x1, x2, d_hat, F, eta_d'')``, earth-frame arrays ``(n, 3)``,
to ``(u, s)``: the control in acceleration units (then ``tau_A = M_hat R^T u``
as for the paper's controller) and the law's own sliding or error variable,
recorded as ``s``. All use the same disturbance estimate ``d_hat``. Gains are
held fixed across conditions after the fair tuning protocol
(``auvform tune-baselines``): each is tuned once so that its settling time
(0.01) on paper case 1 matches the paper controller's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvform_mj.core.primitives import sig


@dataclass(frozen=True)
class PDParams:
    """``u = F + eta_d'' - d_hat - kp x1 - kd x2``; ``s = x2 + (kp/kd) x1``."""

    kp: float
    kd: float


@dataclass(frozen=True)
class SMCParams:
    """Linear SMC with boundary layer: ``s = x2 + c x1``,
    ``u = F + eta_d'' - d_hat - c x2 - k sat(s / eps)``."""

    c: float
    k: float
    eps: float


@dataclass(frozen=True)
class NTSMParams:
    """Finite-time nonsingular TSM (Feng, Yu, Man, Automatica 2002):
    ``s = x1 + (1/beta) sig^g(x2)``, ``g = p/q`` in (1, 2),
    ``u = F + eta_d'' - d_hat - (beta/g) sig^(2-g)(x2) - k sat(s / eps)``."""

    beta: float
    p: int
    q: int
    k: float
    eps: float


def pd_control(p: PDParams, x1, x2, d_hat, F, eta_d_ddot):
    """PD with model compensation (SPEC §13)."""
    return F + eta_d_ddot - d_hat - p.kp * x1 - p.kd * x2, x2 + (p.kp / p.kd) * x1


def smc_control(p: SMCParams, x1, x2, d_hat, F, eta_d_ddot):
    """Linear sliding-mode control with a boundary layer (SPEC §13)."""
    s = x2 + p.c * x1
    return F + eta_d_ddot - d_hat - p.c * x2 - p.k * np.clip(s / p.eps, -1.0, 1.0), s


def ntsm_control(p: NTSMParams, x1, x2, d_hat, F, eta_d_ddot):
    """Nonsingular terminal sliding mode (SPEC §13); ``2 - g`` in (0, 1) keeps it finite at ``x2 = 0``."""
    g = p.p / p.q
    s = x1 + sig(x2, g) / p.beta
    return F + eta_d_ddot - d_hat - (p.beta / g) * sig(x2, 2.0 - g) - p.k * np.clip(s / p.eps, -1.0, 1.0), s
