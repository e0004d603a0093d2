"""Stage *control*: the law's acceleration command ``u`` and the body-frame thrust it asks for (eq. 37).

Wraps any :class:`~auvform_mj.laws.protocols.Controller`; then
``tau_A = M_hat R(psi)^T u`` with the nominal mass and the sensed heading.
"""

from __future__ import annotations

import numpy as np

from auvform_mj.core.hydrodynamics import earth_to_body_force
from auvform_mj.laws.protocols import Controller, LawContext, split_output


class ControlStage:
    """``u`` ``(n, 3)`` (earth frame, m/s^2), the law's ``s`` and ``tau_A`` ``(n, 3)`` (body frame, N N N m)."""

    def __init__(self, controller: Controller, context: LawContext):
        self.controller = controller
        self.m_hat = context.nominal.mass
        controller.reset(context)

    def command(self, t: float, x1, x2, d_hat, F, eta_d_ddot, psi_sensed) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u, s = split_output(self.controller.compute(t, x1, x2, d_hat, F, eta_d_ddot))
        if s is None:
            s = np.zeros_like(u)
        return u, s, earth_to_body_force(self.m_hat, psi_sensed, u)  # tau_A = M_hat R^T u
