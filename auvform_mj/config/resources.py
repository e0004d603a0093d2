"""Where the shipped models and scenarios live, and how a vehicle model file is read.

In a wheel they sit inside the package (``auvform_mj/models``,
``auvform_mj/scenarios``); in a source checkout or an editable install they
are the top-level ``models/`` and ``scenarios/`` folders.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from auvform_mj.config.text import TextError, read_toml

_PKG = Path(__file__).resolve().parent.parent  # the auvform_mj package


def _find(name: str) -> Path:
    for cand in (_PKG / name, _PKG.parent / name):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"shipped folder '{name}' not found beside {_PKG}")


def models_dir() -> Path:
    """Folder of the shipped MJCF vehicles, their coefficients and the scene."""
    return _find("models")


def scenarios_dir() -> Path:
    """Folder of the shipped scenario files."""
    return _find("scenarios")


def shipped_scenarios() -> dict[str, Path]:
    """Shipped scenarios by name (file stem); study files (``studies/``) are not scenarios."""
    return {p.stem: p for p in sorted(scenarios_dir().glob("*.toml"))}


class ModelError(ValueError):
    """A vehicle model file is missing or malformed."""


@dataclass(frozen=True)
class VehicleModel:
    """One vehicle type: its MJCF and the hydrodynamic coefficients kept beside it.

    Attributes:
        name: model name.
        mjcf: path of the MJCF file (rigid-body mass and inertia live there).
        added: added mass ``(-X_u', -Y_v', -N_r')``, positive, shape ``(3,)``.
        d_lin: ``(-X_u, -Y_v, -N_r)``, shape ``(3,)``.
        d_quad: ``(-X_u|u|, -Y_v|v|, -N_r|r|)``, shape ``(3,)``.
        source: provenance of the numbers.
        max_thrust: the file's ``[limits] max_thrust`` ``(3,)`` (N, N, N m), or
            ``None``; used where a scenario asks for ``thrust_limit = "model"``.
    """

    name: str
    mjcf: Path
    added: np.ndarray
    d_lin: np.ndarray
    d_quad: np.ndarray
    source: str
    max_thrust: np.ndarray | None = None


def resolve_model_path(model: str, base_dir: Path | None = None) -> Path:
    """A shipped model name (``default_auv``) or a path to a vehicle ``.toml``."""
    shipped = models_dir() / f"{model}.toml"
    if "/" not in model and "\\" not in model and not model.endswith(".toml"):
        if shipped.is_file():
            return shipped
        names = ", ".join(sorted(p.stem for p in models_dir().glob("*.toml")))
        raise ModelError(f"unknown vehicle model '{model}' (shipped: {names}; or give a path to a .toml)")
    path = Path(model)
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    _regular_file(path, "vehicle model file")
    return path.resolve()


def _regular_file(path: Path, what: str) -> None:
    """Raise :class:`ModelError` unless ``path`` is (or links to) a regular file."""
    if path.is_dir():
        raise ModelError(f"{what} {path} is a directory")
    if not path.exists():
        raise ModelError(f"{what} not found: {path}")
    if not path.is_file():
        raise ModelError(f"{what} {path} is not a regular file")


def load_vehicle_model(path: Path) -> VehicleModel:
    """Read a vehicle model ``.toml`` (see ``models/default_auv.toml``).

    Every coefficient must be a finite number <= 0 and ``mjcf`` must name a
    file beside it; the MJCF itself is compiled by the plant
    (:func:`auvform_mj.sim.preflight.check_models` does it before a run).
    """
    try:
        data = read_toml(path, "vehicle model")
    except TextError as exc:
        raise ModelError(str(exc)) from None

    def num(table: str, key: str) -> float:
        try:
            val = data[table][key]
        except (KeyError, TypeError):
            raise ModelError(f"{path}: missing {table}.{key}") from None
        if isinstance(val, bool) or not isinstance(val, (int, float)) or not math.isfinite(val):
            raise ModelError(f"{path}: {table}.{key} = {val!r}: expected a finite number")
        if val > 0:
            raise ModelError(f"{path}: {table}.{key} = {val!r}: hydrodynamic derivatives are <= 0")
        return -float(val)

    for table in ("added_mass", "damping"):
        if table not in data:
            raise ModelError(f"{path}: missing table [{table}] of hydrodynamic derivatives")
        if not isinstance(data[table], dict):
            raise ModelError(f"{path}: {table} = {data[table]!r}: expected a table of hydrodynamic derivatives")
    for key in ("mjcf", "name", "source"):
        if key in data and not isinstance(data[key], str):
            raise ModelError(f"{path}: {key} = {data[key]!r}: expected a string")
    mjcf = path.parent / data.get("mjcf", f"{path.stem}.xml")
    try:
        _regular_file(mjcf, "mjcf file")
    except ModelError as exc:
        raise ModelError(f"{path}: {exc}") from None
    return VehicleModel(
        name=data.get("name", path.stem),
        mjcf=mjcf,
        added=np.array([num("added_mass", k) for k in ("X_udot", "Y_vdot", "N_rdot")]),
        d_lin=np.array([num("damping", k) for k in ("X_u", "Y_v", "N_r")]),
        d_quad=np.array([num("damping", k) for k in ("X_uu", "Y_vv", "N_rr")]),
        source=data.get("source", ""),
        max_thrust=_max_thrust(path, data),
    )


def _max_thrust(path: Path, data: dict) -> np.ndarray | None:
    limits = data.get("limits", {})
    if not isinstance(limits, dict):
        raise ModelError(f"{path}: limits = {limits!r}: expected a table with max_thrust")
    lim = limits.get("max_thrust")
    if lim is None:
        return None
    if (
        not isinstance(lim, list)
        or len(lim) != 3
        or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) and x > 0 for x in lim)
    ):
        raise ModelError(f"{path}: limits.max_thrust = {lim!r}: expected three positive numbers")
    return np.array(lim, dtype=float)
