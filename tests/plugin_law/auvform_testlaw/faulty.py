"""Plug-in laws that break their protocol, for tests/test_extensions.py (registered there, not in pyproject.toml).

``SHAPE``: a controller returning ``u`` of shape ``(n, 2)``; ``BAD_DEFAULT``: a law whose gains
dataclass has a default its own check refuses; ``TupleGainsLaw``: gains of a type the schema cannot
read; ``Sideways``: an unknown ``actuation``.
"""

from dataclasses import dataclass

import numpy as np

from auvform_mj.laws.gains import gain, positive
from auvform_mj.laws.registry import LawSpec


class Returns:
    """A controller that returns ``make(n)`` for ``n`` vehicles."""

    def __init__(self, make):
        self.make = make

    def reset(self, context):
        self.n = len(context.names)

    def compute(self, t, x1, x2, d_hat, F, eta_d_ddot):
        return self.make(self.n)


@dataclass(frozen=True)
class BadDefaultGains:
    omega: float = gain(-1.0, positive, doc="natural frequency, rad/s (a default its own check refuses)")


SHAPE = LawSpec("shape", "controller", lambda g: Returns(lambda n: np.zeros((n, 2))))
BAD_DEFAULT = LawSpec("bad_default", "controller", lambda g: Returns(lambda n: np.zeros((n, 3))), BadDefaultGains)


@dataclass(frozen=True)
class TupleGains:
    k: tuple = (1.0, 2.0)


class TupleGainsLaw(Returns):
    Gains = TupleGains


class Sideways(Returns):
    actuation = "sideways"
