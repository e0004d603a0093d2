"""Hull contacts, clearance and peak acceleration of a run, watched from the loop.

The plant makes the vehicles of a formation collide in MuJoCo
(:func:`~auvform_mj.sim.plant.enable_hull_contacts`); this module keeps the
record:

- **contacts**, every physics step (checking MuJoCo's contact count costs
  well under a microsecond): consecutive steps in which a vehicle pair
  touches make one event, from the first such step's time to the end of the
  last one, with its impulse ``sum_k f_n,k h`` (the normal force MuJoCo
  applied, ``mj_contactForce``, summed over the pair's contact points and
  integrated over the steps), its peak normal force and deepest penetration;
- **clearance**, at the recording rate only (``output.log_every``): the
  surface-to-surface distance of every vehicle pair that can touch
  (:meth:`~auvform_mj.sim.plant.HullGeometry.clearance`), an exact minimum
  over the pair's geoms that queries about two geom pairs per vehicle pair and
  sample (last time's nearest first; the others only where capsule bounds
  allow them to be nearer);
- **peak acceleration**, every physics step: the largest planar earth-frame
  acceleration ``|(x'', y'')|`` of each vehicle (MuJoCo's ``qacc``) and when.

Nothing here feeds back into the simulation. The arrays it adds to a run
(:data:`ARRAYS`) go into ``timeseries.npz``, so ``metrics.json`` can be
recomputed from a run folder.
"""

from __future__ import annotations

import numpy as np

#: Columns of the ``contacts`` array ``(E, 7)``: one row per contact event.
CONTACT_COLUMNS = ("t", "t_end", "i", "j", "impulse_Ns", "peak_force_N", "max_penetration_m")

#: The arrays a run gains: name -> meaning.
ARRAYS = {
    "hull_pairs": "vehicle index pairs (i, j) of the formation whose hulls can touch, (P, 2)",
    "hull_clearance": "surface-to-surface hull distance of each pair per sample, m, (T, P); negative: overlap",
    "contacts": "hull contact events, (E, 7): " + ", ".join(CONTACT_COLUMNS),
    "peak_acceleration": "per vehicle, largest |(x'', y'')| of any physics step, m/s^2, and its time, s, (N, 2)",
}


class HullMonitor:
    """Contact events, per-sample clearance and peak acceleration of every vehicle of a run or batch.

    Args:
        plant: the :class:`~auvform_mj.sim.plant.PlantGroup`.
        h: physics timestep, s.
        n_samples: samples the recording can hold.
    """

    def __init__(self, plant, h: float, n_samples: int):
        self.plant, self.h = plant, h
        self.pairs = plant.hull_pairs
        self.clearance = np.full((n_samples, len(self.pairs)), np.nan)
        n = len(plant.names)
        self.peak = np.zeros(n)
        self.peak_t = np.zeros(n)
        self.open: dict[tuple[int, int], list[float]] = {}  # pair -> [k0, k_last, impulse, peak, depth]
        self.events: list[tuple[float, float, int, int, float, float, float]] = []

    def after_step(self, k: int) -> None:
        """Physics step ``k`` has been taken: its acceleration and contacts."""
        acc = self.plant.acceleration()
        a = np.hypot(acc[:, 0], acc[:, 1])
        up = a > self.peak
        if up.any():
            self.peak[up] = a[up]
            self.peak_t[up] = k * self.h
        if self.plant.in_contact():
            self._touch(k, self.plant.contacts())
        elif self.open:
            self._close([*self.open])

    def _touch(self, k: int, contacts) -> None:
        force: dict[tuple[int, int], float] = {}
        depth: dict[tuple[int, int], float] = {}
        for i, j, f, dist in contacts:
            force[(i, j)] = force.get((i, j), 0.0) + f
            depth[(i, j)] = max(depth.get((i, j), 0.0), -dist)
        self._close([p for p in self.open if p not in force])
        for p, f in force.items():
            ev = self.open.setdefault(p, [k, k, 0.0, 0.0, 0.0])
            ev[1] = k
            ev[2] += f * self.h
            ev[3] = max(ev[3], f)
            ev[4] = max(ev[4], depth[p])

    def _event(self, p: tuple[int, int]) -> tuple[float, float, int, int, float, float, float]:
        k0, k1, imp, peak, dep = self.open[p]
        return k0 * self.h, (k1 + 1) * self.h, p[0], p[1], imp, peak, dep

    def _close(self, pairs) -> None:
        for p in pairs:
            self.events.append(self._event(p))
            del self.open[p]

    def sample(self, j: int) -> None:
        """Clearance of every pair at sample ``j`` (the state just recorded)."""
        if len(self.pairs):
            self.clearance[j] = self.plant.clearance()

    def arrays(self, rows: np.ndarray, count: int) -> dict[str, np.ndarray]:
        """The :data:`ARRAYS` of the vehicles ``rows`` (one formation), first ``count`` samples.

        A contact still going on counts to the end of its last step so far (and
        goes on in the monitor: this may be called mid-run).
        """
        local = {int(r): i for i, r in enumerate(rows)}
        cols = [c for c, (a, b) in enumerate(self.pairs) if int(a) in local and int(b) in local]
        every = sorted(self.events + [self._event(p) for p in self.open])
        ev = [(e[0], e[1], local[e[2]], local[e[3]], *e[4:]) for e in every if e[2] in local and e[3] in local]
        return {
            "hull_pairs": np.array(
                [[local[int(a)], local[int(b)]] for a, b in self.pairs[cols]], dtype=np.int64
            ).reshape(-1, 2),
            "hull_clearance": self.clearance[:count, cols],
            "contacts": np.array(ev, dtype=float).reshape(-1, len(CONTACT_COLUMNS)),
            "peak_acceleration": np.stack([self.peak[rows], self.peak_t[rows]], axis=1),
        }
