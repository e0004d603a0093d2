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
(the process would abort). The planar models have no constraints but hull
contacts, whose overflow MuJoCo reports as a warning (``mjWARN_CONTACTFULL``),
not an error, so none is expected.

The option flags (``mjModel.opt.disableflags``) have no array view: their
address is found at run time (:func:`disableflags_address`), so that the step
kernel can switch MuJoCo's contact search off for a step in which no two
hulls can touch.
"""

from __future__ import annotations

import ctypes
import sys
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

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


class Models(NamedTuple):
    """Each MuJoCo model's addresses, one int64 entry per model (:func:`model_table`).

    Attributes:
        model, data: the ``mjModel*`` and ``mjData*``.
        qpos, qvel, qacc, ctrl, qfrc: the data's arrays (``qfrc``: ``qfrc_applied``).
        warn, warn_stride: ``mjData.warning[i].number`` and its stride in int32s.
        geom_xpos, geom_xmat: the geoms' world poses.
        disable: the address of ``opt.disableflags`` (:func:`disableflags_address`), 0 where other
            geoms than hulls collide; disable_on, disable_off: its value with hull contacts on (the
            model's own) and off.
    """

    model: np.ndarray
    data: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    qacc: np.ndarray
    ctrl: np.ndarray
    qfrc: np.ndarray
    warn: np.ndarray
    warn_stride: np.ndarray
    geom_xpos: np.ndarray
    geom_xmat: np.ndarray
    disable: np.ndarray
    disable_on: np.ndarray
    disable_off: np.ndarray


#: MuJoCo's warnings that void a state (it zeroes the control or resets the data).
BAD_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADCTRL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


#: Bytes of ``mjModel`` searched for its option flags: its sizes and ``opt`` come first (offset ~1 KB in
#: MuJoCo 4.0), and the struct is several times longer, so the search stays inside it.
OPTION_SPAN = 4096


def model_table(plants) -> Models:
    """The addresses of each plant's model, data and arrays (:class:`Models`)."""
    rows = []
    for p in plants:
        m, d = p.model, p.data
        warn = d.warning.number  # a live int32 view of mjData.warning[i].number
        assert warn.strides[0] % 4 == 0 and d.geom_xpos.flags.c_contiguous and d.geom_xmat.flags.c_contiguous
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
                d.geom_xmat.ctypes.data,
                disableflags_address(m) if _only_hulls_collide(p) else 0,
                m.opt.disableflags,
                m.opt.disableflags | int(mujoco.mjtDisableBit.mjDSBL_CONTACT),
            ]
        )
    table = np.array(rows, dtype=np.int64).reshape(-1, len(Models._fields))
    return Models(*(np.ascontiguousarray(table[:, j]) for j in range(len(Models._fields))))


def _only_hulls_collide(plant) -> bool:
    """True when every geom of the plant's model that can collide is a vehicle's hull geom, so that
    the hull reach test (:func:`hull_reach`) covers every contact MuJoCo could find."""
    m = plant.model
    colliding = (m.geom_contype | m.geom_conaffinity) != 0
    return bool(np.all(plant.hulls.geom_row[colliding] >= 0))


def disableflags_address(m: mujoco.MjModel) -> int:
    """Address of ``m.opt.disableflags`` (an ``int``), found at run time, never from a hard-coded offset;
    0 where it cannot be found (the compiled loop then leaves contacts on at every step).

    The bindings give the model's address but not its option struct's, so the
    int is found by changing the flags through the bindings and seeing which
    aligned ``int`` of the model's first :data:`OPTION_SPAN` bytes changes with
    them, to the value set (with two patterns); the flags are restored.
    """
    old, seen = m.opt.disableflags, -1
    try:
        for pattern in (0x2A5A5, 0x15A5A):
            m.opt.disableflags = old
            before = np.frombuffer(ctypes.string_at(m._address, OPTION_SPAN), dtype=np.int32)
            m.opt.disableflags = pattern
            after = np.frombuffer(ctypes.string_at(m._address, OPTION_SPAN), dtype=np.int32)
            changed = np.nonzero(before != after)[0]
            if len(changed) != 1 or after[changed[0]] != pattern or seen not in (-1, changed[0]):
                return 0
            seen = int(changed[0])
    finally:
        m.opt.disableflags = old
    return int(m._address) + 4 * seen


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


_ZERO_CLOCK = None  # the compiled clock of timers_off(), kept alive while MuJoCo holds its address


def timers_off() -> None:
    """Stop MuJoCo's profiling timers (``mjData.timer``) in this process: ``mjcb_time`` becomes a compiled
    function returning 0, so ``mj_step`` no longer reads the clock around each of its stages (7 % of a
    planar formation's ``mj_step``, measured). The timers are instrumentation only: no result depends on
    them. For processes of this package's own, such as sweep workers; the callback is process-wide.
    """
    global _ZERO_CLOCK
    if _ZERO_CLOCK is None:
        from auvform_mj.sim.compiled.clock import zero_clock

        _ZERO_CLOCK = zero_clock
    mujoco.set_mjcb_time(_ZERO_CLOCK.ctypes)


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
def store_i32(typingctx, addr, index, value):
    """``((int*) addr)[index] = value`` (``value`` truncated to 32 bits)."""
    if not all(isinstance(a, types.Integer) for a in (addr, index, value)):
        return None
    sig = types.void(addr, index, value)

    def codegen(context, builder, signature, args):
        p = builder.inttoptr(args[0], ir.IntType(32).as_pointer())
        builder.store(builder.trunc(args[2], ir.IntType(32)), builder.gep(p, [args[1]]))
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
