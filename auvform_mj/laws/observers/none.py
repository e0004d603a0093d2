"""Observer ``none``: ``d_hat = 0``, the paper's controller without its observer."""

from __future__ import annotations

import numpy as np

from auvform_mj.laws.kernel import Kernel, observer_kernel
from auvform_mj.laws.protocols import LawContext, LawSpec


class NoObserver:
    """Estimates nothing: ``d_hat = 0`` at every step."""

    def reset(self, context: LawContext, x2: np.ndarray) -> None:
        pass

    def update(self, x2: np.ndarray, g_prev: np.ndarray, dt: float) -> np.ndarray:
        return np.zeros_like(x2)

    def kernel(self, context: LawContext) -> Kernel:
        """The compiled form (:mod:`auvform_mj.laws.kernel`): :func:`none_kernel`, no gains, no state."""
        return Kernel.of(none_kernel, np.zeros((len(context.names), 1)))


@observer_kernel
def none_kernel(P, S, first, x2, gp, h, d_hat):
    """``d_hat = 0`` for every vehicle and axis."""
    for i in range(x2.shape[0]):
        for c in range(3):
            d_hat[i, c] = 0.0


SPEC = LawSpec("none", "observer", lambda gains: NoObserver(), None, summary="no observer (d_hat = 0)")
