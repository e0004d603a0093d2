"""The compiled loop's Python side: :class:`CompiledLoop`, the NumPy loop with its steps compiled.

It builds the same stages as the NumPy loop (so the divergence guard, the
recording, the sensor generators and the split into runs are the very same
objects) and hands the steps to :func:`~.steps.run_steps` in as few calls as
the outputs allow: one call for a whole run without sinks or progress; with
sinks, one call per recorded sample, after which the sinks get the sample
dict the NumPy loop would give them; with progress, one call per progress
report; with sensor noise, the normal samples are drawn from each
formation's generator ahead of each call, in the order the NumPy loop draws
them. A guard trip comes back to Python, which ends the formation with the
NumPy guard itself and resumes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from auvform_mj.sim import loop as reference
from auvform_mj.sim.compiled import actuate, mjcall, pack, steps
from auvform_mj.sim.recording import ACTUATION_SERIES, LINK_SERIES, SERIES, Recording, Sink

assert tuple(SERIES) == steps.SERIES_ORDER, "the compiled record must follow recording.SERIES"

#: Physics steps per call when sensor noise is drawn ahead: bounds the buffer to about
#: ``NOISE_VALUES`` doubles whatever the batch size.
NOISE_VALUES = 1 << 20
#: Control steps of the link run ahead per call.
LINK_STEPS = 1 << 14


class CompiledLoop(reference.Loop):
    """One run (or batch) of the closed loop, its steps in compiled code (:mod:`.steps`)."""

    def __init__(self, setup, controller, observer, keys: Sequence[str]):
        super().__init__(setup, controller, observer, keys)
        n, F = len(setup.names), len(setup.scenarios)
        plant = setup.plant
        # One block for every recorded series: the kernel writes samples, the Recording views them.
        # The actuation series (tau_achievable; the thrusters' K-wide ones) have blocks of their own.
        every = list(self.rec.series)  # what the NumPy loop records
        keys = [k for k in every if k not in ACTUATION_SERIES and k not in LINK_SERIES]
        T = self.rec.t.shape[0]
        self.rec_all = np.zeros((max(1, len(keys)), T, n, 3))
        self.act = self._actuation(n, T)
        blocks = {k: self.rec_all[i] for i, k in enumerate(keys)}
        blocks["tau_achievable"] = self.act[steps.X_REC_ACH]
        self.lnk = self._link_arrays(n, T)
        blocks.update({k: self.lnk[steps.K_REC][q] for q, k in enumerate(LINK_SERIES)})
        blocks.update({k: self.act[steps.X_REC][q] for q, k in enumerate(("thrust_cmd", "thrust", "actuator_force"))})
        self.rec.series = {k: blocks[k] for k in every}
        self.slot = np.array([keys.index(k) if k in keys else -1 for k in SERIES], dtype=np.int64)
        self.cur = np.zeros((len(SERIES) + 1, n, 3))
        sens = self.sensors
        obs_kind, self.obs_p = pack.observer_params(self.observe.observer, n)
        ctl_kind, self.ctl_p = pack.controller_params(self.control.controller, n)
        lp_mode, self.lp, self.lp_tgt, lp_index, U = pack.harmonic_arrays(setup.leader_path)
        ds_mode, self.ds, self.ds_tgt, ds_index, Ud = pack.harmonic_arrays(setup.disturbance)
        self.lp_u = np.ascontiguousarray(lp_index[setup.form])
        self.ds_u = np.ascontiguousarray(ds_index[setup.form])
        self.lead, self.dist = np.zeros((U, 3, 3)), np.zeros((Ud, 1, 3))
        self.fl = np.array(
            [
                setup.n_steps,
                setup.control_every,
                setup.log_every,
                sens.vel_every,
                sens.active,
                sens.pose_on,
                sens.vel_on,
                obs_kind,
                ctl_kind,
                lp_mode,
                ds_mode,
                self.disturbance.active,
                bool(setup.apf.follower_repulsion),
                plant._has_current,
            ],
            dtype=np.int64,
        )
        self.ist = np.zeros(7, dtype=np.int64)
        self.alive = np.ones(n, dtype=np.uint8)
        self.alive_f = np.ones(F, dtype=np.uint8)
        self.counts_k = np.zeros(F, dtype=np.int64)
        self.stp = np.zeros((5, n, 3))
        self.trig = np.zeros((n, 4))
        self.sens = np.ascontiguousarray(
            np.stack([np.broadcast_to(sens.sigma_pose, (n, 3)), np.broadcast_to(sens.sigma_vel, (n, 3))]),
            dtype=np.float64,
        )
        self.noise = np.zeros((0, n, 3))
        self.delta = np.ascontiguousarray(self.reference.delta, dtype=np.float64)
        nf = len(self.delta)
        self.fol = np.ascontiguousarray(setup.followers, dtype=np.int64)
        apf = setup.apf
        self.apf = tuple(
            np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float).reshape(-1), (nf,)))
            for x in (apf.a, apf.b, apf.c)
        )
        self.apf_d1, self.apf_d2 = np.zeros((nf, 2)), np.zeros((nf, 2))
        self.apf_H = np.zeros((nf, 2, nf, 2)) if apf.follower_repulsion else np.zeros((0, 2, 0, 2))
        self.apf_rex = np.zeros((nf, 3))
        nom, hyd = setup.nominal, plant.hydro
        self.nom = np.ascontiguousarray(
            np.stack([np.broadcast_to(a, (n, 3)) for a in (nom.mass, nom.d_lin, nom.d_quad, self.control.m_hat)])
        )
        self.tru = np.ascontiguousarray(np.stack([hyd.rigid, hyd.mass, hyd.d_lin, hyd.d_quad]))
        self.current = np.ascontiguousarray(plant.current, dtype=np.float64)
        self.lim = np.ascontiguousarray(np.stack([plant.ctrl_lo, plant.ctrl_hi]))
        fs = setup.faults
        self.f_steps = np.ascontiguousarray(fs.steps, dtype=np.int64)
        self.f_eff, self.f_bias = np.ascontiguousarray(fs.effectiveness), np.ascontiguousarray(fs.bias)
        self.obs = np.zeros((3, n, 3))
        self.held = np.zeros((15, n, 3))  # the control step's values (rows C_*), held in between
        # MuJoCo by address; self.plant keeps every model and data alive while the kernel holds their addresses.
        self.mj = mjcall.model_table(plant.plants)
        vt = []
        for p, fp in enumerate(plant.plants):
            ideal = [int(q) for q in np.nonzero(fp.ideal)[0]]  # fp._act: the ideal vehicles' actuators, in order
            for q in range(len(fp.names)):
                act = fp._act[ideal.index(q)] if fp.ideal[q] else (-1, -1, -1)
                vt.append([p, *fp._qadr[q], *fp._dadr[q], *act])
        self.veh = np.array(vt, dtype=np.int64).reshape(n, 10)
        self.badw = mjcall.bad_warning_indices()
        self.step_fn = mjcall.mj_step_address()
        # The hull monitor (self.hulls, auvform_mj.sim.hulls): its peak acceleration and clearance arrays
        # are written here; its contact record is its own, read where two hulls may touch.
        self.hull_R, self.hull_c = mjcall.hull_reach(plant.plants)
        self.hull_vp = np.ascontiguousarray(plant.hull_pairs, dtype=np.int64).reshape(-1, 2)
        self.touch = np.zeros(len(plant.plants), dtype=np.uint8)  # per model: may a hull contact be found
        self.dist_fn = mjcall.function_address("mj_geomDistance")
        lo, hi, where, g1, g2, rsum, caps, caprow, base, cbase = [], [], [], [], [], [], [], [], 0, 0
        for p, fp in enumerate(plant.plants):
            hg = fp.hulls
            for a, b in hg._bounds:  # each pair's geom pairs, in clearance() order
                lo.append(base + a)
                hi.append(base + b)
                where.append(p)
            g1.append(hg._g1)
            g2.append(hg._g2)
            rsum.append(hg._rsum)
            caps.append(np.column_stack([hg.cap_centre, hg.cap_axis, hg.cap_radius]))
            caprow.append(np.column_stack([hg._g1, hg._g2]) + cbase)
            base += len(hg._g1)
            cbase += len(hg.cap_radius)
        i64 = lambda x: np.ascontiguousarray(np.concatenate(x) if x else [], dtype=np.int64)  # noqa: E731
        self.cl_plant = np.array(where, dtype=np.int64)
        self.cl_lo, self.cl_hi = np.array(lo, dtype=np.int64), np.array(hi, dtype=np.int64)
        self.cl_g1, self.cl_g2 = i64(g1), i64(g2)
        self.cl_rsum = np.ascontiguousarray(np.concatenate(rsum) if rsum else [], dtype=np.float64)
        self.cl_cap = np.ascontiguousarray(np.concatenate(caps) if caps else np.zeros((0, 7)), dtype=np.float64)
        self.cl_caprow = np.ascontiguousarray(np.concatenate(caprow) if caprow else np.zeros((0, 2)), dtype=np.int64)
        self.cl_warm = np.full(len(where), -1, dtype=np.int64)  # per pair, the nearest geom pair last time
        self.cl_cen = np.zeros(len(self.cl_g1))  # scratch of clearance(): centre distances,
        self.cl_capw = np.zeros((len(self.cl_cap), 6))  # capsule ends in the world,
        self.cl_stamp = np.zeros(len(self.cl_cap), dtype=np.int64)  # and the sample they are of

    def _actuation(self, n: int, T: int) -> tuple:
        """The tuple ``act`` of :func:`~.steps.run_steps` (rows ``steps.X_*``): the thruster stage's
        arrays (:mod:`.actuate`; ``K = 0`` without thrusters) and the actuation records."""
        thr, plant = self.thrusters, self.setup.plant
        K = 0 if thr is None else thr.bank.width
        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        fl = np.array([thr is not None, self.achievable, 0, 0], dtype=np.int64)
        ids = np.full((n, K), -1, dtype=np.int64)
        if thr is None:
            geo, lo, hi, lag, dz = np.zeros((n, 3, 0)), np.zeros((n, 0)), np.zeros((n, 0)), np.zeros((4, n, 0)), None
            pinv, gram, w, pad, ideal = np.zeros((n, 0, 3)), np.zeros((n, 0, 0)), np.zeros((n, 3)), None, None
        else:
            bank = thr.bank
            if bank.has_fins:  # B at the flow: w, A^+ and H written at each control step (.actuate, fins)
                pinv, gram, w = np.zeros((n, K, 3)), np.zeros((n, K, K)), np.zeros((n, 3))
            else:
                assert thr.pinv is not None and thr.gram is not None
                pinv, gram, w = thr.pinv, thr.gram, thr.w
            geo, lo, hi, dz, pad = bank.geometry, bank.lo, bank.hi, thr.dead_zone, thr.pad
            lag = np.stack([*thr.true_lag, *thr.model_lag])
            fl[actuate.AF_DEAD_ZONE] = dz is not None
            ideal = thr.ideal
            base = 0
            for fp in plant.plants:
                if fp.bank is not None:
                    ids[base + fp._thr_rows, fp._thr_cols] = fp._thr_ids
                base += len(fp.names)
        ws, v, li = actuate.scratch(K)
        return (
            fl,
            f64(geo),
            f64(lo),
            f64(hi),
            f64(np.broadcast_to(lag, (4, n, K))),
            f64(np.zeros((n, K)) if dz is None else dz),
            f64(pinv),
            f64(gram),
            f64(w),
            np.zeros((4, n, K)),
            np.zeros((2, n, K), dtype=np.bool_),
            np.ascontiguousarray(np.zeros(n, dtype=np.bool_) if ideal is None else ideal, dtype=np.bool_),
            ids,
            f64(np.zeros((n, K)) if pad is None else pad),
            ws,
            v,
            np.zeros((3, 3)),
            np.zeros((3, T, n, K)),
            np.zeros((T, n, 3)),
            li,
            actuate.gesv_address() if thr is not None else 0,
            self._fins(n),
        )

    def _fins(self, n: int) -> tuple | None:
        """The fins' tuple, ``act[steps.X_FINS]`` (rows ``actuate.FN_*``), ``None`` without fins."""
        thr = self.thrusters
        if thr is None or not thr.bank.has_fins:
            return None
        bank, K = thr.bank, thr.bank.width
        addr = actuate.blas_addresses()
        assert addr[0] != 0, "compiled.unsupported sends fins without NumPy's OpenBLAS to the NumPy loop"
        sv, li = actuate.fin_scratch(K, actuate.gesdd_lwork(addr[0], K))
        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)  # noqa: E731
        return (
            f64(bank.position),
            f64(bank.fin),
            f64(bank.lift),
            f64(thr.priority),  # the sway weight 0 under an underactuated law
            np.zeros((n, 3, K)),
            np.zeros((3, K)),
            sv,
            li,
            np.array(addr, dtype=np.int64),
        )

    def _link_arrays(self, n: int, T: int) -> tuple:
        """The tuple ``lnk`` of :func:`~.steps.run_steps` (rows ``steps.K_*``); :meth:`_link_ahead` fills it."""
        link = self.link
        fol = np.zeros(0, dtype=np.int64) if link is None else np.ascontiguousarray(link.followers, dtype=np.int64)
        leader = np.zeros(n, dtype=np.int64) if link is None else np.ascontiguousarray(link.leader_of, dtype=np.int64)
        assert tuple(LINK_SERIES) == ("link_age", "link_lost", "formation_error")
        return (
            np.array([link is not None, 0, 0], dtype=np.int64),
            np.zeros((1, 3, len(fol), 3)),
            np.zeros((1, n)),
            np.zeros((1, n)),
            fol,
            leader,
            np.zeros((2, n)),  # the latest age, the lost messages since the last sample
            np.zeros((3, T if link is not None else 0, n)),
        )

    def _link_ahead(self, k0: int, k1: int) -> None:
        """The link's control steps in ``[k0, k1)``, run by the NumPy stage itself in order (its
        messages with ``content = "reference"`` depend on the path and its own draws only): each
        follower's estimate, each vehicle's age and lost messages, after row 0, the latest control
        step before ``k0`` (a sample between ``k0`` and the first control step reads it)."""
        link, ce = self.link, self.setup.control_every
        assert link is not None and not link.state_content.any()  # compiled.unsupported
        first = -(-k0 // ce)
        js = range(first, -(-k1 // ce))
        est, age = self.lnk[steps.K_EST], self.lnk[steps.K_AGE]
        e, a = np.empty((len(js) + 1, *est.shape[1:])), np.empty((len(js) + 1, age.shape[1]))
        q = int(self.lnk[steps.K_FL][steps.LK_Q])
        e[0], a[0] = est[q], age[q]
        lo = np.zeros_like(a)
        h = self.setup.h
        for r, j in enumerate(js, start=1):
            e[r] = link.receive(j, j * ce * h, None, None, {})  # type: ignore[arg-type]
            a[r], lo[r] = link.age, link.lost
            link.lost[:] = 0
        self.lnk = (self.lnk[0], e, a, lo, *self.lnk[4:])
        self.lnk[steps.K_FL][steps.LK_J0] = first - 1
        self.lnk[steps.K_FL][steps.LK_Q] = 0

    # ------------------------------------------------------------------ noise
    def _blocks(self, k0: int, k1: int) -> int:
        """Normal blocks ``(n, 3)`` that the control steps in ``[k0, k1)`` draw."""
        s, ce = self.sensors, self.setup.control_every
        first = -(-k0 // ce) * ce
        ctrl = range(first, k1, ce)
        return len(ctrl) * s.pose_on + (sum(1 for k in ctrl if k % s.vel_every == 0) if s.vel_on else 0)

    def _draw(self, k0: int, k1: int) -> None:
        """The normal samples of ``[k0, k1)`` from each formation's generator, as ``Sensors._normal`` draws them."""
        s = self.sensors
        nb = self._blocks(k0, k1)
        self.noise = np.ascontiguousarray(
            np.concatenate([g.standard_normal((nb, c, 3)) for g, c in zip(s.rngs, s.counts)], axis=1)
        )
        self.ist[steps.I_NOISE] = 0

    # ------------------------------------------------------------------ steps
    def _steps(self, k0: int, k1: int, resume: int) -> tuple[int, int]:
        return steps.run_steps(
            k0,
            k1,
            resume,
            self.setup.h,
            self.period,
            self.step_fn,
            self.fl,
            self.ist,
            self.mj,
            self.veh,
            self.badw,
            self.alive,
            self.alive_f,
            self.counts_k,
            self.stp,
            self.trig,
            self.noise,
            self.sens,
            self.lp,
            self.lp_tgt,
            self.lp_u,
            self.lead,
            self.ds,
            self.ds_tgt,
            self.ds_u,
            self.dist,
            self.delta,
            self.fol,
            self.apf,
            self.apf_d1,
            self.apf_d2,
            self.apf_H,
            self.apf_rex,
            self.nom,
            self.tru,
            self.current,
            self.lim,
            self.f_steps,
            self.f_eff,
            self.f_bias,
            self.obs_p,
            self.ctl_p,
            self.obs,
            self.held,
            self.rec.t,
            self.rec_all,
            self.slot,
            self.cur,
            self.hull_R,
            self.hull_c,
            self.hull_vp,
            self.touch,
            self.hulls.peak,
            self.hulls.peak_t,
            self.dist_fn,
            self.cl_plant,
            self.cl_lo,
            self.cl_hi,
            self.cl_g1,
            self.cl_g2,
            self.cl_rsum,
            self.cl_cap,
            self.cl_caprow,
            self.cl_warm,
            self.cl_cen,
            self.cl_capw,
            self.cl_stamp,
            self.hulls.clearance,
            # None where a stage is off: numba then compiles a kernel without it (half the compile time)
            self.act if self.act[steps.X_FL][actuate.AF_ON] or self.act[steps.X_FL][actuate.AF_ACHIEVABLE] else None,
            self.lnk if self.lnk[steps.K_FL][steps.LK_ON] else None,
        )

    def _emit(self, t: float, sinks: Sequence[Sequence[Sink]]) -> None:
        """The sinks of the sample just recorded, as :meth:`Loop.record` calls them."""
        j = int(self.ist[steps.I_COUNT]) - 1
        sample = {key: self.cur[i].copy() for i, key in enumerate(SERIES)}
        if self.link is not None:
            sample.update({key: self.lnk[steps.K_REC][q, j].copy() for q, key in enumerate(LINK_SERIES)})
        if "tau_achievable" in self.rec.series:
            sample["tau_achievable"] = self.held[steps.C_TAU_ACH].copy()
        if self.thrusters is not None:
            st, pad = self.act[steps.X_ST], self.act[steps.X_PAD]
            for q, key in (
                (actuate.A_CMD, "thrust_cmd"),
                (actuate.A_STATE, "thrust"),
                (actuate.A_FORCE, "actuator_force"),
            ):
                sample[key] = st[q] + pad
        if len(sinks) == 1:
            for sink in sinks[0]:
                sink(j, t, sample)
            return
        for f, own in enumerate(sinks):
            if own and self.guard.ended[f] is None:
                rows = self.setup.members(f)
                part = {key: v[rows] for key, v in sample.items()}
                for sink in own:
                    sink(int(self.counts_k[f]) - 1, t, part)

    def run(self, progress: reference.Progress | None, sinks: Sequence[Sequence[Sink]]) -> list[Recording]:
        setup, h, n_steps, le = self.setup, self.setup.h, self.setup.n_steps, self.setup.log_every
        every = max(1, (n_steps + 1) // 200)
        emit = any(len(s) for s in sinks)
        noisy = self.sensors.pose_on or self.sensors.vel_on
        span = max(1, NOISE_VALUES // (3 * len(setup.names) * (self.sensors.pose_on + self.sensors.vel_on) or 1))
        self.plant.set_state(*setup.initial_state())
        k, end, resume = 0, 0, steps.FRESH
        while k <= n_steps:
            if resume == steps.FRESH:
                end = n_steps + 1
                if progress is not None:
                    end = min(end, -(-k // every) * every + 1)
                if emit:
                    end = min(end, -(-k // le) * le + 1)
                if noisy:
                    end = min(end, k + span)
                    self._draw(k, end)
                if self.link is not None:
                    end = min(end, k + LINK_STEPS * setup.control_every)
                    self._link_ahead(k, end)
            status, kk = self._steps(k, end, resume)
            resume = steps.FRESH
            t = kk * h
            if status == steps.GUARD:
                self.guard.check(t, self.stp[3].copy(), self.stp[4].copy())
                if self.guard.all_ended:
                    break
                eta, eta_dot = self.stp[0].copy(), self.stp[1].copy()
                self.plant.set_state(self.guard.mask(eta), self.guard.mask(eta_dot))  # freeze the ended ones
                self.plant.retire_hulls(self.guard.alive)  # ... whose hulls collide no more
                self.alive[:] = self.guard.alive
                self.alive_f[:] = [e is None for e in self.guard.ended]
                self.ist[steps.I_ANY_ENDED] = 1
                k, resume = kk, steps.AT_PHYSICS
                continue
            if status == steps.HULLS:  # two hulls may touch: the monitor reads MuJoCo's contacts
                self.hulls.after_step(kk)
                self.ist[steps.I_HULL_OPEN] = bool(self.hulls.open)
                k, resume = kk, steps.AFTER_PHYSICS
                continue
            if status == steps.REJECTED:
                self.rejected(t, self.stp[0].copy(), self.stp[1].copy())  # named from the state before the step
                break
            last = end - 1
            if emit and last % le == 0:
                self._emit(last * h, sinks)
            if progress is not None and last % every == 0:
                progress(last / n_steps)
            k = end
        if progress is not None:
            progress(1.0)
        self.rec.count = int(self.ist[steps.I_COUNT])
        self.counts = [int(c) for c in self.counts_k]
        return self.split()
