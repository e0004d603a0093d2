"""Stage *observe*: the disturbance estimate ``d_hat`` (docs/model.md §6, §12).

Wraps any :class:`~auvform_mj.laws.protocols.Observer`. The estimate is 0 at
the first control step, where the observer is reset; afterwards it is
updated with the velocity error and the known input ``g = u - F - eta_d''``
held over the last period, which this stage keeps (its only state). With
``observer.input = "achievable"`` the loop passes, for ``u``, the achievable
wrench as an acceleration, ``R(psi) M_hat^-1 tau_achievable`` (docs/actuation.md),
so that what the actuators cannot deliver is not read as disturbance.
"""

from __future__ import annotations

import numpy as np

from auvform_mj.laws.protocols import LawContext, Observer, checked_output


class ObserveStage:
    """``d_hat`` ``(n, 3)``, m/s^2, earth frame, once per control step."""

    def __init__(self, observer: Observer, context: LawContext):
        self.observer, self.context = observer, context
        self.g_prev: np.ndarray | None = None
        self.started = False
        self.checked = False  # its first estimate is checked (shape, finite), once per run

    def estimate(self, x2: np.ndarray, dt: float) -> np.ndarray:
        if not self.started:
            self.observer.reset(self.context, x2)
            self.started = True
            return np.zeros_like(x2)
        assert self.g_prev is not None
        d_hat = self.observer.update(x2, self.g_prev, dt)
        if not self.checked:
            self.checked = True
            return checked_output("observer", self.observer, "update", d_hat, x2.shape, "d_hat", pair=False)[0]
        return d_hat

    def known_input(self, u: np.ndarray, F: np.ndarray, eta_d_ddot: np.ndarray) -> None:
        """Remember ``g = u - F - eta_d''`` for the next update."""
        self.g_prev = u - F - eta_d_ddot
