"""Stage *sense*: what the controller may know of the state (docs/model.md §11).

White noise on pose and velocity, given as densities (per-sample sigma =
density x sqrt(sample rate)), and a velocity sensor that samples at
``sensors.velocity_rate`` and holds in between (a DVL). Each formation draws
from its own generator seeded by its ``scenario.seed``, so a batched run senses
exactly what the same scenario senses alone. Inactive (exact state) by default.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np


class Sensors:
    """Sensed pose and velocity at each control step.

    State: the generators and the held velocity sample.
    """

    def __init__(self, scns: Sequence[Any], form: np.ndarray):
        sc = scns[0].scenario
        h, ce = sc.timestep, sc.control_every
        rate = scns[0].sensors.velocity_rate
        self.vel_every = round(1.0 / (rate * h)) if rate > 0 else ce
        dens_p = np.array([s.sensors.pose_noise for s in scns])[form]
        dens_v = np.array([s.sensors.velocity_noise for s in scns])[form]
        self.sigma_pose = dens_p * np.sqrt(1.0 / (h * ce))
        self.sigma_vel = dens_v * np.sqrt(1.0 / (h * self.vel_every))
        self.pose_on, self.vel_on = bool(self.sigma_pose.any()), bool(self.sigma_vel.any())
        self.active = self.pose_on or self.vel_on or self.vel_every != ce
        self.rngs = [np.random.default_rng(s.scenario.seed) for s in scns]
        self.counts = np.bincount(form, minlength=len(scns))
        self.held: np.ndarray | None = None

    def _normal(self) -> np.ndarray:
        # Formations are contiguous in vehicle order; each draws its own block.
        return np.concatenate([g.standard_normal((c, 3)) for g, c in zip(self.rngs, self.counts)])

    def read(self, k: int, eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensed ``(eta, eta')`` at physics step ``k`` (a control step), each ``(n, 3)``, earth frame."""
        if not self.active:
            return eta, eta_dot
        eta_s = eta + self.sigma_pose * self._normal() if self.pose_on else eta
        if self.held is None or k % self.vel_every == 0:
            self.held = eta_dot + self.sigma_vel * self._normal() if self.vel_on else eta_dot
        return eta_s, self.held
