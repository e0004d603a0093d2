"""Capsule bounds of convex geoms and the distance of two segments: lower bounds on hull clearance.

The hull clearance (:meth:`auvform_mj.sim.plant.HullGeometry.clearance`) is
the minimum of MuJoCo's exact ``mj_geomDistance`` over the geom pairs of two
vehicles. Most pairs cannot be the minimum, and a cheap lower bound on each
pair's distance tells which: a geom lies inside a *capsule* (a segment and a
radius), so the distance of two geoms is at least the distance of their
segments less the two radii. Capsules fit elongated hull parts (a cylinder or
an ellipsoidal nose) far tighter than bounding spheres.

The capsule of each geom type, in the geom's own frame (``size`` as MuJoCo's
``geom_size``):

- sphere ``(r)``: the centre, radius ``r``;
- capsule and cylinder ``(r, h)``: the segment ``z in [-h, h]``, radius ``r``
  (a cylinder lies inside the capsule of its radius and half-length);
- ellipsoid ``(a_x, a_y, a_z)``: along its longest semi-axis ``a``, the
  segment ``[-(a - r), a - r]`` with ``r`` the largest other semi-axis (for
  ``|x| > a - r`` a point of the ellipse is within ``r`` of the segment's end
  exactly when ``x <= a``);
- anything else (box, mesh ...): its local bounding box (MuJoCo's
  ``geom_aabb``, centre ``c`` and half-sizes ``s``), along the longest
  half-size ``s_k`` the segment ``c +- s_k e_k``, radius the other two
  half-sizes' hypotenuse (a corner is that far from the segment's end).
"""

from __future__ import annotations

import math

import numpy as np

#: MuJoCo's geom type numbers (``mjtGeom``), so that this module needs no MuJoCo.
SPHERE, CAPSULE, ELLIPSOID, CYLINDER = 2, 3, 4, 5

#: Below this a squared length (m^2) or determinant counts as zero: a segment that is a point, parallel segments.
TINY = 1e-30


def local_capsule(kind: int, size: np.ndarray, aabb: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``(centre, half_axis, radius)`` of a geom's capsule in its own frame (module docstring).

    ``centre`` and ``half_axis`` are 3-vectors: the segment runs from
    ``centre - half_axis`` to ``centre + half_axis``.
    """
    size, aabb = np.asarray(size, dtype=float), np.asarray(aabb, dtype=float)
    zero = np.zeros(3)
    if kind == SPHERE:
        return zero, zero.copy(), float(size[0])
    if kind in (CAPSULE, CYLINDER):
        return zero, np.array([0.0, 0.0, size[1]]), float(size[0])
    if kind == ELLIPSOID:
        k = int(np.argmax(size))
        r = float(max(size[i] for i in range(3) if i != k))
        axis = np.zeros(3)
        axis[k] = size[k] - r
        return zero, axis, r
    centre, half = aabb[:3].copy(), aabb[3:6]
    k = int(np.argmax(half))
    axis = np.zeros(3)
    axis[k] = half[k]
    return centre, axis, float(math.hypot(*(half[i] for i in range(3) if i != k)))


def segment_distance(p1: np.ndarray, q1: np.ndarray, p2: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Least distance between the segments ``p1 q1`` and ``p2 q2``, row by row (``(..., 3)`` each).

    The closest points ``p1 + s d1`` and ``p2 + t d2`` minimise
    ``|r + s d1 - t d2|^2`` (``r = p1 - p2``) over ``s, t in [0, 1]``: the
    unconstrained ``s`` clamped, ``t`` for that ``s``, and where ``t`` leaves
    ``[0, 1]`` it is clamped and ``s`` recomputed (Ericson, *Real-Time
    Collision Detection*, 2005, sec. 5.1.9). Parallel segments take ``s = 0``
    first; a segment that is a point (a sphere's) has its own case.
    """
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = (d1 * d1).sum(-1), (d2 * d2).sum(-1), (d2 * r).sum(-1)
    b, c = (d1 * d2).sum(-1), (d1 * r).sum(-1)
    den = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        line = a > TINY
        s_lo = np.where(line, np.clip(-c / a, 0.0, 1.0), 0.0)  # closest on segment 1 to p2
        s_hi = np.where(line, np.clip((b - c) / a, 0.0, 1.0), 0.0)  # ... to q2
        s = np.where(den > TINY, np.clip((b * f - c * e) / den, 0.0, 1.0), 0.0)
        t = np.where(e > TINY, (b * s + f) / e, 0.0)
    s = np.where(t < 0.0, s_lo, np.where(t > 1.0, s_hi, s))
    t = np.clip(t, 0.0, 1.0)
    point = e <= TINY  # segment 2 is a point: s for p2, t = 0
    s, t = np.where(point, s_lo, s), np.where(point, 0.0, t)
    gap = r + s[..., None] * d1 - t[..., None] * d2
    return np.sqrt((gap * gap).sum(-1))
