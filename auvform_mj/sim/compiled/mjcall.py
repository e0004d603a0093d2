"""Reaching MuJoCo's memory and ``mj_step`` from compiled code, by address.

The compiled loop calls MuJoCo's C function ``mj_step(const mjModel*, mjData*)``
directly, with no Python between steps. Every address comes from the Python
bindings at run time, never from a hard-coded struct offset: the model and
data pointers from ``MjModel._address`` / ``MjData._address``, each array
(``qpos``, ``qvel``, ``qacc``, ``ctrl``, ``qfrc_applied``, the warning counters)
from the NumPy view the bindings give of it (``.ctypes.data``), and
``mj_step`` from the MuJoCo library the bindings loaded. These addresses stay
valid as long as the ``MjModel``/``MjData`` objects live: the caller keeps
them alive for as long as the compiled loop runs.

A ``mju_error`` raised inside ``mj_step`` cannot unwind through compiled code
(the process would abort); the planar models here have no contacts or
constraints, where MuJoCo could run out of arena memory, so none is expected.
"""

from __future__ import annotations

import ctypes
import sys
from functools import lru_cache
from pathlib import Path

import mujoco
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic


class MujocoLibraryError(RuntimeError):
    """The MuJoCo shared library (for ``mj_step``) cannot be found."""


def _library_candidates() -> list[Path]:
    here = Path(mujoco.__file__).resolve().parent
    names = {"linux": "libmujoco.so*", "darwin": "libmujoco*.dylib", "win32": "mujoco*.dll"}
    pattern = names.get(sys.platform, "libmujoco*")
    found = sorted(here.glob(pattern)) + sorted(here.glob("**/" + pattern))
    if sys.platform == "linux":  # prefer the very file this process mapped for the bindings
        try:
            maps = Path("/proc/self/maps").read_text().splitlines()
        except OSError:
            maps = []
        mapped = {Path(line.split()[-1]) for line in maps if "libmujoco" in line and line.split()[-1].startswith("/")}
        found = sorted(mapped) + [p for p in found if p not in mapped]
    return found


@lru_cache(maxsize=4)
def function_address(name: str) -> int:
    """Address of the C function ``name`` in the MuJoCo library the Python bindings use."""
    for path in _library_candidates():
        try:
            lib = ctypes.CDLL(str(path))
        except OSError:
            continue
        address = ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
        if address:
            return int(address)
    raise MujocoLibraryError(f"no MuJoCo shared library found beside {mujoco.__file__}")


def mj_step_address() -> int:
    """Address of ``mj_step``."""
    return function_address("mj_step")


#: Columns of the per-model address table (:func:`model_table`).
M_MODEL, M_DATA, M_QPOS, M_QVEL, M_QACC, M_CTRL, M_QFRC, M_WARN, M_WARN_STRIDE, M_GEOM_XPOS = range(10)

#: MuJoCo's warnings that void a state (it zeroes the control or resets the data).
BAD_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADCTRL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


def model_table(plants) -> np.ndarray:
    """``(P, 10)`` int64 addresses of each plant's model, data and arrays (columns ``M_*``)."""
    rows = []
    for p in plants:
        m, d = p.model, p.data
        warn = d.warning.number  # a live int32 view of mjData.warning[i].number
        assert warn.strides[0] % 4 == 0 and d.geom_xpos.flags.c_contiguous
        rows.append(
            [
                m._address,
                d._address,
                d.qpos.ctypes.data,
                d.qvel.ctypes.data,
                d.qacc.ctypes.data,
                d.ctrl.ctypes.data,
                d.qfrc_applied.ctypes.data,
                warn.ctypes.data,
                warn.strides[0] // 4,
                d.geom_xpos.ctypes.data,
            ]
        )
    return np.array(rows, dtype=np.int64).reshape(-1, 10)


def hull_reach(plants) -> tuple[np.ndarray, np.ndarray]:
    """Per vehicle of the group, ``(R, c)``: no hull geom reaches farther than ``R`` (m) in the
    plane from the yaw axis, which sits at ``c + (x, y)`` (``c`` ``(n, 2)``, from ``qpos``).

    Two vehicles whose axes are farther apart than ``R_i + R_j`` cannot touch: MuJoCo
    finds no contact between them (each geom lies inside its bounding sphere). Reads the
    model at the current state after ``mj_kinematics`` (which changes no state).
    """
    R, c = [], []
    for p in plants:
        m, d = p.model, p.data
        mujoco.mj_kinematics(m, d)
        hull = (p.hulls.geom_row >= 0) & ((m.geom_contype | m.geom_conaffinity) != 0)
        for q, name in enumerate(p.names):
            axis = d.xanchor[m.joint(f"{name}/yaw").id][:2]
            g = np.nonzero(hull & (p.hulls.geom_row == q))[0]
            reach = np.hypot(*(d.geom_xpos[g, :2] - axis).T) + m.geom_rbound[g]
            R.append(float(reach.max()) if len(g) else -np.inf)
            c.append(axis - d.qpos[p._qadr[q, :2]])
    return np.array(R), np.array(c, dtype=float).reshape(-1, 2)


def bad_warning_indices() -> np.ndarray:
    return np.array([int(w) for w in BAD_WARNINGS], dtype=np.int64)


@intrinsic
def call_step(typingctx, fn, model, data):
    """``fn(model, data)``: call the C function at address ``fn`` as ``void fn(void*, void*)``."""
    if not all(isinstance(a, types.Integer) for a in (fn, model, data)):
        return None
    sig = types.void(fn, model, data)

    def codegen(context, builder, signature, args):
        vp = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.VoidType(), [vp, vp])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        builder.call(f, [builder.inttoptr(args[1], vp), builder.inttoptr(args[2], vp)])
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def call_geom_distance(typingctx, fn, model, data, geom1, geom2, distmax):
    """``fn(model, data, geom1, geom2, distmax, NULL)`` as ``mj_geomDistance`` (``double``)."""
    if not (all(isinstance(a, types.Integer) for a in (fn, model, data, geom1, geom2)) and distmax == types.float64):
        return None
    sig = types.float64(fn, model, data, geom1, geom2, distmax)

    def codegen(context, builder, signature, args):
        vp, i32, dbl = ir.IntType(8).as_pointer(), ir.IntType(32), ir.DoubleType()
        fnty = ir.FunctionType(dbl, [vp, vp, i32, i32, dbl, dbl.as_pointer()])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(
            f,
            [
                builder.inttoptr(args[1], vp),
                builder.inttoptr(args[2], vp),
                builder.trunc(args[3], i32),
                builder.trunc(args[4], i32),
                args[5],
                ir.Constant(dbl.as_pointer(), None),
            ],
        )

    return sig, codegen


@intrinsic
def load_f64(typingctx, addr, index):
    """``((double*) addr)[index]``."""
    if not (isinstance(addr, types.Integer) and isinstance(index, types.Integer)):
        return None
    sig = types.float64(addr, index)

    def codegen(context, builder, signature, args):
        p = builder.inttoptr(args[0], ir.DoubleType().as_pointer())
        return builder.load(builder.gep(p, [args[1]]))

    return sig, codegen


@intrinsic
def store_f64(typingctx, addr, index, value):
    """``((double*) addr)[index] = value``."""
    if not (isinstance(addr, types.Integer) and isinstance(index, types.Integer) and value == types.float64):
        return None
    sig = types.void(addr, index, value)

    def codegen(context, builder, signature, args):
        p = builder.inttoptr(args[0], ir.DoubleType().as_pointer())
        builder.store(args[2], builder.gep(p, [args[1]]))
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def load_i32(typingctx, addr, index):
    """``((int*) addr)[index]``, widened to int64."""
    if not (isinstance(addr, types.Integer) and isinstance(index, types.Integer)):
        return None
    sig = types.int64(addr, index)

    def codegen(context, builder, signature, args):
        p = builder.inttoptr(args[0], ir.IntType(32).as_pointer())
        return builder.sext(builder.load(builder.gep(p, [args[1]])), ir.IntType(64))

    return sig, codegen
