"""Planar AUV hydrodynamics: the body-frame model of eqs. (10)-(13).

Pure NumPy, vectorised over vehicles. Arrays of shape ``(n, 3)`` hold one row
per vehicle; columns are the surge, sway and yaw components. Body-frame
velocity ``nu = (u, v, r)`` in m/s, m/s, rad/s; forces ``(X, Y, N)`` in N, N, N m.

Model (eq. 11): ``M nu' + C(nu) nu + D(nu) nu = tau + tau_d`` with

    M = M_RB + M_A = diag(m11, m22, m33)
    C(nu) nu = [-m22 v r, m11 u r, (m22 - m11) u v]
    D(nu) = diag(d_lin + d_quad |nu|)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from auvform_mj.core.primitives import rotate, rotate_t, skew_times


@dataclass(frozen=True)
class Hydrodynamics:
    """Hydrodynamic coefficients of n vehicles, each array of shape ``(n, 3)``.

    Attributes:
        rigid: rigid-body inertia ``(m, m, I_z)`` (kg, kg, kg m^2), read from
            the compiled MuJoCo model.
        added: added mass ``(-X_u', -Y_v', -N_r')``, positive.
        d_lin: linear damping ``(-X_u, -Y_v, -N_r)``, positive.
        d_quad: quadratic damping ``(-X_u|u|, -Y_v|v|, -N_r|r|)``, positive.
    """

    rigid: np.ndarray
    added: np.ndarray
    d_lin: np.ndarray
    d_quad: np.ndarray

    @property
    def mass(self) -> np.ndarray:
        """Diagonal of ``M = M_RB + M_A``: ``(m11, m22, m33)``, shape ``(n, 3)``."""
        return self.rigid + self.added

    def scaled(self, factor: float | np.ndarray) -> Hydrodynamics:
        """Nominal model: every coefficient times ``factor`` (docs/model.md §4, 0.8 default)."""
        return Hydrodynamics(self.rigid * factor, self.added * factor, self.d_lin * factor, self.d_quad * factor)


def coriolis(mass: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """``C(nu) nu`` of eq. (11), rigid body plus added mass.

    ``C = [[0, 0, -m22 v], [0, 0, m11 u], [m22 v, -m11 u, 0]]``.

    Args:
        mass: ``(m11, m22, m33)``, shape ``(n, 3)``.
        nu: body-frame velocity, shape ``(n, 3)``.
    """
    u, v, r = nu[:, 0], nu[:, 1], nu[:, 2]
    out = np.empty_like(nu)
    out[:, 0] = -mass[:, 1] * v * r
    out[:, 1] = mass[:, 0] * u * r
    out[:, 2] = (mass[:, 1] - mass[:, 0]) * u * v
    return out


def rigid_coriolis(rigid: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """``C_RB(nu) nu = [-m r v, m r u, 0]`` (docs/model.md §10), shape ``(n, 3)``."""
    return rigid * skew_times(nu[:, 2], nu)


def damping(hyd: Hydrodynamics, nu: np.ndarray) -> np.ndarray:
    """``D(nu) nu = (d_lin + d_quad |nu|) nu`` of eq. (11), shape ``(n, 3)``."""
    return (hyd.d_lin + hyd.d_quad * np.abs(nu)) * nu


def body_acceleration(hyd: Hydrodynamics, nu_r: np.ndarray, force: np.ndarray) -> np.ndarray:
    """Solve eq. (11) for the body-frame acceleration.

    ``nu_r' = M^-1 (force - C(nu_r) nu_r - D(nu_r) nu_r)``.

    Args:
        hyd: coefficients.
        nu_r: body-frame velocity relative to the water, shape ``(n, 3)``.
        force: ``tau + tau_d``, body frame, shape ``(n, 3)``.

    Returns:
        ``nu_r'``, shape ``(n, 3)``. With an irrotational constant current
        ``nu' = nu_r' - S(r) nu_c`` (Fossen 2011, Sec. 10.3).
    """
    return (force - coriolis(hyd.mass, nu_r) - damping(hyd, nu_r)) / hyd.mass


def earth_frame_drift(hyd: Hydrodynamics, psi: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """``F = M_eta^-1 (C_eta + D_eta) eta'`` of eq. (19), earth frame.

    With eq. (13), ``M_eta = R M R^T``, ``C_eta = R (C - M S) R^T``,
    ``D_eta = R D R^T`` and ``eta' = R nu``, this is
    ``F = R (M^-1 (C(nu) nu + D(nu) nu) - S(r) nu)``.

    Args:
        hyd: the (nominal) coefficients the controller believes.
        psi: headings, shape ``(n,)``.
        nu: body-frame velocity, shape ``(n, 3)``.

    Returns:
        ``F`` in m/s^2, m/s^2, rad/s^2, shape ``(n, 3)``.
    """
    m = hyd.mass
    body = (coriolis(m, nu) + damping(hyd, nu)) / m - skew_times(nu[:, 2], nu)
    return rotate(psi, body)


def earth_to_body_force(mass: np.ndarray, psi: np.ndarray, acc_earth: np.ndarray) -> np.ndarray:
    """``M R^T a``: body-frame force that produces the earth-frame acceleration ``a``.

    Used for ``tau_A = M_hat R^T u`` (Sec. 3.2) and for the disturbance
    ``tau_d = M_hat R^T w`` (docs/model.md §4).
    """
    return mass * rotate_t(psi, acc_earth)
