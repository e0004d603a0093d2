"""A clock that reads 0, for MuJoCo's ``mjcb_time`` (:func:`~.mjcall.timers_off`), compiled once and cached."""

from __future__ import annotations

from auvform_mj.core.jit import cfunc


@cfunc("float64()")
def zero_clock():
    return 0.0
