"""auvform_mj: fixed-time, disturbance-observer-based AUV formation control in MuJoCo.

Use from Python::

    import auvform_mj as af
    run = af.simulate(af.load("paper_case2"))
    run.metrics["vehicles"]["auv1"]["settling_time_s"]

Layers (each imports only those above it):

- :mod:`auvform_mj.core`: pure math, no MuJoCo: primitives, hydrodynamics
  (eqs. 10-13), formation reference (eqs. 3-9), the fault timeline (eq. 12);
- :mod:`auvform_mj.laws`: controllers and observers, one module per law, the
  :class:`Controller` / :class:`Observer` protocols and the registry;
- :mod:`auvform_mj.config`: scenario schema, the typed :class:`Scenario`, shipped resources;
- :mod:`auvform_mj.sim`: the plant (the one MuJoCo door), the loop's stages,
  recording, metrics and :class:`Run`;
- :mod:`auvform_mj.outputs`: run folder, figures, Rerun, video;
- :mod:`auvform_mj.sweeps`: sweeps, studies, reports, tuning, falsification;
- :mod:`auvform_mj.cli`: the ``auvform`` command; :mod:`auvform_mj.gym`: a Gymnasium environment.

``import auvform_mj`` stays light: MuJoCo loads with the first simulation.
"""

from __future__ import annotations

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version
from typing import TYPE_CHECKING, Any

try:
    __version__ = version("auvform_mj")  # the one home of the version: pyproject.toml
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

_EXPORTS = {
    "load": "auvform_mj.config.scenario",
    "Scenario": "auvform_mj.config.scenario",
    "ScenarioError": "auvform_mj.config.scenario",
    "simulate": "auvform_mj.sim.simulate",
    "simulate_many": "auvform_mj.sim.simulate",
    "Run": "auvform_mj.sim.run",
    "SERIES": "auvform_mj.sim.recording",
    "Controller": "auvform_mj.laws.protocols",
    "Observer": "auvform_mj.laws.protocols",
    "LawContext": "auvform_mj.laws.protocols",
    "ControlOutput": "auvform_mj.laws.protocols",
    "LawSpec": "auvform_mj.laws.registry",
    "gain": "auvform_mj.laws.gains",
    "falsify": "auvform_mj.sweeps.falsify",
}
__all__ = [
    "SERIES",
    "ControlOutput",
    "Controller",
    "LawContext",
    "LawSpec",
    "Observer",
    "Run",
    "Scenario",
    "ScenarioError",
    "__version__",
    "falsify",
    "gain",
    "load",
    "simulate",
    "simulate_many",
]

if TYPE_CHECKING:
    from auvform_mj.config.scenario import Scenario, ScenarioError, load
    from auvform_mj.laws.gains import gain
    from auvform_mj.laws.protocols import Controller, ControlOutput, LawContext, Observer
    from auvform_mj.laws.registry import LawSpec
    from auvform_mj.sim.recording import SERIES
    from auvform_mj.sim.run import Run
    from auvform_mj.sim.simulate import simulate, simulate_many
    from auvform_mj.sweeps.falsify import falsify


assert set(__all__) == {"__version__", *_EXPORTS}


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'auvform_mj' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
