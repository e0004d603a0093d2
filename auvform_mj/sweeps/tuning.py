"""The fair tuning protocol for the baseline controllers (docs/model.md §13).

Each baseline has one rate ``omega`` (1/s) that sets its gains:

- ``pd``:   ``kp = omega^2``, ``kd = 2 omega`` (critically damped);
- ``smc``:  ``c = omega`` (surface slope), reaching gain ``k = omega x 1 m/s``,
  boundary layer fixed;
- ``ntsm``: ``beta = omega``, reaching gain ``k = omega x 1 m/s``, exponent
  ``g = p/q`` and boundary layer fixed.

(The reaching gain scales with the rate: with a fixed one, the reaching phase
alone would take longer than the paper controller's settling time.) A coarse
log-spaced scan brackets the rate where the settling time (0.01) on paper
case 1 crosses the paper controller's, then bisection refines it; the gains
are then held fixed across every other condition.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

from auvform_mj.config import scenario as scenario_mod
from auvform_mj.sim.simulate import simulate

BASELINES = ("pd", "smc", "ntsm")


def gains(kind: str, omega: float, base: dict) -> dict:
    """The gain table of baseline ``kind`` for rate ``omega``; other keys from ``base``."""
    g = dict(base)
    if kind == "pd":
        g.update(kp=omega * omega, kd=2.0 * omega)
    elif kind == "smc":
        g.update(c=omega, k=omega * 1.0)
    elif kind == "ntsm":
        g.update(beta=omega, k=omega * 1.0)
    else:
        raise ValueError(f"unknown baseline {kind!r}")
    return g


def settling(scn: dict) -> float | None:
    """The slowest follower's settling time of a run, ``None`` if one never settles."""
    run = simulate(scn)
    if run.diverged:
        return None
    m = run.metrics
    ts = [v["settling_time_s"] for v in m["vehicles"].values() if v["role"] == "follower"]
    return None if any(t is None for t in ts) else max(ts)


def tune(
    spec: str = "paper_case1",
    duration: float = 10.0,
    kinds=BASELINES,
    lo: float = 0.5,
    hi: float = 200.0,
    iters: int = 10,
    log: Callable[[str], None] = lambda s: None,
) -> dict:
    """Tune each baseline's rate so its settling time matches the paper controller's.

    Args:
        spec: the tuning scenario (paper case 1).
        duration: simulated seconds per trial (settling happens in the first few).
        kinds: baselines to tune.
        lo, hi: bracket for ``omega``, 1/s; iters: bisection steps (in log omega).
            The result is the smallest rate found whose settling time does not exceed the target.

    Returns:
        ``{"target_s": t, kind: {"omega": w, "settling_s": t_kind, "gains": {...}}}``.
    """
    base = scenario_mod.load(spec).to_dict()
    base["scenario"]["duration"] = duration
    target = settling(base)
    log(f"paper controller (nfftsm): settling {target:.3f} s on {spec}")
    out: dict = {"target_s": target, "scenario": spec, "duration_s": duration}
    for kind in kinds:

        def trial(omega: float, kind: str = kind) -> float | None:  # bound now: the loop moves on
            scn = copy.deepcopy(base)
            scn["controller"]["kind"] = kind
            scn["controller"][kind] = gains(kind, omega, base["controller"][kind])
            return settling(scenario_mod.resolve(scn))

        grid = [lo * (hi / lo) ** (i / 12) for i in range(13)]
        times = [trial(w) for w in grid]
        slow = lambda ts: ts is None or ts > target  # noqa: E731
        pair = next((i for i in range(12) if slow(times[i]) and not slow(times[i + 1])), None)
        if pair is None:
            raise RuntimeError(f"{kind}: no rate in [{lo}, {hi}] 1/s reaches {target:.3f} s on {spec}")
        a, b = math.log(grid[pair]), math.log(grid[pair + 1])
        best = (grid[pair + 1], times[pair + 1])
        for _ in range(iters):
            mid = 0.5 * (a + b)
            ts = trial(math.exp(mid))
            if not slow(ts):
                b, best = mid, (math.exp(mid), ts)
            else:
                a = mid
        omega, ts = best
        out[kind] = {"omega": omega, "settling_s": ts, "gains": gains(kind, omega, base["controller"][kind])}
        log(f"{kind:5s}: omega = {omega:.4g} 1/s, settling {ts:.3f} s, gains {out[kind]['gains']}")
    return out


def as_toml(result: dict) -> str:
    """The tuned gains as ``[controller.<kind>]`` tables to paste into a scenario."""
    lines = [f"# auvform tune-baselines: settling matched to {result['target_s']:.3f} s on {result['scenario']}"]
    for kind in BASELINES:
        if kind in result:
            lines.append(f"[controller.{kind}]")
            for k, v in result[kind]["gains"].items():
                lines.append(f"{k} = {round(v, 6) if isinstance(v, float) else v}")
    return "\n".join(lines) + "\n"
