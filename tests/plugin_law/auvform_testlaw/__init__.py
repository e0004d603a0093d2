"""A critically damped linear law with model compensation, as a plug-in: ``controller.kind = "damped"``.

``u = F + eta_d'' - d_hat - omega^2 x1 - 2 omega x2``; gains in ``[controller.damped]``.
"""

from dataclasses import dataclass

from auvform_mj.laws.gains import gain, positive
from auvform_mj.laws.registry import LawSpec


@dataclass(frozen=True)
class DampedGains:
    omega: float = gain(3.0, positive, doc="natural frequency, rad/s")


class Damped:
    def __init__(self, gains: DampedGains):
        self.w = gains.omega

    def reset(self, context):
        pass

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot):
        return F + eta_d_ddot - d_hat - self.w**2 * x1 - 2.0 * self.w * x2


SPEC = LawSpec("damped", "controller", Damped, DampedGains, summary="critically damped linear law (test plug-in)")
