"""Benchmark: sweep throughput, runs of 60 s per minute, on one core and on two, in one go.

Runs the command-line sweep of issue 11 (``auvform sweep paper_case1
--samples 128 --grid scenario.duration=60 --vary 'vehicles[0].eta0[0]=...'``,
the batched engine, process backend) with ``--workers 1`` and then
``--workers 2``, each as a fresh process, and prints for each: wall time, the
CPU time of the sweep and its workers, runs of 60 s per minute (wall), and the
one-core figure implied by the CPU time; then the parallel efficiency
``rate(2 workers) / (2 x rate(1 worker))``. The load average is printed before
and after: on a shared machine other work takes cores, which lowers the wall
figures (the CPU-time figure is less affected). Compare the two wall rates
of one invocation, taken a minute apart.

Usage: ``python bench/sweep.py [--samples N] [--seconds S] [--workers 1,2]``.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time


def one(samples: int, seconds: float, workers: int, out: str) -> tuple[float, float]:
    """Wall and CPU seconds (this sweep's processes) of one sweep."""
    cmd = [
        sys.executable,
        "-m",
        "auvform_mj",
        "sweep",
        "paper_case1",
        "--samples",
        str(samples),
        "--grid",
        f"scenario.duration={seconds:g}",
        "--vary",
        "vehicles[0].eta0[0]=uniform(-6,-2)",
        "--workers",
        str(workers),
        "--out",
        out,
    ]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise SystemExit(done.stderr[-2000:])
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per run")
    ap.add_argument("--workers", default="1,2", help="worker counts to time, comma-separated")
    args = ap.parse_args()
    print(
        f"{args.samples} runs of {args.seconds:g} s of paper_case1, batched engine; "
        f"load average before {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores"
    )
    scale = 60.0 / args.seconds  # report runs of 60 s
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        for w in (int(x) for x in args.workers.split(",")):
            wall, cpu = one(args.samples, args.seconds, w, os.path.join(tmp, f"w{w}"))
            rates[w] = 60.0 * args.samples / wall / scale
            print(
                f"workers {w}: wall {wall:6.1f} s, CPU {cpu:6.1f} s: {rates[w]:6.0f} runs of 60 s per minute (wall), "
                f"{60.0 * args.samples / cpu / scale:6.0f} per CPU-minute; load average now {os.getloadavg()[0]:.2f}"
            )
    if 1 in rates and 2 in rates:
        print(f"parallel efficiency, 2 workers: {rates[2] / (2 * rates[1]):.0%}")


if __name__ == "__main__":
    main()
