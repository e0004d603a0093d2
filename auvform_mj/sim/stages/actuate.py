"""Stage *actuate*: what the actuators deliver, ``tau = E(t) tau_A + tau_bar(t)`` (eq. 12), within limits.

``E`` and ``tau_bar`` follow the fault timeline (:mod:`auvform_mj.core.faults`);
the result is clipped to the vehicle's ``ctrlrange`` (``thrust_limit``). State:
the active fault entry.
"""

from __future__ import annotations

import numpy as np

from auvform_mj.core.faults import FaultSchedule


class Actuators:
    """Delivered body-frame wrench ``(n, 3)``, N N N m."""

    def __init__(self, faults: FaultSchedule, lo: np.ndarray, hi: np.ndarray):
        self.faults, self.lo, self.hi = faults, lo, hi
        self.entry = 0
        self.next_step = faults.steps[0] if len(faults.steps) else None
        self.eff, self.bias = faults.effectiveness[0], faults.bias[0]

    def at_step(self, k: int) -> None:
        """Move to the fault entry active at physics step ``k``."""
        if self.next_step is not None and k >= self.next_step:
            self.entry = self.faults.index(k)
            self.eff, self.bias = self.faults.effectiveness[self.entry], self.faults.bias[self.entry]
            self.next_step = self.faults.steps[self.entry] if self.entry < len(self.faults.steps) else None

    def deliver(self, tau_cmd: np.ndarray) -> np.ndarray:
        return np.clip(self.eff * tau_cmd + self.bias, self.lo, self.hi)  # eq. (12), then ctrlrange
