"""A law of your own at compiled speed: PID with model compensation, its integral the kernel's state.

    python examples/compiled_controller.py [--duration 10] [--repeat 5]

The law (every array ``(n, 3)``, earth frame; ``h`` the control period)::

    z_k = z_{k-1} + h x1_k,   z_{-1} = 0         (the integral of the position error, forward Euler)
    u   = F + eta_d'' - d_hat - kp x1 - kd x2 - ki z
    s   = x2 + (kp x1 + ki z) / kd               (recorded as the series "s")

One class holds both forms of it. ``reset`` / ``compute`` are the NumPy form, which the NumPy
loop (``engine="python"``) calls and which is the kernel's oracle. ``kernel(context)`` returns
the compiled form (``auvform_mj.laws.kernel``): a numba function with the controller signature
``kernel(params, state, t, x, u, s)``, the gains as ``params`` ``(n, p)`` and the integral as
``state`` ``(1, n, 3)``. The compiled loop calls ``kernel(context)`` once per run and keeps its
own copy of the state, so every run starts from ``z = 0``, as ``reset`` does. Nothing is registered.

It prints the settling time on paper case 1 on both engines, how far apart the two runs are,
and the closed loop's cost per physics step against raw ``mj_step`` on the same model, measured
as ``bench/closed_loop.py`` measures it (same process, interleaved, best of ``--repeat``).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass

import mujoco
import numpy as np

import auvform_mj as af
from auvform_mj.laws.kernel import Kernel, columns, controller_kernel


@dataclass(frozen=True)
class PIDGains:
    """kp, kd: the ``pd`` baseline's. On paper case 1, ki = 1 settles (0.01) in 1.02 s against the PD's
    1.12 s; ki = 2 winds up over the first second's large errors and settles only after 5.6 s."""

    kp: float = af.gain(27.282334, doc="position gain, 1/s^2")
    kd: float = af.gain(10.446499, doc="velocity gain, 1/s")
    ki: float = af.gain(1.0, doc="integral gain, 1/s^3")


class PID:
    """PID with model compensation (module docstring), NumPy form and compiled form."""

    def __init__(self, gains: PIDGains = PIDGains()):
        self.gains = gains

    def reset(self, context: af.LawContext) -> None:
        self.h = context.control_period
        self.z = np.zeros((len(context.names), 3))

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot) -> af.ControlOutput:
        g = self.gains
        self.z = self.z + self.h * x1
        u = F + eta_d_ddot - d_hat - g.kp * x1 - g.kd * x2 - g.ki * self.z
        return af.ControlOutput(u, x2 + (g.kp * x1 + g.ki * self.z) / g.kd)

    def kernel(self, context: af.LawContext) -> Kernel:
        g, n = self.gains, len(context.names)
        return Kernel.of(pid_kernel, columns(n, g.kp, g.kd, g.ki, context.control_period), np.zeros((1, n, 3)))


@controller_kernel
def pid_kernel(P, S, t, x, u, s):
    """Every vehicle and axis of :meth:`PID.compute`, in its order of operations; ``P[i] = (kp, kd, ki, h)``,
    ``S[0]`` the integral ``z``."""
    for i in range(u.shape[0]):
        kp, kd, ki, h = P[i, 0], P[i, 1], P[i, 2], P[i, 3]
        for c in range(3):
            x1 = x.x1[i, c]
            z = S[0, i, c] + h * x1
            S[0, i, c] = z
            u[i, c] = x.F[i, c] + x.eta_d_ddot[i, c] - x.d_hat[i, c] - kp * x1 - kd * x.x2[i, c] - ki * z
            s[i, c] = x.x2[i, c] + (kp * x1 + ki * z) / kd


def settling(run: af.Run) -> float:
    """The slowest follower's settling time, s (inf if one never settles)."""
    return max(v["settling_time_s"] or np.inf for v in run.metrics["vehicles"].values() if v["role"] == "follower")


def cost_per_step(scenario: af.Scenario, controller, repeat: int) -> tuple[float, float, int]:
    """``(closed loop, raw mj_step)`` seconds per physics step and the number of steps, timed as
    ``bench/closed_loop.py`` times them: the compiled loop on a built setup against ``mj_step`` on the
    same MuJoCo model from the same initial state, called from Python, interleaved, best of ``repeat``."""
    from auvform_mj.sim.setup import build
    from auvform_mj.sim.simulate import default_laws, run_setup

    setup = build(scenario)
    m, d, steps = setup.plant.model, setup.plant.data, setup.n_steps + 1
    observer = default_laws(setup)[1]

    def raw():  # from the scenario's initial state, as the bench does (at qpos = 0 the hulls overlap)
        setup.plant.set_state(*setup.initial_state())
        for _ in range(steps):
            mujoco.mj_step(m, d)

    best = {"loop": np.inf, "raw": np.inf}
    for _ in range(repeat):  # interleaved: a change of load on the machine hits both alike
        for name, run in (("loop", lambda: run_setup(setup, controller, observer, engine="compiled")), ("raw", raw)):
            t0 = time.perf_counter()
            run()
            best[name] = min(best[name], time.perf_counter() - t0)
    return best["loop"] / steps, best["raw"] / steps, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    ap.add_argument("--repeat", type=int, default=5, help="timing rounds (best of)")
    args = ap.parse_args()
    scn = af.load("paper_case1", {"scenario.duration": args.duration})
    law = PID()
    compiled = af.simulate(scn, controller=law, engine="compiled")  # raises if the law cannot run compiled
    t0 = time.perf_counter()
    python = af.simulate(scn, controller=law, engine="python")  # the same object: compute(), not the kernel
    wall = time.perf_counter() - t0
    gap = max(float(np.max(np.abs(compiled.series[k] - python.series[k]))) for k in ("eta", "u"))
    print(f"PID settles in {settling(compiled):.2f} s compiled, {settling(python):.2f} s in NumPy")
    print(f"largest difference between the two runs in eta and u: {gap:.1e}")
    loop, raw, steps = cost_per_step(scn, law, args.repeat)
    print(f"raw mj_step    {raw * 1e6:7.2f} us/step")
    print(f"compiled loop  {loop * 1e6:7.2f} us/step: ratio to raw mj_step {loop / raw:.2f}")
    print(f"NumPy loop     {wall / steps * 1e6:7.2f} us/step: ratio to raw mj_step {wall / steps / raw:.1f}")


if __name__ == "__main__":
    main()
