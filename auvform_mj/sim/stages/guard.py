"""Divergence guard: stop a formation before MuJoCo silently zeroes a huge control.

MuJoCo zeroes a control, or resets its whole state, when a value is non-finite
or beyond ``mjMAXVAL`` (1e10). So the loop checks the delivered wrench and the
applied forces before each step, per formation: a formation that fails is
ended with a one-line message naming the time and the vehicle, and frozen (at
rest at the origin, no forces) while the others of a batch go on. State: which
vehicles are alive and each formation's end.
"""

from __future__ import annotations

import numpy as np

HUGE = 1e10  # mjMAXVAL


def diverged_record(t: float, vehicle: str, what: str) -> dict:
    """The ``diverged`` entry of a recording and ``metrics.json``."""
    message = f"diverged at t = {t:.3f} s: {what} (vehicle {vehicle}); run stopped"
    return {"t": t, "vehicle": vehicle, "message": message}


class DivergenceGuard:
    """Per-formation divergence bookkeeping for ``n`` vehicles in formations ``form``."""

    def __init__(self, names: list[str], form: np.ndarray, n_formations: int):
        self.names, self.form = names, form
        self.alive = np.ones(len(names), dtype=bool)
        self.ended: list[dict | None] = [None] * n_formations

    def check(self, t: float, tau: np.ndarray, force: np.ndarray) -> bool:
        """End every formation whose wrench or force is non-finite or huge; ``True`` if any just ended."""
        tau_ok = (np.abs(tau) <= HUGE).all(axis=1)
        bad = (~tau_ok | ~(np.abs(force) <= HUGE).all(axis=1)) & self.alive
        if not bad.any():
            return False
        for f in np.unique(self.form[bad]):
            rows = np.nonzero(self.form == f)[0]
            mag = np.nan_to_num(np.abs(tau[rows]) + np.abs(force[rows]), nan=np.inf).max(axis=1)
            who = self.names[rows[int(np.argmax(mag))]]
            what = "thrust command is non-finite or huge" if not tau_ok[rows].all() else "state became non-finite"
            self.ended[f] = diverged_record(t, who, what)
            self.alive[rows] = False
        return True

    def end_all(self, t: float, what: str, who: list[str] | None = None) -> None:
        """End every formation still running (MuJoCo itself rejected the state)."""
        for f, e in enumerate(self.ended):
            if e is None:
                self.ended[f] = diverged_record(t, who[f] if who else "?", what)

    @property
    def all_ended(self) -> bool:
        return not self.alive.any()

    @property
    def any_ended(self) -> bool:
        return not self.alive.all()

    def mask(self, x: np.ndarray) -> np.ndarray:
        """``x`` with the ended formations' rows zeroed."""
        return np.where(self.alive[:, None], x, 0.0)
