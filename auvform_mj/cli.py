"""Command line: ``auvform run | list | bounds | check``.

Bad input prints one line on stderr and exits with status 2, no traceback.
A run that diverges prints where, writes what it recorded and exits with 1.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from . import scenario as scenario_mod
from .resources import ModelError, shipped_scenarios

EXIT_BAD_INPUT = 2
EXIT_DIVERGED = 1


class UsageError(Exception):
    """A user-facing error; the CLI prints it as one line and exits 2."""


class _ArgParser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints usage too)
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"auvform: error: {message}\n")


class ProgressBar:
    """A one-line progress bar on a terminal; silent when stderr is not one."""

    def __init__(self, label: str, stream=None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self.label, self.t0, self.last = label, time.perf_counter(), -1

    def __call__(self, frac: float) -> None:
        if not self.enabled:
            return
        pct = int(frac * 100)
        if pct == self.last:
            return
        self.last = pct
        n = int(frac * 30)
        el = time.perf_counter() - self.t0
        self.stream.write(f"\r{self.label} [{'#' * n}{'.' * (30 - n)}] {pct:3d}%  {el:6.1f} s")
        if frac >= 1.0:
            self.stream.write("\n")
        self.stream.flush()


def _load(spec: str) -> dict:
    try:
        return scenario_mod.load(spec)
    except (scenario_mod.ScenarioError, ModelError) as exc:
        raise UsageError(f"{spec}: {exc}") from None


def _fmt(x: Optional[float], unit: str = "", digits: int = 4) -> str:
    return "-" if x is None else f"{x:.{digits}g}{unit}"


def summary_table(metrics: dict) -> str:
    """Per-vehicle settling time, final distance to the leader and observer RMS."""
    rows = [("vehicle", "role", "settling", "dist. to leader", "observer RMS (x, y, psi)")]
    for name, v in metrics["vehicles"].items():
        rms = v["observer_rms"]
        rows.append(
            (
                name,
                v["role"],
                _fmt(v["settling_time_s"], " s"),
                _fmt(v["final_distance_to_leader_m"], " m", 6),
                "-" if rms is None else ", ".join(f"{x:.2e}" for x in rms),
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    b = metrics["bounds_s"]
    lines.append(f"fixed-time bound T = {b['T']:.1f} s; min pairwise distance {_fmt(metrics['min_pairwise_distance_m'], ' m')}")
    return "\n".join(lines)


def cmd_run(args) -> int:
    from . import metrics as metrics_mod
    from .plant import silence_mujoco_warnings
    from .runfolder import write_run
    from .simulation import simulate

    scn = _load(args.scenario)
    out = Path(args.out) if args.out else Path("renders") / scn["scenario"]["name"]
    silence_mujoco_warnings()
    bar = ProgressBar(scn["scenario"]["name"])
    t0 = time.perf_counter()
    rec, setup = simulate(scn, progress=bar)
    wall = time.perf_counter() - t0
    arrays = rec.arrays()
    met = metrics_mod.compute(arrays, scn, setup.bounds, rec.diverged)
    write_run(out, scn, arrays, met)
    if rec.diverged:
        print(f"auvform: {rec.diverged['message']}; wrote what was recorded to {out}/", file=sys.stderr)
        return EXIT_DIVERGED
    print(summary_table(met))
    dur = scn["scenario"]["duration"]
    print(f"simulated {dur:g} s in {wall:.1f} s ({dur / wall:.2f}x real time); run folder: {out}/")
    return 0


def cmd_list(args) -> int:
    for name, path in shipped_scenarios().items():
        desc = scenario_mod.load(path)["scenario"]["description"]
        print(f"{name:28s} {desc}")
    return 0


def cmd_bounds(args) -> int:
    from .bounds import settling_bounds
    from .controller import ControllerParams
    from .observer import ObserverParams
    from .simulation import _params

    scn = _load(args.scenario)
    b = settling_bounds(_params(ObserverParams, scn["observer"]), _params(ControllerParams, scn["controller"]))
    print(f"T0 = {b['T0']:.4f} s   (observer, eq. 24)")
    print(f"T1 = {b['T1']:.4f} s   (reaching phase, eq. 38)")
    print(f"T2 = {b['T2']:.4f} s   (sliding phase, eq. 39)")
    print(f"T  = {b['T']:.4f} s   (settling bound max(T0, T1) + T2)")
    return 0


def cmd_check(args) -> int:
    scn = _load(args.scenario)
    print(f"{args.scenario}: ok ({scn['scenario']['name']}, {len(scn['vehicles'])} vehicles)")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = _ArgParser(prog="auvform", description="Fixed-time AUV formation control in MuJoCo.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_ArgParser)
    r = sub.add_parser("run", help="run a scenario headless and write its run folder")
    r.add_argument("scenario", help="scenario file, or the name of a shipped scenario")
    r.add_argument("--out", help="run folder (default: renders/<scenario name>/)")
    r.set_defaults(func=cmd_run)
    sub.add_parser("list", help="list the shipped scenarios").set_defaults(func=cmd_list)
    b = sub.add_parser("bounds", help="print the fixed-time bounds T0, T1, T2, T")
    b.add_argument("scenario")
    b.set_defaults(func=cmd_bounds)
    c = sub.add_parser("check", help="validate a scenario only")
    c.add_argument("scenario")
    c.set_defaults(func=cmd_check)
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except UsageError as exc:
        print(f"auvform: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("auvform: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
