"""The closed loop: one function that runs a resolved scenario.

Each physics step ``k`` (time ``t = k h``):

    sensed state -> formation reference -> observer -> controller
      -> actuator faults and limits -> disturbance -> hydrodynamic forces -> mj_step

The controller runs every ``control_every`` physics steps (zero-order hold in
between). Recording is an observer of the loop: samples every
``output.log_every`` steps, starting at ``t = 0``, go to a preallocated
:class:`Recording` and to optional sinks; nothing recorded feeds back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, NamedTuple, Optional

import numpy as np

from .bounds import settling_bounds
from .controller import ControllerParams, nfftsm_control
from .hydrodynamics import Hydrodynamics, earth_frame_drift, earth_to_body_force
from .baselines import NTSMParams, PDParams, SMCParams, ntsm_control, pd_control, smc_control
from .observer import (
    AccelFreeParams,
    ObserverParams,
    accel_free_init,
    accel_free_update,
    observer_init,
    observer_update,
)
from .plant import FormationPlant, VehicleSpec
from .primitives import rotate_t, wrap_angle
from .reference import ApfParams, HarmonicSeries, apf_flow, desired_states
from .resources import load_vehicle_model, resolve_model_path
from .scenario import AXES, CHANNELS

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


class Diverged(RuntimeError):
    """The state became non-finite; carries the time and vehicle."""


@dataclass(frozen=True)
class FaultSchedule:
    """Actuator faults of eq. (12): ``tau = E(t) tau_A + tau_bar(t)``.

    ``E`` and ``tau_bar`` are piecewise constant in the step index; a change
    "after t0" applies from the first step ``k`` with ``k h > t0``.

    Attributes:
        steps: sorted step indices where something changes, ``(K,)``.
        effectiveness, bias: values from each change on, ``(K + 1, n, 3)``
            (entry 0 holds the values at step 0).
    """

    steps: np.ndarray
    effectiveness: np.ndarray
    bias: np.ndarray

    @classmethod
    def from_vehicles(cls, faults: list[dict], h: float) -> "FaultSchedule":
        events = []
        for i, f in enumerate(faults):
            for e in f["events"]:
                events.append((first_step_after(e["after"], h), i, CHANNELS.index(e["channel"]), e))
        steps = sorted({s for s, *_ in events})
        eff = np.zeros((len(steps) + 1, len(faults), 3))
        bias = np.zeros_like(eff)
        eff[0] = [f["effectiveness"] for f in faults]
        bias[0] = [f["bias"] for f in faults]
        for j, s in enumerate(steps, start=1):
            eff[j], bias[j] = eff[j - 1], bias[j - 1]
            for s2, i, c, e in events:
                if s2 == s:
                    eff[j, i, c] = e.get("effectiveness", eff[j, i, c])
                    bias[j, i, c] = e.get("bias", bias[j, i, c])
        return cls(np.array(steps, dtype=np.int64), eff, bias)

    def index(self, k: int) -> int:
        """Which entry is active at step ``k``."""
        return int(np.searchsorted(self.steps, k, side="right"))


def first_step_after(t0: float, h: float) -> int:
    """Smallest ``k`` with ``k h > t0``, robust to ``t0/h`` landing a hair off an integer."""
    q = t0 / h
    if abs(q - round(q)) <= 1e-9 * max(1.0, abs(q)):
        q = round(q)
    return int(math.floor(q)) + 1


@dataclass
class Setup:
    """Everything a run needs, built once from a resolved scenario."""

    scenario: dict
    plant: FormationPlant
    nominal: Hydrodynamics
    observer: ObserverParams
    accel_free: AccelFreeParams
    controller: ControllerParams
    apf: ApfParams
    leader_path: HarmonicSeries
    disturbance: HarmonicSeries
    faults: FaultSchedule
    names: list[str]
    roles: list[str]
    leader: int
    followers: np.ndarray
    h: float
    n_steps: int

    @property
    def bounds(self) -> dict[str, float]:
        return settling_bounds(self.observer, self.controller)


def _params(cls, table: dict):
    return cls(**{k: v for k, v in table.items() if k in cls.__dataclass_fields__})


def build(scn: dict) -> Setup:
    """Compile the plant and parameter objects of a resolved scenario."""
    sc = scn["scenario"]
    vehicles = scn["vehicles"]
    specs = []
    for v in vehicles:
        model = load_vehicle_model(resolve_model_path(v["model"]))
        lim = None if v["thrust_limit"] == "none" else v["thrust_limit"]
        specs.append(VehicleSpec(v["name"], model, lim))
    plant = FormationPlant(specs, sc["timestep"], scn["disturbance"]["current"])
    roles = [v["role"] for v in vehicles]
    fr = scn["formation"]
    return Setup(
        scenario=scn,
        plant=plant,
        nominal=plant.hydro.scaled(scn["uncertainty"]["nominal_scale"]),
        observer=_params(ObserverParams, scn["observer"]),
        accel_free=_params(AccelFreeParams, scn["observer"]["accel_free"]),
        controller=_params(ControllerParams, scn["controller"]),
        apf=ApfParams(fr["a"], fr["b"], fr["c"], fr["follower_repulsion"]),
        leader_path=HarmonicSeries.from_terms([scn["leader_path"][a] for a in AXES]),
        disturbance=HarmonicSeries.from_terms([scn["disturbance"][a] for a in AXES]),
        faults=FaultSchedule.from_vehicles([v["faults"] for v in vehicles], sc["timestep"]),
        names=[v["name"] for v in vehicles],
        roles=roles,
        leader=roles.index("leader"),
        followers=np.array([i for i, r in enumerate(roles) if r == "follower"], dtype=np.intp),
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


def make_controller(table: dict, paper: ControllerParams) -> Callable:
    """``control(x1, x2, d_hat, F, eta_d'') -> (u, s)`` for ``controller.kind``."""
    kind = table["kind"]
    if kind == "nfftsm":
        return lambda *a: nfftsm_control(paper, *a)
    laws = {"pd": (PDParams, pd_control), "smc": (SMCParams, smc_control), "ntsm": (NTSMParams, ntsm_control)}
    cls, law = laws[kind]
    p = _params(cls, table[kind])
    return lambda *a: law(p, *a)


class Sensors:
    """Sensed pose and velocity (SPEC §11): white noise given as a density
    (per-sample sigma = density x sqrt(sample rate)) and a velocity sensor
    that samples at ``sensors.velocity_rate`` and holds in between. Seeded by
    ``scenario.seed``; inactive (exact state) by default."""

    def __init__(self, scn: dict, n: int):
        sen, sc = scn["sensors"], scn["scenario"]
        h, ce = sc["timestep"], sc["control_every"]
        rate = sen["velocity_rate"]
        self.vel_every = round(1.0 / (rate * h)) if rate > 0 else ce
        self.sigma_pose = np.asarray(sen["pose_noise"]) * np.sqrt(1.0 / (h * ce))
        self.sigma_vel = np.asarray(sen["velocity_noise"]) * np.sqrt(1.0 / (h * self.vel_every))
        self.pose_on, self.vel_on = bool(self.sigma_pose.any()), bool(self.sigma_vel.any())
        self.active = self.pose_on or self.vel_on or self.vel_every != ce
        self.rng = np.random.default_rng(sc["seed"])
        self.n = n
        self.held = None

    def read(self, k: int, eta: np.ndarray, eta_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensed ``(eta, eta')`` at physics step ``k`` (a control step), each ``(n, 3)``."""
        if not self.active:
            return eta, eta_dot
        eta_s = eta + self.sigma_pose * self.rng.standard_normal((self.n, 3)) if self.pose_on else eta
        if self.held is None or k % self.vel_every == 0:
            noise = self.sigma_vel * self.rng.standard_normal((self.n, 3)) if self.vel_on else 0.0
            self.held = eta_dot + noise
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
    def allocate(cls, names, roles, n_samples: int) -> "Recording":
        n = len(names)
        return cls(list(names), list(roles), np.zeros(n_samples), {k: np.zeros((n_samples, n, 3)) for k in SERIES})

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded part (``count`` samples) in the run-folder layout."""
        out = {"t": self.t[: self.count], "names": np.array(self.names), "roles": np.array(self.roles)}
        out.update({k: v[: self.count] for k, v in self.series.items()})
        return out


Sink = Callable[[int, float, dict], None]
_HUGE = 1e10  # mjMAXVAL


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
        scn: resolved scenario (:func:`auvform_mj.scenario.load`).
        progress: called with the fraction done, about 200 times a run.
        sinks: called as ``sink(index, t, sample)`` after each recorded sample
            (``sample`` maps each :data:`SERIES` name to an ``(N, 3)`` view);
            they must not modify it.
        setup: a prebuilt :func:`build` result (default: built here).

    Returns:
        ``(recording, setup)``. ``recording.diverged`` is ``None`` or a dict
        with ``t``, ``vehicle`` and ``message``; samples up to it are kept.
    """
    S = setup or build(scn)
    plant, nom = S.plant, S.nominal
    n, h = len(S.names), S.h
    ce = scn["scenario"]["control_every"]
    le = scn["output"]["log_every"]
    hc = h * ce
    n_steps = S.n_steps
    rec = Recording.allocate(S.names, S.roles, n_steps // le + 1)
    eta0 = np.array([v["eta0"] for v in scn["vehicles"]], dtype=float)
    etad0 = np.array([v["eta_dot0"] for v in scn["vehicles"]], dtype=float)
    plant.set_state(eta0, etad0)
    delta = np.array([scn["vehicles"][i]["offset"] for i in S.followers], dtype=float).reshape(-1, 2)
    m_hat = nom.mass
    fidx, fnext = 0, (S.faults.steps[0] if len(S.faults.steps) else None)
    eff, bias = S.faults.effectiveness[0], S.faults.bias[0]
    obs_state = None
    observer = make_observer(scn["observer"]["kind"], S.observer, S.accel_free)
    control = make_controller(scn["controller"], S.controller)
    sensors = Sensors(scn, n)
    tau_cmd = np.zeros((n, 3))
    every = max(1, (n_steps + 1) // 200)
    has_dist = not S.disturbance.is_zero

    for k in range(n_steps + 1):
        t = k * h
        if fnext is not None and k >= fnext:
            fidx = S.faults.index(k)
            eff, bias = S.faults.effectiveness[fidx], S.faults.bias[fidx]
            fnext = S.faults.steps[fidx] if fidx < len(S.faults.steps) else None
        eta, eta_dot = plant.state()
        psi = eta[:, 2]
        if k % ce == 0:
            # Sensing (SPEC §11): what the controller may use.
            eta_s, eta_dot_s = sensors.read(k, eta, eta_dot)
            psi_s = eta_s[:, 2]
            # Formation reference (SPEC §5).
            lead = S.leader_path.evaluate(t, 2)
            if len(delta):
                d1, d2 = apf_flow(delta, S.apf)
            else:
                d1 = d2 = delta
            eta_d, eta_d_dot, eta_d_ddot = desired_states(lead, delta, d1, d2, S.followers, n)
            x1 = eta_s - eta_d
            x1[:, 2] = wrap_angle(x1[:, 2])
            x2 = eta_dot_s - eta_d_dot
            F = earth_frame_drift(nom, psi_s, rotate_t(psi_s, eta_dot_s))
            # Observer: d_hat_0 = 0, then the discrete update (SPEC §6, §12).
            if obs_state is None:
                obs_state = observer.init(x2)
                d_hat = np.zeros((n, 3))
            else:
                d_hat, obs_state = observer.update(obs_state, x2, hc)
            u, s = control(x1, x2, d_hat, F, eta_d_ddot)
            obs_state = obs_state._replace(g_prev=u - F - eta_d_ddot)
            tau_cmd = earth_to_body_force(m_hat, psi_s, u)  # tau_A = M_hat R^T u
            delta = delta + hc * d1  # APF offsets, forward Euler at the control rate
        tau_applied = plant.clip(eff * tau_cmd + bias)  # eq. (12)
        if has_dist:
            w = S.disturbance.evaluate(t, 0)[0]
            tau_d = earth_to_body_force(m_hat, psi, np.broadcast_to(w, (n, 3)))  # SPEC §4
        else:
            tau_d = np.zeros((n, 3))
        recording = k % le == 0
        # MuJoCo zeroes a control or resets its state when a value is non-finite
        # or beyond mjMAXVAL (1e10), so stop before that and name the vehicle.
        mag = np.nan_to_num(np.abs(tau_applied), nan=np.inf).max(axis=1)
        if mag.max() > _HUGE:
            rec.diverged = _diverged(t, S.names[int(np.argmax(mag))], "thrust command is non-finite or huge")
            break
        force = plant.step(tau_applied, tau_d)
        if plant.diverged() or not np.isfinite(force).all():
            mag = np.nan_to_num(np.abs(force), nan=np.inf).max(axis=1)
            rec.diverged = _diverged(t, S.names[int(np.argmax(mag))], "state became non-finite")
            break
        if recording:
            j = rec.count
            qacc = plant.acceleration()
            if sensors.active:
                # Record the true errors; the controller saw the sensed ones.
                x1_true = eta - eta_d
                x1_true[:, 2] = wrap_angle(x1_true[:, 2])
                x2_true = eta_dot - eta_d_dot
                F_true = earth_frame_drift(nom, psi, rotate_t(psi, eta_dot))
            else:
                x1_true, x2_true, F_true = x1, x2, F
            sample = {
                "eta": eta,  # pre-step state (plant.state() returns copies)
                "eta_dot": eta_dot,
                "nu": rotate_t(psi, eta_dot),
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
            for key, val in sample.items():
                rec.series[key][j] = val
            rec.count = j + 1
            for sink in sinks:
                sink(j, t, sample)
        if progress is not None and k % every == 0:
            progress(k / n_steps)
    if progress is not None:
        progress(1.0)
    return rec, S
