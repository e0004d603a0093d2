"""Benchmark: single-run vs batched engine cost per vehicle-step, and raw mj_step.

Runs B copies of a paper scenario (initial x of AUV1 spread so they differ)
once batched (``simulate_many``) and a few singly (``simulate``), in one
process, and prints the cost per vehicle-step of each, their ratio, and the
implied throughput of 60 s runs per minute per core. Report the ratios: these
machines are noisy.

Usage: ``python bench/batched.py [--formations B] [--seconds S] [--scenario NAME]``.
"""

from __future__ import annotations

import argparse
import copy
import time

import mujoco

from auvform_mj.config import scenario
from auvform_mj.sim.setup import build
from auvform_mj.sim.simulate import simulate, simulate_many


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--formations", type=int, default=48)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--scenario", default="paper_case1")
    ap.add_argument("--singles", type=int, default=3, help="single runs timed for the comparison")
    args = ap.parse_args()
    base = scenario.load(args.scenario).to_dict()
    base["scenario"]["duration"] = args.seconds
    scns = []
    for i in range(args.formations):
        s = copy.deepcopy(base)
        s["vehicles"][0]["eta0"][0] -= 0.05 * i
        scns.append(scenario.resolve(s))
    nveh = len(base["vehicles"])
    t0 = time.perf_counter()
    simulate_many(scns)
    t_batch = time.perf_counter() - t0
    setup = build([scenario.as_scenario(s) for s in scns])
    steps = setup.n_steps + 1
    t0 = time.perf_counter()
    for s in scns[: args.singles]:
        simulate(s)
    t_single = (time.perf_counter() - t0) / args.singles
    # Raw mj_step over the batch's MuJoCo models, for the share MuJoCo takes.
    t0 = time.perf_counter()
    for _ in range(steps):
        for p in setup.plant.plants:
            mujoco.mj_step(p.model, p.data)
    t_raw = time.perf_counter() - t0
    per_b = t_batch / steps / (nveh * args.formations)
    per_s = t_single / steps / nveh
    per_raw = t_raw / steps / (nveh * args.formations)
    one_min = 60.0 / (per_b * nveh * 60_001)
    print(f"{args.formations} formations x {nveh} vehicles, {steps} steps, {len(setup.plant.plants)} MuJoCo models")
    print(f"single run      {per_s * 1e6:8.2f} us per vehicle-step")
    print(f"batched         {per_b * 1e6:8.2f} us per vehicle-step   (single / batched = {per_s / per_b:.1f})")
    print(f"raw mj_step     {per_raw * 1e6:8.2f} us per vehicle-step   (share of batched: {per_raw / per_b:.0%})")
    print(f"implied: {one_min:.0f} runs of 60 s per minute per core (batched, build time excluded)")


if __name__ == "__main__":
    main()
