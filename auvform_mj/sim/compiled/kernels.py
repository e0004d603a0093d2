"""Scalar kernels of the closed loop: the NumPy reference, one vehicle and one component at a time.

Each function here transcribes a readable NumPy function of the package
(named in its docstring) operation for operation: the same operands in the
same order, no reassociation, no fused multiply-add. The NumPy functions stay
the documented reference; these exist only to be compiled.

Powers follow NumPy exactly: ``x ** k`` with a *scalar* ``k`` takes NumPy's
shortcuts (``k`` in 0, 1, 2, 0.5, -1: ``1``, ``x``, ``x*x``, ``sqrt``,
``1/x``; :func:`spow`), with an *array* ``k`` every element goes to the C
library's ``pow`` (:func:`apow`; ``pow(x, 1) = x`` and ``pow(x, 0) = 1``
exactly, so those two are taken without the call). Where NumPy uses its own
SIMD ``exp``/``pow`` (AVX-512 machines) the two differ by an ulp now and then;
with NumPy's SIMD dispatch off they agree to the last bit
(``tests/test_compiled.py``).
"""

from __future__ import annotations

import math
import sys

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from auvform_mj.core import geometry
from auvform_mj.sim.compiled._numba import jit

PI = math.pi
TWO_PI = 2.0 * math.pi
#: glibc's ``sincos`` returns exactly its ``sin`` and ``cos`` (one argument reduction for both).
GLIBC_SINCOS = sys.platform.startswith("linux")


@intrinsic
def _libm_sincos(typingctx, x):
    """``(sin x, cos x)`` from the C library's ``sincos``."""
    if x != types.float64:
        return None
    sig = types.UniTuple(types.float64, 2)(x)

    def codegen(context, builder, signature, args):
        dbl = ir.DoubleType()
        fnty = ir.FunctionType(ir.VoidType(), [dbl, dbl.as_pointer(), dbl.as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "sincos")
        s, c = cgutils.alloca_once(builder, dbl), cgutils.alloca_once(builder, dbl)
        builder.call(fn, [args[0], s, c])
        return context.make_tuple(builder, signature.return_type, [builder.load(s), builder.load(c)])

    return sig, codegen


# Copied, not imported into the kernels: the machine-code cache is keyed to this folder's sources only.
TINY = 1e-30
if geometry.TINY != TINY:
    raise RuntimeError("update TINY in sim/compiled/kernels.py with core/geometry.py's")


@jit
def sincos(x):
    """``(sin x, cos x)``, bit for bit ``math.sin`` and ``math.cos`` (one call on glibc)."""
    if GLIBC_SINCOS:
        return _libm_sincos(x)
    return math.sin(x), math.cos(x)


# ------------------------------------------------------------ primitives
@jit
def sgn(x):
    """``np.sign``: -1, 0 or 1 (``nan`` stays ``nan``)."""
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return x


@jit
def spow(x, k):
    """``x ** k`` for an array ``x`` and a scalar ``k`` (NumPy's fast paths)."""
    if k == 2.0:
        return x * x
    if k == 1.0:
        return x
    if k == 0.0:
        return 1.0
    if k == 0.5:
        return math.sqrt(x)
    if k == -1.0:
        return 1.0 / x
    return math.pow(x, k)


@jit
def apow(x, k):
    """``x ** k`` element by element (``np.power`` with an array exponent)."""
    if k == 1.0:
        return x
    if k == 0.0:
        return 1.0
    return math.pow(x, k)


@jit
def xpow(x, k, scalar):
    """:func:`spow` where the reference's exponent is a scalar, else :func:`apow`."""
    return spow(x, k) if scalar else apow(x, k)


@jit
def sig(x, k):
    """``sig^k(x) = |x|^k sign(x)`` (:func:`auvform_mj.core.primitives.sig`), ``k`` from an array
    or a scalar that cannot hit a NumPy shortcut."""
    return apow(abs(x), k) * sgn(x)


@jit
def fast_gain(x, a, one_minus_a, minus_b, c):
    """``N(x) = a + (1 - a) exp(-b |x|^c')`` (:func:`~auvform_mj.core.primitives.fast_gain`)."""
    ax = abs(x)
    cp = c if ax >= 1.0 else 1.0
    return a + one_minus_a * math.exp(minus_b * apow(ax, cp))


@jit
def switch_exponent(x, half):
    """``1 + (m/(2n)) (1 + sign(|x| - 1))`` with ``half = m/(2.0 n)``
    (:func:`~auvform_mj.core.primitives.switch_exponent`)."""
    return 1.0 + half * (1.0 + sgn(abs(x) - 1.0))


@jit
def terminal_smooth(x, k4, k4m1, phi, s1, s2):
    """``(Sc(x), dSc/dx)`` of eq. (33) (:func:`~auvform_mj.core.primitives.terminal_smooth`)."""
    ax = abs(x)
    if ax < phi:
        return s1 * x + s2 * x * ax, s1 + 2.0 * s2 * ax
    return apow(ax, k4) * sgn(x), k4 * apow(ax, k4m1)


@jit
def wrap_angle(a):
    """``pi - mod(pi - a, 2 pi)`` with NumPy's ``mod`` (:func:`~auvform_mj.core.primitives.wrap_angle`)."""
    y = PI - a
    if 0.0 <= y < TWO_PI:  # fmod(y, 2 pi) = y exactly here: skip the library call
        return PI - y
    return PI - y % TWO_PI  # numba's float % is Python's: fmod, then the divisor's sign, as np.mod


@jit
def clip1(x):
    """``np.clip(x, -1, 1)`` (``nan`` stays ``nan``)."""
    if x < -1.0:
        return -1.0
    if x > 1.0:
        return 1.0
    return x


@jit
def clip(x, lo, hi):
    """``np.clip(x, lo, hi)``."""
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


# ------------------------------------------------------------ frames and hydrodynamics
@jit
def rotate(c, s, v0, v1, v2):
    """``R(psi) v`` with ``c, s = cos psi, sin psi`` (:func:`~auvform_mj.core.primitives.rotate`)."""
    return c * v0 - s * v1, s * v0 + c * v1, v2


@jit
def rotate_t(c, s, w0, w1, w2):
    """``R(psi)^T w`` (:func:`~auvform_mj.core.primitives.rotate_t`)."""
    return c * w0 + s * w1, -s * w0 + c * w1, w2


@jit
def coriolis(m0, m1, u, v, r):
    """``C(nu) nu`` of eq. (11) (:func:`~auvform_mj.core.hydrodynamics.coriolis`)."""
    return -m1 * v * r, m0 * u * r, (m1 - m0) * u * v


@jit
def drift(c, s, m0, m1, m2, l0, l1, l2, q0, q1, q2, u, v, r):
    """``F = R (M^-1 (C nu + D nu) - S(r) nu)`` of eq. (19)
    (:func:`~auvform_mj.core.hydrodynamics.earth_frame_drift`)."""
    c0, c1, c2 = coriolis(m0, m1, u, v, r)
    b0 = (c0 + (l0 + q0 * abs(u)) * u) / m0 - -r * v
    b1 = (c1 + (l1 + q1 * abs(v)) * v) / m1 - r * u
    b2 = (c2 + (l2 + q2 * abs(r)) * r) / m2 - 0.0
    return rotate(c, s, b0, b1, b2)


@jit
def body_acceleration(m0, m1, m2, l0, l1, l2, q0, q1, q2, u, v, r, f0, f1, f2):
    """``M^-1 (force - C nu - D nu)`` of eq. (11) (:func:`~auvform_mj.core.hydrodynamics.body_acceleration`)."""
    c0, c1, c2 = coriolis(m0, m1, u, v, r)
    return (
        (f0 - c0 - (l0 + q0 * abs(u)) * u) / m0,
        (f1 - c1 - (l1 + q1 * abs(v)) * v) / m1,
        (f2 - c2 - (l2 + q2 * abs(r)) * r) / m2,
    )


# ------------------------------------------------------------ controllers (one component)
@jit
def nfftsm(P, i, x1, x2, dh, F, edd):
    """``(u, S)`` of eqs. (32)-(37) (:func:`auvform_mj.laws.controllers.nfftsm.nfftsm_control`).

    ``P[i]``: the row of :func:`auvform_mj.sim.compiled.pack.controller_params`.
    """
    l3, l4, l5, l6 = P[i, 0], P[i, 1], P[i, 2], P[i, 3]
    ax1, sg1 = abs(x1), sgn(x1)
    cp = P[i, 14] if ax1 >= 1.0 else 1.0
    ex = math.exp(P[i, 12] * apow(ax1, cp))
    n2 = P[i, 10] + P[i, 11] * ex
    n2_dot = P[i, 13] * cp * apow(ax1, cp - 1.0) * sg1 * ex * x2
    k3 = switch_exponent(x1, P[i, 9])
    pw = apow(ax1, k3 - 1.0)
    sc, p2 = terminal_smooth(x1, P[i, 5], P[i, 6], P[i, 4], P[i, 7], P[i, 8])
    g = l3 * pw * ax1 * sg1 + l4 * sc
    s = x2 + g / n2
    u1 = -(dh - F - edd + (n2 * (l3 * k3 * pw + l4 * p2) * x2 - n2_dot * g) / (n2 * n2))
    k5 = switch_exponent(s, P[i, 15])
    u2 = -(l5 * sig(s, k5) + l6 * sig(s, P[i, 16])) / fast_gain(s, P[i, 17], P[i, 18], P[i, 19], P[i, 20])
    return u1 + u2, s


@jit
def pd(P, i, x1, x2, dh, F, edd):
    """(:func:`auvform_mj.laws.controllers.pd.pd_control`); ``P[i] = (kp, kd, kp/kd)``."""
    return F + edd - dh - P[i, 0] * x1 - P[i, 1] * x2, x2 + P[i, 2] * x1


@jit
def smc(P, i, x1, x2, dh, F, edd):
    """(:func:`auvform_mj.laws.controllers.smc.smc_control`); ``P[i] = (c, k, eps)``."""
    s = x2 + P[i, 0] * x1
    return F + edd - dh - P[i, 0] * x2 - P[i, 1] * clip1(s / P[i, 2]), s


@jit
def ntsm(P, i, x1, x2, dh, F, edd):
    """(:func:`auvform_mj.laws.controllers.ntsm.ntsm_control`); ``P[i] = (g, beta, beta/g, 2-g, k, eps)``."""
    s = x1 + sig(x2, P[i, 0]) / P[i, 1]
    return F + edd - dh - P[i, 2] * sig(x2, P[i, 3]) - P[i, 4] * clip1(s / P[i, 5]), s


@jit
def np_min(a, b):
    """``np.minimum(a, b)``: ``nan`` if either is."""
    if a != a or b != b:
        return a + b
    return a if a <= b else b


@jit
def np_max(a, b):
    """``np.maximum(a, b)``: ``nan`` if either is."""
    if a != a or b != b:
        return a + b
    return a if a >= b else b


@jit
def los(P, i, c, s, psi, x, y, xd, yd, vxd, vyd, u, v, r, m0, m2, F0, F1, F2, D0, D1, D2):
    """One vehicle of :func:`auvform_mj.laws.controllers.los.los_control`: ``(X, N, u_d - u, |p_e|, e_psi)``.

    ``c, s``: cos and sin of the sensed heading ``psi``; ``(x, y)`` the sensed position, ``(xd, yd)`` and
    ``(vxd, vyd)`` the desired point and its velocity; ``(u, v, r)`` the sensed body velocity; ``m0, m2``
    the nominal surge and yaw mass; ``F`` the earth-frame drift and ``D`` the observer's estimate.
    ``P[i]``: the row of :func:`auvform_mj.sim.compiled.pack.controller_params` (kappa, Delta**2, max_speed,
    k_u, omega, zeta, crab, crab_speed, observer).
    """
    pe0, pe1 = x - xd, y - yd
    dist = math.hypot(pe0, pe1)
    root = math.sqrt(dist * dist + P[i, 1])  # dist**2: NumPy's square
    vd0 = vxd - P[i, 0] * pe0 / root
    vd1 = vyd - P[i, 0] * pe1 / root
    speed = math.hypot(vd0, vd1)
    scale = np_min(speed, P[i, 2]) / (speed if speed > 0 else 1.0)
    vd0, vd1 = vd0 * scale, vd1 * scale
    chi_d = math.atan2(vd1, vd0)
    beta = 0.0
    if P[i, 6] != 0.0 and math.hypot(u, v) > P[i, 7]:
        beta = math.atan2(v, u)
    e_psi = wrap_angle(psi - (chi_d - beta))
    u_d = np_max(0.0, vd0 * c + vd1 * s)
    fb0, _, fb2 = rotate_t(c, s, F0, F1, F2)
    tf0 = m0 * (fb0 + -r * v)
    tf2 = m2 * (fb2 + 0.0)
    db0, _, db2 = rotate_t(c, s, D0, D1, D2)
    X = m0 * (P[i, 3] * (u_d - u) - P[i, 8] * db0) + tf0
    w = P[i, 4]
    yaw = -w * w * e_psi - 2.0 * P[i, 5] * w * r - P[i, 8] * db2
    return X, m2 * yaw + tf2, u_d - u, dist, e_psi


# ------------------------------------------------------------ observers (one component)
@jit
def paper_observer(P, i, z, xh, x2p, x2, gp, h):
    """One step of eqs. (20)-(29) (:func:`auvform_mj.laws.observers.paper.observer_update`).

    Returns ``(d_hat, z, xh)``; ``P[i]``: the row of :func:`auvform_mj.sim.compiled.pack.observer_params`.
    """
    g1, g32 = P[i, 0], P[i, 1]
    a_k = (x2 - x2p) / h
    x_f = z - g1 * x2p
    zdot = g1 * (gp - x_f)
    xfdot = zdot - g1 * a_k
    xt = x_f - xh
    d_hat = -xfdot / g1 - xh
    k1 = switch_exponent(xt, P[i, 5])
    corr = (P[i, 2] * sig(xt, k1) + P[i, 3] * sig(xt, P[i, 4])) / fast_gain(xt, P[i, 6], P[i, 7], P[i, 8], P[i, 9])
    xh_new = xh + h * (-g32 * xh + xfdot + g32 * x_f + corr)
    return d_hat, z + h * zdot, xh_new


@jit
def accel_free_observer(P, i, x2h, dh, e, x2, gp, h):
    """One step of the acceleration-free observer (:func:`auvform_mj.laws.observers.accel_free.accel_free_update`).

    Returns ``(d_hat, x2_hat, e)``; ``P[i]``: the row of :func:`auvform_mj.sim.compiled.pack.observer_params`.
    """
    sa, sb = P[i, 8] != 0.0, P[i, 9] != 0.0
    ae, se = abs(e), sgn(e)
    x2h = x2h + h * (gp + dh + P[i, 2] * (xpow(ae, P[i, 0], sa) * se) + P[i, 3] * (xpow(ae, P[i, 1], sb) * se))
    e = x2 - x2h
    ae, se = abs(e), sgn(e)
    dh = dh + h * (P[i, 4] * (xpow(ae, P[i, 6], sa) * se) + P[i, 5] * (xpow(ae, P[i, 7], sb) * se))
    return dh, x2h, e


@jit
def unit_clip(x):
    """``x`` clamped to ``[0, 1]`` as ``np.clip(x, 0.0, 1.0)``."""
    return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)


@jit
def segment_distance(p, q, u, v):
    """:func:`auvform_mj.core.geometry.segment_distance` of the segments ``p[0:3] q[0:3]`` and ``u v``."""
    d10, d11, d12 = q[0] - p[0], q[1] - p[1], q[2] - p[2]
    d20, d21, d22 = v[0] - u[0], v[1] - u[1], v[2] - u[2]
    r0, r1, r2 = p[0] - u[0], p[1] - u[1], p[2] - u[2]
    a = d10 * d10 + d11 * d11 + d12 * d12
    e = d20 * d20 + d21 * d21 + d22 * d22
    f = d20 * r0 + d21 * r1 + d22 * r2
    b = d10 * d20 + d11 * d21 + d12 * d22
    c = d10 * r0 + d11 * r1 + d12 * r2
    den = a * e - b * b
    s_lo = unit_clip(-c / a) if a > TINY else 0.0
    s_hi = unit_clip((b - c) / a) if a > TINY else 0.0
    s = unit_clip((b * f - c * e) / den) if den > TINY else 0.0
    t = (b * s + f) / e if e > TINY else 0.0
    if t < 0.0:
        s = s_lo
    elif t > 1.0:
        s = s_hi
    t = unit_clip(t)
    if e <= TINY:
        s, t = s_lo, 0.0
    g0 = r0 + s * d10 - t * d20
    g1 = r1 + s * d11 - t * d21
    g2 = r2 + s * d12 - t * d22
    return math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
