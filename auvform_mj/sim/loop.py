"""The closed loop: one loop that runs one resolved scenario or a batch of them.

Each physics step ``k`` (time ``t = k h``):

    sensed state -> formation reference -> observer -> controller
      -> actuator faults and limits -> disturbance -> hydrodynamic forces -> mj_step

The controller runs every ``control_every`` physics steps (zero-order hold in
between). Recording is an observer of the loop: samples every
``output.log_every`` steps, starting at ``t = 0``, go to a preallocated
:class:`Recording` and to optional sinks; nothing recorded feeds back.

:func:`simulate_many` runs several compatible scenarios (same time grid,
observer and controller kinds) as one vectorised loop over all their
vehicles, MuJoCo stepping them in chunks; :func:`simulate` is its one-scenario
case, so single and batched runs share every line of the dynamics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Optional

import numpy as np

from auvform_mj.core.faults import FaultSchedule
from auvform_mj.laws.bounds import scenario_bounds
from auvform_mj.laws.controllers.nfftsm import ControllerParams, nfftsm_control
from auvform_mj.core.hydrodynamics import Hydrodynamics, earth_frame_drift, earth_to_body_force
from auvform_mj.laws.controllers.baselines import NTSMParams, PDParams, SMCParams, ntsm_control, pd_control, smc_control
from auvform_mj.laws.observers.paper import (
    AccelFreeParams,
    ObserverParams,
    accel_free_init,
    accel_free_update,
    observer_init,
    observer_update,
)
from auvform_mj.sim.plant import FormationPlant, PlantGroup, VehicleSpec
from auvform_mj.core.primitives import rotate_t, wrap_angle
from auvform_mj.core.reference import ApfParams, HarmonicBatch, HarmonicSeries, apf_flow, desired_states
from auvform_mj.config.resources import load_vehicle_model, resolve_model_path
from auvform_mj.config.scenario import AXES, CHANNELS

#: Per-vehicle series recorded every sample, each ``(T, N, 3)``: name -> meaning.
SERIES = {
    "eta": "pose (x, y, psi), earth frame, m m rad (heading unwrapped)",
    "eta_dot": "velocity, earth frame, m/s m/s rad/s",
    "nu": "velocity (u, v, r), body frame",
    "eta_d": "desired pose, earth frame",
    "eta_d_dot": "desired velocity, earth frame",
    "eta_d_ddot": "desired acceleration, earth frame",
    "x1": "true position error eta - eta_d, heading wrapped to (-pi, pi] (eq. 19)",
    "x2": "true velocity error eta' - eta_d' (eq. 19)",
    "s": "sliding variable S (eq. 32; a baseline's own s)",
    "d_hat": "observer estimate of the composite disturbance, m/s^2 (eq. 29)",
    "d_true": "composite disturbance, qacc - u + F (true state), same step (SPEC §6)",
    "u": "control in acceleration units, earth frame (eqs. 36-37)",
    "tau_cmd": "controller command tau_A = M_hat R^T u, body frame, N N N.m",
    "tau_applied": "delivered wrench E tau_A + tau_bar (after limits), body frame",
    "eta_sensed": "pose the controller sensed (SPEC §11; equals eta without sensor noise)",
    "eta_dot_sensed": "earth-frame velocity the controller sensed (noise, sample-and-hold)",
}


def _stacked(cls, tables: list[dict], rows: np.ndarray):
    """One parameter object for many formations: a field that differs between
    them becomes a per-row ``(len(rows), 1)`` array (``rows``: formation of each row)."""
    vals = {}
    for k in cls.__dataclass_fields__:
        col = [t[k] for t in tables]
        vals[k] = col[0] if all(c == col[0] for c in col) else np.asarray(col, dtype=float)[rows][:, None]
    return cls(**vals)


#: Scenario keys that must agree for scenarios to share one batched loop.
BATCH_KEYS = (
    ("scenario", "timestep"), ("scenario", "duration"), ("scenario", "control_every"),
    ("output", "log_every"), ("observer", "kind"), ("controller", "kind"), ("sensors", "velocity_rate"),
)


def batch_key(scn: dict) -> tuple:
    """Scenarios with equal keys can run in one :func:`simulate_many` batch (with
    ``formation.follower_repulsion`` off, or alone)."""
    return tuple(scn[a][b] for a, b in BATCH_KEYS) + (scn["formation"]["follower_repulsion"],)


@dataclass
class Setup:
    """Everything a run (or a batch of runs) needs, built once from resolved scenarios.

    Vehicles of all formations are concatenated; ``form`` gives each one's
    formation. Parameters that differ between formations are per-vehicle
    ``(n, 1)`` arrays (see :func:`_stacked`).
    """

    scenarios: list[dict]
    plant: PlantGroup
    nominal: Hydrodynamics
    observer: ObserverParams
    accel_free: AccelFreeParams
    controller: ControllerParams
    controller_tables: list[dict]
    apf: ApfParams
    leader_path: HarmonicBatch
    disturbance: HarmonicBatch
    faults: FaultSchedule
    names: list[str]
    roles: list[str]
    form: np.ndarray
    leader: int
    followers: np.ndarray
    h: float
    n_steps: int

    @property
    def scenario(self) -> dict:
        return self.scenarios[0]

    @property
    def bounds(self) -> dict[str, float]:
        """Fixed-time bounds of the first (or only) scenario."""
        return self.bounds_of(0)

    def bounds_of(self, f: int) -> dict[str, float]:
        return scenario_bounds(self.scenarios[f])

    def members(self, f: int) -> np.ndarray:
        """Vehicle rows of formation ``f``."""
        return np.nonzero(self.form == f)[0]


def build(scn: dict | list[dict], chunk_bodies: int = 30) -> Setup:
    """Compile the plant(s) and parameter objects of one or several resolved scenarios.

    Args:
        scn: a resolved scenario, or a list of compatible ones (:func:`batch_key`).
        chunk_bodies: most vehicles per MuJoCo model (formations are not split).
    """
    scns = [scn] if isinstance(scn, dict) else list(scn)
    keys = {batch_key(s) for s in scns}
    if len(keys) > 1:
        raise ValueError("scenarios in one batch must share " + ", ".join(".".join(k) for k in BATCH_KEYS))
    if len(scns) > 1 and scns[0]["formation"]["follower_repulsion"]:
        raise ValueError("follower repulsion couples a formation's followers: run such scenarios one at a time")
    sc = scns[0]["scenario"]
    plants, chunk, chunk_current, names, roles, form = [], [], [], [], [], []
    for f, s in enumerate(scns):
        specs, cur = [], []
        for v in s["vehicles"]:
            model = load_vehicle_model(resolve_model_path(v["model"]))
            lim = None if v["thrust_limit"] == "none" else v["thrust_limit"]
            # Unique MuJoCo names across a batch; a single run keeps the plain names.
            specs.append(VehicleSpec(v["name"] if len(scns) == 1 else f"f{f}_{v['name']}", model, lim))
            cur.append(s["disturbance"]["current"])
            names.append(v["name"])
            roles.append(v["role"])
            form.append(f)
        if chunk and len(chunk) + len(specs) > chunk_bodies:
            plants.append(FormationPlant(chunk, sc["timestep"], np.array(chunk_current)))
            chunk, chunk_current = [], []
        chunk += specs
        chunk_current += cur
    plants.append(FormationPlant(chunk, sc["timestep"], np.array(chunk_current)))
    plant = PlantGroup(plants)
    form = np.array(form, dtype=np.intp)
    follower_rows = np.array([i for i, r in enumerate(roles) if r == "follower"], dtype=np.intp)
    scale = np.array([s["uncertainty"]["nominal_scale"] for s in scns])
    fr = [s["formation"] for s in scns]
    apf_rows = form[follower_rows]
    return Setup(
        scenarios=scns,
        plant=plant,
        nominal=plant.hydro.scaled(scale[form][:, None] if len(set(scale)) > 1 else scale[0]),
        observer=_stacked(ObserverParams, [s["observer"] for s in scns], form),
        accel_free=_stacked(AccelFreeParams, [s["observer"]["accel_free"] for s in scns], form),
        controller=_stacked(ControllerParams, [s["controller"] for s in scns], form),
        controller_tables=[s["controller"] for s in scns],
        apf=_stacked(ApfParams, [{**f, "follower_repulsion": f["follower_repulsion"]} for f in fr], apf_rows),
        leader_path=HarmonicBatch([HarmonicSeries.from_terms([s["leader_path"][a] for a in AXES]) for s in scns]),
        disturbance=HarmonicBatch([HarmonicSeries.from_terms([s["disturbance"][a] for a in AXES]) for s in scns]),
        faults=FaultSchedule.from_vehicles([v for s in scns for v in s["vehicles"]], sc["timestep"]),
        names=names,
        roles=roles,
        form=form,
        leader=roles.index("leader"),
        followers=follower_rows,
        h=sc["timestep"],
        n_steps=round(sc["duration"] / sc["timestep"]),
    )


class _Observer(NamedTuple):
    init: Callable[[np.ndarray], tuple]
    update: Callable[[tuple, np.ndarray, float], tuple[np.ndarray, tuple]]


class _NoState(NamedTuple):
    g_prev: Optional[np.ndarray] = None


def make_observer(kind: str, paper: ObserverParams, accel_free: AccelFreeParams) -> _Observer:
    """The disturbance observer of a scenario: ``paper`` (SPEC §6), ``accel_free``
    (SPEC §12) or ``none`` (``d_hat = 0``, the paper's controller without observer)."""
    if kind == "paper":
        return _Observer(observer_init, lambda st, x2, h: observer_update(paper, st, x2, h))
    if kind == "accel_free":
        return _Observer(accel_free_init, lambda st, x2, h: accel_free_update(accel_free, st, x2, h))
    if kind == "none":
        return _Observer(lambda x2: _NoState(), lambda st, x2, h: (np.zeros_like(x2), st))
    raise ValueError(f"unknown observer kind {kind!r}")


def make_controller(tables: list[dict], paper: ControllerParams, rows: np.ndarray) -> Callable:
    """``control(x1, x2, d_hat, F, eta_d'') -> (u, s)`` for ``controller.kind``.

    Args:
        tables: the ``controller`` table of each formation (one kind for all).
        paper: the paper controller's (stacked) gains.
        rows: formation of each vehicle row.
    """
    kind = tables[0]["kind"]
    if kind == "nfftsm":
        return lambda *a: nfftsm_control(paper, *a)
    laws = {"pd": (PDParams, pd_control), "smc": (SMCParams, smc_control), "ntsm": (NTSMParams, ntsm_control)}
    cls, law = laws[kind]
    p = _stacked(cls, [t[kind] for t in tables], rows)
    return lambda *a: law(p, *a)


class Sensors:
    """Sensed pose and velocity (SPEC §11): white noise given as a density
    (per-sample sigma = density x sqrt(sample rate)) and a velocity sensor
    that samples at ``sensors.velocity_rate`` and holds in between. Each
    formation draws from its own generator seeded by its ``scenario.seed``, so
    a batched run senses exactly what the same scenario senses alone.
    Inactive (exact state) by default."""

    def __init__(self, scns: list[dict], form: np.ndarray):
        sc = scns[0]["scenario"]
        h, ce = sc["timestep"], sc["control_every"]
        rate = scns[0]["sensors"]["velocity_rate"]
        self.vel_every = round(1.0 / (rate * h)) if rate > 0 else ce
        dens_p = np.array([s["sensors"]["pose_noise"] for s in scns])[form]
        dens_v = np.array([s["sensors"]["velocity_noise"] for s in scns])[form]
        self.sigma_pose = dens_p * np.sqrt(1.0 / (h * ce))
        self.sigma_vel = dens_v * np.sqrt(1.0 / (h * self.vel_every))
        self.pose_on, self.vel_on = bool(self.sigma_pose.any()), bool(self.sigma_vel.any())
        self.active = self.pose_on or self.vel_on or self.vel_every != ce
        self.rngs = [np.random.default_rng(s["scenario"]["seed"]) for s in scns]
        self.counts = np.bincount(form, minlength=len(scns))
        self.held = None

    def _normal(self) -> np.ndarray:
        # Formations are contiguous in vehicle order; each draws its own block.
        return np.concatenate([g.standard_normal((c, 3)) for g, c in zip(self.rngs, self.counts)])

    def read(self, k: int, eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensed ``(eta, eta')`` at physics step ``k`` (a control step), each ``(n, 3)``."""
        if not self.active:
            return eta, eta_dot
        eta_s = eta + self.sigma_pose * self._normal() if self.pose_on else eta
        if self.held is None or k % self.vel_every == 0:
            self.held = eta_dot + self.sigma_vel * self._normal() if self.vel_on else eta_dot
        return eta_s, self.held


@dataclass
class Recording:
    """Samples of a run: ``t`` ``(T,)`` and each of :data:`SERIES` ``(T, N, 3)``."""

    names: list[str]
    roles: list[str]
    t: np.ndarray
    series: dict[str, np.ndarray]
    count: int = 0
    diverged: Optional[dict] = None
    extras: dict = field(default_factory=dict)

    @classmethod
    def allocate(cls, names, roles, n_samples: int, keys=tuple(SERIES)) -> "Recording":
        n = len(names)
        return cls(list(names), list(roles), np.zeros(n_samples), {k: np.zeros((n_samples, n, 3)) for k in keys})

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded part (``count`` samples) in the run-folder layout."""
        out = {"t": self.t[: self.count], "names": np.array(self.names), "roles": np.array(self.roles)}
        out.update({k: v[: self.count] for k, v in self.series.items()})
        return out


Sink = Callable[[int, float, dict], None]
_HUGE = 1e10  # mjMAXVAL: MuJoCo zeroes a control or resets its state beyond it


def _diverged(t: float, vehicle: str, what: str) -> dict:
    return {"t": t, "vehicle": vehicle, "message": f"diverged at t = {t:.3f} s: {what} (vehicle {vehicle}); run stopped"}


def simulate(
    scn: dict,
    progress: Optional[Callable[[float], None]] = None,
    sinks: tuple[Sink, ...] = (),
    setup: Optional[Setup] = None,
) -> tuple[Recording, Setup]:
    """Run a resolved scenario to its end or to divergence.

    Args:
        scn: resolved scenario (:func:`auvform_mj.config.scenario.load`).
        progress: called with the fraction done, about 200 times a run.
        sinks: called as ``sink(index, t, sample)`` after each recorded sample
            (``sample`` maps each :data:`SERIES` name to an ``(N, 3)`` array);
            they must not modify it.
        setup: a prebuilt :func:`build` result (default: built here).

    Returns:
        ``(recording, setup)``. ``recording.diverged`` is ``None`` or a dict
        with ``t``, ``vehicle`` and ``message``; samples up to it are kept.
    """
    S = setup or build(scn)
    return _run(S, progress, sinks)[0], S


def simulate_many(
    scns: list[dict],
    progress: Optional[Callable[[float], None]] = None,
    chunk_bodies: int = 30,
    series: Optional[tuple[str, ...]] = None,
) -> tuple[list[Recording], Setup]:
    """Run compatible resolved scenarios (:func:`batch_key`) as one vectorised loop.

    Each formation diverges on its own: it is then frozen (state zeroed, no
    forces) and its recording ends there, while the others go on.

    Args:
        scns: resolved scenarios.
        progress: as for :func:`simulate`.
        chunk_bodies: most vehicles per MuJoCo model.
        series: the :data:`SERIES` to record (default all); a sweep that only
            needs its metrics records fewer and so fits more formations in memory.

    Returns:
        One :class:`Recording` per scenario, in order, and the shared setup
        (``setup.bounds_of(i)`` gives scenario ``i``'s bounds).
    """
    unknown = set(series or ()) - set(SERIES)
    if unknown:
        raise ValueError(f"unknown series {sorted(unknown)}; expected some of {list(SERIES)}")
    S = build(scns, chunk_bodies)
    return _run(S, progress, (), tuple(series) if series else tuple(SERIES)), S


def _run(S: Setup, progress, sinks, keys: tuple[str, ...] = tuple(SERIES)) -> list[Recording]:
    """The loop of :func:`simulate` and :func:`simulate_many`."""
    scns, plant, nom = S.scenarios, S.plant, S.nominal
    n, h, F = len(S.names), S.h, len(scns)
    ce = scns[0]["scenario"]["control_every"]
    le = scns[0]["output"]["log_every"]
    hc = h * ce
    n_steps = S.n_steps
    rec = Recording.allocate(S.names, S.roles, n_steps // le + 1, keys)
    eta0 = np.array([v["eta0"] for s in scns for v in s["vehicles"]], dtype=float)
    etad0 = np.array([v["eta_dot0"] for s in scns for v in s["vehicles"]], dtype=float)
    plant.set_state(eta0, etad0)
    delta = np.array(
        [v["offset"] for s in scns for v in s["vehicles"] if v["role"] == "follower"], dtype=float
    ).reshape(-1, 2)
    m_hat = nom.mass
    fidx, fnext = 0, (S.faults.steps[0] if len(S.faults.steps) else None)
    eff, bias = S.faults.effectiveness[0], S.faults.bias[0]
    obs_state = None
    observer = make_observer(scns[0]["observer"]["kind"], S.observer, S.accel_free)
    control = make_controller(S.controller_tables, S.controller, S.form)
    sensors = Sensors(scns, S.form)
    tau_cmd = np.zeros((n, 3))
    every = max(1, (n_steps + 1) // 200)
    has_dist = not S.disturbance.is_zero
    # Per-formation bookkeeping: a diverged formation is frozen and stops recording.
    alive = np.ones(n, dtype=bool)
    ended: list[Optional[dict]] = [None] * F
    counts = [0] * F
    zero3 = np.zeros((n, 3))

    for k in range(n_steps + 1):
        t = k * h
        if fnext is not None and k >= fnext:
            fidx = S.faults.index(k)
            eff, bias = S.faults.effectiveness[fidx], S.faults.bias[fidx]
            fnext = S.faults.steps[fidx] if fidx < len(S.faults.steps) else None
        eta, eta_dot = plant.state()
        psi = eta[:, 2]
        nu = rotate_t(psi, eta_dot)  # body-frame velocity: drift, forcing and record share it
        if k % ce == 0:
            # Sensing (SPEC §11): what the controller may use.
            eta_s, eta_dot_s = sensors.read(k, eta, eta_dot)
            psi_s = eta_s[:, 2]
            # Formation reference (SPEC §5).
            lead = S.leader_path.evaluate(t, 2)[:, S.form]
            if len(delta):
                d1, d2 = apf_flow(delta, S.apf)
            else:
                d1 = d2 = delta
            eta_d, eta_d_dot, eta_d_ddot = desired_states(lead, delta, d1, d2, S.followers)
            x1 = eta_s - eta_d
            x1[:, 2] = wrap_angle(x1[:, 2])
            x2 = eta_dot_s - eta_d_dot
            F_nom = earth_frame_drift(nom, psi_s, rotate_t(psi_s, eta_dot_s) if sensors.active else nu)
            # Observer: d_hat_0 = 0, then the discrete update (SPEC §6, §12).
            if obs_state is None:
                obs_state = observer.init(x2)
                d_hat = np.zeros((n, 3))
            else:
                d_hat, obs_state = observer.update(obs_state, x2, hc)
            u, s = control(x1, x2, d_hat, F_nom, eta_d_ddot)
            obs_state = obs_state._replace(g_prev=u - F_nom - eta_d_ddot)
            tau_cmd = earth_to_body_force(m_hat, psi_s, u)  # tau_A = M_hat R^T u
            delta = delta + hc * d1  # APF offsets, forward Euler at the control rate
        tau_applied = plant.clip(eff * tau_cmd + bias)  # eq. (12)
        if has_dist:
            w = S.disturbance.evaluate(t, 0)[0][S.form]
            tau_d = earth_to_body_force(m_hat, psi, w)  # SPEC §4
        else:
            tau_d = zero3
        force = plant.hydro_force(psi, nu, tau_applied, tau_d)
        # MuJoCo zeroes a control or resets its whole state when a value is
        # non-finite or beyond mjMAXVAL, so catch it here, per formation.
        bad = ~(np.abs(tau_applied) <= _HUGE).all(axis=1) | ~(np.abs(force) <= _HUGE).all(axis=1)
        bad &= alive
        if bad.any():
            for f in np.unique(S.form[bad]):
                rows = S.members(f)
                mag = np.nan_to_num(np.abs(tau_applied[rows]) + np.abs(force[rows]), nan=np.inf).max(axis=1)
                who = S.names[rows[int(np.argmax(mag))]]
                what = "thrust command is non-finite or huge" if not (np.abs(tau_applied[rows]) <= _HUGE).all() \
                    else "state became non-finite"
                ended[f] = _diverged(t, who, what)
                alive[rows] = False
            if not alive.any():
                break
            # Freeze the diverged formations: at rest at the origin, no forces.
            eta, eta_dot = np.where(alive[:, None], eta, 0.0), np.where(alive[:, None], eta_dot, 0.0)
            plant.set_state(eta, eta_dot)
        if not alive.all():
            tau_applied = np.where(alive[:, None], tau_applied, 0.0)
            force = np.where(alive[:, None], force, 0.0)
        recording = k % le == 0
        plant.advance(tau_applied, force)
        # MuJoCo's own flags cost ~1 us per model; reading them before each
        # record is enough: a reset state is never recorded, the run stops there.
        if (recording or k == n_steps) and plant.diverged():
            # Only reachable if the checks above missed a value MuJoCo rejects.
            for f in range(F):
                if ended[f] is None:
                    ended[f] = _diverged(t, "?", "MuJoCo rejected the state")
            break
        if recording:
            j = rec.count
            qacc = plant.acceleration()
            if sensors.active:
                # Record the true errors; the controller saw the sensed ones.
                x1_true = eta - eta_d
                x1_true[:, 2] = wrap_angle(x1_true[:, 2])
                x2_true = eta_dot - eta_d_dot
                F_true = earth_frame_drift(nom, psi, nu)
            else:
                x1_true, x2_true, F_true = x1, x2, F_nom
            sample = {
                "eta": eta,  # pre-step state (plant.state() returns copies)
                "eta_dot": eta_dot,
                "nu": nu,
                "eta_d": eta_d,
                "eta_d_dot": eta_d_dot,
                "eta_d_ddot": eta_d_ddot,
                "x1": x1_true,
                "x2": x2_true,
                "s": s,
                "d_hat": d_hat,
                "d_true": qacc - u + F_true,
                "u": u,
                "tau_cmd": tau_cmd,
                "tau_applied": tau_applied,
                "eta_sensed": eta_s,
                "eta_dot_sensed": eta_dot_s,
            }
            rec.t[j] = t
            for key, series in rec.series.items():
                series[j] = sample[key]
            rec.count = j + 1
            for f in range(F):
                if ended[f] is None:
                    counts[f] = j + 1
            for sink in sinks:
                sink(j, t, sample)
        if progress is not None and k % every == 0:
            progress(k / n_steps)
    if progress is not None:
        progress(1.0)
    if F == 1:
        rec.diverged = ended[0]
        return [rec]
    out = []
    for f in range(F):
        rows = S.members(f)
        c = counts[f]
        r = Recording([S.names[i] for i in rows], [S.roles[i] for i in rows], rec.t[:c].copy(),
                      {k: v[:c, rows] for k, v in rec.series.items()}, c, ended[f])
        out.append(r)
    return out
