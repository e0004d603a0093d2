"""Where the built-in cameras look: smoothed paths computed from the whole recording.

``top`` looks straight down and zooms to keep every vehicle and its desired
pose in frame, clear of the overlay; ``top_fixed`` looks straight down from one
place that frames the whole rendered range; ``chase`` looks obliquely along
the formation's direction of travel from behind and above. The moving cameras
follow a path smoothed over the whole recording, so they lead rather than lag.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


def gaussian(y: np.ndarray, sigma: float) -> np.ndarray:
    """Centred Gaussian smoothing along axis 0 with edge padding; ``sigma`` in samples."""
    if sigma < 0.5 or len(y) < 3:
        return y.copy()
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(y[:1], r, 0), y, np.repeat(y[-1:], r, 0)])
    flat = pad.reshape(len(pad), -1)
    out = np.stack([np.convolve(flat[:, j], k, mode="valid") for j in range(flat.shape[1])], axis=1)
    return out.reshape(y.shape)


def running_max(y: np.ndarray, half: int) -> np.ndarray:
    """Max of ``y (T,)`` over ``[k - half, k + half]``."""
    if half < 1:
        return y.copy()
    pad = np.concatenate([np.full(half, y[0]), y, np.full(half, y[-1])])
    return np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1).max(axis=1)


def interp(t: np.ndarray, y: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Linear interpolation of samples ``y (T, ...)`` at times ``tq (F,)``, clamped at the ends."""
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    w = np.clip((tq - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    w = w.reshape((-1,) + (1,) * (y.ndim - 1))
    return (1.0 - w) * y[i] + w * y[i + 1]


class CameraPose(NamedTuple):
    """A free camera: ``lookat (3,)`` m, ``distance`` m, ``elevation`` and ``azimuth`` deg."""

    lookat: np.ndarray
    distance: float
    elevation: float
    azimuth: float


class CameraPath:
    """Lookat, distance and azimuth of a built-in camera on the recording's sample grid.

    The framed points are every vehicle and its desired pose. The centre is
    smoothed (Gaussian, 1.5 s); the distance that fits the points around the
    smoothed centre is widened by a running max over +-3 s before it is
    smoothed, so the camera zooms out ahead of the formation spreading. The
    fixed top view frames every point of ``[start, end]`` at once.

    Args:
        kind: ``top``, ``top_fixed`` or ``chase``.
        t: sample times ``(T,)``, s.
        eta, eta_d: poses and desired poses ``(T, N, 3)``, earth frame.
        leader: the leader's index (its heading aims the chase camera at rest).
        radius: hull reach from the body origin, m (hulls and labels must fit).
        fovy: vertical field of view, rad; aspect: width / height.
        band: ``(r_top, r_bot)``, the fractions of the frame height the overlay
            covers at the top and bottom, kept clear of the formation.
        start, end: the rendered range, s (``top_fixed`` frames it).
    """

    def __init__(
        self,
        kind: str,
        t,
        eta,
        eta_d,
        leader: int,
        radius: float,
        fovy: float,
        aspect: float,
        band: tuple[float, float],
        start: float = 0.0,
        end: float | None = None,
    ):
        self.kind = kind
        dt = float(np.median(np.diff(t)))
        pts = np.concatenate([eta[:, :, :2], eta_d[:, :, :2]], axis=1)  # (T, 2N, 2)
        centre = 0.5 * (pts.min(axis=1) + pts.max(axis=1))
        tan = math.tan(fovy / 2)
        r_top, r_bot = band
        # Fit the points into the band between the overlay boxes, v in
        # [-1 + 2 r_bot, 1 - 2 r_top] of the half-height, and 85 % of the width.
        v_half = max(1.0 - r_top - r_bot, 0.4)
        sig = 1.5 / dt
        if kind == "top_fixed":
            end = float(t[-1]) if end is None else end
            # The samples bracketing [start, end]: every frame interpolates between them.
            i0 = max(int(np.searchsorted(t, start, side="right")) - 1, 0)
            i1 = min(int(np.searchsorted(t, end, side="left")), len(t) - 1)
            p = pts[i0 : i1 + 1].reshape(-1, 2)
            mid = 0.5 * (p.min(axis=0) + p.max(axis=0))
            half = 0.5 * (p.max(axis=0) - p.min(axis=0)) + radius + 0.3
            d = max(max(half[1] / v_half, half[0] / (0.85 * aspect)) / tan, 6.0)
            c = np.repeat(mid[None], len(t), axis=0)
            dist = np.full(len(t), d)
        else:
            c = gaussian(centre, sig)
            half2 = np.abs(pts - c[:, None, :]).max(axis=1) + radius + 0.3  # (T, 2), m
            dist = np.maximum(half2[:, 1] / v_half, half2[:, 0] / (0.85 * aspect)) / tan
            dist = np.maximum(gaussian(running_max(dist, int(3.0 / dt)), sig), 6.0)
        self.t = t
        self.dist = dist
        # Top view: image up is +y, so moving the lookat by -v_c * (half-height)
        # puts the formation centre at v_c, the middle of the band.
        v_c = r_bot - r_top
        self.lookat = c - np.column_stack([np.zeros(len(t)), v_c * dist * tan])
        self.centre = c
        # Chase: look along the smoothed direction of travel of the formation
        # centre; hold the last direction while it is nearly at rest.
        vel = np.gradient(gaussian(centre, 3.0 / dt), t, axis=0)
        speed = np.linalg.norm(vel, axis=1)
        az = np.arctan2(vel[:, 1], vel[:, 0])
        ok = speed > 1e-3
        if ok.any():
            idx = np.maximum.accumulate(np.where(ok, np.arange(len(t)), 0))
            first = int(np.argmax(ok))
            idx[:first] = first
            az = np.unwrap(az[idx])
        else:
            az = np.full(len(t), eta[0, leader, 2])
        self.az = gaussian(az, 3.0 / dt)

    @property
    def typical_distance(self) -> float:
        """Median camera distance, m (what the fog is fitted to)."""
        return float(np.median(self.dist))

    def at(self, t: float) -> CameraPose:
        """The camera at time ``t``, s."""
        tq = np.array([t])
        dist = float(interp(self.t, self.dist, tq)[0])
        if self.kind != "chase":
            lookat = interp(self.t, self.lookat, tq)[0]
            return CameraPose(np.array([lookat[0], lookat[1], 0.0]), dist, -90.0, 90.0)
        az = float(interp(self.t, self.az, tq)[0])
        centre = interp(self.t, self.centre, tq)[0]
        # Seen obliquely the formation is foreshortened: come closer than the top view.
        return CameraPose(np.array([centre[0], centre[1], -0.5]), 0.9 * dist, -28.0, math.degrees(az))
