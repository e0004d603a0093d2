"""Scalar kernels of the compiled loop and the laws' kernels: the NumPy reference, one vehicle and one
component at a time.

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

from auvform_mj.core import geometry, reference
from auvform_mj.core.jit import jit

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


# Copied, not imported into the kernels: the machine-code cache is keyed to the compiled sources only
# (auvform_mj.core.jit.SOURCES).
TINY = 1e-30
if geometry.TINY != TINY:
    raise RuntimeError("update TINY in core/kernels.py with core/geometry.py's")
COURSE_MIN_SPEED2 = 1e-12
if reference.COURSE_MIN_SPEED2 != COURSE_MIN_SPEED2:
    raise RuntimeError("update COURSE_MIN_SPEED2 in core/kernels.py with core/reference.py's")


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


# ------------------------------------------------------------ the formation reference's options
@jit
def course_heading(x1, y1, x2, y2, x3, y3, prev, unwrap):
    """``(psi, psi', psi'')`` of the course (:func:`~auvform_mj.core.reference.course_heading`) from the
    path's first three derivatives of ``x`` and ``y``; ``unwrap``: against the previous heading ``prev``
    (else ``atan2``'s)."""
    s = x1 * x1 + y1 * y1
    n = x1 * y2 - y1 * x2
    psi = math.atan2(y1, x1)
    if not s > COURSE_MIN_SPEED2:  # the path stops: the heading held, its rates 0
        return (prev if unwrap else psi), 0.0, 0.0
    if unwrap:
        psi = prev + wrap_angle(psi - prev)  # pi - mod(pi - (psi - prev), 2 pi)
    return psi, n / s, ((x1 * y3 - y1 * x3) * s - 2.0 * n * (x1 * x2 + y1 * y2)) / (s * s)


@jit
def leader_frame(psi, r, rd, dx, dy, d1x, d1y, d2x, d2y):
    """An offset ``delta`` in the leader's frame, its rates ``d1``, ``d2``, in the earth frame with their
    derivatives (:func:`~auvform_mj.core.reference.leader_frame_offsets`), ``psi, r, rd`` the leader's
    heading and its rates: ``R delta``, ``R (d1 + r S delta)``, ``R (d2 + 2 r S d1 + rd S delta - r^2 delta)``."""
    s, c = sincos(psi)
    w0, w1 = d1x + r * -dy, d1y + r * dx
    v0 = d2x + 2.0 * r * -d1y + rd * -dy - r * r * dx
    v1 = d2y + 2.0 * r * d1x + rd * dx - r * r * dy
    return c * dx - s * dy, s * dx + c * dy, c * w0 - s * w1, s * w0 + c * w1, c * v0 - s * v1, s * v0 + c * v1
