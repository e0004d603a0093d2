"""Offscreen video of a recorded run: replay the recorded states, never simulate.

A run folder holds what the loop produced (``timeseries.npz``) and the resolved
scenario it came from (``scenario.toml``). Rendering rebuilds the *same* MuJoCo
model with :func:`auvform_mj.sim.plant.build_spec`, writes the recorded pose
``eta`` (linearly interpolated to each frame time) into ``qpos`` and calls
``mj_forward``; no ``mj_step`` runs, so the video cannot change the dynamics.

What a frame shows (extra geoms in the ``mjvScene`` and composited text; the
model's physics is untouched):

- the hulls in one colour per vehicle (the hull material, recoloured; the
  palette is :data:`auvform_mj.outputs.plots.VEHICLE_COLOURS`, shared with the figures);
- the leader marked by a gold beacon on a mast, and a label on every hull;
- each vehicle's desired pose ``eta_d`` as a translucent ghost hull, fading
  out as the vehicle reaches it;
- trails (the last :attr:`RenderOptions.trail_s` seconds of the path);
- formation edges, leader to follower coloured by how far the distance is
  from the APF radius (green on it, red far off), follower to follower grey;
- the sea floor 4 m below with a 1 m grid, water fog, and in oblique views a
  shadow and a plumb line under each hull as depth cues;
- an overlay: scenario, time, maximum formation error, the active faults and
  a legend.

Cameras: ``top`` looks straight down (x to the right, y up, as in Fig. 2) and
zooms to keep every vehicle and its ghost in frame, clear of the overlay;
``chase`` looks obliquely along the formation's direction of travel from
behind and above. Both follow a smoothed path computed from the whole
recording, so they lead rather than lag. Any camera named in the model
(``overview`` in ``models/scene.xml``) works too.

Headless OpenGL: ``MUJOCO_GL`` picks the backend; unset, EGL (Mesa's software
EGL works without a GPU or display) is tried, then OSMesa. When none starts,
:class:`GLUnavailable` says in one line what to install.

Speed: software GL (llvmpipe) on two cores. No shadows, reflections or
multisampling (``models/scene.xml``); an untextured floor of few quads with
grid lines; pixel-wide lines rather than capsules for trails and edges (a
capsule costs ~100x a line); text that rarely changes drawn once and
composited with NumPy; frames stream to ffmpeg, which encodes in its own
process. See ``renders/README.md`` for measured frame rates.
"""

from __future__ import annotations

import atexit
import importlib
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, NamedTuple, Optional, Sequence

import numpy as np

from auvform_mj.outputs import runfolder
from auvform_mj.config import scenario as scenario_mod
from auvform_mj.outputs.plots import vehicle_rgb
from auvform_mj.core.reference import ApfParams
from auvform_mj.config.resources import load_vehicle_model, resolve_model_path

VIDEO = "video.mp4"
CAMERAS = ("top", "chase")
#: Debian packages for Mesa's EGL (software rendering without a display).
GL_PACKAGES = ("libegl1", "libegl-mesa0", "libgl1-mesa-dri", "libopengl0")
OSMESA_PACKAGE = "libosmesa6"
#: Backends tried in order when ``MUJOCO_GL`` is unset.
DEFAULT_BACKENDS = ("egl", "osmesa")
_OFFSCREEN = ("egl", "osmesa", "glfw")

LEADER_BEACON = (1.0, 0.84, 0.25, 1.0)
WATER = np.array([0.3, 0.42, 0.45])  # what old trail segments fade toward
PLUMB = np.array([0.75, 0.8, 0.8, 1.0], dtype=np.float32)
SAND = (0.53, 0.48, 0.36, 1.0)  # the floor (the mean of models/scene.xml's checker)
GRID = np.array([0.42, 0.39, 0.29, 1.0], dtype=np.float32)  # floor grid lines
SHADOW = np.array([0.3, 0.28, 0.21, 1.0], dtype=np.float32)  # the floor's sand, darkened
SEAFLOOR_DEPTH = 4.0  # m below the vehicles' plane; models/scene.xml puts the floor at z = -4


class RenderError(ValueError):
    """Bad render options (time range, size, camera): one line for the user."""


class GLUnavailable(RuntimeError):
    """No OpenGL backend could start; the message says what to install."""


@dataclass(frozen=True)
class RenderOptions:
    """What to render.

    Attributes:
        fps: frames per second of the video.
        width, height: frame size in pixels (even numbers: H.264 with 4:2:0 chroma).
        camera: ``top``, ``chase`` or the name of a camera in the model.
        start, end: time range, s (``end=None``: the last recorded sample).
            Frames sit at ``start + k / fps`` for ``k = 0 .. round((end - start) fps) - 1``.
        trail_s: trail length, s.
    """

    fps: float = 30.0
    width: int = 1280
    height: int = 720
    camera: str = "top"
    start: float = 0.0
    end: Optional[float] = None
    trail_s: float = 30.0


# ------------------------------------------------------------------ OpenGL
_mujoco_module = None
_gl: dict = {}  # the one live context: backend, ctx, size
_atexit_registered = False


def _mujoco():
    """Import ``mujoco`` without its import-time OpenGL set-up.

    ``import mujoco`` reads ``MUJOCO_GL`` and imports PyOpenGL for that backend
    on the spot; a missing library then fails the import itself (with an
    ``AttributeError`` from inside PyOpenGL, not an ``ImportError``). The
    renderer starts its backend itself, so the import runs with GL disabled.
    """
    global _mujoco_module
    if _mujoco_module is None:
        if "mujoco" not in sys.modules:
            saved = os.environ.get("MUJOCO_GL")
            os.environ["MUJOCO_GL"] = "disable"
            try:
                importlib.import_module("mujoco")
            finally:
                if saved is None:
                    del os.environ["MUJOCO_GL"]
                else:
                    os.environ["MUJOCO_GL"] = saved
        _mujoco_module = sys.modules["mujoco"]
    return _mujoco_module


def _forget_pyopengl() -> None:
    """Unload PyOpenGL so another platform can be tried (it binds one per process)."""
    for name in list(sys.modules):
        if name == "OpenGL" or name.startswith(("OpenGL.", "mujoco.egl", "mujoco.osmesa")):
            del sys.modules[name]
    os.environ.pop("PYOPENGL_PLATFORM", None)


#: Shared libraries each backend loads, by ``ctypes.util.find_library`` name.
_LIBRARIES = {"egl": ("EGL", "OpenGL"), "osmesa": ("OSMesa",), "glfw": ()}


def _start_backend(backend: str, width: int, height: int):
    """A current GL context of ``backend`` able to hold ``width x height``; raises on failure."""
    import ctypes.util

    # A missing library makes PyOpenGL fail deep inside its import with an
    # unhelpful AttributeError; name the library instead.
    missing = [lib for lib in _LIBRARIES[backend] if ctypes.util.find_library(lib) is None]
    if missing:
        raise RuntimeError(", ".join(f"lib{lib}.so not found" for lib in missing))
    _mujoco()
    loaded = "OpenGL" in sys.modules
    platform = os.environ.get("PYOPENGL_PLATFORM")
    want = None if backend == "glfw" else backend
    if loaded and (platform or None) != want:
        raise RuntimeError(f"PyOpenGL is already loaded for {platform or 'glx'}")
    if want and not loaded:
        os.environ["PYOPENGL_PLATFORM"] = want
    try:
        mod = importlib.import_module(f"mujoco.{backend}")
        ctx = mod.GLContext(width, height)
        ctx.make_current()
    except BaseException:
        if not loaded:  # we loaded PyOpenGL for this backend: let the next one load its own
            _forget_pyopengl()
        raise
    return ctx


def _free_gl() -> None:
    ctx = _gl.pop("ctx", None)
    _gl.clear()
    if ctx is not None:
        ctx.free()


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    text = text[0] if text else type(exc).__name__
    return text if len(text) <= 90 else text[:87] + "..."


def _install_hint() -> str:
    return f"install Mesa's EGL (apt-get install {' '.join(GL_PACKAGES)}) or OSMesa ({OSMESA_PACKAGE}, MUJOCO_GL=osmesa)"


def open_gl(width: int = 64, height: int = 64) -> str:
    """Start (or reuse) the offscreen OpenGL context; returns the backend name.

    ``MUJOCO_GL`` names the backend (``egl``, ``osmesa``, or ``glfw`` with a
    display); unset, EGL then OSMesa are tried and the one that starts is
    written back to ``MUJOCO_GL``.

    Raises:
        GLUnavailable: no backend started; the message is one line naming the
            packages to install.
    """
    global _atexit_registered
    requested = os.environ.get("MUJOCO_GL", "").strip().lower()
    if _gl:
        w, h = _gl["size"]
        # An EGL context renders into MuJoCo's own framebuffer of any size;
        # an OSMesa context owns a buffer of fixed size.
        if _gl["backend"] != "osmesa" or (width <= w and height <= h):
            _gl["ctx"].make_current()
            return _gl["backend"]
        _gl.pop("ctx").free()
        _gl.clear()
    order = (requested,) if requested else DEFAULT_BACKENDS
    failures = []
    for backend in order:
        if backend not in _OFFSCREEN:
            failures.append(f"MUJOCO_GL={backend!r} is not an offscreen backend (use egl or osmesa)")
            continue
        try:
            ctx = _start_backend(backend, width, height)
        except Exception as exc:  # any failure here means "this backend is unusable"
            failures.append(f"{backend}: {_reason(exc)}")
            continue
        os.environ["MUJOCO_GL"] = backend
        if not _atexit_registered:
            # Free the context while PyOpenGL still works: left to the garbage
            # collector at interpreter exit, OSMesa's free() prints errors.
            atexit.register(_free_gl)
            _atexit_registered = True
        _gl.update(backend=backend, ctx=ctx, size=(width, height))
        return backend
    raise GLUnavailable(f"no OpenGL backend for offscreen rendering started ({'; '.join(failures)}); {_install_hint()}")


# ------------------------------------------------------------------ helpers
class _Sprite(NamedTuple):
    """An overlay element: premultiplied colour ``(h, w, 3)`` in 0..255 and opacity
    ``(h, w, 1)`` in 0..1, float32, with its top-left pixel ``(x0, y0)`` (column, row)."""

    rgb: np.ndarray
    alpha: np.ndarray
    x0: int
    y0: int


def _composite(img: np.ndarray, sp: _Sprite, x0: int, y0: int) -> None:
    """Blend a sprite into ``img (H, W, 3)`` uint8 at top-left ``(x0, y0)``, clipped to the frame."""
    h, w = sp.alpha.shape[:2]
    H, W = img.shape[:2]
    a0, b0 = max(0, -y0), max(0, -x0)
    a1, b1 = min(h, H - y0), min(w, W - x0)
    if a1 <= a0 or b1 <= b0:
        return
    region = img[y0 + a0 : y0 + a1, x0 + b0 : x0 + b1]
    out = region * (1.0 - sp.alpha[a0:a1, b0:b1]) + sp.rgb[a0:a1, b0:b1]
    region[...] = np.clip(out + 0.5, 0.0, 255.0).astype(np.uint8)


def _font_for(height: int) -> tuple[int, int]:
    """MuJoCo font scale (percent) for a frame height, and its line height in pixels.

    The overlay should take a similar share of the frame at every size.
    """
    for max_h, scale, px in ((560, 100, 22), (900, 150, 33)):  # MuJoCo's smallest font is 100 %
        if height <= max_h:
            return scale, px
    return 200, 44


def _gaussian(y: np.ndarray, sigma: float) -> np.ndarray:
    """Centred Gaussian smoothing along axis 0 with edge padding; ``sigma`` in samples."""
    if sigma < 0.5 or len(y) < 3:
        return y.copy()
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(y[:1], r, 0), y, np.repeat(y[-1:], r, 0)])
    flat = pad.reshape(len(pad), -1)
    out = np.stack([np.convolve(flat[:, j], k, mode="valid") for j in range(flat.shape[1])], axis=1)
    return out.reshape(y.shape)


def _running_max(y: np.ndarray, half: int) -> np.ndarray:
    """Max of ``y (T,)`` over ``[k - half, k + half]``."""
    if half < 1:
        return y.copy()
    pad = np.concatenate([np.full(half, y[0]), y, np.full(half, y[-1])])
    return np.lib.stride_tricks.sliding_window_view(pad, 2 * half + 1).max(axis=1)


def _interp(t: np.ndarray, y: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Linear interpolation of samples ``y (T, ...)`` at times ``tq (F,)``, clamped at the ends."""
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    w = np.clip((tq - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    w = w.reshape((-1,) + (1,) * (y.ndim - 1))
    return (1.0 - w) * y[i] + w * y[i + 1]


def active_faults(vehicles: Sequence[dict], t: float, terse: bool = False) -> list[str]:
    """Short descriptions of the actuator faults active at time ``t``, s.

    A fault is an effectiveness other than 1 or a non-zero bias (eq. 12); an
    event counts from the first time after its ``after`` (SPEC §4). Vehicles
    with the same faults share one line; a line names them unless all share it.

    Args:
        vehicles: the resolved scenario's ``vehicles`` tables.
        terse: one line per group of vehicles, e.g. ``"surge x1.2 yaw x0.9 bias"``
            (for small frames).
    """
    per_vehicle = []
    for v in vehicles:
        f = v["faults"]
        eff, bias, since = list(f["effectiveness"]), list(f["bias"]), [0.0, 0.0, 0.0]
        for e in sorted(f["events"], key=lambda e: e["after"]):
            if t > e["after"]:
                c = scenario_mod.CHANNELS.index(e["channel"])
                eff[c] = e.get("effectiveness", eff[c])
                bias[c] = e.get("bias", bias[c])
                since[c] = e["after"]
        if terse:
            items = [f"{ch} x{eff[c]:g}" for c, ch in enumerate(scenario_mod.CHANNELS) if eff[c] != 1.0]
            items += ["bias"] if any(b != 0.0 for b in bias) else []
            items = [" ".join(items)] if items else []
        else:
            items = [
                f"{ch} e={eff[c]:g} (t>{since[c]:g} s)" for c, ch in enumerate(scenario_mod.CHANNELS) if eff[c] != 1.0
            ]
            if any(b != 0.0 for b in bias):
                items.append("bias " + "/".join(f"{b:g}" for b in bias))
        per_vehicle.append(tuple(items))
    groups: dict[tuple, list[str]] = {}
    for v, items in zip(vehicles, per_vehicle):
        if items:
            groups.setdefault(items, []).append(v["name"])
    lines = []
    for items, names in groups.items():
        who = "" if len(names) == len(vehicles) else ",".join(names) + ": "
        lines.extend(who + it for it in items)
    return lines


# ------------------------------------------------------------------ replay
class ReplayState(NamedTuple):
    """The recorded state at one time.

    Attributes:
        eta, eta_d: pose and desired pose ``(N, 3)``, earth frame, m m rad.
        err: max over the vehicles of the planar position error ``|x1[:2]|``, m.
        err_psi: max over the vehicles of the heading error ``|x1[2]|``, rad.
    """

    eta: np.ndarray
    eta_d: np.ndarray
    err: float
    err_psi: float


class Replay:
    """A recorded run loaded into its MuJoCo model, drawing frames offscreen.

    Args:
        folder: run folder (``scenario.toml`` + ``timeseries.npz``).
        options: size, camera, trail length (``fps``/``start``/``end`` are used
            by :func:`render_video` only).

    Raises:
        FileNotFoundError: not a run folder.
        RenderError: bad options.
        GLUnavailable: no OpenGL backend.
    """

    def __init__(self, folder: Path, options: RenderOptions = RenderOptions()):
        self.folder = Path(folder)
        for f in (runfolder.SCENARIO, runfolder.TIMESERIES):
            if not (self.folder / f).is_file():
                raise FileNotFoundError(f"{self.folder}: not a run folder (no {f})")
        self.options = options
        w, h = options.width, options.height
        _check_size(w, h)
        self.backend = open_gl(w, h)
        mj = self.mj = _mujoco()
        from auvform_mj.sim import plant  # after open_gl: plant imports mujoco at module level

        self.scn = scenario_mod.load(self.folder / runfolder.SCENARIO)
        arrays = runfolder.read_timeseries(self.folder)
        self.t = arrays["t"]
        if len(self.t) < 2:
            raise RenderError(f"{self.folder}: the run recorded fewer than two samples")
        self.eta, self.eta_d, self.x1 = arrays["eta"], arrays["eta_d"], arrays["x1"]
        self.names = [str(x) for x in arrays["names"]]
        self.roles = [str(x) for x in arrays["roles"]]
        self.leader = self.roles.index("leader")
        self.name = self.scn["scenario"]["name"]
        fr = self.scn["formation"]
        try:
            self.r_eq = ApfParams(fr["a"], fr["b"], fr["c"]).equilibrium_distance()
        except ValueError:  # no APF equilibrium: edges are drawn without the distance colour
            self.r_eq = None

        specs = [
            plant.VehicleSpec(v["name"], load_vehicle_model(resolve_model_path(v["model"]))) for v in self.scn["vehicles"]
        ]
        self.model = m = plant.build_spec(specs, self.scn["scenario"]["timestep"]).compile()
        self.data = mj.MjData(m)
        self.ghost = mj.MjData(m)  # kinematics of the desired poses, for the ghost hulls
        self._qadr = np.array(
            [[m.jnt_qposadr[m.joint(f"{v}/{j}").id] for j in plant.JOINTS] for v in self.names], dtype=np.intp
        )
        bodies = [m.jnt_bodyid[m.joint(f"{v}/x").id] for v in self.names]
        self._geoms = [np.nonzero(m.geom_bodyid == b)[0] for b in bodies]
        # Hull radius, m: farthest reach of any vehicle geom from its body origin.
        self.radius = float(max((m.geom_rbound[g] + np.linalg.norm(m.geom_pos[g], axis=1)).max() for g in self._geoms))
        # A ghost is the hull's large pieces only (hull, nose, tail; not fins or
        # masts): transparent geoms are drawn twice, and the shape reads without them.
        self._ghost_geoms = [g[m.geom_rbound[g] >= 0.3 * m.geom_rbound[g].max()] for g in self._geoms]
        if options.camera not in CAMERAS:
            try:
                self._fixed_cam = m.camera(options.camera).id
            except KeyError:
                cams = ", ".join(list(CAMERAS) + [m.camera(i).name for i in range(m.ncam)])
                raise RenderError(f"camera {options.camera!r}: expected one of {cams}") from None
        self.colours = [vehicle_rgb(i) for i in range(len(self.names))]
        self.aspect = w / h
        self.fovy = math.radians(m.vis.global_.fovy)
        self.font_scale, self.font_px = _font_for(h)
        # Small frames get a one-column overlay and no legend (the hull labels remain).
        self.compact = w < 560
        if options.camera in CAMERAS:
            self._camera_path()
        self._recolour()
        self._visuals(w, h)
        self._trail_index()
        self.rgb = np.zeros((h, w, 3), dtype=np.uint8)
        self._make_sprites()

    # ------------------------------------------------------------ model set-up
    def _recolour(self) -> None:
        """Paint each vehicle's hull in its colour (visual only: rgba of material or geom)."""
        m = self.model
        for i, name in enumerate(self.names):
            rgba = (*self.colours[i], 1.0)
            try:
                m.mat_rgba[m.material(f"{name}/hull").id] = rgba
            except KeyError:  # a model without a "hull" material: colour all its geoms
                m.geom_matid[self._geoms[i]] = -1
                m.geom_rgba[self._geoms[i]] = rgba

    def _visuals(self, w: int, h: int) -> None:
        """Rendering context, scene, fog and floor for this frame size and camera."""
        mj, m = self.mj, self.model
        m.vis.global_.offwidth, m.vis.global_.offheight = max(w, m.vis.global_.offwidth), max(h, m.vis.global_.offheight)
        ext = m.stat.extent
        # znear and zfar are fractions of the model extent (80 m with the 400 m
        # floor): near plane at 5 cm so the chase camera may come close.
        m.vis.map.znear, m.vis.map.zfar = 0.05 / ext, 400.0 / ext
        # Coarser tessellation of the round hull pieces (MuJoCo's default is
        # 28 x 16): at these sizes it looks the same, and vertices are lit in software.
        m.vis.quality.numslices, m.vis.quality.numstacks = 16, 8
        # The sea floor, drawn cheaply. llvmpipe lights per vertex, and MuJoCo
        # tessellates a plane at its third size (0.1 m: thousands of quads); a
        # textured fragment costs several plain ones. So: a plain sand plane of
        # 50 m quads (directional light and linear fog are exact on them), and
        # a 1 m grid of lines drawn per frame where the camera looks, which
        # shows the motion under a camera that follows the formation.
        self._floor_z = -SEAFLOOR_DEPTH
        floors = np.nonzero((m.geom_type == mj.mjtGeom.mjGEOM_PLANE) & (m.geom_bodyid == 0))[0]
        if len(floors):
            self._floor_z = float(m.geom_pos[floors[0], 2])
        # Water: linear fog, fitted to the camera's typical distance D (MuJoCo
        # sets the fog range once, when the context is made; the distances are
        # fractions of the extent too). In the chase view the far floor fades
        # into the water colour. In the top view every point of the floor is
        # about D + depth away, so the fog is baked into the floor's colour and
        # switched off: the same picture without per-pixel fog.
        cam = self.options.camera
        if cam in CAMERAS:
            D = float(np.median(self._cam_dist))
            start, depth = (D - 1.0, 4.0 * SEAFLOOR_DEPTH) if cam == "top" else (0.7 * D, 35.0)
        else:
            start, depth = 0.8 * float(np.linalg.norm(m.cam_pos[self._fixed_cam])), 60.0
        m.vis.map.fogstart, m.vis.map.fogend = start / ext, (start + depth) / ext
        self._fog = cam != "top"
        sand, self._grid_rgba = np.array(SAND), GRID.copy()
        if not self._fog:
            # GL fog mixes the *lit* colour with the fog colour; a material is
            # lit by about k = ambient + diffuse of the lights that shine down
            # on it, so the fog colour enters the material divided by k.
            f = min(max((D - self._floor_z - start) / depth, 0.0), 1.0)
            hl = m.vis.headlight
            k = float(np.mean(hl.ambient) + np.mean(hl.diffuse))
            k += float(sum(np.mean(m.light_ambient[i]) + np.mean(m.light_diffuse[i]) * max(0.0, -m.light_dir[i, 2]) for i in range(m.nlight)))
            water = np.asarray(m.vis.rgba.fog, dtype=float)[:3] / max(k, 1e-3)
            sand[:3] = (1 - f) * sand[:3] + f * water
            self._grid_rgba[:3] = (1 - f) * GRID[:3] + f * water
        for g in floors:
            m.geom_size[g, 2] = 50.0
            mid = m.geom_matid[g]
            if mid >= 0:
                m.mat_texid[mid] = -1
                m.mat_rgba[mid] = sand
                m.mat_specular[mid] = 0.0
            else:
                m.geom_rgba[g] = sand
        self.con = mj.MjrContext(m, getattr(mj.mjtFontScale, f"mjFONTSCALE_{self.font_scale}"))
        mj.mjr_setBuffer(mj.mjtFramebuffer.mjFB_OFFSCREEN, self.con)
        self.scene = mj.MjvScene(m, maxgeom=m.ngeom * 2 + 4000)
        R = mj.mjtRndFlag
        # Fog is off by default in an mjvScene; shadows and reflections are the
        # expensive passes of software GL, and the look does not need them.
        sky = int(self.options.camera != "top")  # looking straight down, the floor hides the sky
        fog = int(self._fog)
        for flag, on in ((R.mjRND_FOG, fog), (R.mjRND_HAZE, 1), (R.mjRND_SKYBOX, sky), (R.mjRND_SHADOW, 0), (R.mjRND_REFLECTION, 0)):
            self.scene.flags[flag] = on
        self.opt = mj.MjvOption()
        self.pert = mj.MjvPerturb()
        self.cam = mj.MjvCamera()
        self.viewport = mj.MjrRect(0, 0, w, h)

    def _camera_path(self) -> None:
        """Smoothed camera lookat, distance and azimuth on the sample grid.

        The framed points are every vehicle and its desired pose. The centre is
        smoothed (Gaussian, 1.5 s); the distance that fits the points around
        the smoothed centre is widened by a running max over +-3 s before it is
        smoothed, so the camera zooms out ahead of the formation spreading.
        """
        t, dt = self.t, float(np.median(np.diff(self.t)))
        pts = np.concatenate([self.eta[:, :, :2], self.eta_d[:, :, :2]], axis=1)  # (T, 2N, 2)
        centre = 0.5 * (pts.min(axis=1) + pts.max(axis=1))
        sig = 1.5 / dt
        c = _gaussian(centre, sig)
        half = np.abs(pts - c[:, None, :]).max(axis=1) + self.radius + 0.3  # (T, 2), m; hulls and labels fit
        tan = math.tan(self.fovy / 2)
        # Keep the formation clear of the overlay: the text boxes span the top
        # (the taller, with every fault active, is r_top of the frame), the
        # camera label and legend the bottom corners. Fit the points into the
        # band between, v in [-1 + 2 r_bot, 1 - 2 r_top] of the half-height, and
        # 85 % of the width.
        events = sorted({e["after"] for v in self.scn["vehicles"] for e in v["faults"]["events"]})
        n_faults = max(len(active_faults(self.scn["vehicles"], x + 1e-6)) for x in [0.0, *events])
        lines = 4 if self.compact else max(3, 1 + max(n_faults, 1))
        r_top = (lines * self.font_px + 12) / self.options.height
        r_bot = 1.5 * self.font_px / self.options.height
        v_half = max(1.0 - r_top - r_bot, 0.4)
        dist = np.maximum(half[:, 1] / v_half, half[:, 0] / (0.85 * self.aspect)) / tan
        dist = np.maximum(_gaussian(_running_max(dist, int(3.0 / dt)), sig), 6.0)
        self._cam_t = t
        self._cam_dist = dist
        # Top view: image up is +y, so moving the lookat by -v_c * (half-height)
        # puts the formation centre at v_c, the middle of the band.
        v_c = r_bot - r_top
        self._cam_lookat = c - np.column_stack([np.zeros(len(t)), v_c * dist * tan])
        self._cam_centre = c
        # Chase: look along the smoothed direction of travel of the formation
        # centre; hold the last direction while it is nearly at rest.
        vel = np.gradient(_gaussian(centre, 3.0 / dt), t, axis=0)
        speed = np.linalg.norm(vel, axis=1)
        az = np.arctan2(vel[:, 1], vel[:, 0])
        ok = speed > 1e-3
        if ok.any():
            idx = np.maximum.accumulate(np.where(ok, np.arange(len(t)), 0))
            first = int(np.argmax(ok))
            idx[:first] = first
            az = np.unwrap(az[idx])
        else:
            az = np.full(len(t), self.eta[0, self.leader, 2])
        self._cam_az = _gaussian(az, 3.0 / dt)

    def _trail_index(self) -> None:
        """Per vehicle, the recorded samples kept as trail vertices.

        A vertex is kept once the path has turned by 4 degrees, or run 0.5 m, or
        1 s has passed since the last one: a smooth path needs few segments, and
        each line costs the software renderer more than its Python call.
        """
        self._trail = []
        for i in range(len(self.names)):
            p = self.eta[:, i, :2]
            d = np.diff(p, axis=0)
            arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))]).tolist()  # path length, m
            course = np.unwrap(np.arctan2(d[:, 1], d[:, 0])).tolist()  # direction of each step, rad
            t = self.t.tolist()
            turn = math.radians(4.0)
            keep, last = [0], 0
            for k in range(1, len(p)):
                moved = arc[k] - arc[last]
                turned = abs(course[k - 1] - course[last]) if moved > 1e-6 else 0.0
                if turned >= turn or moved >= 0.5 or t[k] - t[last] >= 1.0:
                    keep.append(k)
                    last = k
            self._trail.append(np.array(keep, dtype=np.intp))

    # ------------------------------------------------------------ drawing
    def _geom(self, gtype, size, pos, mat, rgba, emission: float = 0.0, label: str = "", specular: float = 0.3):
        """Append one decorative geom to the scene (no-op when the scene is full)."""
        scn = self.scene
        if scn.ngeom >= scn.maxgeom:
            return None
        g = scn.geoms[scn.ngeom]
        self.mj.mjv_initGeom(g, gtype, size, pos, mat, rgba)
        g.category = self.mj.mjtCatBit.mjCAT_DECOR
        g.transparent = 1 if rgba[3] < 1.0 else 0
        g.emission = emission
        g.specular = specular
        if label:
            g.label = label
        scn.ngeom += 1
        return g

    def _line(self, a, b, rgba, width: float) -> None:
        g = self._geom(self.mj.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba)
        if g is not None:
            self.mj.mjv_connector(g, self.mj.mjtGeom.mjGEOM_LINE, width, a, b)

    def _decorate(self, t: float, eta: np.ndarray, eta_d: np.ndarray) -> None:
        """Ghosts, trails, edges, leader beacon, shadows and labels for one frame."""
        mj, m, G = self.mj, self.model, self.mj.mjtGeom
        n = len(self.names)
        self._floor_grid()
        # Ghost hulls at the desired poses: the model's own geoms placed by
        # forward kinematics, 6 % larger so that they never z-fight with the
        # hull. A ghost fades out as its vehicle reaches it (fully gone within
        # 2 cm): a shell over a settled hull would only wash out its colour.
        self.ghost.qpos[self._qadr] = eta_d
        mj.mj_kinematics(m, self.ghost)
        off = np.hypot(eta[:, 0] - eta_d[:, 0], eta[:, 1] - eta_d[:, 1]) + self.radius * np.abs(
            np.angle(np.exp(1j * (eta[:, 2] - eta_d[:, 2])))
        )
        for i in range(n):
            alpha = 0.32 * min(max((off[i] - 0.02) / 0.3, 0.0), 1.0)
            if alpha <= 0.0:
                continue
            r, g_, b = self.colours[i]
            rgba = np.array([0.5 + 0.5 * r, 0.5 + 0.5 * g_, 0.5 + 0.5 * b, alpha], dtype=np.float32)
            for gid in self._ghost_geoms[i]:
                self._geom(m.geom_type[gid], m.geom_size[gid] * 1.06, self.ghost.geom_xpos[gid], self.ghost.geom_xmat[gid], rgba, 0.4)
        # Trails: the last trail_s seconds of recorded path, fading with age.
        for i in range(n):
            idx = self._trail[i]
            sel = idx[(self.t[idx] >= t - self.options.trail_s) & (self.t[idx] <= t)]
            pts = np.column_stack([self.eta[sel, i, :2], np.zeros(len(sel))])
            pts = np.vstack([pts, [eta[i, 0], eta[i, 1], 0.0]])
            # Fade by mixing toward the water colour, not by alpha: MuJoCo draws
            # every transparent geom twice (front-to-back and back-to-front).
            age = np.clip((t - self.t[sel]) / self.options.trail_s, 0.0, 1.0)[:, None]
            rgba = np.ones((len(sel), 4), dtype=np.float32)
            rgba[:, :3] = (1.0 - 0.75 * age) * np.array(self.colours[i]) + 0.75 * age * WATER
            for k in range(len(pts) - 1):
                self._line(pts[k], pts[k + 1], rgba[k], 2.0)
        # Formation edges at hull height (hidden inside the hulls near their ends).
        L = self.leader
        followers = [i for i in range(n) if i != L and self.roles[i] == "follower"]
        p3 = np.column_stack([eta[:, :2], np.zeros(n)])
        for f in followers:
            dist = float(np.linalg.norm(eta[f, :2] - eta[L, :2]))
            if self.r_eq is None:
                rgba = np.array([0.9, 0.9, 0.9, 1.0], dtype=np.float32)
            else:
                x = min(abs(dist - self.r_eq) / (0.25 * self.r_eq), 1.0)  # 0 on the APF radius, 1 at 25 % off
                rgba = np.array([0.2 + 0.8 * x, 0.95 - 0.6 * x, 0.3, 1.0], dtype=np.float32)
            self._line(p3[L], p3[f], rgba, 3.0)
        for a, b in zip(followers[:-1], followers[1:]):
            self._line(p3[a], p3[b], np.array([0.8, 0.8, 0.8, 1.0], dtype=np.float32), 2.0)
        # Depth cues for oblique views: a shadow on the floor under each hull and
        # a faint plumb line (the top view looks along them; there the fog on
        # the floor is the cue). The shadow is opaque, a darker sand, for the
        # same reason as the trails.
        zf = self._floor_z + 0.01
        for i in range(n if self.options.camera != "top" else 0):
            c, s = math.cos(eta[i, 2]), math.sin(eta[i, 2])
            mat = np.array([c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0])
            self._geom(
                G.mjGEOM_ELLIPSOID,
                np.array([self.radius * 0.65, self.radius * 0.18, 0.005]),
                np.array([eta[i, 0], eta[i, 1], zf]),
                mat,
                SHADOW,
                specular=0.0,  # a highlight from the headlight would make it paler than the floor
            )
            self._line(np.array([eta[i, 0], eta[i, 1], -0.2]), np.array([eta[i, 0], eta[i, 1], zf]), PLUMB, 1.0)
        # Leader beacon: a mast and a glowing ball.
        x, y = eta[L, 0], eta[L, 1]
        mast = 1.0 + 0.3 * self.radius
        self._line(np.array([x, y, 0.2]), np.array([x, y, mast]), np.array(LEADER_BEACON, dtype=np.float32), 3.0)
        self._geom(G.mjGEOM_SPHERE, np.array([0.16, 0.16, 0.16]), np.array([x, y, mast]), np.eye(3).ravel(), np.array(LEADER_BEACON, dtype=np.float32), 0.8)

    def _label_points(self, eta: np.ndarray) -> np.ndarray:
        """Where the hull labels hang, world frame ``(N, 3)``, m: above each hull (the
        leader's above its beacon), and beside it in the top view to keep the hull clear."""
        side = 0.35 * self.radius if self.options.camera == "top" else 0.0
        z = np.full(len(self.names), 0.6)
        z[self.leader] = 1.25 + 0.3 * self.radius
        return np.column_stack([eta[:, 0] + side, eta[:, 1] + side, z])

    def _floor_grid(self, spacing: float = 1.0) -> None:
        """Grid lines on the floor around the camera's lookat, ``spacing`` m apart.

        The square covered reaches the frame's corners for the top view and the
        fog's end for the others (beyond it everything is fog colour).
        """
        cam, z = self.cam, self._floor_z + 0.005
        if self.options.camera == "top":
            hy = (cam.distance - self._floor_z) * math.tan(self.fovy / 2) + spacing
            hx = hy * self.aspect + spacing
        else:
            hx = hy = 25.0  # the fog has all but swallowed the floor there
            spacing *= 2.0
        cx, cy = cam.lookat[0], cam.lookat[1]
        for x in np.arange(math.ceil((cx - hx) / spacing), math.floor((cx + hx) / spacing) + 1) * spacing:
            self._line(np.array([x, cy - hy, z]), np.array([x, cy + hy, z]), self._grid_rgba, 1.0)
        for y in np.arange(math.ceil((cy - hy) / spacing), math.floor((cy + hy) / spacing) + 1) * spacing:
            self._line(np.array([cx - hx, y, z]), np.array([cx + hx, y, z]), self._grid_rgba, 1.0)

    def _set_camera(self, t: float) -> None:
        mj, cam = self.mj, self.cam
        if self.options.camera not in CAMERAS:
            cam.type = mj.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = self._fixed_cam
            return
        cam.type = mj.mjtCamera.mjCAMERA_FREE
        lookat = _interp(self._cam_t, self._cam_lookat, np.array([t]))[0]
        dist = float(_interp(self._cam_t, self._cam_dist, np.array([t]))[0])
        if self.options.camera == "top":
            cam.lookat[:] = (lookat[0], lookat[1], 0.0)
            cam.distance, cam.elevation, cam.azimuth = dist, -90.0, 90.0
        else:
            az = float(_interp(self._cam_t, self._cam_az, np.array([t]))[0])
            centre = _interp(self._cam_t, self._cam_centre, np.array([t]))[0]
            cam.lookat[:] = (centre[0], centre[1], -0.5)
            # Seen obliquely the formation is foreshortened: come closer than the top view.
            cam.distance, cam.elevation, cam.azimuth = 0.9 * dist, -28.0, math.degrees(az)

    def state_at(self, t: float) -> "ReplayState":
        """The recorded state at time ``t``, s, linearly interpolated between samples."""
        tq = np.array([t])
        eta = _interp(self.t, self.eta, tq)[0]
        eta_d = _interp(self.t, self.eta_d, tq)[0]
        x1 = _interp(self.t, self.x1, tq)[0]
        return ReplayState(eta, eta_d, float(np.max(np.hypot(x1[:, 0], x1[:, 1]))), float(np.max(np.abs(x1[:, 2]))))

    def _prepare(self, t: float) -> tuple:
        """Build the scene of the frame at ``t``, s (no GL calls).

        Returns:
            ``(t, ReplayState, label pixel positions (N, 2))`` for
            :meth:`_draw` and :meth:`_read`.
        """
        mj, m, d = self.mj, self.model, self.data
        st = self.state_at(t)
        d.qpos[self._qadr] = st.eta
        mj.mj_forward(m, d)
        self._set_camera(t)
        mj.mjv_updateScene(m, d, self.opt, self.pert, self.cam, mj.mjtCatBit.mjCAT_ALL, self.scene)
        self._decorate(t, st.eta, st.eta_d)
        return t, st, self.project(self._label_points(st.eta))

    def _draw(self, state: tuple) -> None:
        """Issue the GL drawing of a prepared frame."""
        t, st, _ = state
        self.mj.mjr_render(self.viewport, self.scene, self.con)
        self._overlay(t, st)

    def _read(self, state: tuple) -> np.ndarray:
        """Read the drawn frame back and composite the sprites; ``(H, W, 3)`` uint8, top row first."""
        t, _, labels = state
        self.mj.mjr_readPixels(self.rgb, None, self.viewport, self.con)
        img = self.rgb[::-1]
        if not self.compact:
            # Fault sets are piecewise constant between event times; _make_sprites drew each one.
            faults = tuple(active_faults(self.scn["vehicles"], t) or ["none"])
            for sp in (self._fault_sprites[faults], *self._static_sprites):
                _composite(img, sp, sp.x0, sp.y0)
        for sp, px in zip(self._label_sprites, labels):
            _composite(img, sp, int(round(px[0])) + sp.x0, int(round(px[1])) + sp.y0)
        return img

    def frame(self, t: float) -> np.ndarray:
        """Draw the frame at time ``t``, s; returns ``(height, width, 3)`` uint8, top row first.

        The array is reused by the next call; copy it to keep it.
        """
        self.make_current()
        state = self._prepare(t)
        self._draw(state)
        return self._read(state)

    def _overlay(self, t: float, st: "ReplayState") -> None:
        """The text that changes every frame, drawn by MuJoCo: scenario, time, formation error."""
        mj = self.mj
        err = st.err
        err_txt = (f"{err * 1000:.1f} mm" if err < 0.1 else f"{err:.3f} m") + f", {math.degrees(st.err_psi):.1f} deg"
        if self.compact:
            faults = active_faults(self.scn["vehicles"], t, terse=True) or ["none"]
            text = "\n".join([self.name, f"t = {t:.2f} s", f"max error {err_txt}", "faults: " + "; ".join(faults)])
            mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_TOPLEFT, self.viewport, text, "", self.con)
            return
        left = "\n".join(["scenario", "time", "max formation error"])
        right = "\n".join([self.name, f"{t:7.2f} s", err_txt])
        mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_TOPLEFT, self.viewport, left, right, self.con)

    def _draw_faults(self, faults: Sequence[str]) -> None:
        mj = self.mj
        text = "\n".join(["active faults", *faults])
        mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_TOPRIGHT, self.viewport, text, "", self.con)

    def _draw_legend(self) -> None:
        """Bottom left: each name in its vehicle's colour, on a dark backing.

        mjr_rectangle leaves the GL viewport on its rectangle, and mjr_text
        places text relative to the current viewport: positions are fractions
        of the backing box.
        """
        mj, px = self.mj, self.font_px
        lines = [("ghost: desired pose", (0.85, 0.85, 0.85))]
        lines += [(f"{self.names[i]}  {self.roles[i]}", self.colours[i]) for i in reversed(range(len(self.names)))]
        box_w = int(px * 0.45 * max(len(text) for text, _ in lines)) + px
        box_h = int(px * (len(lines) + 0.6))
        mj.mjr_rectangle(mj.MjrRect(0, 0, box_w, box_h), 0.0, 0.0, 0.0, 0.45)
        for k, (text, (r, g, b)) in enumerate(lines):
            mj.mjr_text(mj.mjtFont.mjFONT_NORMAL, text, self.con, 0.4 * px / box_w, (0.35 + k) * px / box_h, r, g, b)

    def _draw_camera_name(self) -> None:
        mj = self.mj
        view = self.options.camera + (" view" if self.options.camera in CAMERAS else " camera")
        mj.mjr_overlay(mj.mjtFont.mjFONT_NORMAL, mj.mjtGridPos.mjGRID_BOTTOMRIGHT, self.viewport, view, "", self.con)

    def _capture(self, draw: Callable[[], None]) -> "_Sprite":
        """What ``draw`` paints into the frame, as a sprite to composite later.

        Software GL spends ~15 us a character on text; the legend, fault box,
        camera name and hull labels change rarely or never, so they are drawn
        once here and blended into each frame with NumPy. Drawing the same
        thing over black and over white recovers its exact opacity,
        ``alpha = 1 - (white - black) / 255``, and colour (premultiplied: the
        over-black image itself).
        """
        mj = self.mj
        shots = []
        for bg in (0.0, 1.0):
            mj.mjr_rectangle(self.viewport, bg, bg, bg, 1.0)
            draw()
            mj.mjr_readPixels(self.rgb, None, self.viewport, self.con)
            shots.append(self.rgb[::-1].astype(np.float32))
        black, white = shots
        alpha = 1.0 - (white - black).mean(axis=2, keepdims=True) / 255.0
        rows, cols = np.nonzero(alpha[..., 0] > 1.0 / 255.0)
        if not len(rows):
            return _Sprite(np.zeros((0, 0, 3), np.float32), np.zeros((0, 0, 1), np.float32), 0, 0)
        r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
        return _Sprite(black[r0:r1, c0:c1], np.clip(alpha[r0:r1, c0:c1], 0.0, 1.0), int(c0), int(r0))

    def _make_sprites(self) -> None:
        """Capture the static overlay and each hull label (see :meth:`_capture`)."""
        mj = self.mj
        self._static_sprites, self._fault_sprites = [], {}
        if not self.compact:
            self._static_sprites = [self._capture(self._draw_legend), self._capture(self._draw_camera_name)]
            events = sorted({e["after"] for v in self.scn["vehicles"] for e in v["faults"]["events"]})
            for x in [0.0, *(e + 1e-6 for e in events)]:
                faults = tuple(active_faults(self.scn["vehicles"], x) or ["none"])
                if faults not in self._fault_sprites:
                    self._fault_sprites[faults] = self._capture(lambda f=faults: self._draw_faults(f))
        # A hull label is drawn with its anchor at the frame centre; its offset
        # from there is where it goes relative to a projected point.
        self._label_sprites = []
        cx, cy = self.options.width // 2, self.options.height // 2
        for i, name in enumerate(self.names):
            text = f"{name} (leader)" if i == self.leader else name
            draw = lambda text=text: mj.mjr_text(  # noqa: E731
                mj.mjtFont.mjFONT_SHADOW, text, self.con, cx / self.options.width, 1.0 - cy / self.options.height, 1, 1, 1
            )
            sp = self._capture(draw)
            self._label_sprites.append(sp._replace(x0=sp.x0 - cx, y0=sp.y0 - cy))

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(K, 2)`` (column, row from the top) of world points ``(K, 3)``
        in the last frame drawn (perspective cameras)."""
        c = self.scene.camera[0]
        pos, fwd, up = np.array(c.pos), np.array(c.forward), np.array(c.up)
        right = np.cross(fwd, up)
        rel = np.asarray(points, dtype=float) - pos
        x, y, z = rel @ right, rel @ up, rel @ fwd
        half_h = 0.5 * (c.frustum_top - c.frustum_bottom)
        half_w = half_h * self.aspect
        u = (c.frustum_near * x / z - (c.frustum_center - half_w)) / (2 * half_w)
        v = (c.frustum_near * y / z - c.frustum_bottom) / (2 * half_h)
        return np.column_stack([u * self.options.width, (1.0 - v) * self.options.height])

    def make_current(self) -> None:
        """Make this replay's GL context current (a no-op with one replay at a time)."""
        _gl["ctx"].make_current()

    def close(self) -> None:
        """Free the GPU-side resources (the GL context stays for the next replay)."""
        if getattr(self, "con", None) is not None:
            self.con.free()
            self.con = None

    def __enter__(self) -> "Replay":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def t_end(self) -> float:
        return float(self.t[-1])


def _check_size(w: int, h: int) -> None:
    if not (isinstance(w, int) and isinstance(h, int) and 16 <= w <= 8192 and 16 <= h <= 8192) or w % 2 or h % 2:
        raise RenderError(f"size {w}x{h}: width and height must be even numbers of pixels, 16 to 8192")


def check_options(options: RenderOptions, duration: Optional[float] = None) -> None:
    """Reject bad options before anything is simulated or rendered.

    Args:
        options: the render options.
        duration: the run's length, s, when known (checks ``start``/``end``).

    Raises:
        RenderError: the first problem, in one line.
    """
    _check_size(options.width, options.height)
    if options.camera not in CAMERAS:
        from auvform_mj.config.resources import models_dir

        spec = _mujoco().MjSpec.from_file(str(models_dir() / "scene.xml"))
        names = [c.name for c in spec.cameras]
        if options.camera not in names:
            raise RenderError(f"camera {options.camera!r}: expected one of {', '.join([*CAMERAS, *names])}")
    frame_times(options, duration if duration is not None else max(options.start, options.end or 0.0) + 1.0)


def frame_times(options: RenderOptions, t_end: float) -> np.ndarray:
    """Frame times, s: ``start + k / fps`` for ``k = 0 .. round((end - start) fps) - 1``.

    Raises:
        RenderError: ``fps`` not positive, or the range empty or outside ``[0, t_end]``.
    """
    fps, start = options.fps, options.start
    end = t_end if options.end is None else options.end
    if not (math.isfinite(fps) and 0 < fps <= 1000):
        raise RenderError(f"--fps {fps:g}: expected a number of frames per second in (0, 1000]")
    if not (math.isfinite(start) and start >= 0):
        raise RenderError(f"--start {start:g}: expected a time >= 0 s")
    if not math.isfinite(end) or end > t_end + 1e-9:
        raise RenderError(f"--end {end:g}: the run ends at {t_end:g} s")
    n = round((end - start) * fps)
    if n < 1:
        raise RenderError(f"--start {start:g} / --end {end:g}: no frame in that range at {fps:g} fps")
    return start + np.arange(n) / fps


@dataclass(frozen=True)
class RenderResult:
    """What :func:`render_video` wrote and how fast.

    Attributes:
        path: the video file.
        frames: number of frames.
        wall_s: wall time of the whole render (model, context, encoding), s.
        frames_s: wall time of the frame loop alone, drawing and encoding, s.
        backend: the OpenGL backend used.
    """

    path: Path
    frames: int
    wall_s: float
    frames_s: float
    backend: str

    @property
    def fps(self) -> float:
        """Frames rendered and encoded per second of wall time in the frame loop."""
        return self.frames / self.frames_s if self.frames_s > 0 else float("inf")


def render_video(
    folder: Path,
    options: RenderOptions = RenderOptions(),
    out: Optional[Path] = None,
    progress: Optional[Callable[[float], None]] = None,
) -> RenderResult:
    """Render a run folder to an H.264 mp4 (default ``<folder>/video.mp4``).

    The video is written to a temporary name beside the target and renamed
    into place when complete, so the target is whole or absent.

    Args:
        folder: the run folder.
        options: frame rate, size, camera, time range.
        out: the video path.
        progress: called with the fraction of frames done.

    Raises:
        FileNotFoundError, RenderError, GLUnavailable: see :class:`Replay`.
    """
    import imageio_ffmpeg

    wall0 = time.perf_counter()
    folder = Path(folder)
    out = Path(out) if out is not None else folder / VIDEO
    with Replay(folder, options) as rp:
        times = frame_times(options, rp.t_end)
        with runfolder.atomic_path(out, suffix=out.suffix or ".mp4") as tmp:
            writer = imageio_ffmpeg.write_frames(
                tmp,
                (options.width, options.height),
                fps=float(options.fps),
                codec="libx264",
                quality=None,
                macro_block_size=2,
                ffmpeg_log_level="error",
                # veryfast keeps the encoder from competing with software GL for the CPUs.
                output_params=["-preset", "veryfast", "-crf", "23", "-movflags", "+faststart"],
            )
            writer.send(None)
            loop0 = time.perf_counter()
            try:
                for k, t in enumerate(times):
                    writer.send(np.ascontiguousarray(rp.frame(float(t))))
                    if progress is not None:
                        progress((k + 1) / len(times))
            finally:
                writer.close()  # waits for ffmpeg to finish the file
            loop_s = time.perf_counter() - loop0
        backend = rp.backend
    return RenderResult(out, len(times), time.perf_counter() - wall0, loop_s, backend)


def render_still(folder: Path, t: float, path: Path, options: RenderOptions = RenderOptions()) -> Path:
    """Write the frame at time ``t``, s, of a run folder as a PNG (atomically)."""
    import imageio.v3 as iio

    with Replay(folder, options) as rp:
        if not 0.0 <= t <= rp.t_end:
            raise RenderError(f"t = {t:g} s: the run covers 0 to {rp.t_end:g} s")
        img = rp.frame(float(t)).copy()
    data = iio.imwrite("<bytes>", img, extension=".png")
    runfolder.atomic_write(Path(path), lambda f: f.write(data), binary=True)
    return Path(path)
