"""Whether some sample of a sweep reads each varied key.

A law's gains are read only by that law: ``controller.pd.kp`` by
``controller.kind = "pd"``, the paper controller's ``controller.lambda4`` by
``nfftsm``, the paper observer's ``observer.gamma1`` by ``observer.kind =
"paper"``, ``observer.accel_free.k1`` by ``accel_free``. Varying a gain of a law
that no sample selects changes nothing, so a sweep doing that is refused
before anything runs, unless it also varies the law's ``kind`` so that some
sample selects it.

A stage is read the same way: ``[actuation]`` changes the thrusters and fins
of the vehicles that have them, and vehicles with ideal actuation ignore it,
so varying ``actuation.*`` while every sample's vehicles are ideal is refused
too, unless the sweep varies a vehicle's ``model``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from auvform_mj.sweeps.options import Grid, SweepSpecError, Vary, linked, parse_path

#: The scenario tables whose keys belong to the law ``<table>.kind`` selects.
LAW_TABLES = ("controller", "observer")


def law_of(path: str, resolved: dict) -> tuple[str, str] | None:
    """``(table, law)`` of the law that alone reads key path ``path``, or ``None`` (every sample reads it)."""
    from auvform_mj.config.schema import gains_keys
    from auvform_mj.laws import registry

    tokens = parse_path(path)
    table = tokens[0]
    if table not in LAW_TABLES or len(tokens) < 2 or not isinstance(tokens[1], str):
        return None
    key = tokens[1]
    for name in registry.builtin_names(table):
        spec = registry.get(table, name)
        if spec.inline and key in gains_keys(spec.gains):
            return table, name  # the paper's laws keep their gains in the table itself
    if isinstance(resolved[table].get(key), dict):
        return table, key  # a law's own sub-table [<table>.<law>]
    return None


def kinds(table: str, resolved: dict, options: Sequence[Grid | Vary]) -> list:
    """Every ``<table>.kind`` some sample selects: the varied values, else the base's one."""
    for opt in options:
        if f"{table}.kind" in linked(opt.key):
            return list(opt.values) if isinstance(opt, Grid) else list(opt.dist.args)
    return [resolved[table]["kind"]]


def models(resolved: dict, options: Sequence[Grid | Vary]) -> list[str]:
    """Every vehicle model some sample flies: the base's, and the values of varied ``vehicles[i].model``."""
    out = [v["model"] for v in resolved["vehicles"]]
    for opt in options:
        if any(k.startswith("vehicles[") and k.endswith("].model") for k in linked(opt.key)):
            values = opt.values if isinstance(opt, Grid) else opt.dist.args
            out += [v for v in values if isinstance(v, str)]
    return list(dict.fromkeys(out))


def _all_ideal(names: list[str], base_dir: Path | None) -> bool:
    from auvform_mj.config.resources import ModelError, load_vehicle_model, resolve_model_path

    try:
        return all(load_vehicle_model(resolve_model_path(m, base_dir)).ideal for m in names)
    except ModelError:
        return False  # a model that does not load: the sample's own check names it


def check_read(resolved: dict, vary: Sequence[Vary], grid: Sequence[Grid], base_dir: Path | None = None) -> None:
    """Refuse (one line) a varied key that the law or stage of every sample does not read."""
    options: list[Grid | Vary] = [*grid, *vary]
    for opt in options:
        flag = "--grid" if isinstance(opt, Grid) else "--vary"
        for path in linked(opt.key):
            if path.startswith("actuation.") and _all_ideal(flown := models(resolved, options), base_dir):
                raise SweepSpecError(
                    f"{flag} {opt.text}: {path} changes only thrusters and fins, and every sample flies vehicles "
                    f"with ideal actuation ({', '.join(flown)}), so it would change nothing; fly a vehicle model "
                    "with thrusters (vehicles[i].model), or vary another key"
                )
            owner = law_of(path, resolved)
            if owner is None:
                continue
            table, law = owner
            selected = kinds(table, resolved, options)
            if law not in selected:
                now = " or ".join(repr(k) for k in selected)
                raise SweepSpecError(
                    f"{flag} {opt.text}: {path} is read only by {table}.kind = {law!r}, but every sample runs "
                    f"{table}.kind = {now}, so it would change nothing; vary a key of that law, or {table}.kind too"
                )
