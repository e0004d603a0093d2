"""Benchmark: closed-loop cost per physics step against raw ``mj_step`` on the same model.

Times, in one process (these machines are noisy: report the ratios, which
compare numbers taken seconds apart, not the absolute times):

1. raw ``mj_step`` on the compiled paper-case model (3 vehicles), called from
   a Python loop (the baseline of issue 11) and as ``mj_step(nstep=N)`` (no
   Python at all), and ``mj_step(nstep=N)`` with MuJoCo's contact search off
   (the compiled loop switches it off for the steps in which no two hulls can
   touch, so this is the physics floor under the loop);
2. the compiled closed loop (``engine="compiled"``: reference, observer,
   controller, faults, disturbance, exact hydrodynamics, guard, recording);
3. the NumPy closed loop (``engine="python"``) over a shorter run.

Each is the best of ``--repeat`` rounds, interleaved; the compiled loop is warmed up once
first (the first call loads the cached machine code, or compiles it).

Usage: ``python bench/closed_loop.py [SCENARIO | --scenario NAME] [--seconds S] [--python-seconds S] [--repeat R]``
(``--scenario paper_case1_thrusters``: the thruster allocation and dynamics).
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco

from auvform_mj.config import scenario
from auvform_mj.sim.engine import run_setup
from auvform_mj.sim.setup import build
from auvform_mj.sim.simulate import default_laws


def best_of(repeat: int, *fns) -> list[float]:
    """Best wall time of each function over ``repeat`` rounds, the functions interleaved in
    each round so that a change of load on the machine hits all of them alike."""
    out = [[] for _ in fns]
    for _ in range(repeat):
        for times, fn in zip(out, fns):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
    return [min(t) for t in out]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="paper_case1")
    ap.add_argument("--scenario", dest="scenario_opt", metavar="NAME", help="the scenario (as the positional one)")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per compiled repeat")
    ap.add_argument("--python-seconds", type=float, default=2.0, help="simulated seconds per NumPy repeat (0: skip)")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    args.scenario = args.scenario_opt or args.scenario
    scn = scenario.load(args.scenario, {"scenario.duration": args.seconds})
    setup = build(scn)
    m, d = setup.plant.model, setup.plant.data
    steps = setup.n_steps + 1
    laws = default_laws(setup)

    t0 = time.perf_counter()
    run_setup(build(scenario.load(args.scenario, {"scenario.duration": 0.01})), *default_laws(setup), engine="compiled")
    warm = time.perf_counter() - t0

    # From the scenario's initial state, not mj_resetData: at qpos = 0 every hull sits at the origin
    # and MuJoCo would spend the steps on their contacts.
    def raw_python():
        setup.plant.set_state(*setup.initial_state())
        for _ in range(steps):
            mujoco.mj_step(m, d)

    def raw_c():
        setup.plant.set_state(*setup.initial_state())
        mujoco.mj_step(m, d, nstep=steps)

    contact = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)

    def raw_c_no_contacts():
        m.opt.disableflags |= contact
        try:
            raw_c()
        finally:
            m.opt.disableflags &= ~contact

    r, rc, rn, c = (
        x / steps
        for x in best_of(
            args.repeat, raw_python, raw_c, raw_c_no_contacts, lambda: run_setup(setup, *laws, engine="compiled")
        )
    )
    n = len(setup.names)
    print(
        f"scenario {scn.name}: {n} vehicles, {steps} steps x {args.repeat} repeats (best of); "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(f"first compiled call    {warm:9.3f} s    (loads the cached machine code, or compiles it)")
    print(f"raw mj_step (Python)   {r * 1e6:9.2f} us/step")
    print(f"raw mj_step (nstep)    {rc * 1e6:9.2f} us/step")
    print(f"  ... contact search off {rn * 1e6:7.2f} us/step")
    print(f"compiled loop          {c * 1e6:9.2f} us/step  ({c / n * 1e6:.2f} us per vehicle-step)")
    if args.python_seconds > 0:
        pset = build(scenario.load(args.scenario, {"scenario.duration": args.python_seconds}))
        plaws = default_laws(pset)
        p = best_of(max(1, args.repeat // 2), lambda: run_setup(pset, *plaws, engine="python"))[0] / (pset.n_steps + 1)
        print(f"NumPy loop             {p * 1e6:9.2f} us/step  ({p / n * 1e6:.2f} us per vehicle-step)")
    print(f"ratio compiled / raw mj_step (Python loop)  {c / r:6.2f}   (issue 11: <= 2, stretch 1.5)")
    print(f"ratio compiled / mj_step(nstep)             {c / rc:6.2f}")
    print(f"ratio compiled / mj_step(nstep), no contact search {c / rn:6.2f}   (against the physics it mostly steps)")
    if args.python_seconds > 0:
        print(f"ratio NumPy / raw mj_step (Python loop)     {p / r:6.1f}")
        print(f"speed-up compiled over NumPy                {p / c:6.1f}")
    print(f"real-time factor (compiled)                 {setup.h / c:6.0f}x  (simulated s per wall s)")


if __name__ == "__main__":
    main()
