"""Rerun output: live streaming, saved recordings, a layout that reads like the paper.

Everything of Rerun lives here, and ``rerun`` is imported only inside the
functions of this module: a run without ``--rerun`` neither imports nor pays
for it. Tested against ``rerun-sdk >=0.41,<0.42``.

Modes and Rerun's conventions
-----------------------------
Rerun's own scripts take ``rr.script_add_args`` flags (``--save PATH``,
``--connect [--url URL]``, ``--serve``, ``--stdout``, ``--headless``; spawning
a viewer when none is given) and act on them in ``rr.script_setup``. The
``auvform`` command keeps one flag, ``--rerun MODE [URL]``, because a run
already has a place for its files (the run folder) and because "no flag"
must mean "no Rerun", not "spawn a viewer". The mapping:

=================================  ===============================================
``auvform run S --rerun save``     ``--save <run folder>/run.rrd``; written after
                                   the run, whole or not at all (temp + rename)
``auvform run S --rerun spawn``    Rerun's default: ``rec.spawn()``, live stream
``auvform run S --rerun connect``  ``--connect [--url URL]``: ``rec.connect_grpc``,
``[URL]``                          default URL Rerun's (``rerun+http://127.0.0.1:9876/proxy``)
``auvform view RUN``               ``rerun RUN/run.rrd`` (the viewer CLI); ``run.rrd`` is
                                   first built from ``timeseries.npz`` when missing or
                                   older (``--no-spawn``: build only, print the path)
=================================  ===============================================

As in ``script_setup``, the layout goes out as the application's *default*
blueprint (application id ``auvform_mj``): a layout the user rearranged in
the viewer is kept, and "reset blueprint" brings this one back.

Cost
----
A saved recording is built after the run from the recorded arrays, with one
``send_columns`` call per entity at the full recorded rate (``output.log_every``),
so it costs well under a second for a 100 s run. Live modes buffer each
recorded sample (a copy, the loop's arrays are never touched) and send what
accumulated through the same column code, at most every
:data:`LIVE_PERIOD_S` of wall-clock time and with at most
:data:`LIVE_BUDGET` of the wall time spent sending (a batch costs about
0.1 ms per entity whatever its length, so batching, not decimation, is what
keeps the cost down). The viewer receives the full recorded rate, in
batches: a live stream carries the same series as a saved recording.

Timeline and entity paths
-------------------------
One timeline, ``sim_time`` (a duration; sample ``k`` at ``k h log_every``,
stored as integer nanoseconds rounded from seconds). ``<v>`` is a vehicle
name, ``<f>`` a follower's, ``<c>`` one of ``x, y, psi`` (earth frame) and
``<ch>`` one of ``surge, sway, yaw`` (body frame).

==============================================  =====================================================
``world``                                       view coordinates: right-handed, z up; the AUVs move
                                                in the plane z = 0, as in the paper's Fig. 2
``world/sea_floor``                             a flat box :data:`FLOOR_DEPTH_M` below (static)
``world/reference_path``                        leader reference ``eta_l(t)`` over the run (static)
``world/vehicles/<v>``                          pose (Transform3D from ``eta``) and body axes
``world/vehicles/<v>/hull/<shape>``             the MJCF's visual geoms (static), ``<shape>`` one of
                                                ``ellipsoids, boxes, cylinders, capsules``
``world/vehicles/<v>/marker``                   labelled point above the hull; larger, gold: leader
``world/desired/<f>``                           desired pose ``eta_d`` of each follower (Transform3D)
``world/desired/<f>/ghost``                     translucent wireframe ellipsoid around the hull
``world/trails/<v>``                            the last :data:`TRAIL_S` s of positions, 10 Hz
``world/formation/<f>``                         leader-follower edge, labelled with its distance
``plots/distance/<f>``                          planar leader-follower distance, m (Fig. 3)
``plots/x1/<v>/<c>``, ``plots/x2/<v>/<c>``      position / velocity errors (Figs. 8-9)
``plots/tau/<v>/<ch>/cmd``, ``.../applied``     ``tau_cmd`` and ``tau_applied``, N, N, N m (Fig. 10)
``plots/disturbance/<v>/<c>/d``, ``.../d_hat``  composite disturbance ``d_true`` and its estimate
                                                (Figs. 11-12); the viewer draws a plot's series in
                                                path order, so the estimate lies on top
``plots/s/<v>/<c>``                             sliding variable ``S`` (eq. 32)
``plots/reference/settle_tol/upper``, lower     ``+-output.settle_tol`` (on the x1 plots)
``plots/reference/apf_spacing``                 APF equilibrium spacing (on the distance plot)
``plots/reference/bound_T/<group>[/<c>]``       vertical line at the fixed-time bound ``T``
                                                (metrics.json ``bounds_s.T``), drawn only when
                                                ``T`` lies within the run
``log/events``                                  TextLog: fault onsets (at their ``after`` times),
                                                the bound ``T``, a divergence
``log/summary``                                 TextLog: the end-of-run summary, at the last sample
``scenario``, ``summary``                       TextDocuments: resolved scenario, run summary
==============================================  =====================================================

Vehicle entities sit under ``world/vehicles`` (not ``world/<v>``) so that no
vehicle name can collide with the scene's own entities.

Screenshots
-----------
:func:`screenshot` (``auvform view RUN --screenshot PNG``) drives a headless
viewer (``rerun.experimental.ViewerClient.spawn(headless=True)``); it needs a
graphics adapter, a GPU or Mesa's lavapipe (Debian: ``mesa-vulkan-drivers``),
and fails with a one-line error without one.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
import tomllib
import uuid
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from auvform_mj.outputs import runfolder
from auvform_mj.core.reference import ApfParams, HarmonicSeries
from auvform_mj.config.resources import ModelError, load_vehicle_model, resolve_model_path
from auvform_mj.config.scenario import AXES, CHANNELS

APP_ID = "auvform_mj"
TIMELINE = "sim_time"
RRD = "run.rrd"
MODES = ("save", "spawn", "connect")
_URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")  # what rec.connect_grpc accepts
#: How long a live stream may wait for its viewer (at the start and at the end), s.
CONNECT_TIMEOUT_S = 5.0

#: Live modes send what accumulated at most this often (wall clock), s, and spend
#: at most this fraction of the wall time doing it (the batch rate drops if needed).
LIVE_PERIOD_S, LIVE_BUDGET = 0.1, 0.05
#: Length of the position trails, s of simulated time, and their vertex spacing.
TRAIL_S, TRAIL_DT = 20.0, 0.1
#: Depth of the drawn sea floor below the vehicles' plane, m (visual only).
FLOOR_DEPTH_M = 3.0
#: Spacing of the drawn leader reference path, s.
PATH_DT = 0.1

#: Series the recording reads, each ``(T, N, 3)`` (see ``simulation.SERIES``).
LOGGED = ("eta", "eta_d", "x1", "x2", "s", "d_hat", "d_true", "tau_cmd", "tau_applied")

_UNITS = {"x": "m", "y": "m", "psi": "rad"}
_RATE_UNITS = {"x": "m/s", "y": "m/s", "psi": "rad/s"}
_ACC_UNITS = {"x": "m/s²", "y": "m/s²", "psi": "rad/s²"}
_TAU_UNITS = {"surge": "N", "sway": "N", "yaw": "N·m"}
_LEADER_RGB = (255, 190, 20)
_FOLLOWER_RGB = [(31, 119, 180), (44, 160, 44), (214, 39, 40), (148, 103, 189), (23, 190, 207), (227, 119, 194)]
_SAND_RGB = (150, 135, 100)
_REF_RGB = (120, 120, 120)


def parse_target(values: Sequence[str]) -> tuple[str, Optional[str]]:
    """Check the words of ``--rerun MODE [URL]``; returns ``(mode, url)``.

    Raises:
        ValueError: a one-line message for users.
    """
    if not values or values[0] not in MODES:
        got = values[0] if values else ""
        raise ValueError(f"--rerun {got!r}: expected one of {', '.join(MODES)}")
    mode, rest = values[0], list(values[1:])
    if mode == "connect" and len(rest) <= 1:
        url = rest[0] if rest else None
        if url is not None and not url.startswith(_URL_SCHEMES):
            raise ValueError(f"--rerun connect {url!r}: expected a URL starting with {', '.join(_URL_SCHEMES)}")
        return mode, url
    if rest:
        what = "one URL" if mode == "connect" else "no URL"
        raise ValueError(f"--rerun {mode} takes {what}, got {' '.join(rest)!r}")
    return mode, None


class ViewerError(RuntimeError):
    """No viewer took the live stream; ``str()`` is a one-line message for users."""


# ---------------------------------------------------------------------- scene
@dataclass(frozen=True)
class Hull:
    """One vehicle's visual geoms in its body frame, grouped by Rerun shape.

    Attributes:
        shapes: shape -> archetype keyword arrays (``centers`` ``(G, 3)`` m,
            ``quaternions`` ``(G, 4)`` xyzw, sizes, ``colors`` ``(G, 4)`` uint8).
        lo, hi: body-frame bounding box, ``(3,)`` m.
    """

    shapes: dict
    lo: np.ndarray
    hi: np.ndarray


def _floats(s: Optional[str], n: int, default: Sequence[float]) -> np.ndarray:
    if s is None:
        return np.array(default, dtype=float)
    v = np.array([float(x) for x in s.split()], dtype=float)
    return v[:n] if len(v) >= n else np.concatenate([v, np.array(default[len(v):n], dtype=float)])


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions (MuJoCo's order)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``v`` ``(3,)`` by the unit wxyz quaternion ``q``."""
    return _qmul(_qmul(q, np.r_[0.0, v]), q * np.array([1, -1, -1, -1]))[1:]


def _z_to(d: np.ndarray) -> np.ndarray:
    """wxyz quaternion turning +z onto the unit vector ``d`` (Rerun's cylinder axis is +z)."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, d))
    if c < -1.0 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    q = np.r_[1.0 + c, np.cross(z, d)]
    return q / np.linalg.norm(q)


_ORIENTATION_ATTRS = ("euler", "axisangle", "xyaxes", "zaxis")


def hull_from_mjcf(path: Path) -> Hull:
    """Read the geoms of an MJCF vehicle into Rerun shapes (no MuJoCo needed).

    Handles ``sphere``, ``ellipsoid``, ``box``, ``cylinder`` and ``capsule``
    geoms placed by ``pos``/``quat`` or ``fromto``, in nested bodies placed by
    ``pos``/``quat``; colours from ``rgba`` or the geom's material. Geoms of
    other types, or oriented by ``euler``/``axisangle``/``xyaxes``/``zaxis``,
    are left out of the picture (this is a drawing, not the physics).
    """
    root = ET.parse(path).getroot()
    materials = {m.get("name"): _floats(m.get("rgba"), 4, (0.5, 0.5, 0.5, 1.0)) for m in root.iter("material")}
    shapes: dict[str, dict[str, list]] = {}
    corners = []

    def add(shape: str, center, quat_wxyz, colour, extent, **sizes):
        d = shapes.setdefault(shape, {"centers": [], "quaternions": [], "colors": [], **{k: [] for k in sizes}})
        d["centers"].append(center)
        d["quaternions"].append(np.r_[quat_wxyz[1:], quat_wxyz[0]])  # Rerun stores xyzw
        d["colors"].append(np.round(np.clip(colour, 0, 1) * 255).astype(np.uint8))
        for k, v in sizes.items():
            d[k].append(v)
        corners.extend([center - extent, center + extent])

    def walk(body, pos, quat):
        for g in body.findall("geom"):
            kind = g.get("type", "sphere")
            if any(g.get(a) is not None for a in _ORIENTATION_ATTRS):
                continue
            size = _floats(g.get("size"), 3, (0.0, 0.0, 0.0))
            colour = _floats(g.get("rgba"), 4, materials.get(g.get("material"), (0.5, 0.5, 0.5, 1.0)))
            fromto = g.get("fromto")
            if fromto is not None and kind in ("cylinder", "capsule", "box", "ellipsoid"):
                ab = _floats(fromto, 6, (0.0,) * 6)
                a, b = pos + _qrot(quat, ab[:3]), pos + _qrot(quat, ab[3:])
                length = float(np.linalg.norm(b - a))
                axis = (b - a) / length if length > 0 else np.array([0.0, 0.0, 1.0])
                q, center, half = _z_to(axis), 0.5 * (a + b), 0.5 * length
            else:
                gq = _floats(g.get("quat"), 4, (1.0, 0.0, 0.0, 0.0))
                q = _qmul(quat, gq / np.linalg.norm(gq))
                center = pos + _qrot(quat, _floats(g.get("pos"), 3, (0.0, 0.0, 0.0)))
                half = size[1]
            r = size[0]
            if kind == "sphere":
                add("ellipsoids", center, q, colour, np.full(3, r), half_sizes=np.full(3, r))
            elif kind in ("ellipsoid", "box"):
                hs = size if fromto is None else np.array([r, r, half])
                ext = np.abs(_quat_matrix(q)) @ hs
                add("ellipsoids" if kind == "ellipsoid" else "boxes", center, q, colour, ext, half_sizes=hs)
            elif kind == "cylinder":
                ext = np.abs(_quat_matrix(q)) @ np.array([r, r, half])
                add("cylinders", center, q, colour, ext, lengths=2 * half, radii=r)
            elif kind == "capsule":
                ext = np.abs(_quat_matrix(q)) @ np.array([r, r, half + r])
                # Rerun's capsule starts at its translation and runs along +z.
                start = center - _qrot(q, np.array([0.0, 0.0, half]))
                add("capsules", start, q, colour, ext, lengths=2 * half, radii=r)
        for child in body.findall("body"):
            bq = _floats(child.get("quat"), 4, (1.0, 0.0, 0.0, 0.0))
            walk(child, pos + _qrot(quat, _floats(child.get("pos"), 3, (0.0, 0.0, 0.0))),
                 _qmul(quat, bq / np.linalg.norm(bq)))

    world = root.find("worldbody")
    if world is not None:
        walk(world, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    if not corners:
        raise ModelError(f"{path}: no drawable geoms")
    pts = np.array(corners)
    arrays = {s: {k: np.asarray(v) for k, v in d.items()} for s, d in shapes.items()}
    return Hull(arrays, pts.min(axis=0), pts.max(axis=0))


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of the unit wxyz quaternion ``q``."""
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _generic_hull() -> Hull:
    """A 2 m x 0.4 m grey ellipsoid for a vehicle whose MJCF cannot be read."""
    hs = np.array([1.0, 0.2, 0.2])
    shapes = {"ellipsoids": {"centers": np.zeros((1, 3)), "quaternions": np.array([[0.0, 0.0, 0.0, 1.0]]),
                             "colors": np.array([[160, 160, 160, 255]], dtype=np.uint8), "half_sizes": hs[None]}}
    return Hull(shapes, -hs, hs)


@dataclass(frozen=True)
class Scene:
    """What a recording needs besides the recorded arrays, from a resolved scenario.

    Attributes:
        scenario: the resolved scenario (dict) and ``text`` its TOML.
        names, roles: per vehicle, ``N`` each; ``leader`` its index,
            ``followers`` theirs.
        colors: per-vehicle RGB, ``(N, 3)`` uint8.
        hulls: per-vehicle :class:`Hull`.
        path: leader reference positions, ``(P, 3)`` m (z = 0).
        floor_center, floor_half: sea-floor box, ``(3,)`` m each.
        sample_dt: time between recorded samples, s.
        spacing: APF equilibrium leader-follower distance, m (``None`` if none).
        notes: warnings for the event log (a hull that could not be read).
    """

    scenario: dict
    text: str
    names: list
    roles: list
    leader: int
    followers: list
    colors: np.ndarray
    hulls: list
    path: np.ndarray
    floor_center: np.ndarray
    floor_half: np.ndarray
    sample_dt: float
    spacing: Optional[float]
    notes: list = field(default_factory=list)

    @classmethod
    def from_scenario(cls, scn: dict, text: str) -> "Scene":
        """Build from a resolved scenario (``scenario.load`` or a run folder's ``scenario.toml``)."""
        sc = scn["scenario"]
        vehicles = scn["vehicles"]
        names = [v["name"] for v in vehicles]
        roles = [v["role"] for v in vehicles]
        leader = roles.index("leader")
        followers = [i for i, r in enumerate(roles) if r == "follower"]
        colors = np.zeros((len(names), 3), dtype=np.uint8)
        for j, i in enumerate(followers):
            colors[i] = _FOLLOWER_RGB[j % len(_FOLLOWER_RGB)]
        for i, r in enumerate(roles):
            if r == "leader":
                colors[i] = _LEADER_RGB
        hulls, notes = [], []
        for v in vehicles:
            try:
                hulls.append(hull_from_mjcf(load_vehicle_model(resolve_model_path(v["model"])).mjcf))
            except (ModelError, OSError, ET.ParseError) as exc:
                hulls.append(_generic_hull())
                notes.append(f"{v['name']}: hull drawn as a generic ellipsoid ({exc})")
        duration = float(sc["duration"])
        lead = HarmonicSeries.from_terms([scn["leader_path"][a] for a in AXES])
        tp = np.linspace(0.0, duration, max(2, int(round(duration / PATH_DT)) + 1))
        path = np.zeros((len(tp), 3))
        path[:, :2] = [lead.evaluate(float(t), 0)[0, :2] for t in tp]
        # Floor under the path, the followers' nominal slots along it and the start poses.
        offs = [np.array(vehicles[i]["offset"], dtype=float) for i in followers]
        pts = [path[:, :2]] + [path[:, :2] + o for o in offs] + [np.array([v["eta0"][:2] for v in vehicles])]
        pts = np.concatenate(pts)
        margin = 3.0 + max(float(np.max(np.abs(np.r_[h.lo, h.hi]))) for h in hulls)
        lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
        fr = scn["formation"]
        try:
            spacing = ApfParams(fr["a"], fr["b"], fr["c"]).equilibrium_distance() if followers else None
        except ValueError:
            spacing = None
        return cls(
            scenario=scn, text=text, names=names, roles=roles, leader=leader, followers=followers,
            colors=colors, hulls=hulls, path=path,
            floor_center=np.r_[0.5 * (lo + hi), -FLOOR_DEPTH_M], floor_half=np.r_[0.5 * (hi - lo), 0.02],
            sample_dt=float(sc["timestep"]) * int(scn["output"]["log_every"]),
            spacing=spacing, notes=notes,
        )

    def fault_events(self) -> list[tuple[float, str]]:
        """Fault onsets within the run: ``(after, message)``, identical events merged across vehicles."""
        merged: dict[tuple, list[str]] = {}
        duration = float(self.scenario["scenario"]["duration"])
        for name, v in zip(self.names, self.scenario["vehicles"]):
            for e in v["faults"]["events"]:
                if e["after"] >= duration:  # takes effect after the last step: never in this run
                    continue
                what = tuple((k, e[k]) for k in ("effectiveness", "bias") if k in e)
                merged.setdefault((float(e["after"]), e["channel"], what), []).append(name)
        out = []
        for (after, channel, what), who in sorted(merged.items()):
            change = ", ".join(f"{k} -> {val:g}" for k, val in what)
            out.append((after, f"fault onset (eq. 12): {channel} {change} on {', '.join(who)}, "
                               f"from the first step after t = {after:g} s"))
        return out


# ------------------------------------------------------------------- logging
def _ns(t: np.ndarray) -> np.ndarray:
    """Seconds -> integer nanoseconds, rounded (Rerun's own float path truncates)."""
    return np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


def _time(rr, t: np.ndarray):
    return [rr.TimeColumn(TIMELINE, duration=_ns(t).astype("timedelta64[ns]"))]


def _yaw_quat(psi: np.ndarray) -> np.ndarray:
    """xyzw quaternions of a rotation by ``psi`` ``(T,)`` rad about +z, ``(T, 4)``."""
    h = 0.5 * np.asarray(psi)
    return np.stack([np.zeros_like(h), np.zeros_like(h), np.sin(h), np.cos(h)], axis=1)


def _planar(eta: np.ndarray) -> np.ndarray:
    """``(T, 3)`` poses -> ``(T, 3)`` positions in the plane z = 0."""
    return np.c_[eta[:, :2], np.zeros(len(eta))]


def distances(eta: np.ndarray, leader: int, follower: int) -> np.ndarray:
    """Planar leader-follower distance, ``(T,)`` m, from poses ``eta`` ``(T, N, 3)``."""
    return np.hypot(eta[:, follower, 0] - eta[:, leader, 0], eta[:, follower, 1] - eta[:, leader, 1])


def _blueprint(scene: Scene, active_tab: int = 0):
    """The layout: the formation and the event log beside one tab per figure group."""
    import rerun as rr
    import rerun.blueprint as rrb

    # The whole run on every time axis: Rerun's default window follows the cursor
    # and hides the transient the paper's figures are about.
    duration = float(scene.scenario["scenario"]["duration"])
    whole = rrb.TimeAxis(view_range=rr.TimeRange(start=rrb.TimeRangeBoundary.absolute(seconds=0.0),
                                                 end=rrb.TimeRangeBoundary.absolute(seconds=duration)))

    def series(origin: str, name: str, contents: Optional[list] = None):
        return rrb.TimeSeriesView(origin=origin, name=name, contents=contents or "$origin/**", axis_x=whole)

    def per_component(group: str, label: str, units: dict, refs: Sequence[str] = ()):
        views = []
        for c in AXES:
            contents = [f"/plots/{group}/{v}/{c}" for v in scene.names]
            contents += [r.format(c=c) for r in refs]
            views.append(series(f"/plots/{group}", f"{label} {c} ({units[c]})", contents))
        return views

    fig3 = series("/plots/distance", "Fig. 3: leader-follower distance (m)",
                  ["/plots/distance/**", "/plots/reference/apf_spacing", "/plots/reference/bound_T/distance"])
    x1_refs = ["/plots/reference/settle_tol/**", "/plots/reference/bound_T/x1/{c}"]
    fig8 = rrb.Vertical(*per_component("x1", "x1", _UNITS, x1_refs), name="Fig. 8: x1")
    fig9 = rrb.Vertical(*per_component("x2", "x2", _RATE_UNITS, ["/plots/reference/bound_T/x2/{c}"]),
                        name="Fig. 9: x2")
    fig10 = rrb.Grid(*[series(f"/plots/tau/{v}/{ch}", f"{v} tau {ch} ({_TAU_UNITS[ch]})")
                       for v in scene.names for ch in CHANNELS], grid_columns=3, name="Fig. 10: tau")
    fig11 = rrb.Grid(*[series(f"/plots/disturbance/{v}/{c}", f"{v} d {c} ({_ACC_UNITS[c]})")
                       for v in scene.names for c in AXES], grid_columns=3, name="Figs. 11-12: d_hat vs d")
    sliding = rrb.Vertical(*per_component("s", "S", _RATE_UNITS), name="S (eq. 32)")
    docs = rrb.Horizontal(rrb.TextDocumentView(origin="/scenario", name="scenario.toml"),
                          rrb.TextDocumentView(origin="/summary", name="summary"), name="Scenario")
    # Look steeply down on the plane (about 65 deg), so the formation reads like Fig. 2.
    c, h = scene.floor_center, scene.floor_half
    eye = rrb.EyeControls3D(position=[c[0], c[1] - 0.7 * h[1], 1.6 * max(h[0], h[1])],
                            look_target=[c[0], c[1], 0.0], eye_up=[0.0, 0.0, 1.0])
    left = rrb.Vertical(
        rrb.Spatial3DView(origin="/world", name="Formation", eye_controls=eye),
        rrb.TextLogView(origin="/log", name="Events"),
        row_shares=[4, 1],
    )
    # Following: a live run shows its newest sample; a saved one opens on its end, plots complete.
    tabs = rrb.Tabs(fig3, fig8, fig9, fig10, fig11, sliding, docs, name="Paper figures",
                    active_tab=active_tab)
    return rrb.Blueprint(
        rrb.Horizontal(left, tabs, column_shares=[2, 3]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE, play_state="following"),
    )


def _send_static(rr, rec, scene: Scene) -> None:
    """Everything that does not change over the run."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("world/sea_floor", rr.Boxes3D(centers=[scene.floor_center], half_sizes=[scene.floor_half],
                                          colors=[_SAND_RGB], fill_mode="solid"), static=True)
    rec.log("world/reference_path", rr.LineStrips3D([scene.path], colors=[_REF_RGB], radii=0.015,
                                                    labels=["leader reference"]), static=True)
    kinds = {"ellipsoids": rr.Ellipsoids3D, "boxes": rr.Boxes3D,
             "cylinders": rr.Cylinders3D, "capsules": rr.Capsules3D}
    for i, (v, hull) in enumerate(zip(scene.names, scene.hulls)):
        base = f"world/vehicles/{v}"
        reach = float(np.max(np.abs(np.r_[hull.lo, hull.hi])))
        rec.log(base, rr.TransformAxes3D(axis_length=1.3 * reach), static=True)
        for shape, arrays in hull.shapes.items():
            kw = dict(arrays)
            if shape == "capsules":
                kw["translations"] = kw.pop("centers")
            rec.log(f"{base}/hull/{shape}", kinds[shape](**kw, fill_mode="solid"), static=True)
        lead = i == scene.leader
        rec.log(f"{base}/marker", rr.Points3D([[0.0, 0.0, hull.hi[2] + 0.35]], radii=0.15 if lead else 0.08,
                                             colors=[scene.colors[i]], labels=[f"{v} (leader)" if lead else v],
                                             show_labels=True), static=True)
        rec.log(f"world/trails/{v}", rr.LineStrips3D.from_fields(colors=[scene.colors[i]], radii=0.03), static=True)
    for i in scene.followers:
        v, hull = scene.names[i], scene.hulls[i]
        reach = float(np.max(np.abs(np.r_[hull.lo, hull.hi])))
        rec.log(f"world/desired/{v}", rr.TransformAxes3D(axis_length=0.8 * reach), static=True)
        rec.log(f"world/desired/{v}/ghost", rr.Ellipsoids3D(
            centers=[0.5 * (hull.lo + hull.hi)], half_sizes=[0.5 * (hull.hi - hull.lo)],
            colors=[np.r_[scene.colors[i], 90].astype(np.uint8)], fill_mode="densewireframe"), static=True)
        rec.log(f"world/formation/{v}", rr.LineStrips3D.from_fields(colors=[np.r_[scene.colors[i], 200]],
                                                                     radii=0.02, show_labels=True), static=True)
        rec.log(f"plots/distance/{v}", rr.SeriesLines(names=f"{v}-{scene.names[scene.leader]}",
                                                       colors=[scene.colors[i]], widths=2), static=True)
    for i, v in enumerate(scene.names):
        col = scene.colors[i]
        dark = (col * 0.45).astype(np.uint8)
        for c in AXES:
            for group in ("x1", "x2", "s"):
                rec.log(f"plots/{group}/{v}/{c}", rr.SeriesLines(names=v, colors=[col], widths=1.5), static=True)
            # A wide grey band under the estimate: where they agree, both stay visible.
            rec.log(f"plots/disturbance/{v}/{c}/d", rr.SeriesLines(names="d (true)", colors=[[150, 150, 150]],
                                                                    widths=5), static=True)
            rec.log(f"plots/disturbance/{v}/{c}/d_hat", rr.SeriesLines(names="d_hat", colors=[col], widths=1.5),
                    static=True)
        for ch in CHANNELS:
            rec.log(f"plots/tau/{v}/{ch}/cmd", rr.SeriesLines(names="tau_cmd", colors=[col], widths=1.5), static=True)
            rec.log(f"plots/tau/{v}/{ch}/applied", rr.SeriesLines(names="tau_applied", colors=[dark], widths=1.5),
                    static=True)
    # Reference lines: two samples span the run; a series line joins them.
    tol = float(scene.scenario["output"]["settle_tol"])
    span = np.array([0.0, float(scene.scenario["scenario"]["duration"])])
    for side, sign in (("upper", 1.0), ("lower", -1.0)):
        p = f"plots/reference/settle_tol/{side}"
        rec.log(p, rr.SeriesLines(names=f"settle tol ±{tol:g}", colors=[_REF_RGB], widths=1), static=True)
        rec.send_columns(p, indexes=_time(rr, span), columns=rr.Scalars.columns(scalars=np.full(2, sign * tol)))
    if scene.spacing is not None:
        p = "plots/reference/apf_spacing"
        rec.log(p, rr.SeriesLines(names=f"APF spacing {scene.spacing:.4f} m", colors=[_REF_RGB], widths=1),
                static=True)
        rec.send_columns(p, indexes=_time(rr, span), columns=rr.Scalars.columns(scalars=np.full(2, scene.spacing)))
    rec.log("scenario", rr.TextDocument(f"```toml\n{scene.text}\n```", media_type=rr.MediaType.MARKDOWN), static=True)
    events = scene.fault_events()
    notes = [(0.0, n) for n in scene.notes]
    if events or notes:
        rows = notes + events
        rec.send_columns("log/events", indexes=_time(rr, np.array([t for t, _ in rows])),
                         columns=rr.TextLog.columns(text=[m for _, m in rows],
                                                    level=["WARN"] * len(rows)))


def _send_rows(rr, rec, scene: Scene, t: np.ndarray, s: dict, lo: int, hi: int) -> None:
    """Send samples ``lo:hi`` of ``t`` ``(T,)`` and ``s[name]`` ``(T, N, 3)``, one call per entity.

    Rows before ``lo`` are read only for the trails.
    """
    if hi <= lo:
        return
    idx = _time(rr, t[lo:hi])
    eta, eta_d = s["eta"][lo:hi], s["eta_d"][lo:hi]
    for i, v in enumerate(scene.names):
        rec.send_columns(f"world/vehicles/{v}", indexes=idx,
                         columns=rr.Transform3D.columns(translation=_planar(eta[:, i]),
                                                        quaternion=_yaw_quat(eta[:, i, 2])))
    L = scene.leader
    for i in scene.followers:
        v = scene.names[i]
        rec.send_columns(f"world/desired/{v}", indexes=idx,
                         columns=rr.Transform3D.columns(translation=_planar(eta_d[:, i]),
                                                        quaternion=_yaw_quat(eta_d[:, i, 2])))
        d = distances(eta, L, i)
        strips = np.stack([_planar(eta[:, L]), _planar(eta[:, i])], axis=1)
        rec.send_columns(f"world/formation/{v}", indexes=idx,
                         columns=rr.LineStrips3D.columns(strips=strips, labels=[f"{x:.3f} m" for x in d]))
        rec.send_columns(f"plots/distance/{v}", indexes=idx, columns=rr.Scalars.columns(scalars=d))
    # Trails: every TRAIL_DT, the positions of the last TRAIL_S at TRAIL_DT spacing.
    stride = max(1, int(round(TRAIL_DT / scene.sample_dt)))
    window = stride * max(1, int(round(TRAIL_S / (stride * scene.sample_dt))))
    ks = np.arange(-(-lo // stride) * stride, hi, stride)
    if len(ks):
        tidx = _time(rr, t[ks])
        for i, v in enumerate(scene.names):
            xy = _planar(s["eta"][:, i])
            strips = [xy[max(0, k - window): k + 1: stride] for k in ks]
            rec.send_columns(f"world/trails/{v}", indexes=tidx, columns=rr.LineStrips3D.columns(strips=strips))
    for i, v in enumerate(scene.names):
        for j, c in enumerate(AXES):
            for group in ("x1", "x2", "s"):
                rec.send_columns(f"plots/{group}/{v}/{c}", indexes=idx,
                                 columns=rr.Scalars.columns(scalars=s[group][lo:hi, i, j]))
            for key, leaf in (("d_true", "d"), ("d_hat", "d_hat")):
                rec.send_columns(f"plots/disturbance/{v}/{c}/{leaf}", indexes=idx,
                                 columns=rr.Scalars.columns(scalars=s[key][lo:hi, i, j]))
        for j, ch in enumerate(CHANNELS):
            for key, leaf in (("tau_cmd", "cmd"), ("tau_applied", "applied")):
                rec.send_columns(f"plots/tau/{v}/{ch}/{leaf}", indexes=idx,
                                 columns=rr.Scalars.columns(scalars=s[key][lo:hi, i, j]))


def _send_closing(rr, rec, scene: Scene, t: np.ndarray, s: dict, metrics: Optional[dict]) -> None:
    """The bound ``T`` markers, the summary and a divergence, once the run has ended."""
    if metrics is None or not len(t):
        return
    from auvform_mj.sim.metrics import summary_table  # one formatter for the terminal and the viewer

    t_end = float(t[-1])
    T = float(metrics["bounds_s"]["T"])
    rows = []
    if t[0] <= T <= t_end:
        rows.append((T, "INFO", f"fixed-time settling bound T = {T:.2f} s (eqs. 24, 38, 39)"))
        # A vertical segment: two samples at the same time, spanning the plotted range.
        lines = {"distance": np.concatenate([distances(s["eta"], scene.leader, i) for i in scene.followers])
                 if scene.followers else None}
        for group in ("x1", "x2"):
            for j, c in enumerate(AXES):
                lines[f"{group}/{c}"] = s[group][:, :, j].ravel()
        for key, vals in lines.items():
            if vals is None or not len(vals):
                continue
            p = f"plots/reference/bound_T/{key}"
            rec.log(p, rr.SeriesLines(names=f"bound T = {T:.1f} s", colors=[[200, 60, 60]], widths=1), static=True)
            rec.send_columns(p, indexes=_time(rr, np.array([T, T])),
                             columns=rr.Scalars.columns(scalars=np.array([np.min(vals), np.max(vals)])))
    div = metrics.get("diverged")
    if div:
        rows.append((float(div["t"]), "ERROR", div["message"]))
    if rows:
        rec.send_columns("log/events", indexes=_time(rr, np.array([r[0] for r in rows])),
                         columns=rr.TextLog.columns(text=[r[2] for r in rows], level=[r[1] for r in rows]))
    table = summary_table(metrics)
    rec.send_columns("log/summary", indexes=_time(rr, np.array([t_end])),
                     columns=rr.TextLog.columns(text=[f"run ended at t = {t_end:g} s\n{table}"], level=["INFO"]))
    rec.log("summary", rr.TextDocument(f"```\n{table}\n```", media_type=rr.MediaType.MARKDOWN), static=True)


def _stream(rr):
    # A fresh id per recording: Rerun's default id is per process, and two
    # recordings sharing one would merge in a viewer.
    return rr.RecordingStream(APP_ID, recording_id=str(uuid.uuid4()))


def _check_arrays(scene: Scene, arrays: dict) -> None:
    names = [str(x) for x in arrays["names"]]
    if names != scene.names:
        raise ValueError(f"timeseries.npz vehicles {names} differ from scenario.toml's {scene.names}")
    missing = [k for k in LOGGED if k not in arrays]
    if missing:
        raise ValueError(f"timeseries.npz lacks {', '.join(missing)}")


def write_recording(path: Path, scene: Scene, arrays: dict, metrics: Optional[dict]) -> Path:
    """Write a whole run as an ``.rrd``: to a temporary name beside ``path``, then renamed.

    Args:
        path: target file.
        scene: :meth:`Scene.from_scenario` of the run's scenario.
        arrays: the run-folder arrays (``t`` ``(T,)``, ``names``, each of :data:`LOGGED` ``(T, N, 3)``).
        metrics: the ``metrics.json`` document, or ``None`` (no summary, no bound markers).
    """
    import rerun as rr

    _check_arrays(scene, arrays)
    path = Path(path)
    with runfolder.atomic_path(path) as tmp:
        rec = _stream(rr)
        try:
            rec.save(tmp, default_blueprint=_blueprint(scene))
            rec.send_recording_name(scene.scenario["scenario"]["name"])
            t = np.asarray(arrays["t"], dtype=float)
            _send_static(rr, rec, scene)
            _send_rows(rr, rec, scene, t, arrays, 0, len(t))
            _send_closing(rr, rec, scene, t, arrays, metrics)
            rec.flush()
        finally:
            rec.disconnect()  # writes the footer and closes the file (before any removal)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
    return path


def save_run(folder: Path, scn: dict, arrays: dict, metrics: Optional[dict]) -> Path:
    """``--rerun save``: write ``<folder>/run.rrd`` from a finished run's arrays; returns its path."""
    from auvform_mj.config.scenario import dumps

    return write_recording(Path(folder) / RRD, Scene.from_scenario(scn, dumps(scn)), arrays, metrics)


def build_recording(folder: Path, out: Optional[Path] = None) -> Path:
    """Build ``run.rrd`` from a run folder's ``scenario.toml``, ``timeseries.npz`` and ``metrics.json``.

    Args:
        folder: the run folder.
        out: target file (default ``<folder>/run.rrd``).

    Raises:
        FileNotFoundError: ``scenario.toml`` or ``timeseries.npz`` is missing.
        ValueError: they do not belong together or cannot be parsed.
    """
    folder = Path(folder)
    for name in (runfolder.SCENARIO, runfolder.TIMESERIES):
        if not (folder / name).is_file():
            raise FileNotFoundError(f"{folder}: no {name}")
    text = (folder / runfolder.SCENARIO).read_text()
    try:
        scn = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{folder / runfolder.SCENARIO}: {exc}") from None
    metrics = runfolder.read_metrics(folder) if (folder / runfolder.METRICS).is_file() else None
    arrays = runfolder.read_timeseries(folder)
    return write_recording(out or folder / RRD, Scene.from_scenario(scn, text), arrays, metrics)


# ---------------------------------------------------------------------- live
class LiveStream:
    """A simulation sink that streams a run to a recording stream as it happens.

    Call as ``sink(index, t, sample)`` (``simulation.simulate``'s contract);
    the sample is copied, never modified. Samples go out in batches, at most
    every ``period_s`` of wall-clock time and at most ``budget`` of the wall
    time spent sending (a batch costs about 0.1 ms per entity, whatever its
    length); :meth:`close` sends the rest and the end-of-run content.

    Args:
        rec: a ``rerun.RecordingStream`` already connected to its sink.
        scene: the run's :class:`Scene`.
        period_s: shortest time between batches, s.
        budget: largest fraction of wall time spent sending, or ``None`` for no limit.
    """

    def __init__(self, rec, scene: Scene, period_s: float = LIVE_PERIOD_S, budget: Optional[float] = LIVE_BUDGET):
        import rerun as rr

        self._rr, self.rec, self.scene, self.period, self.budget = rr, rec, scene, period_s, budget
        sc = scene.scenario["scenario"]
        n = round(sc["duration"] / sc["timestep"]) // int(scene.scenario["output"]["log_every"]) + 1
        self.t = np.zeros(n)
        self.series = {k: np.zeros((n, len(scene.names), 3)) for k in LOGGED}
        self.count = self.sent = 0
        self._next = time.perf_counter()
        rec.send_recording_name(sc["name"])
        _send_static(rr, rec, scene)

    def __call__(self, index: int, t: float, sample: dict) -> None:
        self.t[index] = t
        for k in LOGGED:
            self.series[k][index] = sample[k]
        self.count = index + 1
        start = time.perf_counter()
        if start >= self._next:
            self.flush()
            cost = time.perf_counter() - start
            self._next = start + max(self.period, cost / self.budget if self.budget else 0.0)

    def flush(self) -> None:
        """Send the samples received since the last flush."""
        _send_rows(self._rr, self.rec, self.scene, self.t, self.series, self.sent, self.count)
        self.sent = self.count

    def wait(self, what: str) -> None:
        """Block until everything sent so far reached the viewer.

        Raises:
            ViewerError: not within :data:`CONNECT_TIMEOUT_S`.
        """
        try:
            self.rec.flush(timeout_sec=CONNECT_TIMEOUT_S)
        except RuntimeError as exc:  # the SDK's "unable to connect" / timeout
            raise ViewerError(f"{what}: {exc}") from None

    def close(self, metrics: Optional[dict]) -> None:
        """Send the rest, the bound markers and the summary; then close the stream.

        Raises:
            ViewerError: the viewer did not take the data.
        """
        self.flush()
        n = self.count
        _send_closing(self._rr, self.rec, self.scene, self.t[:n], {k: v[:n] for k, v in self.series.items()}, metrics)
        try:
            self.wait("Rerun viewer went away")
        finally:
            self.rec.disconnect()


def _check_display(what: str, hint: str) -> None:
    """Refuse to start a GUI viewer where it cannot open a window.

    Without a display the viewer exits at once, and ``rec.spawn`` with a
    blueprint then waits for it forever (rerun-sdk 0.41).
    """
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ViewerError(f"{what}: no display here (DISPLAY and WAYLAND_DISPLAY are unset); {hint}")


def _ensure_viewer_on_path() -> None:
    # rec.spawn() looks for the `rerun` executable on PATH only; an unactivated
    # venv (calling .venv/bin/auvform directly) has it beside the interpreter.
    here = Path(sys.executable).parent
    if shutil.which("rerun") is None and (here / "rerun").exists():
        os.environ["PATH"] = f"{here}{os.pathsep}{os.environ.get('PATH', '')}"


class Output:
    """What ``--rerun MODE [URL]`` does around one run.

    ``save`` writes ``run.rrd`` at :meth:`finish`; ``spawn`` and ``connect``
    open the stream here and feed it through :attr:`sinks` while the run goes.
    """

    def __init__(self, mode: str, url: Optional[str], scn: dict):
        from auvform_mj.config.scenario import dumps

        self.mode, self.url, self.scn = mode, url, scn
        self.live: Optional[LiveStream] = None
        if mode == "save":
            return
        import rerun as rr

        scene = Scene.from_scenario(scn, dumps(scn))
        rec = _stream(rr)
        if mode == "spawn":
            _check_display("--rerun spawn", "use --rerun save (then 'auvform view' where there is a display) "
                           "or --rerun connect URL to a viewer elsewhere")
            _ensure_viewer_on_path()
            rec.spawn(default_blueprint=_blueprint(scene))
        else:
            rec.connect_grpc(url, default_blueprint=_blueprint(scene))
        live = LiveStream(rec, scene)
        # Fail before the run, not after it, when nobody listens.
        try:
            live.wait(f"no Rerun viewer at {url or 'the default URL'} (start one with 'rerun')")
        except ViewerError:
            rec.disconnect()
            raise
        self.live = live

    @property
    def sinks(self) -> tuple:
        return (self.live,) if self.live is not None else ()

    def finish(self, folder: Path, arrays: dict, metrics: Optional[dict]) -> Optional[Path]:
        """After the run: write ``run.rrd`` (save) or close the live stream. Returns the file, if any."""
        if self.live is not None:
            try:
                self.live.close(metrics)
            except ViewerError as exc:  # the run folder is whole; only the viewer missed the end
                print(f"auvform: warning: {exc}", file=sys.stderr)
            return None
        return save_run(folder, self.scn, arrays, metrics)


# ---------------------------------------------------------------------- view
def resolve_recording(target: Path, rebuild: bool = False) -> Path:
    """The ``.rrd`` of ``target`` (a run folder or an ``.rrd`` file).

    In a run folder, ``run.rrd`` is (re)built from ``timeseries.npz`` when it
    is missing, older than ``timeseries.npz`` (a later run without
    ``--rerun save`` overwrote the arrays) or ``rebuild`` is set.

    Raises:
        FileNotFoundError: nothing to open or build.
        ValueError: the run folder's files cannot be read together.
    """
    target = Path(target)
    if target.is_dir():
        rrd, npz = target / RRD, target / runfolder.TIMESERIES
        if not npz.is_file():
            if rrd.is_file() and not rebuild:
                return rrd
            raise FileNotFoundError(f"{target}: no {runfolder.TIMESERIES} to build {RRD} from")
        if rebuild or not rrd.is_file() or rrd.stat().st_mtime < npz.stat().st_mtime:
            return build_recording(target)
        return rrd
    if target.is_file() and target.suffix == ".rrd":
        return target
    raise FileNotFoundError(f"{target}: not a run folder or an .rrd file")


def open_viewer(rrd: Path) -> subprocess.Popen:
    """Start the Rerun viewer on ``rrd``, detached, with this interpreter's ``rerun``.

    Raises:
        ViewerError: no display to show it on.
    """
    _check_display("auvform view", "open the .rrd where there is a display, or use --no-spawn or --screenshot PNG")
    return subprocess.Popen([sys.executable, "-m", "rerun", str(rrd)], start_new_session=True,
                            stdin=subprocess.DEVNULL)


def screenshot(rrd: Path, png: Path, max_size: int = 1600, settle_s: float = 5.0) -> Path:
    """Render the layout of ``rrd`` in a headless viewer (1920 x 1080) and save a PNG.

    Args:
        rrd: the recording, shown in its default layout.
        png: output file; the image is scaled so its longer side is ``max_size`` px.
        settle_s: time given to the viewer to load and paint, s.

    Raises:
        RuntimeError: no graphics adapter (a GPU, or Mesa's lavapipe), or the viewer failed.
    """
    from rerun.experimental import ViewerClient

    _ensure_viewer_on_path()
    png = Path(png)
    try:
        viewer = ViewerClient.spawn(headless=True, hide_welcome_screen=True)
    except Exception as exc:
        raise RuntimeError(f"headless viewer did not start: {exc}") from exc
    try:
        viewer.open(str(Path(rrd).resolve()))
        time.sleep(settle_s)  # let the viewer load the chunks and paint
        data = viewer.take_screenshot(max_size=max_size)
    except Exception as exc:
        raise RuntimeError(f"headless screenshot failed (no graphics adapter?): {exc}") from exc
    finally:
        viewer.quit()
    png.parent.mkdir(parents=True, exist_ok=True)
    runfolder.atomic_write(png, lambda f: f.write(data), binary=True)
    return png
