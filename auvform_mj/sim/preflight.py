"""Checks before the first step that need MuJoCo: what ``check`` and ``run`` share.

:func:`preflight` refuses, each with one :class:`PreflightError` line, what
would otherwise fail minutes into a run or as a traceback:

- a run too big for its limits (:func:`auvform_mj.sim.budget.check`; checked
  once the engine's libraries are loaded and before the recording is allocated);
- an initial state MuJoCo would reject (a coordinate beyond ``mjMAXVAL``,
  1e10: MuJoCo resets such a state, so a run could not say which vehicle);
- a vehicle model file that does not load, or whose MJCF does not compile
  through the plant (mass 0 or negative, not an MJCF, no planar root, missing
  joints or actuators), each vehicle model compiled once on its own;
- a controller the vehicles cannot follow: a fully actuated law on an
  underactuated vehicle (:func:`~auvform_mj.sim.setup.check_actuation`).

It then builds what the run builds before its first step, with the run's own
code: the :class:`~auvform_mj.sim.setup.Setup` (the whole plant compiled, the
fault timeline converted to steps), the scenario's laws, and the loop
(:func:`auvform_mj.sim.engine.prepare`: the engine chosen, every stage, the link
included, the recording allocated, the compiled loop's arrays packed; nothing
is compiled or stepped). So ``auvform check`` passes only what would start to
run, and meets an allocation that fails (``MemoryError``: the CLI's one line,
exit 4) where the run would.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from auvform_mj.config.resources import ModelError, load_vehicle_model, resolve_model_path
from auvform_mj.sim import budget as budget_mod

#: MuJoCo's mjMAXVAL: it treats a position, velocity or control beyond it as diverged.
MJ_MAXVAL = 1e10


class PreflightError(ValueError):
    """A scenario that would fail in the run; ``str()`` is one line with the key path."""


def _get(obj: Any, key: str) -> Any:
    return obj[key] if isinstance(obj, dict) else getattr(obj, key)


def check_state(scn: Any) -> None:
    """Initial poses and velocities within MuJoCo's range."""
    for i, v in enumerate(_get(scn, "vehicles")):
        for key in ("eta0", "eta_dot0"):
            for j, x in enumerate(_get(v, key)):
                if not abs(x) <= MJ_MAXVAL:
                    raise PreflightError(
                        f"vehicles[{i}].{key}[{j}] = {x!r}: beyond MuJoCo's limit of {MJ_MAXVAL:g} on a coordinate"
                    )


def check_models(scn: Any) -> None:
    """Load each vehicle's model file and compile its MJCF alone through the plant."""
    from auvform_mj.sim.plant import FormationPlant, VehicleSpec

    h = _get(_get(scn, "scenario"), "timestep")
    done: set[tuple[Path, Any]] = set()
    for i, v in enumerate(_get(scn, "vehicles")):
        where = f"vehicles[{i}].model = {_get(v, 'model')!r}"
        try:
            model = load_vehicle_model(resolve_model_path(_get(v, "model")))
        except ModelError as exc:
            raise PreflightError(f"{where}: {exc}") from None
        if (model.mjcf, model.actuation) in done:  # an MJCF is checked against each [actuation] naming it
            continue
        done.add((model.mjcf, model.actuation))
        try:
            # MjSpec.from_file and compile raise ValueError for a file that is not MJCF or does
            # not compile (mass 0); the plant raises ValueError without a planar root and
            # KeyError where the vehicle's joints or actuators are not named as it needs.
            plant = FormationPlant([VehicleSpec("probe", model, None)], h)
        except ModelError as exc:  # its actuators (plant.check_vehicle): the line names the file
            raise PreflightError(f"{where}: {exc}") from None
        except (ValueError, KeyError) as exc:
            text = " ".join(str(exc).strip("'\"").split())
            raise PreflightError(f"{where}: {model.mjcf}: {text}") from None
        rigid = plant.hydro.rigid[0]
        if not all(math.isfinite(x) and x > 0 for x in rigid):
            raise PreflightError(f"{where}: {model.mjcf}: rigid inertia (m, m, I_z) = {list(rigid)} must be > 0")


def preflight(scn: Any, max_memory: int | None = None, max_steps: int | None = None) -> budget_mod.Budget:
    """Every check before the first step; returns the run's :class:`~auvform_mj.sim.budget.Budget`.

    Args:
        scn: the resolved scenario.
        max_memory, max_steps: limits for :func:`auvform_mj.sim.budget.check`.

    Raises:
        PreflightError: one line.
    """
    check_state(scn)
    check_models(scn)
    from auvform_mj.config.fields import ScenarioError
    from auvform_mj.sim.engine import prepare, select
    from auvform_mj.sim.setup import build, check_actuation
    from auvform_mj.sim.simulate import default_laws

    try:
        check_actuation(scn)  # a fully actuated law on a propeller-and-rudder vehicle (docs/actuation.md)
    except ScenarioError as exc:
        raise PreflightError(str(exc)) from None
    setup = build(scn)
    laws = default_laws(setup)
    select(*laws, "auto", setup)  # the engine's imports (numba, LLVM) map memory: before the rlimit's headroom is read
    try:
        b = budget_mod.check(scn, max_memory, max_steps)
    except budget_mod.BudgetError as exc:
        raise PreflightError(str(exc)) from None
    prepare(setup, *laws)  # as simulate() builds it (the recording allocated), then dropped
    return b
