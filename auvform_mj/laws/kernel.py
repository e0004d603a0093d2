"""Compiled laws: how a controller or an observer runs inside the compiled loop.

A law object that has a method ``kernel(context)`` runs in the compiled loop
(:mod:`auvform_mj.sim.compiled`); one without it runs in the NumPy loop, and
the loop says so once. ``kernel`` returns a :class:`Kernel`: a numba-compiled
function with the role's fixed signature, its gains as a float array
``params`` ``(n, p)`` (one row per vehicle: a gain that differs between the
formations of a batch is a column of different values) and its state
``state`` ``(m, n, 3)`` (``m`` values per vehicle and axis, ``m = 0`` for a
stateless law), which the loop hands back at every call. The loop never
looks inside either array: their layout is the law's own, written next to
its equations in its module.

Signatures (every array C-contiguous float64, ``(n, 3)`` over the run's
vehicles unless said; the law writes its outputs in place):

- controller, :data:`CONTROLLER`: ``kernel(params, state, t, x, u, s)``.
  ``x`` is a :class:`~auvform_mj.laws.protocols.LawInput` of the sensed state,
  the references, the errors, ``d_hat`` and ``F``. A ``"full"`` controller
  writes ``u`` (the earth-frame acceleration command of eq. 37); an
  ``"underactuated"`` one writes the body wrench ``(X, 0, N)`` into ``u``.
  ``s`` is its sliding (or error) variable, recorded as the series ``s``.
- observer, :data:`OBSERVER`: ``kernel(params, state, first, x2, g_prev, dt, d_hat)``.
  ``first`` is 1 at the first control step (reset the state from ``x2``; the
  estimate there is 0) and 0 after; ``g_prev = u - F - eta_d''`` held over
  the last period ``dt`` (docs/model.md §6).

The function is called through its address (numba's first-class function
type), so the compiled loop is compiled once for every law of a role and a
plug-in law needs no change to this package. Write it with
:func:`controller_kernel` / :func:`observer_kernel` (``numba.njit`` with the
project's options: NumPy's error model, no fast-math, the on-disk cache), or
with any ``numba.njit`` function that compiles for the signature.

Debugging: with ``NUMBA_DISABLE_JIT=1`` every kernel is plain Python, and
:func:`call_controller` / :func:`call_observer` run it line by line (``pdb``,
prints) on arrays you give it; the compiled loop itself cannot run then (it
reaches MuJoCo by address), so ``engine="auto"`` takes the NumPy loop, which
runs the laws' NumPy ``compute``/``update``: the independent oracle the
kernels are tested against (docs/contributing.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import types
from numba.experimental.function_type import _get_wrapper_address

from auvform_mj.core.jit import kernel_jit
from auvform_mj.laws.protocols import LawInput

A2 = types.float64[:, ::1]
A3 = types.float64[:, :, ::1]
#: numba's type of a :class:`LawInput` of ``(n, 3)`` arrays.
LAW_INPUT = types.NamedUniTuple(A2, len(LawInput._fields), LawInput)
#: ``kernel(params, state, t, x, u, s)`` of a controller.
CONTROLLER = types.void(A2, A3, types.float64, LAW_INPUT, A2, A2)
#: ``kernel(params, state, first, x2, g_prev, dt, d_hat)`` of an observer.
OBSERVER = types.void(A2, A3, types.int64, A2, A2, types.float64, A2)
SIGNATURES = {"controller": CONTROLLER, "observer": OBSERVER}


def controller_kernel(fn):
    """Decorate a controller's kernel (:data:`CONTROLLER`); compiled on first use, cached on disk."""
    return kernel_jit(fn)


def observer_kernel(fn):
    """Decorate an observer's kernel (:data:`OBSERVER`); compiled on first use, cached on disk."""
    return kernel_jit(fn)


@dataclass(frozen=True)
class Kernel:
    """A law's compiled form (module docstring).

    Attributes:
        function: a numba dispatcher that compiles for the role's signature.
        params: the law's gains ``(n, p)`` float64, its own layout.
        state: the law's state ``(m, n, 3)`` float64, its own layout (the loop owns this copy).
    """

    function: Any
    params: np.ndarray
    state: np.ndarray

    @classmethod
    def of(cls, function: Any, params: np.ndarray, state: np.ndarray | None = None, n: int = 0) -> Kernel:
        """A :class:`Kernel` with C-contiguous float64 arrays; ``state`` ``None``: no state (``(0, n, 3)``)."""
        p = np.ascontiguousarray(params, dtype=np.float64)
        if p.ndim != 2:
            raise ValueError(f"a kernel's params must be (n, p), not of shape {p.shape}")
        s = np.zeros((0, n or p.shape[0], 3)) if state is None else np.ascontiguousarray(state, dtype=np.float64)
        if s.ndim != 3 or s.shape[2] != 3:
            raise ValueError(f"a kernel's state must be (m, n, 3), not of shape {s.shape}")
        return cls(function, p, s)


class Address(types.WrapperAddressProtocol):
    """A kernel as numba's first-class function value: its address for the role's signature."""

    def __init__(self, function: Any, signature: Any):
        self.function, self.sig = function, signature
        self.address = 0

    def __wrapper_address__(self) -> int:
        # numba asks at every call of a compiled function that takes this one (looking it up costs
        # ~60 us): the address is found once, after which the kernel stays compiled in this process.
        if not self.address:
            self.address = _get_wrapper_address(self.function, self.sig)
        return self.address

    def signature(self) -> Any:
        return self.sig


def columns(n: int, *values: Any) -> np.ndarray:
    """``(n, len(values))`` float64: each value a scalar, or a per-vehicle ``(n, 1)`` array (a batch's
    differing gain), broadcast down its column."""
    out = np.empty((n, max(1, len(values))))
    for j, v in enumerate(values):
        out[:, j] = np.broadcast_to(np.asarray(v, dtype=float).reshape(-1), (n,))
    return out


#: The methods whose arithmetic a kernel replaces, by role.
METHODS = {"controller": ("compute", "compute_wrench"), "observer": ("reset", "update")}


def _owner(cls: type, name: str) -> type | None:
    """The class in ``cls``'s MRO that defines ``name``."""
    return next((c for c in cls.__mro__ if name in vars(c)), None)


def why_python(law: object, role: str) -> str | None:
    """``None`` when the law runs compiled, else why it runs in the NumPy loop: it has no ``kernel``, or a
    subclass overrides its Python arithmetic (:data:`METHODS`) below the class that wrote the kernel (the
    kernel would no longer be the law)."""
    cls = type(law)
    owner = _owner(cls, "kernel")
    if owner is None or not callable(getattr(law, "kernel", None)):
        return f"{role} {cls.__name__} has no compiled kernel (auvform_mj.laws.kernel)"
    for name in METHODS[role]:
        o = _owner(cls, name)
        if o is not None and o is not owner and issubclass(o, owner):
            return f"{role} {cls.__name__} overrides {name}() but not kernel()"
    return None


def kernel_of(law: object, context: Any, role: str) -> Kernel | None:
    """The law's :class:`Kernel` for this run, or ``None`` for a Python-only law.

    Raises:
        TypeError: ``kernel()`` returned something other than a :class:`Kernel`.
    """
    make = getattr(law, "kernel", None)
    if make is None:
        return None
    k = make(context)
    if not isinstance(k, Kernel):
        raise TypeError(f"{role} {type(law).__name__}.kernel() returned {type(k).__name__}, expected a Kernel")
    return k


def _a2(x: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64)


def call_controller(k: Kernel, t: float, x: LawInput) -> tuple[np.ndarray, np.ndarray]:
    """Run a controller's kernel from Python: ``(u, s)`` (for an underactuated law ``u`` is the wrench)."""
    n = x.x1.shape[0]
    u, s = np.zeros((n, 3)), np.zeros((n, 3))
    k.function(k.params, k.state, float(t), LawInput(*map(_a2, x)), u, s)
    return u, s


def call_observer(k: Kernel, first: bool, x2: np.ndarray, g_prev: np.ndarray, dt: float) -> np.ndarray:
    """Run an observer's kernel from Python: ``d_hat``."""
    d_hat = np.zeros(x2.shape)
    k.function(k.params, k.state, int(first), _a2(x2), _a2(g_prev), float(dt), d_hat)
    return d_hat
