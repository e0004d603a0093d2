"""Controller ``los``: line-of-sight guidance with surge and heading control, for underactuated vehicles.

A vehicle with a propeller and a rudder cannot push sideways, so it cannot
follow the fully actuated laws' acceleration ``u``. This law steers it instead
(docs/actuation.md):

1. **Guidance**, line-of-sight target tracking in Fossen's constant-bearing form
   (Fossen, *Handbook of Marine Craft Hydrodynamics and Motion Control*, Wiley
   2011, Ch. 10, target tracking): toward the moving desired point ``p_d`` with
   velocity ``v_t = p_d'``, the desired ground velocity is

       v_d = v_t - kappa p_e / sqrt(|p_e|^2 + Delta^2),   p_e = p - p_d,

   capped at ``max_speed``; ``kappa`` is the most speed of approach and
   ``Delta`` the distance at which half of it is used.
2. **Course to heading**: the course ``chi_d = atan2(v_d)``; with ``crab`` the
   heading is ``psi_d = chi_d - beta``, ``beta = atan2(v, u)`` the measured crab
   angle (over ground), so that a current across the path is flown out.
3. **Surge and heading**: with the nominal model's body-frame drift
   ``tau_F = M_hat (R^T F + S(r) nu)`` (eq. 13) and the observer's estimate,

       X = m11 k_u (u_d - u) + tau_F,X - c m11 (R^T d_hat)_x,  u_d = max(0, v_d . (cos psi, sin psi))
       N = m33 (-omega^2 wrap(psi - psi_d) - 2 zeta omega r) + tau_F,N - c m33 d_hat_psi

   (``c`` = ``observer``), and ``Y = 0``: the allocation gives sway no weight.

It has no integrator, so nothing in it winds up when the propeller or the
rudder saturates. It ignores the desired heading ``eta_d[:, 2]``: an
underactuated vehicle in a current cannot hold an arbitrary heading, so its
``x1`` heading error is not a tracking error for this law (``s`` records its own).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass

import numpy as np

from auvform_mj.core import kernels as kn
from auvform_mj.core.jit import jit
from auvform_mj.core.primitives import rotate_t, wrap_angle
from auvform_mj.laws.gains import gain, nonnegative, positive
from auvform_mj.laws.kernel import Kernel, columns, controller_kernel
from auvform_mj.laws.protocols import ControlOutput, LawContext, LawInput, LawSpec


@dataclass(frozen=True)
class LOSParams:
    """Gains of the line-of-sight law."""

    approach_speed: float = gain(0.6, positive, doc="kappa: most speed of approach to the desired point, m/s")
    lookahead: float = gain(2.0, positive, doc="Delta: distance at which half the approach speed is used, m")
    max_speed: float = gain(2.2, positive, doc="cap on the desired speed over ground, m/s")
    surge_rate: float = gain(1.0, positive, doc="k_u: surge speed loop rate, 1/s")
    heading_rate: float = gain(1.0, positive, doc="omega: heading loop natural frequency, rad/s")
    heading_damping: float = gain(1.0, positive, doc="zeta: heading loop damping ratio")
    crab: bool = gain(True, doc="steer the course: heading = course - measured crab angle")
    crab_speed: float = gain(0.2, nonnegative, doc="below this speed over ground the crab angle is taken as 0, m/s")
    observer: float = gain(1.0, nonnegative, doc="share of the observer's surge and yaw estimate fed forward")

    def check(self) -> list[tuple[str, str]]:
        # The law squares Delta (Python's float pow in the compiled loop's packing, which raises on overflow).
        if not self.lookahead <= math.sqrt(sys.float_info.max):
            return [("lookahead", "too large: the law squares it, beyond float range")]
        return []


def los_control(p: LOSParams, m_hat: np.ndarray, st: LawInput) -> tuple[np.ndarray, np.ndarray]:
    """``(tau, s)``: the wanted body wrench ``(X, 0, N)`` and ``s = (u_d - u, |p_e|, psi - psi_d)``, each ``(n, 3)``.

    Args:
        m_hat: nominal mass ``(m11, m22, m33)`` ``(n, 3)``.
        st: the sensed state and reference (:class:`LawInput`).
    """
    # A batch's gains that differ between formations come as per-vehicle (n, 1) columns (sim/setup.py
    # stack_gains, shaped for the (n, 3) laws); this law works on (n,) vectors, so they are flattened.
    delta, vmax, ku, w, zeta, crab, crab_speed, c_obs = (
        g[:, 0] if isinstance(g, np.ndarray) else g
        for g in (
            p.lookahead,
            p.max_speed,
            p.surge_rate,
            p.heading_rate,
            p.heading_damping,
            p.crab,
            p.crab_speed,
            p.observer,
        )
    )
    psi, nu = st.eta[:, 2], st.nu
    u, v, r = nu[:, 0], nu[:, 1], nu[:, 2]
    p_e = st.eta[:, :2] - st.eta_d[:, :2]
    dist = np.hypot(p_e[:, 0], p_e[:, 1])
    v_d = st.eta_d_dot[:, :2] - p.approach_speed * p_e / np.sqrt(dist**2 + delta**2)[:, None]  # kappa: as given
    speed = np.hypot(v_d[:, 0], v_d[:, 1])
    v_d = v_d * (np.minimum(speed, vmax) / np.where(speed > 0, speed, 1.0))[:, None]
    chi_d = np.arctan2(v_d[:, 1], v_d[:, 0])
    beta = np.where((np.hypot(u, v) > crab_speed) & (crab != 0), np.arctan2(v, u), 0.0)
    e_psi = wrap_angle(psi - (chi_d - beta))
    u_d = np.maximum(0.0, v_d[:, 0] * np.cos(psi) + v_d[:, 1] * np.sin(psi))
    # The nominal model's known body-frame forces (eq. 13): M_hat (R^T F + S(r) nu) = C nu + D nu.
    f_body = rotate_t(psi, st.F)
    tau_f = m_hat * (f_body + np.stack([-r * v, r * u, np.zeros_like(r)], axis=1))
    d_body = rotate_t(psi, st.d_hat)
    tau = np.zeros_like(nu)
    tau[:, 0] = m_hat[:, 0] * (ku * (u_d - u) - c_obs * d_body[:, 0]) + tau_f[:, 0]
    yaw = -w * w * e_psi - 2.0 * zeta * w * r - c_obs * d_body[:, 2]
    tau[:, 2] = m_hat[:, 2] * yaw + tau_f[:, 2]
    return tau, np.stack([u_d - u, dist, e_psi], axis=1)


class LOS:
    """Line-of-sight guidance, surge and heading control (:class:`~auvform_mj.laws.protocols.WrenchController`)."""

    actuation = "underactuated"

    def __init__(self, gains: LOSParams):
        self.gains = gains
        self.m_hat: np.ndarray | None = None

    def reset(self, context: LawContext) -> None:
        self.m_hat = context.nominal.mass

    def compute_wrench(self, t: float, state: LawInput) -> ControlOutput:
        assert self.m_hat is not None, "reset() first"
        return ControlOutput(*los_control(self.gains, self.m_hat, state))

    def kernel(self, context: LawContext) -> Kernel:
        """The compiled form (:mod:`auvform_mj.laws.kernel`): :func:`los_kernel`, its gains and ``M_hat``."""
        return Kernel.of(los_kernel, los_params(self.gains, context.nominal.mass))


# ------------------------------------------------------------ compiled form (auvform_mj.laws.kernel)
@jit
def _los(P, i, c, s, x):
    """One vehicle of :func:`los_control`: ``(X, N, u_d - u, |p_e|, e_psi)``.

    ``c, s``: cos and sin of the sensed heading; ``x`` the :class:`LawInput`; ``P[i]``: the row of
    :func:`los_params` (kappa, Delta**2, max_speed, k_u, omega, zeta, crab, crab_speed, observer,
    m11, m33).
    """
    psi, u, v, r = x.eta[i, 2], x.nu[i, 0], x.nu[i, 1], x.nu[i, 2]
    m0, m2 = P[i, 9], P[i, 10]
    pe0, pe1 = x.eta[i, 0] - x.eta_d[i, 0], x.eta[i, 1] - x.eta_d[i, 1]
    dist = math.hypot(pe0, pe1)
    root = math.sqrt(dist * dist + P[i, 1])  # dist**2: NumPy's square
    vd0 = x.eta_d_dot[i, 0] - P[i, 0] * pe0 / root
    vd1 = x.eta_d_dot[i, 1] - P[i, 0] * pe1 / root
    speed = math.hypot(vd0, vd1)
    scale = kn.np_min(speed, P[i, 2]) / (speed if speed > 0 else 1.0)
    vd0, vd1 = vd0 * scale, vd1 * scale
    chi_d = math.atan2(vd1, vd0)
    beta = 0.0
    if P[i, 6] != 0.0 and math.hypot(u, v) > P[i, 7]:
        beta = math.atan2(v, u)
    e_psi = kn.wrap_angle(psi - (chi_d - beta))
    u_d = kn.np_max(0.0, vd0 * c + vd1 * s)
    fb0, _, fb2 = kn.rotate_t(c, s, x.F[i, 0], x.F[i, 1], x.F[i, 2])
    tf0 = m0 * (fb0 + -r * v)
    tf2 = m2 * (fb2 + 0.0)
    db0, _, db2 = kn.rotate_t(c, s, x.d_hat[i, 0], x.d_hat[i, 1], x.d_hat[i, 2])
    X = m0 * (P[i, 3] * (u_d - u) - P[i, 8] * db0) + tf0
    w = P[i, 4]
    yaw = -w * w * e_psi - 2.0 * P[i, 5] * w * r - P[i, 8] * db2
    return X, m2 * yaw + tf2, u_d - u, dist, e_psi


@controller_kernel
def los_kernel(P, S, t, x, u, s):
    """Every vehicle of the line-of-sight law: the wrench ``(X, 0, N)`` into ``u`` (an underactuated law)."""
    for i in range(u.shape[0]):
        sn, cs = kn.sincos(x.eta[i, 2])
        X, N, s[i, 0], s[i, 1], s[i, 2] = _los(P, i, cs, sn, x)
        u[i, 0], u[i, 1], u[i, 2] = X, 0.0, N


def los_params(p: LOSParams, m_hat: np.ndarray) -> np.ndarray:
    """The gains and the nominal surge and yaw mass as :func:`los_kernel`'s ``P`` ``(n, 11)``."""
    return columns(
        len(m_hat),
        p.approach_speed,
        p.lookahead**2,  # the reference's own expression: Python's pow, or NumPy's square per vehicle
        p.max_speed,
        p.surge_rate,
        p.heading_rate,
        p.heading_damping,
        p.crab,
        p.crab_speed,
        p.observer,
        m_hat[:, 0],
        m_hat[:, 2],
    )


SPEC = LawSpec(
    "los",
    "controller",
    LOS,
    LOSParams,
    actuation=LOS.actuation,
    summary="line-of-sight guidance with surge and heading control, for underactuated vehicles",
)
