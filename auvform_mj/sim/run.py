"""One run's result: its series, metrics and bounds (:class:`Run`), and how to save and load it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from auvform_mj.config.scenario import Scenario
from auvform_mj.sim import metrics as metrics_mod
from auvform_mj.sim.recording import Recording


@dataclass(frozen=True)
class Run:
    """The result of :func:`auvform_mj.simulate`.

    Attributes:
        scenario: what ran.
        t: sample times ``(T,)``, s.
        names, roles: per vehicle ``(N,)``.
        series: each recorded series ``(T, N, 3)`` (``series["eta"]``, ...;
            :data:`auvform_mj.sim.recording.SERIES` says what each is).
        metrics: the ``metrics.json`` document (settling, distances, observer
            RMS, bounds, and ``diverged`` when it stopped early).
        bounds: fixed-time bounds ``T0, T1, T2, T``, s (eqs. 24, 38, 39); ``None`` where the
            run's laws have no such bound (:data:`auvform_mj.laws.bounds.BOUND_LAWS`).
        diverged: ``None``, or ``{t, vehicle, message}`` where it stopped.
    """

    scenario: Scenario
    t: np.ndarray
    names: tuple[str, ...]
    roles: tuple[str, ...]
    series: dict[str, np.ndarray]
    metrics: dict
    bounds: dict[str, float | None]
    diverged: dict | None = None

    @classmethod
    def from_recording(cls, scenario: Scenario, rec: Recording, bounds: dict[str, float | None]) -> Run:
        arrays = rec.arrays()
        met = metrics_mod.compute(arrays, scenario, bounds, rec.diverged)
        series = {k: v for k, v in arrays.items() if k not in ("t", "names", "roles")}
        return cls(scenario, arrays["t"], tuple(rec.names), tuple(rec.roles), series, met, dict(bounds), rec.diverged)

    def arrays(self) -> dict[str, np.ndarray]:
        """The ``timeseries.npz`` layout: ``t``, ``names``, ``roles`` and every series."""
        out: dict[str, Any] = {"t": self.t, "names": np.array(self.names), "roles": np.array(self.roles)}
        out.update(self.series)
        return out

    def save(self, folder: str | Path, force: bool = False) -> Path:
        """Write the run folder (``scenario.toml``, ``timeseries.npz``, ``metrics.json``); returns it.

        An existing run folder is replaced whole, with the outputs made from it
        (video, figures, ``run.rrd``); a folder holding anything else is refused
        (:class:`~auvform_mj.outputs.runfolder.RunFolderError`) unless ``force``.
        """
        from auvform_mj.outputs.runfolder import write_run

        return write_run(Path(folder), self.scenario, self.arrays(), self.metrics, force=force)

    @classmethod
    def load(cls, folder: str | Path) -> Run:
        """A saved run folder back as a :class:`Run` (nothing is simulated).

        Raises:
            FileNotFoundError: not a run folder.
            RunFolderError: the folder breaks its contract
                (:func:`auvform_mj.outputs.runfolder.read_run`); one line.
        """
        from auvform_mj.outputs.runfolder import read_run

        c = read_run(Path(folder))
        met = c.metrics
        return cls(
            c.scenario,
            c.t,
            tuple(c.names),
            tuple(c.roles),
            c.series,
            met,
            dict(met.get("bounds_s") or {}),
            met.get("diverged"),
        )

    def settling_time(self, vehicle: str) -> float | None:
        """A vehicle's settling time (s; ``None`` if it never settles)."""
        return self.metrics["vehicles"][vehicle]["settling_time_s"]
