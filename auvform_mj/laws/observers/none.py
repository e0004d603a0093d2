"""Observer ``none``: ``d_hat = 0``, the paper's controller without its observer."""

from __future__ import annotations

import numpy as np

from auvform_mj.laws.protocols import LawContext
from auvform_mj.laws.registry import LawSpec


class NoObserver:
    """Estimates nothing: ``d_hat = 0`` at every step."""

    def reset(self, context: LawContext, x2: np.ndarray) -> None:
        pass

    def update(self, x2: np.ndarray, g_prev: np.ndarray, dt: float) -> np.ndarray:
        return np.zeros_like(x2)


SPEC = LawSpec("none", "observer", lambda gains: NoObserver(), None, summary="no observer (d_hat = 0)")
