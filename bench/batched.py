"""Benchmark: the batched engine's cost per vehicle-step against raw ``mj_step``, single runs and the NumPy loop.

Runs B copies of a paper scenario (initial x of AUV1 spread so they differ),
in one process: batched (``simulate_many``) with the compiled loop, a few
single compiled runs, a short batched NumPy run, and raw ``mj_step`` on the
batch's own MuJoCo models (``nstep``, no Python). Prints the cost per
vehicle-step of each (best of ``--repeat``, CPU time of this process, so that
other work on a shared machine counts less), their ratios, and the implied
throughput of 60 s runs per minute per core. Report the ratios: these
machines are noisy.

Usage: ``python bench/batched.py [--formations B] [--seconds S] [--scenario NAME] [--chunk N]``.
"""

from __future__ import annotations

import argparse
import copy
import os
import time

import mujoco

from auvform_mj.config import scenario
from auvform_mj.sim.setup import build
from auvform_mj.sim.simulate import simulate, simulate_many

ROW_SERIES = ("eta", "x1", "d_hat", "d_true", "tau_cmd", "tau_applied")  # what a sweep records


def cpu_best(repeat: int, fn) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        out.append(time.process_time() - t0)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--formations", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--scenario", default="paper_case1")
    ap.add_argument("--chunk", type=int, default=12, help="most vehicles per MuJoCo model")
    ap.add_argument("--singles", type=int, default=3, help="single runs timed for the comparison")
    ap.add_argument("--python-seconds", type=float, default=1.0, help="simulated seconds of the NumPy batch (0: skip)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    base = scenario.load(args.scenario).to_dict()

    def batch(seconds: float) -> list[dict]:
        out = []
        for i in range(args.formations):
            s = copy.deepcopy(base)
            s["scenario"]["duration"] = seconds
            s["vehicles"][0]["eta0"][0] -= 0.05 * i
            out.append(scenario.resolve(s))
        return out

    scns = batch(args.seconds)
    simulate(scns[0] | {"scenario": scns[0]["scenario"] | {"duration": 0.01}})  # load the compiled loop
    nveh = len(base["vehicles"])
    setup = build([scenario.as_scenario(s) for s in scns], chunk_bodies=args.chunk)
    steps = setup.n_steps + 1
    vsteps = steps * nveh * args.formations
    t_batch = cpu_best(args.repeat, lambda: simulate_many(scns, chunk_bodies=args.chunk, series=ROW_SERIES))
    t_single = cpu_best(args.repeat, lambda: [simulate(s) for s in scns[: args.singles]]) / args.singles

    def raw():
        setup.plant.set_state(*setup.initial_state())
        for p in setup.plant.plants:
            mujoco.mj_step(p.model, p.data, nstep=steps)

    t_raw = cpu_best(args.repeat, raw)
    per_b, per_s, per_raw = t_batch / vsteps, t_single / (steps * nveh), t_raw / vsteps
    print(
        f"{args.formations} formations x {nveh} vehicles, {steps} steps, {len(setup.plant.plants)} MuJoCo models "
        f"(<= {args.chunk} vehicles); CPU time, best of {args.repeat}; load average {os.getloadavg()[0]:.1f} "
        f"on {os.cpu_count()} cores"
    )
    print(f"raw mj_step (nstep)   {per_raw * 1e6:8.3f} us per vehicle-step")
    print(
        f"batched, compiled     {per_b * 1e6:8.3f} us per vehicle-step   "
        f"(batched / raw mj_step = {per_b / per_raw:.2f})"
    )
    print(f"single, compiled      {per_s * 1e6:8.3f} us per vehicle-step   (single / batched = {per_s / per_b:.2f})")
    if args.python_seconds > 0:
        pscns = batch(args.python_seconds)
        psteps = round(args.python_seconds / setup.h) + 1
        t_py = cpu_best(1, lambda: simulate_many(pscns, chunk_bodies=args.chunk, series=ROW_SERIES, engine="python"))
        per_py = t_py / (psteps * nveh * args.formations)
        print(
            f"batched, NumPy        {per_py * 1e6:8.3f} us per vehicle-step   (NumPy / compiled = {per_py / per_b:.1f})"
        )
    run_steps = nveh * (round(60.0 / setup.h) + 1)
    print(
        f"implied: {60.0 / (per_b * run_steps):.0f} runs of 60 s per minute per core "
        "(batched, compiled; build, validation and metrics included)"
    )


if __name__ == "__main__":
    main()
