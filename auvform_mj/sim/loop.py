"""The closed loop as named stages: sense, reference, observe, control, actuate, disturb, physics, record.

Each physics step ``k`` (time ``t = k h``), in the manner of dm_control's
small hooks, :class:`Loop` calls:

- on a control step (every ``control_every`` physics steps; zero-order hold
  in between), :meth:`Loop.control_step`: **sense** (:mod:`.stages.sense`),
  **link** (only with ``[communication]``: the followers' leader estimates,
  :mod:`.stages.link`), **reference** (:mod:`.stages.reference`), errors ``x1, x2`` (eq. 19) and the
  nominal drift ``F`` (eq. 13), **observe** (:mod:`.stages.observe`) and
  **control** (:mod:`.stages.control`);
- every step, :meth:`Loop.physics_step`: **actuate** (faults and limits,
  :mod:`.stages.actuate`), **disturb** (:mod:`.stages.disturb`), the
  hydrodynamic forces and ``mj_step`` through the plant (the one MuJoCo door),
  with the divergence guard (:mod:`.stages.guard`) in front of MuJoCo;
- every ``log_every`` steps, :meth:`Loop.record`: the sample goes to the
  preallocated :class:`~auvform_mj.sim.recording.Recording` and to the sinks;
  nothing recorded feeds back.

A batch of compatible formations runs as one vectorised loop over all their
vehicles (MuJoCo steps them in chunks); a single run is its one-formation
case, so single and batched runs share every line of the dynamics.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from auvform_mj.core.hydrodynamics import earth_frame_drift
from auvform_mj.core.primitives import rotate, rotate_t, wrap_angle
from auvform_mj.core.reference import CourseHeading
from auvform_mj.laws.protocols import Controller, LawContext, LawInput, Observer
from auvform_mj.sim.hulls import HullMonitor
from auvform_mj.sim.recording import (  # noqa: F401 (SERIES: re-exported)
    ACTUATION_SERIES,
    ALL_SERIES,
    LINK_SERIES,
    SERIES,
    Recording,
    Sink,
)
from auvform_mj.sim.setup import Setup
from auvform_mj.sim.stages.actuate import Actuators, ThrusterStage
from auvform_mj.sim.stages.control import ControlStage
from auvform_mj.sim.stages.disturb import Disturbance
from auvform_mj.sim.stages.guard import DivergenceGuard
from auvform_mj.sim.stages.link import Link
from auvform_mj.sim.stages.observe import ObserveStage
from auvform_mj.sim.stages.reference import FormationReference
from auvform_mj.sim.stages.sense import Sensors

Progress = Callable[[float], None]


def law_context(setup: Setup) -> LawContext:
    """What the laws of a run may know (:class:`~auvform_mj.laws.protocols.LawContext`)."""
    return LawContext(
        setup.nominal, setup.thrust_limit(), setup.h * setup.control_every, tuple(setup.names), tuple(setup.roles)
    )


def errors(eta: np.ndarray, eta_dot: np.ndarray, eta_d: np.ndarray, eta_d_dot: np.ndarray):
    """``x1 = eta - eta_d`` (heading wrapped to (-pi, pi]) and ``x2 = eta' - eta_d'`` (eq. 19), each ``(n, 3)``."""
    x1 = eta - eta_d
    x1[:, 2] = wrap_angle(x1[:, 2])
    return x1, eta_dot - eta_d_dot


class Loop:
    """One run (or batch) of the closed loop; its stages hold all evolving state."""

    def __init__(self, setup: Setup, controller: Controller, observer: Observer, keys: Sequence[str]):
        self.setup, self.plant, self.nominal = setup, setup.plant, setup.nominal
        context = law_context(setup)
        self.period = context.control_period
        self.sensors = Sensors(setup.scenarios, setup.form)
        self.reference = FormationReference(
            setup.leader_path,
            setup.apf,
            setup.initial_offsets(),
            setup.form,
            setup.followers,
            self.period,
            setup.frame,
            setup.heading,
        )
        # A batch shares one kind of link (batch_key): all formations have [communication] or none.
        lead_path = CourseHeading(setup.leader_path) if setup.heading == "course" else setup.leader_path
        self.link = Link(setup.scenarios, lead_path, self.period) if setup.scenario.communication else None
        keys = [k for k in keys if self.link is not None or k not in LINK_SERIES]
        self.observe = ObserveStage(observer, context)
        self.control = ControlStage(controller, context)
        self.actuators = Actuators(setup.faults, setup.plant.ctrl_lo, setup.plant.ctrl_hi)
        self.disturbance = Disturbance(setup.disturbance, setup.form, setup.nominal.mass)
        self.guard = DivergenceGuard(setup.names, setup.form, len(setup.scenarios))
        # Actuation (docs/actuation.md): thrusters and fins, and the observer's input.
        bank = setup.actuators
        self.thrusters = (
            None
            if bank is None
            else ThrusterStage(
                bank,
                setup.plant.ideal,
                setup.plant.ctrl_lo,
                setup.plant.ctrl_hi,
                setup.plant.current,
                setup.h,
                self.period,
                self.control.underactuated,
            )
        )
        self.achievable = setup.scenario.observer.input == "achievable"
        self.tau_ach: np.ndarray | None = None
        widths: dict[str, int] = {}
        keys = tuple(k for k in keys if k not in ACTUATION_SERIES)
        if bank is not None or self.achievable:
            keys += tuple(ACTUATION_SERIES) if bank is not None else ("tau_achievable",)
            widths = {k: bank.width for k in ("thrust_cmd", "thrust", "actuator_force")} if bank is not None else {}
        self.rec = Recording.allocate(setup.names, setup.roles, setup.n_steps // setup.log_every + 1, keys, widths)
        setup.plant.restore_hulls()  # a setup run before may have retired an ended formation's hulls
        self.hulls = HullMonitor(setup.plant, setup.h, len(self.rec.t))  # contacts, clearance, peak acceleration
        self.counts = [0] * len(setup.scenarios)  # samples recorded per formation
        self.tau_cmd = np.zeros((len(setup.names), 3))
        self.ctl: dict = {}  # the latest control step's values, held between control steps

    def control_step(self, k: int, t: float, eta: np.ndarray, eta_dot: np.ndarray, nu: np.ndarray) -> None:
        """Sense, reference, observe and control at physics step ``k``."""
        eta_s, eta_dot_s = self.sensors.read(k, eta, eta_dot)
        psi_s = eta_s[:, 2]
        lead = (
            None
            if self.link is None
            else self.link.receive(k // self.setup.control_every, t, eta_s, eta_dot_s, self.ctl)
        )
        eta_d, eta_d_dot, eta_d_ddot = self.reference.desired(t, lead)
        x1, x2 = errors(eta_s, eta_dot_s, eta_d, eta_d_dot)
        nu_s = rotate_t(psi_s, eta_dot_s) if self.sensors.active else nu
        F = earth_frame_drift(self.nominal, psi_s, nu_s)
        d_hat = self.observe.estimate(x2, self.period)
        state = (
            LawInput(eta_s, eta_dot_s, nu_s, eta_d, eta_d_dot, eta_d_ddot, x1, x2, d_hat, F)
            if self.control.underactuated
            else None
        )
        u, s, self.tau_cmd = self.control.command(t, x1, x2, d_hat, F, eta_d_ddot, psi_s, state)
        if self.thrusters is not None:
            self.tau_ach = self.thrusters.allocate(self.tau_cmd, nu_s)
        elif self.achievable:
            self.tau_ach = np.clip(self.tau_cmd, self.plant.ctrl_lo, self.plant.ctrl_hi)
        # The observer's known input: the command (the paper's), or what the actuators can deliver.
        u_known = rotate(psi_s, self.tau_ach / self.nominal.mass) if self.achievable else u  # type: ignore[operator]
        self.observe.known_input(u_known, F, eta_d_ddot)
        self.ctl = dict(
            eta_sensed=eta_s,
            eta_dot_sensed=eta_dot_s,
            eta_d=eta_d,
            eta_d_dot=eta_d_dot,
            eta_d_ddot=eta_d_ddot,
            x1=x1,
            x2=x2,
            F=F,
            d_hat=d_hat,
            u=u,
            s=s,
            u_known=u_known,
        )

    def physics_step(self, k: int, t: float, eta: np.ndarray, eta_dot: np.ndarray, nu: np.ndarray):
        """Actuate, disturb and step MuJoCo; returns ``tau_applied``, or ``None`` when every formation has ended."""
        psi = eta[:, 2]
        self.actuators.at_step(k)
        if self.thrusters is None:
            tau = self.actuators.deliver(self.tau_cmd)
            tau_act = ctrl = None
        else:  # thrusters and fins deliver their wrench; eq. (12) acts on it (docs/actuation.md)
            tau_thr = self.thrusters.deliver(nu, psi)
            tau = self.actuators.deliver(np.where(self.plant.ideal[:, None], self.tau_cmd, tau_thr))
            tau_act, ctrl = np.where(self.plant.ideal[:, None], tau, tau_thr), self.thrusters.force
        force = self.plant.hydro_force(psi, nu, tau, self.disturbance.wrench(t, psi), tau_act)
        if self.guard.check(t, tau, force):
            if self.guard.all_ended:
                return None
            # Freeze the ended formations: at rest at the origin, no forces, hulls that collide no more.
            self.plant.set_state(self.guard.mask(eta), self.guard.mask(eta_dot))
            self.plant.retire_hulls(self.guard.alive)
        if self.guard.any_ended:
            tau, force = self.guard.mask(tau), self.guard.mask(force)
            if ctrl is not None:
                ctrl = np.where(self.guard.alive[:, None], ctrl, 0.0)
        self.plant.advance(tau, force, ctrl)
        self.hulls.after_step(k)
        return tau

    def rejected(self, t: float, eta: np.ndarray, eta_dot: np.ndarray) -> bool:
        """MuJoCo's own flags (~1 us per model; read before each record is enough:
        a reset state is never recorded, the run stops there). The vehicle named
        is the one with the largest state before the step (``eta``, ``eta_dot``):
        after it, MuJoCo has already reset the state."""
        if not self.plant.diverged():
            return False
        mag = np.nan_to_num(np.abs(eta) + np.abs(eta_dot), nan=np.inf).max(axis=1)
        who = [
            self.setup.names[rows[int(np.argmax(mag[rows]))]]
            for rows in map(self.setup.members, range(len(self.counts)))
        ]
        self.guard.end_all(t, "MuJoCo rejected the state (non-finite or beyond 1e10)", who)
        return True

    def record(self, t: float, eta, eta_dot, nu, tau_applied, sinks: Sequence[Sequence[Sink]]) -> None:
        """Store one sample of the true state and the latest control values."""
        c = self.ctl
        if self.sensors.active:  # record the true errors; the controller saw the sensed ones
            x1, x2 = errors(eta, eta_dot, c["eta_d"], c["eta_d_dot"])
            F = earth_frame_drift(self.nominal, eta[:, 2], nu)
        else:
            x1, x2, F = c["x1"], c["x2"], c["F"]
        sample = {
            "eta": eta,
            "eta_dot": eta_dot,
            "nu": nu,  # pre-step state (plant.state() returns copies)
            "eta_d": c["eta_d"],
            "eta_d_dot": c["eta_d_dot"],
            "eta_d_ddot": c["eta_d_ddot"],
            "x1": x1,
            "x2": x2,
            "s": c["s"],
            "d_hat": c["d_hat"],
            "d_true": self.plant.acceleration() - c["u_known"] + F,
            "u": c["u"],
            "tau_cmd": self.tau_cmd,
            "tau_applied": tau_applied,
            "eta_sensed": c["eta_sensed"],
            "eta_dot_sensed": c["eta_dot_sensed"],
        }
        if self.link is not None:
            sample.update(self.link.sample(eta, c["eta_d"]))
        if self.tau_ach is not None:
            sample["tau_achievable"] = self.tau_ach
        if self.thrusters is not None:
            sample.update(self.thrusters.sample())
        j = self.rec.store(t, sample)
        self.hulls.sample(j)
        for f, e in enumerate(self.guard.ended):
            if e is None:
                self.counts[f] = j + 1
        if len(sinks) == 1:
            for sink in sinks[0]:
                sink(j, t, sample)
            return
        for f, own in enumerate(sinks):  # a batch: each run's sinks see only its vehicles, while it runs
            if own and self.guard.ended[f] is None:
                rows = self.setup.members(f)
                part = {key: v[rows] for key, v in sample.items()}
                for sink in own:
                    sink(self.counts[f] - 1, t, part)

    def run(self, progress: Progress | None, sinks: Sequence[Sequence[Sink]]) -> list[Recording]:
        """Step to the end or until every formation has ended; one recording per formation."""
        setup, h, n_steps = self.setup, self.setup.h, self.setup.n_steps
        ce, le = setup.control_every, setup.log_every
        every = max(1, (n_steps + 1) // 200)
        self.plant.set_state(*setup.initial_state())
        for k in range(n_steps + 1):
            t = k * h
            eta, eta_dot = self.plant.state()
            nu = rotate_t(eta[:, 2], eta_dot)  # body-frame velocity: drift, forcing and record share it
            if k % ce == 0:
                self.control_step(k, t, eta, eta_dot, nu)
            tau = self.physics_step(k, t, eta, eta_dot, nu)
            if tau is None:
                break
            recording = k % le == 0
            if (recording or k == n_steps) and self.rejected(t, eta, eta_dot):
                break
            if recording:
                self.record(t, eta, eta_dot, nu, tau, sinks)
            if progress is not None and k % every == 0:
                progress(k / n_steps)
        if progress is not None:
            progress(1.0)
        return self.split()

    def split(self) -> list[Recording]:
        if len(self.counts) == 1:
            self.rec.diverged = self.guard.ended[0]
            parts = [self.rec]
        else:
            parts = [self.rec.part(self.setup.members(f), c, self.guard.ended[f]) for f, c in enumerate(self.counts)]
        for f, rec in enumerate(parts):
            rec.extras = self.hulls.arrays(self.setup.members(f), rec.count)
        if self.thrusters is not None and len(parts) > 1:  # a formation without thrusters records what it would alone
            for f, part in enumerate(parts):
                if not self.thrusters.bank.valid[self.setup.members(f)].any():
                    for key in ("thrust_cmd", "thrust", "actuator_force"):
                        part.series.pop(key, None)
        return parts


def run_setup(
    setup: Setup,
    controller: Controller,
    observer: Observer,
    progress: Progress | None = None,
    sinks: Sequence[Sequence[Sink]] = (),
    keys: Sequence[str] = ALL_SERIES,
    engine: str = "auto",
) -> list[Recording]:
    """Run a built setup with the given laws; one :class:`Recording` per formation.

    ``sinks`` holds one list of sinks per formation (or is empty). ``engine``:
    ``"auto"`` runs the compiled loop (:mod:`auvform_mj.sim.compiled`, the
    same stages in numba) when both laws are built-in and this loop otherwise,
    saying once why; ``"python"`` always runs this loop; ``"compiled"`` never falls back.
    """
    sinks = list(sinks) or [[] for _ in setup.scenarios]
    return prepare(setup, controller, observer, keys, engine).run(progress, sinks)


def prepare(
    setup: Setup, controller: Controller, observer: Observer, keys: Sequence[str] = ALL_SERIES, engine: str = "auto"
) -> Loop:
    """The loop :func:`run_setup` runs, built and not stepped: the engine chosen, every stage made,
    the recording allocated and (compiled) the setup packed, nothing compiled.
    ``auvform check`` builds it too (:mod:`auvform_mj.sim.preflight`), so it fails where a run would."""
    from auvform_mj.sim.compiled import select

    loop_class = select(controller, observer, engine, setup) or Loop
    return loop_class(setup, controller, observer, keys)
