"""Element-wise math primitives of the paper (Sec. 2.1, Lemma 1; eqs. 10, 33).

Every function acts element by element on NumPy arrays of any shape, usually
``(n_vehicles, 3)``; scalar parameters may also be arrays that broadcast
against them (``(n_vehicles, 1)`` for per-vehicle gains in batched runs).
Earth-frame 3-vectors are ``(x, y, psi)``, body-frame
3-vectors ``(u, v, r)``.
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def sig(x: np.ndarray, k) -> np.ndarray:
    """``sig^k(x) = |x|^k sign(x)`` (paper notation, Lemma 1)."""
    return np.abs(x) ** k * np.sign(x)


def fast_gain(x: np.ndarray, a: float, b: float, c: int) -> np.ndarray:
    """The fast gain function of Lemma 1: ``N(x) = a + (1 - a) exp(-b |x|^c')``.

    ``c' = c`` where ``|x| >= 1`` and ``c' = 1`` where ``|x| < 1``. The value lies
    in ``(a, 1]``; it is continuous because both branches give ``exp(-b)`` at 1.
    """
    ax = np.abs(x)
    cp = np.where(ax >= 1.0, c, 1.0)  # c may be a per-vehicle array
    return a + (1.0 - a) * np.exp(-b * ax**cp)


def fast_gain_dx(x: np.ndarray, a: float, b: float, c: int) -> np.ndarray:
    """``dN/dx = -(1 - a) b c' |x|^(c'-1) sign(x) exp(-b |x|^c')`` (used in eq. 36)."""
    ax = np.abs(x)
    cp = np.where(ax >= 1.0, c, 1.0)
    return -(1.0 - a) * b * cp * ax ** (cp - 1.0) * np.sign(x) * np.exp(-b * ax**cp)


def switch_exponent(x: np.ndarray, m: int, n: int) -> np.ndarray:
    """Switching exponent of Lemma 1: ``k(x) = 1 + (m/(2n)) (1 + sign(|x| - 1))``.

    ``1 + m/n`` where ``|x| > 1``, ``1`` where ``|x| < 1``, ``1 + m/(2n)`` at 1.
    """
    return 1.0 + (m / (2.0 * n)) * (1.0 + np.sign(np.abs(x) - 1.0))


def terminal_coefficients(k4: float, phi: float) -> tuple[float, float]:
    """``sigma1 = (2 - k4) phi^(k4-1)``, ``sigma2 = (k4 - 1) phi^(k4-2)`` (eq. 33)."""
    return (2.0 - k4) * phi ** (k4 - 1.0), (k4 - 1.0) * phi ** (k4 - 2.0)


def terminal_smooth(x: np.ndarray, k4: float, phi: float) -> tuple[np.ndarray, np.ndarray]:
    """Nonsingular terminal term ``Sc(x)`` of eq. (33) and its slope ``dSc/dx``.

    ``Sc = sig^k4(x)`` for ``|x| >= phi``; inside, the quadratic
    ``sigma1 x + sigma2 x^2 sign(x)``, which matches ``sig^k4`` and its slope at
    ``|x| = phi`` and so removes the singular slope ``|x|^(k4-1)`` at 0.

    Returns:
        ``(Sc, P2)`` with ``P2 = k4 |x|^(k4-1)`` outside and
        ``sigma1 + 2 sigma2 |x|`` inside (eq. 36).
    """
    s1, s2 = terminal_coefficients(k4, phi)
    ax = np.abs(x)
    inside = ax < phi
    # Evaluate the power branch on a safe argument so that x = 0 raises nothing.
    ax_out = np.where(inside, phi, ax)
    sc = np.where(inside, s1 * x + s2 * x * ax, ax_out**k4 * np.sign(x))
    slope = np.where(inside, s1 + 2.0 * s2 * ax, k4 * ax_out ** (k4 - 1.0))
    return sc, slope


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles to ``(-pi, pi]``."""
    return np.pi - np.mod(np.pi - a, TWO_PI)


def rotate(psi: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``R(psi) v`` of eq. (10): body frame to earth frame.

    Args:
        psi: headings, shape ``(n,)``, rad.
        v: body-frame vectors, shape ``(n, 3)``.

    Returns:
        Earth-frame vectors, shape ``(n, 3)``.
    """
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty_like(v)
    out[:, 0] = c * v[:, 0] - s * v[:, 1]
    out[:, 1] = s * v[:, 0] + c * v[:, 1]
    out[:, 2] = v[:, 2]
    return out


def rotate_t(psi: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``R(psi)^T w``: earth frame to body frame; shapes as :func:`rotate`."""
    c, s = np.cos(psi), np.sin(psi)
    out = np.empty_like(w)
    out[:, 0] = c * w[:, 0] + s * w[:, 1]
    out[:, 1] = -s * w[:, 0] + c * w[:, 1]
    out[:, 2] = w[:, 2]
    return out


def rotation_matrix(psi: float) -> np.ndarray:
    """``R(psi)`` of eq. (10) as a ``(3, 3)`` matrix (for tests and docs)."""
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def skew_times(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``S(r) v = [-r v_y, r v_x, 0]`` with ``R' = R S(r)`` (Sec. 2.2.2)."""
    out = np.zeros_like(v)
    out[:, 0] = -r * v[:, 1]
    out[:, 1] = r * v[:, 0]
    return out
