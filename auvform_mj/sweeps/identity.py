"""What makes two sweeps the same sweep, so that one may resume the other.

A sweep is its *content*, never the path it was spelled by: the base scenario
as written and resolved, the bytes of every file its vehicles are built from
(each vehicle ``.toml``, its MJCF, every file that MJCF includes or loads, and
the scene), the option values as parsed (``uniform(1,3)`` and ``uniform(1, 3)``
are one option), the engine and the package version. :func:`parts` names each
piece by its hash; :func:`fingerprint` hashes them all; :func:`what_changed`
says in one line which piece differs between two sweeps.
"""

from __future__ import annotations

import hashlib
import json
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from auvform_mj.config.resources import ModelError, load_vehicle_model, models_dir, resolve_model_path
from auvform_mj.sweeps.options import Grid, Vary
from auvform_mj.sweeps.reads import models


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _doc_sha(doc: Any) -> str:
    return _sha(json.dumps(doc, sort_keys=True, default=str).encode())


def _mjcf_files(path: Path, seen: dict[str, Path]) -> None:
    """``path`` and, recursively, every file its ``file=`` attributes name (includes, meshes, textures)."""
    key = str(path.resolve())
    if key in seen:
        return
    seen[key] = path
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return  # hashed as it is (or as missing); the plant says what is wrong when it loads
    compiler = root.find("compiler")
    dirs = [path.parent] + [
        path.parent / compiler.get(a, "")
        for a in ("assetdir", "meshdir", "texturedir")
        if compiler is not None and compiler.get(a)
    ]
    for el in root.iter():
        name = el.get("file")
        if not name:
            continue
        found = next((d / name for d in dirs if (d / name).is_file()), dirs[0] / name)
        if el.tag == "include":
            _mjcf_files(found, seen)
        else:
            seen.setdefault(str(found.resolve()), found)


def model_files(models: Iterable[str], base_dir: Path | None = None) -> list[Path]:
    """Every file the vehicle models ``models`` (shipped names or paths) and the scene are built from."""
    seen: dict[str, Path] = {}
    _mjcf_files(models_dir() / "scene.xml", seen)
    for model in dict.fromkeys(models):
        try:
            path = resolve_model_path(model, base_dir)
            seen.setdefault(str(path.resolve()), path)
            _mjcf_files(load_vehicle_model(path).mjcf, seen)
        except ModelError:
            continue  # a model that does not load: the scenario's own check names it
    return list(seen.values())


def _file_sha(path: Path) -> str:
    try:
        return _sha(path.read_bytes())
    except OSError as exc:
        return f"unreadable: {exc.strerror or exc}"


def parts(
    raw: dict,
    resolved: dict,
    base_dir: Path | None,
    vary: Sequence[Vary],
    grid: Sequence[Grid],
    samples: int | None,
    seed: int,
    engine: str,
) -> dict:
    """The pieces of a sweep's identity, each as a hash (module docstring)."""
    from auvform_mj import __version__
    from auvform_mj.sweeps.rows import SCHEMA_VERSION

    flown = models(resolved, [*grid, *vary])  # a varied model brings its files too
    chosen = {
        "grid": [[g.key, list(g.values)] for g in grid],
        "vary": [[v.key, v.dist.kind, list(v.dist.args)] for v in vary],
        "samples": samples,
        "seed": seed,
    }
    return {
        "version": f"{__version__} (rows v{SCHEMA_VERSION})",
        "scenario": _doc_sha({"raw": raw, "resolved": resolved}),
        "models": {str(p): _file_sha(p) for p in model_files(flown, base_dir)},
        "options": _doc_sha(chosen),
        "engine": engine,
    }


def fingerprint(pieces: dict) -> str:
    """One hash of :func:`parts`."""
    return _doc_sha(pieces)


def what_changed(old: dict | None, new: dict) -> str:
    """Which piece of the sweep differs, in words ("another scenario or other options" when unknown)."""
    if not isinstance(old, dict):
        return "another scenario or other options (the folder does not record which)"
    if old.get("version") != new["version"]:
        return f"auvform_mj {old.get('version')} wrote it, this is {new['version']}"
    was, now = old.get("models") or {}, new["models"]
    for path in now:
        if path in was and was[path] != now[path]:
            return f"the model file {path} has changed since"
    if set(was) != set(now):
        gone, added = sorted(set(was) - set(now)), sorted(set(now) - set(was))
        return "other model files (" + ", ".join([f"was {p}" for p in gone] + [f"now {p}" for p in added]) + ")"
    if old.get("scenario") != new["scenario"]:
        return "another base scenario (its content differs)"
    if old.get("options") != new["options"]:
        return "other --vary/--grid/--samples/--seed options"
    if old.get("engine") != new["engine"]:
        return f"another engine (was {old.get('engine')}, now {new['engine']})"
    return "another scenario or other options"
