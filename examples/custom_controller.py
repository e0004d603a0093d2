"""Put your own law on the paper's plant, beside the paper's: a PD on the sliding surface.

    python examples/custom_controller.py [--duration 10]

A law is any object with ``reset`` and ``compute`` (the ``auvform_mj.Controller``
protocol); nothing is registered. This one keeps the paper's sliding surface
``S = x2 + sigma(x1)`` (eq. 32, ``sigma`` its position part) and drives it with a
PD-like reaching law instead of the fast fixed-time one (eqs. 36-37):

    u = F + eta_d'' - d_hat - k S - c sigma(x1)
"""

import argparse

import numpy as np

import auvform_mj as af
from auvform_mj.laws.controllers.nfftsm import ControllerParams, sliding_surface


class SurfacePD:
    """PD reaching on the paper's surface; every array ``(n, 3)``, earth frame."""

    def __init__(self, surface: ControllerParams, k: float = 5.0, c: float = 2.0):
        self.surface, self.k, self.c = surface, k, c

    def reset(self, context: af.LawContext) -> None:
        pass  # stateless; context.nominal, .thrust_limit, .control_period are there if needed

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot):
        s = sliding_surface(self.surface, x1, x2)
        u = F + eta_d_ddot - d_hat - self.k * s - self.c * (s - x2)
        return af.ControlOutput(u, s)  # s is recorded as the series "s"


def settling(run: af.Run) -> float:
    """The slowest follower's settling time, s (inf if one never settles)."""
    return max(v["settling_time_s"] or np.inf for v in run.metrics["vehicles"].values() if v["role"] == "follower")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds")
    args = ap.parse_args()
    scn = af.load("paper_case1", {"scenario.duration": args.duration})
    paper = af.simulate(scn)
    mine = af.simulate(scn, controller=SurfacePD(scn.controller.params))
    print(f"paper's law (nfftsm)   settles in {settling(paper):.2f} s")
    print(f"surface PD (this file) settles in {settling(mine):.2f} s")
