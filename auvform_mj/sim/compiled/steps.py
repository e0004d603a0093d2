"""The compiled closed loop: every stage of :class:`auvform_mj.sim.loop.Loop` for a range of physics steps.

:func:`run_steps` runs physics steps ``k0 <= k < k1`` of a packed run
(:mod:`.pack`) without returning to Python: sense, reference, observe,
control (on control steps), actuate, disturb, the exact hydrodynamic forces,
the divergence guard and ``mj_step`` of every MuJoCo model (called by address,
:mod:`.mjcall`), then MuJoCo's own rejection flags and the recorded sample.
Its state lives in the arrays it is given, so the Python driver
(:mod:`.loop`) can stop it at any step (for sinks, progress, a guard trip)
and go on. It returns ``(status, k)``: :data:`DONE` (all steps run),
:data:`GUARD` (the wrench or force of a running formation is non-finite or
huge at step ``k``: nothing stepped; the driver decides, then resumes at
``k``), :data:`HULLS` (after step ``k``, two hulls may be touching, or a
contact event is open: the driver lets the hull monitor read MuJoCo's
contacts, then resumes after the physics of ``k``) or :data:`REJECTED`
(MuJoCo flagged the state after step ``k``). The monitor's peak acceleration
and per-sample clearance are computed here (:func:`clearance`).
"""

from __future__ import annotations

import math

from auvform_mj.sim import plant
from auvform_mj.sim.compiled._numba import entry, jit
from auvform_mj.sim.compiled.actuate import (
    A_CMD,
    A_FORCE,
    A_STATE,
    AF_ACHIEVABLE,
    AF_HINT,
    AF_ON,
    FN_B,
    allocate,
    deliver,
    fin_allocation_matrix,
)
from auvform_mj.sim.compiled.kernels import (
    accel_free_observer,
    body_acceleration,
    clip,
    drift,
    los,
    nfftsm,
    ntsm,
    paper_observer,
    pd,
    rotate,
    rotate_t,
    segment_distance,
    sincos,
    smc,
    wrap_angle,
)
from auvform_mj.sim.compiled.mjcall import (
    M_CTRL,
    M_DATA,
    M_DISABLE,
    M_DISABLE_OFF,
    M_DISABLE_ON,
    M_GEOM_XMAT,
    M_GEOM_XPOS,
    M_MODEL,
    M_QACC,
    M_QFRC,
    M_QPOS,
    M_QVEL,
    M_WARN,
    M_WARN_STRIDE,
    call_geom_distance,
    call_step,
    load_f64,
    load_i32,
    store_f64,
    store_i32,
)

DONE, GUARD, REJECTED, HULLS = 0, 1, 2, 3
# How a call resumes at its first step: from the start, at the physics (a guard trip was
# handled), or after the physics (the hull monitor read the step).
FRESH, AT_PHYSICS, AFTER_PHYSICS = 0, 1, 2
HUGE = 1e10  # mjMAXVAL, as auvform_mj.sim.stages.guard
# Constants of other modules are copied here: the machine-code cache is keyed to this folder's sources only
# (_numba.source_hash), so a change elsewhere must fail here rather than run stale code.
CLEARANCE_SLACK = 1e-9
if plant.CLEARANCE_SLACK != CLEARANCE_SLACK:
    raise RuntimeError("update CLEARANCE_SLACK in sim/compiled/steps.py with sim/plant.py's")

#: Recorded series in the order of :data:`auvform_mj.sim.recording.SERIES` (rows of ``cur``).
SERIES_ORDER = (
    "eta",
    "eta_dot",
    "nu",
    "eta_d",
    "eta_d_dot",
    "eta_d_ddot",
    "x1",
    "x2",
    "s",
    "d_hat",
    "d_true",
    "u",
    "tau_cmd",
    "tau_applied",
    "eta_sensed",
    "eta_dot_sensed",
)

# Flags (int64 vector ``fl``).
(
    F_NSTEPS,
    F_CE,
    F_LE,
    F_VEL_EVERY,
    F_SENS,
    F_POSE,
    F_VEL,
    F_OBS,
    F_CTL,
    F_LP_MODE,
    F_DS_MODE,
    F_DS_ON,
    F_REP,
    F_CURRENT,
) = range(14)
# Integer state (int64 vector ``ist``).
I_ENTRY, I_NOISE, I_COUNT, I_OBS_STARTED, I_HELD, I_ANY_ENDED, I_HULL_OPEN = range(7)
# Rows of ``ctl``: the latest control step's values, held in between.
# C_TAU_ACH: tau_achievable; C_U_KNOWN: the observer's known input (u, or the achievable wrench as an acceleration).
(
    C_ETA_S,
    C_HELD,
    C_ETA_D,
    C_ETA_D_DOT,
    C_ETA_D_DDOT,
    C_X1,
    C_X2,
    C_F,
    C_DHAT,
    C_U,
    C_S,
    C_TAU_CMD,
    C_GPREV,
    C_TAU_ACH,
    C_U_KNOWN,
) = range(15)
# The actuation tuple ``act`` (CompiledLoop.act): flags, then the arrays of .actuate, then scratch and records.
(
    X_FL,
    X_GEO,
    X_LO,
    X_HI,
    X_LAG,
    X_DZ,
    X_PINV,
    X_GRAM,
    X_W,
    X_ST,
    X_HELD,
    X_IDEAL,
    X_IDS,
    X_PAD,
    X_WS,
    X_V,
    X_VEC,
    X_REC,
    X_REC_ACH,
    X_LI,
    X_GESV,
    X_FINS,
) = range(22)
# The link tuple ``lnk`` (CompiledLoop.lnk): the [communication] stage run ahead by the driver, per control
# step of the call: the followers' leader estimates, each vehicle's message age and its lost messages.
K_FL, K_EST, K_AGE, K_LOST, K_FOL, K_LEADER, K_ACC, K_REC = range(8)
LK_ON, LK_J0, LK_Q = range(3)  # flags: link on, first control step of the call's block, the latest one
# Observer and controller kinds.
OBS_PAPER, OBS_ACCEL_FREE, OBS_NONE = 0, 1, 2
CTL_NFFTSM, CTL_PD, CTL_SMC, CTL_NTSM, CTL_LOS = 0, 1, 2, 3, 4


@jit
def harmonic(mode, order, t, c0, c1, w, ph, ca, sa, tgt, out):
    """``out[u, j, a]``: derivative ``j <= order`` of axis ``a`` of unique series ``u`` at ``t``.

    ``mode`` 0 is :meth:`HarmonicSeries.evaluate` (one series: constant and
    rate first, then each term); ``mode`` 1 is :meth:`HarmonicBatch.evaluate`
    (terms summed into their bins from zero, then constant and rate added).
    """
    U = c0.shape[0]
    if mode == 0:
        for a in range(3):
            out[0, 0, a] = c0[0, a] + c1[0, a] * t
            for j in range(1, order + 1):
                out[0, j, a] = c1[0, a] if j == 1 else 0.0
    else:
        for u in range(U):
            for j in range(order + 1):
                for a in range(3):
                    out[u, j, a] = 0.0
    for k in range(w.shape[0]):
        wk = w[k]
        th = wk * t + ph[k]
        st, ct = sincos(th)
        u, a = tgt[k] // 3, tgt[k] % 3
        wj = 1.0
        for j in range(order + 1):
            r = j % 4
            cj = ct if r == 0 else (-st if r == 1 else (-ct if r == 2 else st))
            sj = st if r == 0 else (ct if r == 1 else (-st if r == 2 else -ct))
            if mode == 0:
                out[0, j, a] += wj * (ca[k] * cj + sa[k] * sj)
                wj *= wk
            else:
                wp = 1.0 if j == 0 else (wk if j == 1 else wk * wk)  # omega**j: NumPy's ones/positive/square
                out[u, j, a] += wp * (ca[k] * cj + sa[k] * sj)
    if mode != 0:
        for u in range(U):
            for a in range(3):
                out[u, 0, a] += c0[u, a] + c1[u, a] * t
                if order >= 1:
                    out[u, 1, a] += c1[u, a]


@jit
def apf_flow(delta, fa, fb, fc, rep, d1, d2, H, rex):
    """``delta'`` and ``delta''`` of every follower (:func:`auvform_mj.core.reference.apf_flow`),
    into ``d1``, ``d2`` ``(nf, 2)``. ``H`` ``(nf, 2, nf, 2)`` is scratch for the repulsion case,
    ``rex`` ``(nf, 3)`` for ``|delta|``, ``exp(-|delta|^2/c)`` and ``|delta|^3`` (each computed once:
    the reference computes the same values again)."""
    nf = delta.shape[0]
    for i in range(nf):
        dx, dy = delta[i, 0], delta[i, 1]
        r = math.sqrt(dx * dx + dy * dy)
        ex = math.exp(-(r * r) / fc[i])
        rex[i, 0], rex[i, 1], rex[i, 2] = r, ex, math.pow(r, 3.0)
        d1[i, 0] = -(fa[i] * dx / r - fb[i] * dx * ex)
        d1[i, 1] = -(fa[i] * dy / r - fb[i] * dy * ex)
    if rep and nf > 1:
        b, c = fb[0], fc[0]  # repulsion runs one formation at a time: scalar gains
        for i in range(nf):
            sx, sy = 0.0, 0.0
            for j in range(nf):
                ddx, ddy = delta[i, 0] - delta[j, 0], delta[i, 1] - delta[j, 1]
                e = math.exp(-(ddx * ddx + ddy * ddy) / c)
                if j == 0:
                    sx, sy = ddx * e, ddy * e
                else:
                    sx += ddx * e
                    sy += ddy * e
            d1[i, 0] = -(-d1[i, 0] - b * sx)
            d1[i, 1] = -(-d1[i, 1] - b * sy)
        # The Hessian (apf_jacobian), then d2 = -H d1.
        for i in range(nf):
            r, ex, r3 = rex[i, 0], rex[i, 1], rex[i, 2]
            bex = fb[i] * ex
            for a in range(2):
                for j in range(nf):
                    for bb in range(2):
                        H[i, a, j, bb] = 0.0
                for bb in range(2):
                    eye = 1.0 if a == bb else 0.0
                    outer = delta[i, a] * delta[i, bb]
                    H[i, a, i, bb] = fa[i] * (eye / r - outer / r3) - bex * (eye - 2.0 * outer / c)
        for i in range(nf):
            for j in range(nf):
                if i == j:
                    continue
                ddx, ddy = delta[i, 0] - delta[j, 0], delta[i, 1] - delta[j, 1]
                kb = b * math.exp(-(ddx * ddx + ddy * ddy) / c)
                for a in range(2):
                    da = ddx if a == 0 else ddy
                    for bb in range(2):
                        db = ddx if bb == 0 else ddy
                        eye = 1.0 if a == bb else 0.0
                        kk = kb * (eye - 2.0 * (da * db) / c)
                        H[i, a, i, bb] -= kk
                        H[i, a, j, bb] += kk
        for i in range(nf):
            for a in range(2):
                acc = 0.0
                for j in range(nf):
                    for bb in range(2):
                        acc += H[i, a, j, bb] * d1[j, bb]
                d2[i, a] = -acc
    else:  # block-diagonal Hessian: the reference's closed form
        for i in range(nf):
            r, ex, r3 = rex[i, 0], rex[i, 1], rex[i, 2]
            ed = delta[i, 0] * d1[i, 0] + delta[i, 1] * d1[i, 1]
            for a in range(2):
                da, d1a = delta[i, a], d1[i, a]
                d2[i, a] = -(fa[i] * (d1a / r - da * ed / r3) - fb[i] * ex * (d1a - 2.0 * da * ed / fc[i]))


@jit
def allocation_matrix(i, nu0, nu1, nu2, act, fins):
    """The allocation matrix of vehicle ``i``'s thrusters: their constant geometry, or with fins ``B`` at the
    sensed body velocity ``nu`` (the controller does not know the current), its weights, ``A^+`` and ``H``
    written for :func:`~.actuate.allocate` (:func:`~.actuate.fin_allocation_matrix`). ``fins`` ``None``:
    numba compiles none of the fin code."""
    if fins is None:
        return act[X_GEO]
    fin_allocation_matrix(
        i, nu0, nu1, nu2, act[X_GEO], act[X_LO], act[X_HI], fins, act[X_PINV][i], act[X_GRAM][i], act[X_W][i]
    )
    return fins[FN_B]


@jit
def deliver_any(i, cs, sn, nu, current, act, fins, p, out):
    """:func:`~.actuate.deliver`; with fins at the flow relative to the water, ``nu - R(psi)^T current``
    (``cs``, ``sn``: the true heading's cos and sin)."""
    afl, geo, lag, dz, st = act[X_FL], act[X_GEO], act[X_LAG], act[X_DZ], act[X_ST]
    if fins is None:
        deliver(i, afl, geo, lag, dz, st, p, out, fins, 0.0, 0.0, 0.0)
        return
    w0, w1, w2 = rotate_t(cs, sn, current[i, 0], current[i, 1], current[i, 2])
    deliver(i, afl, geo, lag, dz, st, p, out, fins, nu[i, 0] - w0, nu[i, 1] - w1, nu[i, 2] - w2)


@jit
def control_step(
    k,
    t,
    period,
    fl,
    ist,
    eta,
    eta_dot,
    nu,
    trig,
    noise,
    sens,
    lp,
    lp_tgt,
    lp_u,
    lead,
    delta,
    fol,
    apf,
    apf_d1,
    apf_d2,
    apf_H,
    apf_rex,
    nom,
    obs_p,
    ctl_p,
    obs,
    ctl,
    lim,
    act,
    lnk,
):
    """Sense, reference, errors, drift, observe and control at physics step ``k`` (:meth:`Loop.control_step`),
    then the thrusters' allocation and ``tau_achievable`` (:meth:`ThrusterStage.allocate`)."""
    n = eta.shape[0]
    # sense: the noise blocks of this step, in the order Sensors.read draws them
    bp, bv = -1, -1
    sample_vel = ist[I_HELD] == 0 or k % fl[F_VEL_EVERY] == 0
    if fl[F_SENS]:
        if fl[F_POSE]:
            bp = ist[I_NOISE]
            ist[I_NOISE] += 1
        if sample_vel and fl[F_VEL]:
            bv = ist[I_NOISE]
            ist[I_NOISE] += 1
    for i in range(n):
        for c in range(3):
            ctl[C_ETA_S, i, c] = eta[i, c] + sens[0, i, c] * noise[bp, i, c] if bp >= 0 else eta[i, c]
            if sample_vel or not fl[F_SENS]:
                ctl[C_HELD, i, c] = eta_dot[i, c] + sens[1, i, c] * noise[bv, i, c] if bv >= 0 else eta_dot[i, c]
        if bp >= 0:
            trig[i, 3], trig[i, 2] = sincos(ctl[C_ETA_S, i, 2])
        else:
            trig[i, 2], trig[i, 3] = trig[i, 0], trig[i, 1]
    ist[I_HELD] = 1
    # reference: leader path, APF offsets
    harmonic(fl[F_LP_MODE], 2, t, lp[0], lp[1], lp[2][0], lp[2][1], lp[2][2], lp[2][3], lp_tgt, lead)
    nf = delta.shape[0]
    if nf:
        apf_flow(delta, apf[0], apf[1], apf[2], fl[F_REP], apf_d1, apf_d2, apf_H, apf_rex)
    for i in range(n):
        for j in range(3):
            for c in range(3):
                ctl[C_ETA_D + j, i, c] = lead[lp_u[i], j, c]
    if lnk is not None:  # (None: no link; numba then compiles none of this)
        lfl = lnk[K_FL]
        if lfl[LK_ON]:  # over the link a follower's leader is its estimate (Link.receive, run ahead)
            q = k // fl[F_CE] - lfl[LK_J0]
            lfl[LK_Q] = q
            est, lf, acc = lnk[K_EST], lnk[K_FOL], lnk[K_ACC]
            for f in range(lf.shape[0]):
                for j in range(3):
                    for c in range(3):
                        ctl[C_ETA_D + j, lf[f], c] = est[q, j, f, c]
            for i in range(n):
                acc[0, i] = lnk[K_AGE][q, i]
                acc[1, i] += lnk[K_LOST][q, i]
    for q in range(nf):
        i = fol[q]
        for c in range(2):
            ctl[C_ETA_D, i, c] += delta[q, c]
            ctl[C_ETA_D_DOT, i, c] += apf_d1[q, c]
            ctl[C_ETA_D_DDOT, i, c] += apf_d2[q, c]
    for q in range(nf):
        for c in range(2):
            delta[q, c] = delta[q, c] + period * apf_d1[q, c]
    started = ist[I_OBS_STARTED] != 0
    ok, ck = fl[F_OBS], fl[F_CTL]
    for i in range(n):
        # errors (eq. 19) and the nominal drift F at the sensed state
        for c in range(3):
            ctl[C_X1, i, c] = ctl[C_ETA_S, i, c] - ctl[C_ETA_D, i, c]
            ctl[C_X2, i, c] = ctl[C_HELD, i, c] - ctl[C_ETA_D_DOT, i, c]
        ctl[C_X1, i, 2] = wrap_angle(ctl[C_X1, i, 2])
        cs, sn = trig[i, 2], trig[i, 3]
        if fl[F_SENS]:
            nu0, nu1, nu2 = rotate_t(cs, sn, ctl[C_HELD, i, 0], ctl[C_HELD, i, 1], ctl[C_HELD, i, 2])
        else:
            nu0, nu1, nu2 = nu[i, 0], nu[i, 1], nu[i, 2]
        ctl[C_F, i, 0], ctl[C_F, i, 1], ctl[C_F, i, 2] = drift(
            cs,
            sn,
            nom[0, i, 0],
            nom[0, i, 1],
            nom[0, i, 2],
            nom[1, i, 0],
            nom[1, i, 1],
            nom[1, i, 2],
            nom[2, i, 0],
            nom[2, i, 1],
            nom[2, i, 2],
            nu0,
            nu1,
            nu2,
        )
        for c in range(3):
            x1, x2 = ctl[C_X1, i, c], ctl[C_X2, i, c]
            # observe
            if not started:  # reset at the first control step; d_hat = 0 there
                if ok == OBS_PAPER:
                    obs[0, i, c], obs[1, i, c], obs[2, i, c] = 0.0, 0.0, x2
                elif ok == OBS_ACCEL_FREE:
                    obs[0, i, c], obs[1, i, c], obs[2, i, c] = x2, 0.0, 0.0
                dh = 0.0
            elif ok == OBS_PAPER:
                dh, obs[0, i, c], obs[1, i, c] = paper_observer(
                    obs_p, i, obs[0, i, c], obs[1, i, c], obs[2, i, c], x2, ctl[C_GPREV, i, c], period
                )
                obs[2, i, c] = x2
            elif ok == OBS_ACCEL_FREE:
                dh, obs[0, i, c], obs[2, i, c] = accel_free_observer(
                    obs_p, i, obs[0, i, c], obs[1, i, c], obs[2, i, c], x2, ctl[C_GPREV, i, c], period
                )
                obs[1, i, c] = dh
            else:
                dh = 0.0
            ctl[C_DHAT, i, c] = dh
            # control
            if ck == CTL_LOS:
                continue  # the wrench law reads all three estimates: below
            F, edd = ctl[C_F, i, c], ctl[C_ETA_D_DDOT, i, c]
            if ck == CTL_NFFTSM:
                u, s = nfftsm(ctl_p, i, x1, x2, dh, F, edd)
            elif ck == CTL_PD:
                u, s = pd(ctl_p, i, x1, x2, dh, F, edd)
            elif ck == CTL_SMC:
                u, s = smc(ctl_p, i, x1, x2, dh, F, edd)
            else:
                u, s = ntsm(ctl_p, i, x1, x2, dh, F, edd)
            ctl[C_U, i, c], ctl[C_S, i, c] = u, s
            ctl[C_GPREV, i, c] = u - F - edd  # the known input g of the next observer update
        if ck == CTL_LOS:  # an underactuated law gives tau_A = (X, 0, N) itself; u = R(psi) M_hat^-1 tau_A
            X, N, s0, s1, s2 = los(
                ctl_p,
                i,
                cs,
                sn,
                ctl[C_ETA_S, i, 2],
                ctl[C_ETA_S, i, 0],
                ctl[C_ETA_S, i, 1],
                ctl[C_ETA_D, i, 0],
                ctl[C_ETA_D, i, 1],
                ctl[C_ETA_D_DOT, i, 0],
                ctl[C_ETA_D_DOT, i, 1],
                nu0,
                nu1,
                nu2,
                nom[3, i, 0],
                nom[3, i, 2],
                ctl[C_F, i, 0],
                ctl[C_F, i, 1],
                ctl[C_F, i, 2],
                ctl[C_DHAT, i, 0],
                ctl[C_DHAT, i, 1],
                ctl[C_DHAT, i, 2],
            )
            ctl[C_TAU_CMD, i, 0], ctl[C_TAU_CMD, i, 1], ctl[C_TAU_CMD, i, 2] = X, 0.0, N
            ctl[C_S, i, 0], ctl[C_S, i, 1], ctl[C_S, i, 2] = s0, s1, s2
            ctl[C_U, i, 0], ctl[C_U, i, 1], ctl[C_U, i, 2] = rotate(
                cs, sn, X / nom[3, i, 0], 0.0 / nom[3, i, 1], N / nom[3, i, 2]
            )
            for c in range(3):
                ctl[C_GPREV, i, c] = ctl[C_U, i, c] - ctl[C_F, i, c] - ctl[C_ETA_D_DDOT, i, c]
        else:
            t0, t1, t2 = rotate_t(cs, sn, ctl[C_U, i, 0], ctl[C_U, i, 1], ctl[C_U, i, 2])
            ctl[C_TAU_CMD, i, 0] = nom[3, i, 0] * t0  # tau_A = M_hat R^T u
            ctl[C_TAU_CMD, i, 1] = nom[3, i, 1] * t1
            ctl[C_TAU_CMD, i, 2] = nom[3, i, 2] * t2
        # actuation: allocation and the achievable wrench; with observer.input = "achievable" the
        # observer's known input is that wrench as an acceleration, R(psi) (tau_achievable / M_hat)
        if act is None:  # ideal actuation, the commanded input (numba then compiles none of the rest)
            for c in range(3):
                ctl[C_U_KNOWN, i, c] = ctl[C_U, i, c]
            continue
        afl, ideal, vec = act[X_FL], act[X_IDEAL], act[X_VEC]
        if afl[AF_ON]:
            for c in range(3):
                vec[0, c] = 0.0 if ideal[i] else ctl[C_TAU_CMD, i, c]
            allocate(
                i,
                vec[0],
                afl,
                allocation_matrix(i, nu0, nu1, nu2, act, act[X_FINS]),
                act[X_LO],
                act[X_HI],
                act[X_LAG],
                act[X_DZ],
                act[X_PINV],
                act[X_GRAM],
                act[X_W],
                act[X_ST],
                act[X_HELD],
                act[X_WS],
                act[X_V],
                act[X_LI],
                act[X_GESV],
                vec[1],
            )
        if afl[AF_ON] or afl[AF_ACHIEVABLE]:
            for c in range(3):
                if afl[AF_ON] and not ideal[i]:
                    ctl[C_TAU_ACH, i, c] = vec[1, c]
                else:
                    ctl[C_TAU_ACH, i, c] = clip(ctl[C_TAU_CMD, i, c], lim[0, i, c], lim[1, i, c])
        if afl[AF_ACHIEVABLE]:
            ctl[C_U_KNOWN, i, 0], ctl[C_U_KNOWN, i, 1], ctl[C_U_KNOWN, i, 2] = rotate(
                cs,
                sn,
                ctl[C_TAU_ACH, i, 0] / nom[0, i, 0],
                ctl[C_TAU_ACH, i, 1] / nom[0, i, 1],
                ctl[C_TAU_ACH, i, 2] / nom[0, i, 2],
            )
            for c in range(3):
                ctl[C_GPREV, i, c] = ctl[C_U_KNOWN, i, c] - ctl[C_F, i, c] - ctl[C_ETA_D_DDOT, i, c]
        else:
            for c in range(3):
                ctl[C_U_KNOWN, i, c] = ctl[C_U, i, c]
    ist[I_OBS_STARTED] = 1
    if act is not None:
        act[X_FL][AF_HINT] = 1  # the allocation's held bounds are its next warm start


@jit
def record(
    j, t, fl, ist, eta, eta_dot, nu, trig, tau, nom, ctl, mj, veh, alive_f, counts, rec_t, rec, slot, cur, act, lnk
):
    """Sample ``j``: the true state before the step, the held control values and ``d_true`` (:meth:`Loop.record`)."""
    n = eta.shape[0]
    rec_t[j] = t
    for i in range(n):
        qacc = mj[veh[i, 0], M_QACC]
        if fl[F_SENS]:  # the true errors and drift; the controller saw the sensed ones
            for c in range(3):
                cur[6, i, c] = eta[i, c] - ctl[C_ETA_D, i, c]
                cur[7, i, c] = eta_dot[i, c] - ctl[C_ETA_D_DOT, i, c]
            cur[6, i, 2] = wrap_angle(cur[6, i, 2])
            cur[16, i, 0], cur[16, i, 1], cur[16, i, 2] = drift(
                trig[i, 0],
                trig[i, 1],
                nom[0, i, 0],
                nom[0, i, 1],
                nom[0, i, 2],
                nom[1, i, 0],
                nom[1, i, 1],
                nom[1, i, 2],
                nom[2, i, 0],
                nom[2, i, 1],
                nom[2, i, 2],
                nu[i, 0],
                nu[i, 1],
                nu[i, 2],
            )
        for c in range(3):
            cur[0, i, c] = eta[i, c]
            cur[1, i, c] = eta_dot[i, c]
            cur[2, i, c] = nu[i, c]
            cur[3, i, c] = ctl[C_ETA_D, i, c]
            cur[4, i, c] = ctl[C_ETA_D_DOT, i, c]
            cur[5, i, c] = ctl[C_ETA_D_DDOT, i, c]
            if not fl[F_SENS]:
                cur[6, i, c] = ctl[C_X1, i, c]
                cur[7, i, c] = ctl[C_X2, i, c]
                cur[16, i, c] = ctl[C_F, i, c]
            cur[8, i, c] = ctl[C_S, i, c]
            cur[9, i, c] = ctl[C_DHAT, i, c]
            cur[10, i, c] = load_f64(qacc, veh[i, 4 + c]) - ctl[C_U_KNOWN, i, c] + cur[16, i, c]
            cur[11, i, c] = ctl[C_U, i, c]
            cur[12, i, c] = ctl[C_TAU_CMD, i, c]
            cur[13, i, c] = tau[i, c]
            cur[14, i, c] = ctl[C_ETA_S, i, c]
            cur[15, i, c] = ctl[C_HELD, i, c]
    for s in range(16):
        q = slot[s]
        if q >= 0:
            for i in range(n):
                for c in range(3):
                    rec[q, j, i, c] = cur[s, i, c]
    if act is not None:
        afl = act[X_FL]
        if afl[AF_ON] or afl[AF_ACHIEVABLE]:  # tau_achievable; the actuators' targets, states and forces
            ra, st, pad, rq = act[X_REC_ACH], act[X_ST], act[X_PAD], act[X_REC]
            for i in range(n):
                for c in range(3):
                    ra[j, i, c] = ctl[C_TAU_ACH, i, c]
                if afl[AF_ON]:
                    for k in range(pad.shape[1]):
                        rq[0, j, i, k] = st[A_CMD, i, k] + pad[i, k]
                        rq[1, j, i, k] = st[A_STATE, i, k] + pad[i, k]
                        rq[2, j, i, k] = st[A_FORCE, i, k] + pad[i, k]
    if lnk is not None:
        lfl = lnk[K_FL]
        if lfl[LK_ON]:  # Link.sample: age, lost since the last sample, distance from the place around the true leader
            acc, rl, est, lf, L, q = lnk[K_ACC], lnk[K_REC], lnk[K_EST], lnk[K_FOL], lnk[K_LEADER], lfl[LK_Q]
            for i in range(n):
                rl[0, j, i], rl[1, j, i], rl[2, j, i] = acc[0, i], acc[1, i], 0.0
                acc[1, i] = 0.0
            for f in range(lf.shape[0]):
                i = lf[f]
                dx = eta[i, 0] - eta[L[i], 0] - (ctl[C_ETA_D, i, 0] - est[q, 0, f, 0])
                dy = eta[i, 1] - eta[L[i], 1] - (ctl[C_ETA_D, i, 1] - est[q, 0, f, 1])
                rl[2, j, i] = math.sqrt(dx * dx + dy * dy)
    ist[I_COUNT] = j + 1
    for f in range(counts.shape[0]):
        if alive_f[f]:
            counts[f] = j + 1


@jit
def capsule_ends(xpos, xmat, g, cap, row, out):
    """``out[row]``: the ends of geom ``g``'s capsule (``cap[row]``: centre, half axis, radius) in the world,
    ``(p0, p1, p2, q0, q1, q2)``, from MuJoCo's ``geom_xpos``/``geom_xmat`` (addresses)."""
    for i in range(3):
        c, u = load_f64(xpos, 3 * g + i), 0.0
        for k in range(3):
            m = load_f64(xmat, 9 * g + 3 * i + k)
            c += m * cap[row, k]
            u += m * cap[row, 3 + k]
        out[row, i], out[row, 3 + i] = c - u, c + u


@jit
def clearance(j, mj, fn, cl_plant, cl_lo, cl_hi, cl_g1, cl_g2, cl_rsum, cap, caprow, warm, cen, capw, stamp, out):
    """Row ``j`` of the hull clearance, as :meth:`auvform_mj.sim.plant.HullGeometry.clearance`: per vehicle
    pair, the smallest centre distance, then ``mj_geomDistance`` of last time's nearest geom pair, then of
    each other geom pair whose two lower bounds (bounding spheres, capsules) are below the best so far.

    Scratch: ``cen`` the centre distance of each geom pair, ``capw`` each geom's capsule ends in the world,
    made at most once per sample (``stamp`` the sample they were made for, plus one)."""
    for p in range(cl_plant.shape[0]):
        P = cl_plant[p]
        xpos, xmat, model, data = mj[P, M_GEOM_XPOS], mj[P, M_GEOM_XMAT], mj[P, M_MODEL], mj[P, M_DATA]
        a, b = cl_lo[p], cl_hi[p]
        best = math.inf
        for q in range(a, b):
            g1, g2 = 3 * cl_g1[q], 3 * cl_g2[q]
            dx = load_f64(xpos, g1) - load_f64(xpos, g2)
            dy = load_f64(xpos, g1 + 1) - load_f64(xpos, g2 + 1)
            dz = load_f64(xpos, g1 + 2) - load_f64(xpos, g2 + 2)
            cen[q] = math.sqrt(dx * dx + dy * dy + dz * dz)
            if cen[q] < best:
                best = cen[q]
        w = warm[p]
        if w >= 0:
            v = call_geom_distance(fn, model, data, cl_g1[w], cl_g2[w], best)
            if v < best:
                best = v
        for q in range(a, b):
            if q == w or cen[q] - cl_rsum[q] >= best + CLEARANCE_SLACK:
                continue
            r1, r2 = caprow[q, 0], caprow[q, 1]
            for r, g in ((r1, cl_g1[q]), (r2, cl_g2[q])):
                if stamp[r] != j + 1:
                    capsule_ends(xpos, xmat, g, cap, r, capw)
                    stamp[r] = j + 1
            gap = segment_distance(capw[r1, 0:3], capw[r1, 3:6], capw[r2, 0:3], capw[r2, 3:6])
            if gap - cap[r1, 6] - cap[r2, 6] >= best + CLEARANCE_SLACK:
                continue
            v = call_geom_distance(fn, model, data, cl_g1[q], cl_g2[q], best)
            if v < best:
                best, w = v, q
        warm[p] = max(w, a)
        out[j, p] = best


@entry
def run_steps(
    k0,
    k1,
    resume,
    h,
    period,
    step_fn,
    fl,
    ist,
    mj,
    veh,
    badw,
    alive,
    alive_f,
    counts,
    stp,
    trig,
    noise,
    sens,
    lp,
    lp_tgt,
    lp_u,
    lead,
    ds,
    ds_tgt,
    ds_u,
    dist,
    delta,
    fol,
    apf,
    apf_d1,
    apf_d2,
    apf_H,
    apf_rex,
    nom,
    tru,
    current,
    lim,
    f_steps,
    f_eff,
    f_bias,
    obs_p,
    ctl_p,
    obs,
    ctl,
    rec_t,
    rec,
    slot,
    cur,
    hull_R,
    hull_c,
    hull_vp,
    touch,
    peak,
    peak_t,
    dist_fn,
    cl_plant,
    cl_lo,
    cl_hi,
    cl_g1,
    cl_g2,
    cl_rsum,
    cl_cap,
    cl_caprow,
    cl_warm,
    cl_cen,
    cl_capw,
    cl_stamp,
    clear,
    act,
    lnk,
):
    """Physics steps ``k0 <= k < k1``; returns ``(status, k)`` (module docstring).

    ``resume``: where step ``k0`` starts (:data:`FRESH`, :data:`AT_PHYSICS`, :data:`AFTER_PHYSICS`).
    """
    n = veh.shape[0]
    eta, eta_dot, nu, tau, force = stp[0], stp[1], stp[2], stp[3], stp[4]
    n_steps, ce, le = fl[F_NSTEPS], fl[F_CE], fl[F_LE]
    for k in range(k0, k1):
        t = k * h
        start = resume if k == k0 else FRESH
        if start == FRESH:
            for i in range(n):
                qpos, qvel = mj[veh[i, 0], M_QPOS], mj[veh[i, 0], M_QVEL]
                for c in range(3):
                    eta[i, c] = load_f64(qpos, veh[i, 1 + c])
                    eta_dot[i, c] = load_f64(qvel, veh[i, 4 + c])
                sn, cs = sincos(eta[i, 2])
                trig[i, 0], trig[i, 1] = cs, sn
                nu[i, 0], nu[i, 1], nu[i, 2] = rotate_t(cs, sn, eta_dot[i, 0], eta_dot[i, 1], eta_dot[i, 2])
            if k % ce == 0:
                control_step(
                    k,
                    t,
                    period,
                    fl,
                    ist,
                    eta,
                    eta_dot,
                    nu,
                    trig,
                    noise,
                    sens,
                    lp,
                    lp_tgt,
                    lp_u,
                    lead,
                    delta,
                    fol,
                    apf,
                    apf_d1,
                    apf_d2,
                    apf_H,
                    apf_rex,
                    nom,
                    obs_p,
                    ctl_p,
                    obs,
                    ctl,
                    lim,
                    act,
                    lnk,
                )
            # actuate (eq. 12 and the limits), disturb, hydrodynamic forces, guard
            while ist[I_ENTRY] < f_steps.shape[0] and f_steps[ist[I_ENTRY]] <= k:
                ist[I_ENTRY] += 1
            e = ist[I_ENTRY]
            if fl[F_DS_ON]:
                harmonic(fl[F_DS_MODE], 0, t, ds[0], ds[1], ds[2][0], ds[2][1], ds[2][2], ds[2][3], ds_tgt, dist)
            bad = False
            for i in range(n):
                cs, sn = trig[i, 0], trig[i, 1]
                # thrusters deliver their wrench (ThrusterStage.deliver); eq. (12) acts on it
                thr, on = force[i], False  # (force[i]: a stand-in, read only where on)
                if act is not None:
                    afl, ideal, thr = act[X_FL], act[X_IDEAL], act[X_VEC][2]
                    on = afl[AF_ON] != 0 and not ideal[i]
                    if afl[AF_ON]:
                        p6 = act[X_WS][2 * act[X_LO].shape[1] + 6]
                        deliver_any(i, cs, sn, nu, current, act, act[X_FINS], p6, thr)
                for c in range(3):
                    tau[i, c] = clip(
                        f_eff[e, i, c] * (thr[c] if on else ctl[C_TAU_CMD, i, c]) + f_bias[e, i, c],
                        lim[0, i, c],
                        lim[1, i, c],
                    )
                # the wrench MuJoCo's actuators apply: the thrusters' own (their sites carry their forces)
                ta0, ta1, ta2 = (thr[0], thr[1], thr[2]) if on else (tau[i, 0], tau[i, 1], tau[i, 2])
                if fl[F_DS_ON]:
                    w0, w1, w2 = rotate_t(cs, sn, dist[ds_u[i], 0, 0], dist[ds_u[i], 0, 1], dist[ds_u[i], 0, 2])
                    d0, d1, d2 = nom[3, i, 0] * w0, nom[3, i, 1] * w1, nom[3, i, 2] * w2
                else:
                    d0, d1, d2 = 0.0, 0.0, 0.0
                u, v, r = nu[i, 0], nu[i, 1], nu[i, 2]
                m0, m1, m2 = tru[1, i, 0], tru[1, i, 1], tru[1, i, 2]
                l0, l1, l2 = tru[2, i, 0], tru[2, i, 1], tru[2, i, 2]
                q0, q1, q2 = tru[3, i, 0], tru[3, i, 1], tru[3, i, 2]
                if fl[F_CURRENT]:
                    c0, c1, c2 = rotate_t(cs, sn, current[i, 0], current[i, 1], current[i, 2])
                    a0, a1, a2 = body_acceleration(
                        m0,
                        m1,
                        m2,
                        l0,
                        l1,
                        l2,
                        q0,
                        q1,
                        q2,
                        u - c0,
                        v - c1,
                        r - c2,
                        tau[i, 0] + d0,
                        tau[i, 1] + d1,
                        tau[i, 2] + d2,
                    )
                    a0, a1, a2 = a0 - -r * c1, a1 - r * c0, a2 - 0.0
                else:
                    a0, a1, a2 = body_acceleration(
                        m0, m1, m2, l0, l1, l2, q0, q1, q2, u, v, r, tau[i, 0] + d0, tau[i, 1] + d1, tau[i, 2] + d2
                    )
                g0, g1, g2 = tru[0, i, 0], tru[0, i, 1], tru[0, i, 2]
                force[i, 0], force[i, 1], force[i, 2] = rotate(
                    cs,
                    sn,
                    g0 * a0 + g0 * (-r * v) - ta0,
                    g1 * a1 + g1 * (r * u) - ta1,
                    g2 * a2 + g2 * 0.0 - ta2,
                )
                if alive[i]:
                    for c in range(3):
                        if not (abs(tau[i, c]) <= HUGE and abs(force[i, c]) <= HUGE):
                            bad = True
            if bad:
                return GUARD, k
        if start != AFTER_PHYSICS:
            # physics: ended formations frozen (no forces), then mj_step of every model
            masked = ist[I_ANY_ENDED] != 0
            for i in range(n):
                p = veh[i, 0]
                ctrl, qfrc = mj[p, M_CTRL], mj[p, M_QFRC]
                for c in range(3):
                    if masked and not alive[i]:
                        tau[i, c], force[i, c] = 0.0, 0.0
                    if veh[i, 7 + c] >= 0:  # ideal actuation: the wrench itself
                        store_f64(ctrl, veh[i, 7 + c], tau[i, c])
                    store_f64(qfrc, veh[i, 4 + c], force[i, c])
                if act is not None:
                    ids, ast = act[X_IDS], act[X_ST]
                    for q in range(ids.shape[1]):  # thrusters: the force along each axis
                        if ids[i, q] >= 0:
                            store_f64(ctrl, ids[i, q], 0.0 if masked and not alive[i] else ast[A_FORCE, i, q])
            # ... hull contacts: MuJoCo can only find one where two hulls' reach overlaps (in the state this
            # step starts from, which its collision reads): elsewhere its contact search is switched off for the
            # step (no contact is lost, the step is bit-identical and cheaper); then (or while an event is
            # open) the monitor itself reads the step's contacts.
            near = ist[I_HULL_OPEN] != 0
            touch[:] = 0
            for q in range(hull_vp.shape[0]):
                i, j = hull_vp[q, 0], hull_vp[q, 1]
                if not (alive[i] and alive[j]):
                    continue  # an ended formation's hulls collide no more (PlantGroup.retire_hulls)
                dx = eta[i, 0] + hull_c[i, 0] - eta[j, 0] - hull_c[j, 0]
                dy = eta[i, 1] + hull_c[i, 1] - eta[j, 1] - hull_c[j, 1]
                if math.sqrt(dx * dx + dy * dy) <= hull_R[i] + hull_R[j] + 1e-6:
                    near = True
                    touch[veh[i, 0]] = 1
            for i in range(n):  # a state MuJoCo resets (mj_checkPos, mj_checkVel) puts every hull at the origin
                for c in range(3):
                    if not (abs(eta[i, c]) <= HUGE and abs(eta_dot[i, c]) <= HUGE):
                        touch[veh[i, 0]] = 1
            for p in range(mj.shape[0]):
                flags = mj[p, M_DISABLE]
                if flags != 0:
                    store_i32(flags, 0, mj[p, M_DISABLE_ON] if touch[p] else mj[p, M_DISABLE_OFF])
                call_step(step_fn, mj[p, M_MODEL], mj[p, M_DATA])
                if flags != 0:
                    store_i32(flags, 0, mj[p, M_DISABLE_ON])
            # the hull monitor (auvform_mj.sim.hulls): peak planar acceleration of each vehicle
            for i in range(n):
                qacc = mj[veh[i, 0], M_QACC]
                a = math.hypot(load_f64(qacc, veh[i, 4]), load_f64(qacc, veh[i, 5]))
                if a > peak[i]:
                    peak[i], peak_t[i] = a, k * h
            if near:
                return HULLS, k
        recording = k % le == 0
        if recording or k == n_steps:
            for p in range(mj.shape[0]):
                for w in range(badw.shape[0]):
                    if load_i32(mj[p, M_WARN], badw[w] * mj[p, M_WARN_STRIDE]) > 0:
                        return REJECTED, k
        if recording:
            j = ist[I_COUNT]
            record(
                j,
                t,
                fl,
                ist,
                eta,
                eta_dot,
                nu,
                trig,
                tau,
                nom,
                ctl,
                mj,
                veh,
                alive_f,
                counts,
                rec_t,
                rec,
                slot,
                cur,
                act,
                lnk,
            )
            if cl_plant.shape[0]:
                clearance(
                    j,
                    mj,
                    dist_fn,
                    cl_plant,
                    cl_lo,
                    cl_hi,
                    cl_g1,
                    cl_g2,
                    cl_rsum,
                    cl_cap,
                    cl_caprow,
                    cl_warm,
                    cl_cen,
                    cl_capw,
                    cl_stamp,
                    clear,
                )
    return DONE, k1
