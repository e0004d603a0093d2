"""Studies: named sets of sweeps with their report, ``auvform study STUDY``.

A study file (``scenarios/studies/*.toml``) lists sweeps; each is exactly an
``auvform sweep`` (a base scenario, ``grid``/``vary`` options, ``samples``,
``seed``) plus ``set``, key paths fixed on the base before sweeping, and the
``report`` axes. Running a study runs every sweep into
``<out>/<sweep name>/`` (default ``renders/studies/<study name>/``) and
writes its figures into ``<out>/<sweep name>/figures/``::

    [study]
    name = "fixed_time"
    description = "..."

    [[sweeps]]
    name = "initial_error"
    scenario = "paper_case1"
    set = { "scenario.duration" = 30.0 }
    grid = ["controller.kind=nfftsm,pd,smc,ntsm"]
    report = { x = "init_error_planar_m", group = "controller.kind" }

``report`` may also list ``y``, per-follower columns drawn against ``x``
(``y = ["formation_error_rms_m"]``), and ``facet``, a column whose values
get one panel each in those figures.
"""

from __future__ import annotations

import copy
import difflib
import tomllib
from collections.abc import Callable
from pathlib import Path

from auvform_mj.config.resources import shipped_studies
from auvform_mj.sweeps import sweep as sweep_mod

_SWEEP_KEYS = {"name", "scenario", "description", "set", "grid", "vary", "samples", "seed", "report"}


class StudyError(ValueError):
    """A malformed study file; one line naming the key."""


def locate(spec: str) -> Path:
    p = Path(spec)
    if p.is_file():
        return p
    key = spec[:-5] if spec.endswith(".toml") else spec
    key = key.removeprefix("studies/")
    found = shipped_studies().get(key)
    if found is None:
        raise StudyError(f"{spec}: no such study file or shipped study ({', '.join(shipped_studies())})")
    return found


def load(spec: str) -> tuple[dict, Path]:
    """Read and check a study file; returns ``(study, path)``."""
    path = locate(spec)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise StudyError(f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise StudyError(f"{path}: {exc.strerror or exc}") from None
    if set(data) - {"study", "sweeps"} or "study" not in data or not data.get("sweeps"):
        raise StudyError(f"{path}: expected a [study] table and one or more [[sweeps]]")
    if not isinstance(data["study"].get("name"), str):
        raise StudyError(f"{path}: study.name: missing or not a string")
    names = set()
    for i, sw in enumerate(data["sweeps"]):
        unknown = set(sw) - _SWEEP_KEYS
        if unknown:
            raise StudyError(
                f"{path}: sweeps[{i}].{sorted(unknown)[0]}: unknown key; expected one of {sorted(_SWEEP_KEYS)}"
            )
        if not isinstance(sw.get("name"), str) or not isinstance(sw.get("scenario"), str):
            raise StudyError(f"{path}: sweeps[{i}]: needs a name and a scenario")
        if sw["name"] in names:
            raise StudyError(f"{path}: sweeps[{i}].name = {sw['name']!r}: duplicate sweep name")
        names.add(sw["name"])
    return data, path


def sweep_names(study: dict) -> list[str]:
    """The names of a loaded study's sweeps, in file order."""
    return [sw["name"] for sw in study["sweeps"]]


def check_only(studies: list[tuple[dict, Path]], only: list[str] | None) -> None:
    """Refuse an ``--only`` name that no sweep of these studies has (one line listing theirs)."""
    known = [n for study, _ in studies for n in sweep_names(study)]
    for name in only or ():
        if name not in known:
            close = difflib.get_close_matches(name, known, 1)
            hint = f"did you mean {close[0]!r}? " if close else ""
            where = ", ".join(str(path) for _, path in studies)
            raise StudyError(f"--only {name}: no such sweep in {where}; {hint}its sweeps: {', '.join(known)}")


def base_scenario(sw: dict, study_dir: Path) -> sweep_mod.Base:
    """The base of one sweep: its scenario as written, with ``set`` applied before resolution
    (so that defaults copied from a set key follow it, as for the sweep's own keys)."""
    spec = sw["scenario"]
    cand = study_dir / spec
    base = sweep_mod.Base.load(cand if cand.is_file() else spec)
    raw = copy.deepcopy(base.raw)
    for key, value in sw.get("set", {}).items():
        sweep_mod.check_leaf(base.resolved, key)
        sweep_mod.set_raw(raw, base.resolved, key, value)
    raw["scenario"]["name"] = f"{base.name}_{sw['name']}"
    return sweep_mod.Base.of(raw, base.base_dir)


def run(
    spec: str,
    out: Path | None = None,
    workers: int | None = None,
    only: list[str] | None = None,
    log: Callable[[str], None] = print,
    resume: bool = False,
) -> tuple[Path, int]:
    """Run every (or the ``only``) sweep of a study and write its figures.

    Args:
        resume: finish the sweeps an interrupted run left (a complete one is not run again).

    Returns:
        The study folder, and the worst :func:`~auvform_mj.sweeps.sweep.exit_status`
        of its sweeps (5 over 1 over 0).
    """
    from auvform_mj.sweeps import report as report_mod  # matplotlib: only when figures are drawn

    study, path = load(spec)
    check_only([(study, path)], only)
    name = study["study"]["name"]
    out = Path(out) if out else Path("renders") / "studies" / name
    status = sweep_mod.EXIT_OK
    for sw in study["sweeps"]:
        if only and sw["name"] not in only:
            continue
        base = base_scenario(sw, path.parent)
        folder, summary = sweep_mod.sweep(
            base,
            sw.get("vary", []),
            sw.get("grid", []),
            sw.get("samples"),
            sw.get("seed", 0),
            out / sw["name"],
            workers=workers,
            progress=True,
            resume=resume,
        )
        log(sweep_mod.summary_text(summary, folder))
        status = worst(status, sweep_mod.exit_status(summary))
        rep = sw.get("report", {})
        written, notes = report_mod.report(
            folder, rep.get("x", report_mod.DEFAULT_X), rep.get("group"), rep.get("y", ()), rep.get("facet")
        )
        for p in written:
            log(f"  figure: {p}")
        for note in notes:
            log(f"  note: {note}")
    return out, status


def worst(a: int, b: int) -> int:
    """The more serious of two sweep exit statuses: no result (5), then diverged (1), then ok (0)."""
    order = (sweep_mod.EXIT_OK, sweep_mod.EXIT_DIVERGED, sweep_mod.EXIT_NO_RESULT)
    return max(a, b, key=order.index)
