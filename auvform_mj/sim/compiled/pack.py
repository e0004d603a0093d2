"""A built :class:`~auvform_mj.sim.setup.Setup` and its laws as the flat arrays the compiled loop reads.

Every number is taken from the objects the NumPy loop uses (the same
gains, schedules, series and MuJoCo models), and each derived constant is
computed here with the reference's own expression (``m / (2.0 * n)``,
``terminal_coefficients(p2 / q2, phi)``, ...), so both loops start from the
same bits. Gains are per vehicle: a gain that differs between the
formations of a batch is an ``(n, 1)`` array in the reference
(:func:`~auvform_mj.sim.setup.stack_gains`) and a column here.
"""

from __future__ import annotations

import numpy as np

from auvform_mj.core.primitives import terminal_coefficients
from auvform_mj.core.reference import HarmonicBatch
from auvform_mj.sim.compiled import CONTROLLERS, OBSERVERS, steps

OBS_KIND = {"paper": steps.OBS_PAPER, "accel_free": steps.OBS_ACCEL_FREE, "none": steps.OBS_NONE}
CTL_KIND = {
    "nfftsm": steps.CTL_NFFTSM,
    "pd": steps.CTL_PD,
    "smc": steps.CTL_SMC,
    "ntsm": steps.CTL_NTSM,
    "los": steps.CTL_LOS,
}


def _cols(n: int, *values) -> np.ndarray:
    """``(n, len(values))``: each value a scalar or a per-vehicle ``(n, 1)`` array."""
    out = np.empty((n, max(1, len(values))))
    for j, v in enumerate(values):
        out[:, j] = np.broadcast_to(np.asarray(v, dtype=float).reshape(-1), (n,))
    return out


def observer_params(observer, n: int) -> tuple[int, np.ndarray]:
    """Kind and ``(n, 10)`` gains, columns as :func:`~.kernels.paper_observer` /
    :func:`~.kernels.accel_free_observer` read them."""
    kind = OBS_KIND[OBSERVERS[type(observer)]]
    if kind == steps.OBS_PAPER:
        p = observer.gains
        return kind, _cols(
            n,
            p.gamma1,
            p.gamma3 * p.gamma2,
            p.lambda1,
            p.lambda2,
            p.p1 / p.q1,
            p.m1 / (2.0 * p.n1),
            p.a1,
            1.0 - p.a1,
            -p.b1,
            p.c1,
        )
    if kind == steps.OBS_ACCEL_FREE:
        p = observer.gains
        # A scalar exponent takes NumPy's shortcuts (alpha = 0.75 gives sqrt, beta = 1.5 a square); a
        # per-vehicle one goes to pow, as in the reference.
        return kind, _cols(
            n,
            p.alpha,
            p.beta,
            p.k1,
            p.k1b,
            p.k2,
            p.k2b,
            2.0 * p.alpha - 1.0,
            2.0 * p.beta - 1.0,
            float(np.ndim(p.alpha) == 0),
            float(np.ndim(p.beta) == 0),
        )
    return kind, np.zeros((n, 1))


def controller_params(controller, n: int) -> tuple[int, np.ndarray]:
    """Kind and per-vehicle gains, columns as the kernels of :mod:`.kernels` read them."""
    kind = CTL_KIND[CONTROLLERS[type(controller)]]
    p = controller.gains
    if kind == steps.CTL_NFFTSM:
        k4 = p.p2 / p.q2
        s1, s2 = terminal_coefficients(k4, p.phi)
        return kind, _cols(
            n,
            p.lambda3,
            p.lambda4,
            p.lambda5,
            p.lambda6,
            p.phi,
            k4,
            k4 - 1.0,
            s1,
            s2,
            p.m2 / (2.0 * p.n2),
            p.a2,
            1.0 - p.a2,
            -p.b2,
            -(1.0 - p.a2) * p.b2,
            p.c2,
            p.m3 / (2.0 * p.n3),
            p.p3 / p.q3,
            p.a3,
            1.0 - p.a3,
            -p.b3,
            p.c3,
        )
    if kind == steps.CTL_PD:
        return kind, _cols(n, p.kp, p.kd, p.kp / p.kd)
    if kind == steps.CTL_LOS:
        return kind, _cols(
            n,
            p.approach_speed,
            p.lookahead**2,  # the reference's own expression: Python's pow, or NumPy's square per vehicle
            p.max_speed,
            p.surge_rate,
            p.heading_rate,
            p.heading_damping,
            p.crab,
            p.crab_speed,
            p.observer,
        )
    if kind == steps.CTL_SMC:
        return kind, _cols(n, p.c, p.k, p.eps)
    g = p.p / p.q
    return kind, _cols(n, g, p.beta, p.beta / g, 2.0 - g, p.k, p.eps)


def harmonic_arrays(batch: HarmonicBatch):
    """``(mode, (c0, c1, (omega, phase, cos, sin)), target, index)`` of a :class:`HarmonicBatch`."""
    U = len(batch.series)
    if U == 1:
        s = batch.series[0]
        c0, c1 = s.c0[None, :], s.c1[None, :]
        terms = (s.omega, s.phase, s.cos, s.sin)
        target = np.argmax(s.axis, axis=1) if len(s.axis) else np.zeros(0)
    else:
        c0, c1 = batch.c0, batch.c1
        terms = (batch.omega, batch.phase, batch.cos, batch.sin)
        target = batch.target
    f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
    arrays = (f64(c0).reshape(U, 3), f64(c1).reshape(U, 3), tuple(f64(a).reshape(-1) for a in terms))
    return (
        0 if U == 1 else 1,
        arrays,
        np.ascontiguousarray(target, dtype=np.int64).reshape(-1),
        np.asarray(batch.index, dtype=np.int64),
        U,
    )
