"""Benchmark: what ``--rerun save`` adds to ``auvform run``, and where that time goes.

Runs ``auvform run SCENARIO`` with and without ``--rerun save``, each in a
fresh interpreter under cProfile, interleaved (the order alternates), ``--tries``
times each. Prints the load (``os.getloadavg``), the wall and CPU time of each
process, the median extra and its ratio, and from the profiles of the
``--rerun save`` runs the medians of the parts of that extra: the import of
``rerun``, the scene (the compiled MuJoCo model's geoms), the static content
with the layout, the recorded series, the closing content, Rerun's flush and
footer, and the fsync. Report the ratio and the parts: these machines are
noisy, and CPU time counts other work on a shared machine less than wall time.

Usage: ``python bench/rerun_save.py [--scenario NAME] [--tries N]``.
"""

from __future__ import annotations

import argparse
import os
import pstats
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: Parts of the extra, as ``(label, file suffix, function)`` in the profile of a ``--rerun save`` run.
PARTS = (
    ("import rerun", "rerun/__init__.py", "<module>"),
    ("scene (compiled model)", "outputs/rerun/scene.py", "from_scenario"),
    ("open .rrd + layout", "rerun/recording_stream.py", "save"),
    ("static content", "outputs/rerun/senders.py", "_send_static"),
    ("recorded series", "outputs/rerun/senders.py", "_send_rows"),
    ("closing content", "outputs/rerun/senders.py", "_send_closing"),
    ("rerun flush", "rerun/recording_stream.py", "flush"),
    ("rerun footer/close", "rerun/recording_stream.py", "disconnect"),
    ("fsync", "~", "<built-in method posix.fsync>"),
    ("save_run in all", "outputs/rerun/senders.py", "save_run"),
)


def cumtime(stats: pstats.Stats, suffix: str, func: str) -> float:
    """Cumulative seconds of ``func`` in files ending with ``suffix`` (summed over matches)."""
    return sum(v[3] for (f, _, name), v in stats.stats.items() if f.endswith(suffix) and name == func)  # type: ignore[attr-defined]


def one(scenario: str, out: Path, prof: Path, save: bool) -> tuple[float, float]:
    """One ``auvform run`` under cProfile: ``(wall s, CPU s)`` of its process."""
    cmd = [sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "auvform_mj.cli", "run", scenario]
    cmd += ["--out", str(out)] + (["--rerun", "save"] if save else [])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper_case1")
    ap.add_argument("--tries", type=int, default=3)
    args = ap.parse_args()
    runs: dict[bool, list[tuple[float, float]]] = {False: [], True: []}
    parts: dict[str, list[float]] = {label: [] for label, _, _ in PARTS}
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_rerun_") as tmp:
        one(args.scenario, Path(tmp) / "warm", Path(tmp) / "warm.prof", False)  # compile caches, warm the disk
        for i in range(args.tries):
            for save in (False, True) if i % 2 == 0 else (True, False):
                prof = Path(tmp) / f"{i}_{save}.prof"
                runs[save].append(one(args.scenario, Path(tmp) / f"run_{i}_{save}", prof, save))
                if save:
                    st = pstats.Stats(str(prof))
                    for label, suffix, func in PARTS:
                        parts[label].append(cumtime(st, suffix, func))
    load1 = os.getloadavg()
    print(f"auvform run {args.scenario} [--rerun save], {args.tries} tries each, interleaved, under cProfile")
    print(f"load average {load0[0]:.2f} before, {load1[0]:.2f} after, on {os.cpu_count()} CPUs")
    for save, label in ((False, "plain"), (True, "--rerun save")):
        walls, cpus = zip(*runs[save])
        print(f"  {label:13s} wall {' '.join(f'{w:.2f}' for w in walls)} s, CPU {' '.join(f'{c:.2f}' for c in cpus)} s")
    med = {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for k, v in runs.items()}
    for j, what in ((0, "wall"), (1, "CPU")):
        plain, saved = med[False][j], med[True][j]
        print(f"  median {what}: {plain:.2f} s -> {saved:.2f} s, +{saved - plain:.2f} s (x{saved / plain:.3f})")
    print("  where --rerun save's time goes (profile medians, s):")
    for label, values in parts.items():
        print(f"    {label:24s} {statistics.median(values):.3f}")


if __name__ == "__main__":
    main()
