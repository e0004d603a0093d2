"""Scenario files: schema, defaults, validation and the resolved form.

A scenario is a TOML file. :func:`load` parses it, checks every key against
:data:`SCHEMA`, fills the documented defaults and returns the *resolved*
scenario, a plain nested dict that :func:`dumps` writes back as TOML and that
re-runs the same thing. Bad input raises :class:`ScenarioError`, whose message
names the key path and the offending value in one line.

Defaults: the paper's gains (SPEC §8) and leader path, no disturbance, no
faults, 20 % model uncertainty, semi-implicit Euler at 1 ms, control every
physics step, recording at 100 Hz. See ``scenarios/README.md`` for the
full key list.
"""

from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path
from typing import Any, Callable

from auvform_mj.config.resources import ModelError, load_vehicle_model, models_dir, resolve_model_path, shipped_scenarios

_REQUIRED = object()
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
CHANNELS = ("surge", "sway", "yaw")
AXES = ("x", "y", "psi")


class ScenarioError(ValueError):
    """Invalid scenario input; ``str()`` is the one-line message for users."""


def _fmt(v: Any) -> str:
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, dict):
        return "{...}"
    return repr(v) if not isinstance(v, list) or len(v) <= 6 else "[...]"


def _fail(path: str, value: Any, why: str) -> None:
    raise ScenarioError(f"{path} = {_fmt(value)}: {why}")


# ----------------------------------------------------------------- value checks
def _number(path: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        _fail(path, v, "expected a number")
    if not math.isfinite(v):
        _fail(path, v, "must be finite")
    return float(v)


def _integer(path: str, v: Any) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        _fail(path, v, "expected an integer")
    return int(v)


def _string(path: str, v: Any) -> str:
    if not isinstance(v, str):
        _fail(path, v, "expected a string")
    return v


def _boolean(path: str, v: Any) -> bool:
    if not isinstance(v, bool):
        _fail(path, v, "expected true or false")
    return v


def _vector(n: int) -> Callable[[str, Any], list[float]]:
    def check(path: str, v: Any) -> list[float]:
        if not isinstance(v, list) or len(v) != n:
            _fail(path, v, f"expected a list of {n} numbers")
        return [_number(f"{path}[{i}]", x) for i, x in enumerate(v)]

    return check


def positive(path: str, v: float) -> None:
    if not v > 0:
        _fail(path, v, "must be > 0")


def _nonneg(path: str, v: float) -> None:
    if v < 0:
        _fail(path, v, "must be >= 0")


def _unit_open(path: str, v: float) -> None:
    if not 0.0 < v < 1.0:
        _fail(path, v, "must lie in (0, 1)")


def _odd(path: str, v: int) -> None:
    if v <= 0 or v % 2 == 0:
        _fail(path, v, "must be a positive odd integer")


def _even(path: str, v: int) -> None:
    if v <= 0 or v % 2 == 1:
        _fail(path, v, "must be a positive even integer")


def _one_of(*options: str) -> Callable[[str, str], None]:
    def check(path: str, v: str) -> None:
        if v not in options:
            _fail(path, v, "must be one of " + ", ".join(repr(o) for o in options))

    return check


class Field:
    """One scalar or vector key: a type check, a default and value checks."""

    def __init__(self, kind: Callable[[str, Any], Any], default: Any = _REQUIRED, *checks: Callable, doc: str = ""):
        self.kind, self.default, self.checks, self.doc = kind, default, checks, doc

    def resolve(self, path: str, v: Any) -> Any:
        val = self.kind(path, v)
        for c in self.checks:
            c(path, val)
        return val


def _sub(fields: dict[str, "Field"]) -> Callable[[str, Any], dict]:
    """A nested table as one field (``[controller.pd]``)."""
    return lambda path, v: _table(path, v, fields)


def _table(path: str, data: Any, fields: dict[str, Field]) -> dict:
    if not isinstance(data, dict):
        _fail(path, data, "expected a table")
    for k, v in data.items():
        if k not in fields:
            _fail(f"{path}.{k}" if path else k, v, "unknown key; expected one of " + ", ".join(fields))
    out = {}
    for k, f in fields.items():
        kp = f"{path}.{k}" if path else k
        if k in data:
            out[k] = f.resolve(kp, data[k])
        elif f.default is _REQUIRED:
            raise ScenarioError(f"{kp}: missing required key")
        else:
            out[k] = copy.deepcopy(f.default)
    return out


# ----------------------------------------------------------------------- schema
def _fast(idx: int, a: float = 0.8, b: float = 10.0, c: int = 2, m: int = 35, n: int = 33, p: int = 9, q: int = 15):
    """Parameters of one fast-gain set (N function and exponents, Lemma 1)."""
    return {
        f"a{idx}": Field(_number, a, _unit_open, doc=f"N{idx}: a in (0, 1)"),
        f"b{idx}": Field(_number, b, positive, doc=f"N{idx}: b > 0"),
        f"c{idx}": Field(_integer, c, _even, doc=f"N{idx}: even integer c"),
        f"m{idx}": Field(_integer, m, _odd, doc=f"k{2 * idx - 1}: odd m > n"),
        f"n{idx}": Field(_integer, n, _odd, doc=f"k{2 * idx - 1}: odd n"),
        f"p{idx}": Field(_integer, p, _odd, doc=f"k{2 * idx}: odd p < q"),
        f"q{idx}": Field(_integer, q, _odd, doc=f"k{2 * idx}: odd q"),
    }


TERM_FIELDS = {
    "c0": Field(_number, 0.0, doc="constant"),
    "c1": Field(_number, 0.0, doc="rate (per s)"),
    "cos": Field(_number, 0.0, doc="amplitude of cos(omega t + phase)"),
    "sin": Field(_number, 0.0, doc="amplitude of sin(omega t + phase)"),
    "omega": Field(_number, 0.0, doc="angular frequency, rad/s"),
    "phase": Field(_number, 0.0, doc="phase, rad"),
}

PAPER_PATH = {
    "x": [{"c1": 0.1}],
    "y": [{"c0": -2.0, "cos": 2.0, "omega": 0.1}],
    "psi": [{"c0": 2.5, "c1": 0.01}],
}


def _terms(path: str, v: Any) -> list[dict]:
    if not isinstance(v, list):
        _fail(path, v, "expected a list of term tables {c0, c1, cos, sin, omega, phase}")
    return [_table(f"{path}[{i}]", t, TERM_FIELDS) for i, t in enumerate(v)]


def _series(default: dict) -> dict[str, Field]:
    return {ax: Field(_terms, _terms(ax, default.get(ax, []))) for ax in AXES}


EVENT_FIELDS = {
    "after": Field(_number, _REQUIRED, _nonneg, doc="takes effect from the first step whose time exceeds this, s"),
    "channel": Field(_string, _REQUIRED, _one_of(*CHANNELS)),
    "effectiveness": Field(_number, None, doc="new e_i (omit to keep)"),
    "bias": Field(_number, None, doc="new bias, N or N m (omit to keep)"),
}


def _events(path: str, v: Any) -> list[dict]:
    if not isinstance(v, list):
        _fail(path, v, "expected a list of fault event tables")
    out = []
    for i, e in enumerate(v):
        ep = f"{path}[{i}]"
        ev = _table(ep, e, EVENT_FIELDS)
        if ev["effectiveness"] is None and ev["bias"] is None:
            _fail(ep, e, "a fault event sets effectiveness, bias or both")
        out.append({k: x for k, x in ev.items() if x is not None})
    return out


FAULT_FIELDS = {
    "effectiveness": Field(_vector(3), [1.0, 1.0, 1.0], doc="E(0) diagonal (surge, sway, yaw)"),
    "bias": Field(_vector(3), [0.0, 0.0, 0.0], doc="tau_bar from t = 0, N, N, N m"),
    "events": Field(_events, [], doc="time-switched changes"),
}


def _faults(path: str, v: Any) -> dict:
    return _table(path, v, FAULT_FIELDS)


def _thrust_limit(path: str, v: Any):
    if v in ("none", "model"):
        return v
    vec = _vector(3)(path, v) if isinstance(v, list) else _fail(path, v, "expected 'none', 'model' or [X, Y, N] > 0")
    for i, x in enumerate(vec):
        positive(f"{path}[{i}]", x)
    return vec


VEHICLE_FIELDS = {
    "name": Field(_string, _REQUIRED, doc="identifier (letters, digits, _)"),
    "role": Field(_string, _REQUIRED, _one_of("leader", "follower")),
    "model": Field(_string, "default_auv", doc="shipped model name or path to a vehicle .toml"),
    "offset": Field(_vector(2), None, doc="followers: initial APF offset delta_i(0) from the leader reference, m"),
    "eta0": Field(_vector(3), None, doc="initial pose (x, y, psi), m, m, rad; default: on its desired pose"),
    "eta_dot0": Field(_vector(3), None, doc="initial earth-frame velocity; default: the leader path's"),
    "thrust_limit": Field(_thrust_limit, "none",
                          doc="'none', 'model' (the vehicle file's max_thrust) or |tau| limits [X, Y, N] (ctrlrange)"),
    "faults": Field(_faults, None, doc="actuator faults; default: the top-level [faults]"),
}

def _in_half_open_unit(path: str, v: float) -> None:
    if not 0.5 < v < 1.0:
        _fail(path, v, "must lie in (0.5, 1)")


def _above_one(path: str, v: float) -> None:
    if not v > 1.0:
        _fail(path, v, "must be > 1")


_AF = (lambda o, e, a, b: {  # SPEC §12 defaults: critically damped at omega = 10 rad/s, e_s = 0.02
    "alpha": a, "beta": b,
    "k1": 2 * o * e ** (1 - a), "k1b": 2 * o * e ** (1 - b),
    "k2": o * o * e ** (2 - 2 * a), "k2b": o * o * e ** (2 - 2 * b),
})(10.0, 0.02, 0.6, 1.2)
ACCEL_FREE_FIELDS = {
    "alpha": Field(_number, _AF["alpha"], _in_half_open_unit, doc="exponent a1 in (1/2, 1)"),
    "beta": Field(_number, _AF["beta"], _above_one, doc="exponent b1 > 1"),
    **{k: Field(_number, _AF[k], positive) for k in ("k1", "k1b", "k2", "k2b")},
}
# Baseline gains from the fair protocol (auvform tune-baselines, paper_case1, 10 s):
# each settles (0.01) in the paper controller's 1.12 s, then stays fixed.
PD_FIELDS = {"kp": Field(_number, 27.282334, positive), "kd": Field(_number, 10.446499, positive)}
SMC_FIELDS = {
    "c": Field(_number, 4.784369, positive),
    "k": Field(_number, 4.784369, positive, doc="reaching gain, m/s^2"),
    "eps": Field(_number, 0.1, positive, doc="boundary layer"),
}
NTSM_FIELDS = {
    "beta": Field(_number, 2.741568, positive),
    "p": Field(_integer, 5, _odd),
    "q": Field(_integer, 3, _odd),
    "k": Field(_number, 2.741568, positive, doc="reaching gain, m/s^2"),
    "eps": Field(_number, 0.05, positive, doc="boundary layer"),
}

SCHEMA: dict[str, dict[str, Field]] = {
    "scenario": {
        "name": Field(_string, _REQUIRED, doc="run name (run folder renders/<name>/)"),
        "description": Field(_string, ""),
        "duration": Field(_number, 100.0, positive, doc="s"),
        "timestep": Field(_number, 0.001, positive, doc="physics step, s (semi-implicit Euler)"),
        "control_every": Field(_integer, 1, positive, doc="physics steps per control update"),
        "seed": Field(_integer, 0, _nonneg),
    },
    "output": {
        "log_every": Field(_integer, 10, positive, doc="physics steps per recorded sample"),
        "settle_tol": Field(_number, 0.01, positive, doc="settling tolerance on max |x1|"),
    },
    "leader_path": _series(PAPER_PATH),
    "disturbance": {
        **_series({}),
        "current": Field(_vector(2), [0.0, 0.0], doc="constant ocean current, earth frame, m/s"),
    },
    "uncertainty": {
        "nominal_scale": Field(_number, 0.8, positive, doc="controller coefficients = scale x true"),
    },
    "formation": {
        "a": Field(_number, 0.1, positive),
        "b": Field(_number, 2.5, positive),
        "c": Field(_number, 3.5, positive),
        "follower_repulsion": Field(_boolean, False),
    },
    "observer": {
        "kind": Field(_string, "paper", _one_of("paper", "accel_free", "none"),
                      doc="'paper' (eqs. 20-29), 'accel_free' (SPEC §12) or 'none' (d_hat = 0)"),
        "gamma1": Field(_number, 2.0, positive),
        "gamma2": Field(_number, 6.0, positive),
        "gamma3": Field(_number, 6.0, positive),
        "lambda1": Field(_number, 0.01, positive),
        "lambda2": Field(_number, 2.0, positive),
        **_fast(1),
        "accel_free": Field(_sub(ACCEL_FREE_FIELDS), _table("observer.accel_free", {}, ACCEL_FREE_FIELDS)),
    },
    "controller": {
        "kind": Field(_string, "nfftsm", _one_of("nfftsm", "pd", "smc", "ntsm"),
                      doc="'nfftsm' (the paper, eqs. 32-37) or a baseline of SPEC §13"),
        "lambda3": Field(_number, 0.01, positive),
        "lambda4": Field(_number, 2.0, positive),
        "lambda5": Field(_number, 0.01, positive),
        "lambda6": Field(_number, 2.0, positive),
        "phi": Field(_number, 0.001, positive),
        **_fast(2),
        **_fast(3),
        "pd": Field(_sub(PD_FIELDS), _table("controller.pd", {}, PD_FIELDS)),
        "smc": Field(_sub(SMC_FIELDS), _table("controller.smc", {}, SMC_FIELDS)),
        "ntsm": Field(_sub(NTSM_FIELDS), _table("controller.ntsm", {}, NTSM_FIELDS)),
    },
    "sensors": {
        "pose_noise": Field(_vector(3), [0.0, 0.0, 0.0], doc="pose noise density, m/sqrt(Hz), rad/sqrt(Hz)"),
        "velocity_noise": Field(_vector(3), [0.0, 0.0, 0.0], doc="velocity noise density, m/s/sqrt(Hz)"),
        "velocity_rate": Field(_number, 0.0, doc="velocity sensor rate, Hz, held between samples; 0: every control step"),
    },
    "faults": FAULT_FIELDS,
}


# ------------------------------------------------------------------ resolution
def resolve(data: dict, base_dir: Path | None = None) -> dict:
    """Validate a parsed scenario and fill defaults.

    Args:
        data: the parsed TOML document.
        base_dir: folder that relative model paths are taken from.

    Returns:
        The resolved scenario (a new dict).

    Raises:
        ScenarioError: with the key path and value of the first problem found.
    """
    if not isinstance(data, dict):
        raise ScenarioError("scenario: expected a TOML document")
    known = list(SCHEMA) + ["vehicles"]
    for k, v in data.items():
        if k not in known:
            _fail(k, v, "unknown table; expected one of " + ", ".join(known))
    out = {sec: _table(sec, data.get(sec, {}), fields) for sec, fields in SCHEMA.items()}
    if not _NAME_RE.match(out["scenario"]["name"]):
        _fail("scenario.name", out["scenario"]["name"], "use letters, digits and _ (starting with a letter)")
    _check_steps(out)
    for sec, idx in (("observer", 1), ("controller", 2), ("controller", 3)):
        t = out[sec]
        if not t[f"m{idx}"] > t[f"n{idx}"]:
            _fail(f"{sec}.m{idx}", t[f"m{idx}"], f"must be > {sec}.n{idx} = {t[f'n{idx}']}")
        if not t[f"p{idx}"] < t[f"q{idx}"]:
            _fail(f"{sec}.p{idx}", t[f"p{idx}"], f"must be < {sec}.q{idx} = {t[f'q{idx}']}")
    nt = out["controller"]["ntsm"]
    if not 1.0 < nt["p"] / nt["q"] < 2.0:
        _fail("controller.ntsm.p", nt["p"], f"p/q must lie in (1, 2) (q = {nt['q']})")
    sen = out["sensors"]
    for key in ("pose_noise", "velocity_noise"):
        for i, x in enumerate(sen[key]):
            _nonneg(f"sensors.{key}[{i}]", x)
    if sen["velocity_rate"] < 0:
        _fail("sensors.velocity_rate", sen["velocity_rate"], "must be >= 0 (0: every control step)")
    if sen["velocity_rate"] > 0:
        period = 1.0 / (sen["velocity_rate"] * out["scenario"]["timestep"])
        ce = out["scenario"]["control_every"]
        if abs(period - round(period)) > 1e-6 * period or round(period) % ce:
            _fail("sensors.velocity_rate", sen["velocity_rate"],
                  f"its period must be a whole number of control periods ({ce} x {out['scenario']['timestep']} s)")
    f = out["formation"]
    if f["a"] >= f["b"] * math.sqrt(f["c"] / 2.0) * math.exp(-0.5):
        _fail("formation.a", f["a"], "too large for formation.b and .c: the APF has no equilibrium distance")
    out["vehicles"] = _vehicles(data.get("vehicles"), out, base_dir)
    return out


def _check_steps(out: dict) -> None:
    sc, h = out["scenario"], out["scenario"]["timestep"]
    n = round(sc["duration"] / h)
    if n < 1 or abs(n * h - sc["duration"]) > 1e-9 * max(1.0, sc["duration"]):
        _fail("scenario.duration", sc["duration"], f"must be a whole number of timesteps ({h} s)")
    if out["output"]["log_every"] % sc["control_every"]:
        _fail(
            "output.log_every",
            out["output"]["log_every"],
            f"must be a multiple of scenario.control_every = {sc['control_every']}",
        )


def _vehicles(raw: Any, out: dict, base_dir: Path | None) -> list[dict]:
    if raw is None:
        raise ScenarioError("vehicles: missing; give at least one [[vehicles]] table (one leader)")
    if not isinstance(raw, list) or not raw:
        _fail("vehicles", raw, "expected one or more [[vehicles]] tables")
    from auvform_mj.core.reference import HarmonicSeries

    lead = HarmonicSeries.from_terms([out["leader_path"][a] for a in AXES]).evaluate(0.0, 1)
    vehicles, names = [], set()
    for i, v in enumerate(raw):
        vp = f"vehicles[{i}]"
        veh = _table(vp, v, VEHICLE_FIELDS)
        name = veh["name"]
        if not _NAME_RE.match(name):
            _fail(f"{vp}.name", name, "use letters, digits and _ (starting with a letter)")
        if name in names:
            _fail(f"{vp}.name", name, "duplicate vehicle name")
        names.add(name)
        if veh["role"] == "follower" and veh["offset"] is None:
            raise ScenarioError(f"{vp}.offset: missing; every follower needs its formation offset [dx, dy]")
        if veh["role"] == "leader" and veh["offset"] is not None:
            _fail(f"{vp}.offset", veh["offset"], "the leader has no offset (it tracks leader_path)")
        if veh["role"] == "follower" and math.hypot(*veh["offset"]) == 0.0:
            _fail(f"{vp}.offset", veh["offset"], "a follower offset must be non-zero")
        try:
            path = resolve_model_path(veh["model"], base_dir)
        except ModelError as exc:
            _fail(f"{vp}.model", veh["model"], str(exc))
        if veh["thrust_limit"] == "model":
            lim = load_vehicle_model(path).max_thrust
            if lim is None:
                _fail(f"{vp}.thrust_limit", "model", f"vehicle model {veh['model']!r} gives no [limits] max_thrust")
            veh["thrust_limit"] = [float(x) for x in lim]  # resolved: the numbers themselves
        if path.parent != models_dir():
            veh["model"] = str(path)  # keep custom models findable from the run folder
        if veh["eta0"] is None:
            off = veh["offset"] or [0.0, 0.0]
            veh["eta0"] = [float(lead[0, 0] + off[0]), float(lead[0, 1] + off[1]), float(lead[0, 2])]
        if veh["eta_dot0"] is None:
            veh["eta_dot0"] = [float(x) for x in lead[1]]
        if veh["faults"] is None:
            veh["faults"] = copy.deepcopy(out["faults"])
        if veh["offset"] is None:
            del veh["offset"]
        vehicles.append(veh)
    leaders = [v["name"] for v in vehicles if v["role"] == "leader"]
    if len(leaders) != 1:
        _fail("vehicles", [v["name"] for v in vehicles], f"need exactly one leader, found {len(leaders)}")
    return vehicles


def params_from(cls, table: dict):
    """A frozen parameter dataclass (``ObserverParams``, ``PDParams``, ...) filled
    from the matching keys of a resolved scenario table."""
    return cls(**{k: table[k] for k in cls.__dataclass_fields__})


def locate(spec: str) -> Path:
    """A scenario path, or the name of a shipped scenario (``paper_case1``)."""
    p = Path(spec)
    if p.is_file():
        return p
    shipped = shipped_scenarios()
    key = spec[:-5] if spec.endswith(".toml") else spec
    if key in shipped:
        return shipped[key]
    raise ScenarioError(f"{spec}: no such scenario file or shipped scenario (see 'auvform list')")


def load(spec: str | Path) -> dict:
    """Read, validate and resolve a scenario file or shipped scenario name."""
    path = locate(str(spec))
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f"{path}: {exc.strerror}") from None
    return resolve(data, path.parent)


# ------------------------------------------------------------------- TOML out
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {v!r} as TOML")


def _is_flat(d: dict) -> bool:
    return all(not isinstance(x, dict) and not (isinstance(x, list) and x and isinstance(x[0], dict)) for x in d.values())


def _dump_table(path: str, d: dict, lines: list[str], header: str) -> None:
    if header:
        lines.append(header)
    subs = []
    for k, v in d.items():
        if isinstance(v, dict):
            subs.append((k, v, False))
        elif isinstance(v, list) and v and isinstance(v[0], dict) and not all(_is_flat(x) for x in v):
            subs.append((k, v, True))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v, many in subs:
        kp = f"{path}.{k}" if path else k
        lines.append("")
        if many:
            for i, item in enumerate(v):
                if i:
                    lines.append("")
                _dump_table(kp, item, lines, f"[[{kp}]]")
        else:
            _dump_table(kp, v, lines, f"[{kp}]")


def dumps(resolved: dict) -> str:
    """The resolved scenario as TOML that :func:`load` reads back to the same dict."""
    lines = ["# Resolved scenario: every default filled in. Re-run with 'auvform run <this file>'."]
    _dump_table("", resolved, lines, "")
    return "\n".join(lines) + "\n"
