"""Benchmark: closed-loop cost per physics step against raw ``mj_step`` on the same model.

Times, in one process and one run (these machines are noisy, so report
ratios, not absolute numbers):

1. raw ``mj_step`` on the compiled paper-case model (3 vehicles), no Python work;
2. the full closed loop of ``auvform_mj.sim.loop.simulate`` (reference,
   observer, controller, faults, disturbance, exact hydrodynamics, recording).

Usage: ``python bench/closed_loop.py [SCENARIO] [--seconds S] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import time

import mujoco

from auvform_mj.config import scenario
from auvform_mj.sim.loop import run_setup
from auvform_mj.sim.setup import build
from auvform_mj.sim.simulate import default_laws


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario", nargs="?", default="paper_case1")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per closed-loop repeat")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    scn = scenario.load(args.scenario, {"scenario.duration": args.seconds})
    setup = build(scn)
    m, d = setup.plant.model, setup.plant.data
    steps = setup.n_steps + 1

    raw, loop = [], []
    for _ in range(args.repeat):
        mujoco.mj_resetData(m, d)
        t0 = time.perf_counter()
        for _ in range(steps):
            mujoco.mj_step(m, d)
        raw.append((time.perf_counter() - t0) / steps)
        t0 = time.perf_counter()
        run_setup(setup, *default_laws(setup))
        loop.append((time.perf_counter() - t0) / steps)
    r, c = min(raw), min(loop)
    n = len(setup.names)
    print(f"scenario {scn.name}: {n} vehicles, {steps} steps x {args.repeat} repeats (best of)")
    print(f"raw mj_step            {r * 1e6:9.2f} us/step")
    print(f"closed loop            {c * 1e6:9.2f} us/step  ({c / n * 1e6:.1f} us per vehicle-step)")
    print(f"ratio loop / mj_step   {c / r:9.1f}")
    print(f"real-time factor       {setup.h / c:9.2f}x  (simulated s per wall s)")


if __name__ == "__main__":
    main()
