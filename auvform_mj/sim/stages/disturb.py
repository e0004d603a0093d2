"""Stage *disturb*: the ocean disturbance ``w(t)`` as a body-frame wrench (docs/model.md §4).

``w`` is given in acceleration units, earth frame; it acts on the true vehicle
as ``tau_d = M_hat R(psi)^T w`` (the paper's scaling, with the nominal mass).
"""

from __future__ import annotations

import numpy as np

from auvform_mj.core.hydrodynamics import earth_to_body_force
from auvform_mj.core.reference import HarmonicBatch


class Disturbance:
    """``tau_d`` ``(n, 3)``, body frame, N N N m."""

    def __init__(self, series: HarmonicBatch, form: np.ndarray, m_hat: np.ndarray):
        self.series, self.form, self.m_hat = series, form, m_hat
        self.active = not series.is_zero
        self.zero = np.zeros((len(form), 3))

    def wrench(self, t: float, psi: np.ndarray) -> np.ndarray:
        if not self.active:
            return self.zero
        w = self.series.evaluate(t, 0)[0][self.form]
        return earth_to_body_force(self.m_hat, psi, w)
