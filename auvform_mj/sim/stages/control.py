"""Stage *control*: the law's acceleration command ``u`` and the body-frame thrust it asks for (eq. 37).

Wraps any :class:`~auvform_mj.laws.protocols.Controller`; then
``tau_A = M_hat R(psi)^T u`` with the nominal mass and the sensed heading. An
underactuated law (:class:`~auvform_mj.laws.protocols.WrenchController`) gives
the body wrench itself, and ``u = R(psi) M_hat^-1 tau_A`` is recorded.
"""

from __future__ import annotations

import numpy as np

from auvform_mj.core.hydrodynamics import earth_to_body_force
from auvform_mj.core.primitives import rotate
from auvform_mj.laws.protocols import Controller, LawContext, LawInput, split_output


class ControlStage:
    """``u`` ``(n, 3)`` (earth frame, m/s^2), the law's ``s`` and ``tau_A`` ``(n, 3)`` (body frame, N N N m)."""

    def __init__(self, controller: Controller, context: LawContext):
        self.controller = controller
        self.m_hat = context.nominal.mass
        actuation = getattr(controller, "actuation", "full")
        if actuation not in ("full", "underactuated"):
            raise ValueError(
                f"controller {controller!r}: actuation = {actuation!r}, expected 'full' or 'underactuated'"
            )
        self.underactuated = actuation == "underactuated"
        controller.reset(context)

    def command(
        self, t: float, x1, x2, d_hat, F, eta_d_ddot, psi_sensed, state: LawInput | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.underactuated:  # the law gives the body wrench (X, 0, N) itself
            assert state is not None, "an underactuated law needs the LawInput"
            tau, s = split_output(self.controller.compute_wrench(t, state))  # type: ignore[attr-defined]
            return rotate(psi_sensed, tau / self.m_hat), (np.zeros_like(tau) if s is None else s), tau
        u, s = split_output(self.controller.compute(t, x1, x2, d_hat, F, eta_d_ddot))
        if s is None:
            s = np.zeros_like(u)
        return u, s, earth_to_body_force(self.m_hat, psi_sensed, u)  # tau_A = M_hat R^T u
