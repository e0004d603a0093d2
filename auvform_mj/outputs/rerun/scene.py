"""What a recording shows besides the recorded arrays, read from the compiled MuJoCo model.

The hulls are the vehicles' geoms as MuJoCo compiled them (``geom_type``,
``geom_size``, ``geom_pos``/``geom_quat`` composed down the body tree, the
colour of the geom or its material), so every way MJCF has of placing or
orienting a geom (``fromto``, ``euler``, ``axisangle``, ``xyaxes``, ``zaxis``,
nested bodies, defaults) comes out as MuJoCo itself sees it. The model comes
from the plant's own builder (:func:`auvform_mj.sim.plant.build_spec`), the one
MuJoCo door: nothing here imports ``mujoco`` and only the model's arrays are read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from auvform_mj.config import scenario as scenario_mod
from auvform_mj.config.resources import ModelError, load_vehicle_model, resolve_model_path
from auvform_mj.core.faults import fault_events
from auvform_mj.core.reference import ApfParams, HarmonicSeries
from auvform_mj.outputs import style

#: Spacing of the drawn leader reference path, s.
PATH_DT = 0.1

#: ``mjtGeom`` codes of the shapes drawn (MuJoCo's ABI; ``tests/test_rerun.py`` checks them).
GEOM_SPHERE, GEOM_CAPSULE, GEOM_ELLIPSOID, GEOM_CYLINDER, GEOM_BOX = 2, 3, 4, 5, 6
_GEOM_NAMES = {0: "plane", 1: "hfield", 7: "mesh", 8: "sdf"}


@dataclass(frozen=True)
class Hull:
    """One vehicle's geoms in its body frame, grouped by Rerun shape.

    Attributes:
        shapes: shape (``ellipsoids``, ``boxes``, ``cylinders``, ``capsules``) ->
            archetype keyword arrays: ``centers`` ``(G, 3)`` m, ``quaternions``
            ``(G, 4)`` xyzw, sizes (``half_sizes`` ``(G, 3)``, or ``lengths`` and
            ``radii`` ``(G,)``) m, ``colors`` ``(G, 4)`` uint8.
        lo, hi: body-frame bounding box, ``(3,)`` m.
        skipped: geom types left out (meshes, height fields), one entry per geom.
    """

    shapes: dict
    lo: np.ndarray
    hi: np.ndarray
    skipped: tuple = ()


# ------------------------------------------------------------------ quaternions (wxyz, MuJoCo's order)
def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` of the unit wxyz quaternion ``q``."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def body_poses(model: Any) -> tuple[np.ndarray, np.ndarray]:
    """Every body's world pose at the reference configuration ``qpos = 0``.

    Composes ``body_pos``/``body_quat`` from the world body down the tree
    (MuJoCo numbers a parent before its children). With the planar root
    (slides and a hinge, all at zero) this is MuJoCo's ``xpos``/``xquat`` after
    ``mj_kinematics`` at ``qpos0``.

    Returns:
        ``(pos (nbody, 3) m, quat (nbody, 4) wxyz)``.
    """
    n = int(model.nbody)
    pos, quat = np.zeros((n, 3)), np.zeros((n, 4))
    quat[0] = (1.0, 0.0, 0.0, 0.0)
    for b in range(1, n):
        p = int(model.body_parentid[b])
        pos[b] = pos[p] + quat_matrix(quat[p]) @ model.body_pos[b]
        q = qmul(quat[p], model.body_quat[b])
        quat[b] = q / np.linalg.norm(q)
    return pos, quat


def vehicle_geoms(model: Any, name: str) -> np.ndarray:
    """Ids of the geoms of vehicle ``name``: every geom in the subtree of the body its ``x`` slide moves."""
    root = int(model.jnt_bodyid[model.joint(f"{name}/x").id])
    parent = np.asarray(model.body_parentid)
    inside = np.zeros(int(model.nbody), dtype=bool)
    inside[root] = True
    for b in range(root + 1, int(model.nbody)):
        inside[b] = inside[parent[b]]
    return np.nonzero(inside[np.asarray(model.geom_bodyid)])[0]


def geom_poses(model: Any, geoms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World poses ``(pos (G, 3), quat (G, 4) wxyz)`` of ``geoms`` at ``qpos = 0`` (see :func:`body_poses`)."""
    bpos, bquat = body_poses(model)
    pos, quat = np.zeros((len(geoms), 3)), np.zeros((len(geoms), 4))
    for k, g in enumerate(geoms):
        b = int(model.geom_bodyid[g])
        pos[k] = bpos[b] + quat_matrix(bquat[b]) @ model.geom_pos[g]
        q = qmul(bquat[b], model.geom_quat[g])
        quat[k] = q / np.linalg.norm(q)
    return pos, quat


def geom_rgba(model: Any, g: int) -> np.ndarray:
    """The colour MuJoCo draws geom ``g`` in: its material's, else its own, ``(4,)`` in [0, 1]."""
    mat = int(model.geom_matid[g])
    return np.array(model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g], dtype=float)


def hull_from_model(model: Any, name: str) -> Hull:
    """The geoms of vehicle ``name`` in a compiled model as Rerun shapes, in the vehicle's frame.

    The vehicle frame is the world frame at ``qpos = 0`` (the vehicle at the
    origin, heading 0), which the recorded pose ``(x, y, psi)`` then moves.
    Spheres, ellipsoids, boxes, cylinders and capsules are drawn; meshes and
    height fields are left out (listed in :attr:`Hull.skipped`).

    Raises:
        ModelError: the vehicle has no drawable geom.
    """
    geoms = vehicle_geoms(model, name)
    pos, quat = geom_poses(model, geoms)
    shapes: dict[str, dict[str, list]] = {}
    corners, skipped = [], []
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)

    def add(shape: str, center, q, colour, **sizes):
        d = shapes.setdefault(shape, {"centers": [], "quaternions": [], "colors": [], **{k: [] for k in sizes}})
        d["centers"].append(center)
        d["quaternions"].append(np.r_[q[1:], q[0]])  # Rerun stores xyzw
        d["colors"].append(style.rgb8(colour))
        for k, v in sizes.items():
            d[k].append(v)

    for k, g in enumerate(geoms):
        kind, size, q, c = int(model.geom_type[g]), np.array(model.geom_size[g], dtype=float), quat[k], pos[k]
        colour = geom_rgba(model, g)
        if kind == GEOM_SPHERE:
            add("ellipsoids", c, q, colour, half_sizes=np.full(3, size[0]))
        elif kind == GEOM_ELLIPSOID:
            add("ellipsoids", c, q, colour, half_sizes=size.copy())
        elif kind == GEOM_BOX:
            add("boxes", c, q, colour, half_sizes=size.copy())
        elif kind == GEOM_CYLINDER:
            add("cylinders", c, q, colour, lengths=2.0 * size[1], radii=size[0])
        elif kind == GEOM_CAPSULE:
            # Rerun's capsule starts at its translation and runs along its +z.
            add(
                "capsules",
                c - quat_matrix(q) @ np.array([0.0, 0.0, size[1]]),
                q,
                colour,
                lengths=2.0 * size[1],
                radii=size[0],
            )
        else:
            skipped.append(_GEOM_NAMES.get(kind, f"type {kind}"))
            continue
        # The geom's own bounding box (geom frame: centre, half sizes), placed.
        aabb = np.asarray(model.geom_aabb[g], dtype=float)
        corners.append(c + (aabb[:3] + signs * aabb[3:]) @ quat_matrix(q).T)
    if not corners:
        raise ModelError(f"vehicle {name!r}: no drawable geoms")
    pts = np.concatenate(corners)
    arrays = {s: {k: np.asarray(v) for k, v in d.items()} for s, d in shapes.items()}
    return Hull(arrays, pts.min(axis=0), pts.max(axis=0), tuple(skipped))


def _generic_hull() -> Hull:
    """A 2 m x 0.4 m grey ellipsoid for a vehicle whose model cannot be built."""
    hs = np.array([1.0, 0.2, 0.2])
    shapes = {
        "ellipsoids": {
            "centers": np.zeros((1, 3)),
            "quaternions": np.array([[0.0, 0.0, 0.0, 1.0]]),
            "colors": np.array([[160, 160, 160, 255]], dtype=np.uint8),
            "half_sizes": hs[None],
        }
    }
    return Hull(shapes, -hs, hs)


def compiled_model(scn):
    """The run's MuJoCo model, built by the plant (the one MuJoCo door) from a scenario.

    Raises:
        ModelError: a vehicle model cannot be found; ValueError: MuJoCo cannot compile it.
    """
    from auvform_mj.sim import plant

    scn = scenario_mod.as_scenario(scn)
    specs = [plant.VehicleSpec(v.name, load_vehicle_model(resolve_model_path(v.model))) for v in scn.vehicles]
    return plant.build_spec(specs, float(scn.scenario.timestep)).compile()


@dataclass(frozen=True)
class Thrusters:
    """A vehicle's thrust arrows (docs/actuation.md): per actuator its site in the body frame
    and the body-frame direction of its force, read from the compiled model.

    Attributes:
        names: actuator names, ``K``.
        origins: arrow bases ``(K, 3)``, m (above the hull, so that the arrows show).
        directions: unit force directions ``(K, 3)``.
        metres_per_newton: arrow length per newton along the axis.
    """

    names: list
    origins: np.ndarray
    directions: np.ndarray
    metres_per_newton: float


def thrusters_from_model(model: Any, scn: Any, hulls: list) -> list:
    """Each vehicle's :class:`Thrusters`, or ``None`` where it has ideal actuation.

    The arrows' scale puts a thruster at its largest limit at 0.8 of the hull's
    reach (a fin at the lift it gives at 2 m/s and full deflection).
    """
    from auvform_mj.sim import plant

    specs = [plant.VehicleSpec(v.name, load_vehicle_model(resolve_model_path(v.model))) for v in scn.vehicles]
    if all(sp.model.actuation is None for sp in specs):
        return [None] * len(specs)
    bank = plant.actuator_bank(model, specs)
    out: list = []
    for i, sp in enumerate(specs):
        act = sp.model.actuation
        if act is None:
            out.append(None)
            continue
        K = len(act.actuators)
        ref = max(max(-a.lo, a.hi) * (a.lift * 4.0 if a.kind == "fin" else 1.0) for a in act.actuators)
        reach = float(np.max(np.abs(np.r_[hulls[i].lo, hulls[i].hi])))
        origins = np.c_[bank.position[i, :K], np.full(K, hulls[i].hi[2] + 0.05)]
        dirs = np.c_[bank.geometry[i, :2, :K].T, np.zeros(K)]
        out.append(Thrusters(list(act.names), origins, dirs, 0.8 * reach / ref))
    return out


@dataclass(frozen=True)
class Scene:
    """What a recording needs besides the recorded arrays, from a resolved scenario.

    Attributes:
        scenario: the run's :class:`~auvform_mj.config.scenario.Scenario` and ``text`` its TOML.
        names, roles: per vehicle, ``N`` each; ``leader`` its index,
            ``followers`` theirs.
        colors: per-vehicle RGB, ``(N, 3)`` uint8 (:func:`auvform_mj.outputs.style.vehicle_rgb8`).
        hulls: per-vehicle :class:`Hull`.
        path: leader reference positions, ``(P, 3)`` m (z = 0).
        floor_center, floor_half: sea-floor box, ``(3,)`` m each; its top at ``floor_z``.
        floor_z: height of the floor's surface, m: the compiled scene's
            (:func:`auvform_mj.outputs.style.seafloor_z`), as in the video.
        sample_dt: time between recorded samples, s.
        spacing: APF equilibrium leader-follower distance, m (``None`` if none).
        notes: warnings for the event log (a hull that could not be drawn).
        thrusters: per vehicle its :class:`Thrusters`, or ``None`` (ideal actuation).
    """

    scenario: scenario_mod.Scenario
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
    floor_z: float
    sample_dt: float
    spacing: float | None
    notes: list = field(default_factory=list)
    thrusters: list = field(default_factory=list)

    @classmethod
    def from_scenario(cls, scn, text: str) -> Scene:
        """Build from a scenario (a :class:`~auvform_mj.config.scenario.Scenario`, or its resolved
        dict as in a run folder's ``scenario.toml``)."""
        scn = scenario_mod.as_scenario(scn)
        sc = scn.scenario
        vehicles = scn.vehicles
        names = [v.name for v in vehicles]
        roles = [v.role for v in vehicles]
        leader = roles.index("leader")
        followers = [i for i, r in enumerate(roles) if r == "follower"]
        colors = np.array([style.vehicle_rgb8(i) for i in range(len(names))], dtype=np.uint8).reshape(-1, 3)
        hulls, notes = [], []
        try:
            model = compiled_model(scn)
        except (ModelError, ValueError) as exc:  # a moved or broken model file: draw the run anyway
            model = None
            hulls = [_generic_hull() for _ in vehicles]
            notes.append(f"hulls drawn as generic ellipsoids: the model could not be built ({exc})")
        floor_z = -style.SEAFLOOR_DEPTH
        if model is not None:
            floor_z = style.seafloor_z(model)
            for name in names:
                try:
                    hull = hull_from_model(model, name)
                except ModelError as exc:
                    hull = _generic_hull()
                    notes.append(f"{name}: hull drawn as a generic ellipsoid ({exc})")
                if hull.skipped:
                    kinds = ", ".join(sorted(set(hull.skipped)))
                    notes.append(f"{name}: {len(hull.skipped)} geoms not drawn ({kinds})")
                hulls.append(hull)
        thrusters = thrusters_from_model(model, scn, hulls) if model is not None else [None] * len(names)
        duration = float(sc.duration)
        lead = HarmonicSeries.from_terms(scn.leader_path.axes())
        tp = np.linspace(0.0, duration, max(2, int(round(duration / PATH_DT)) + 1))
        path = np.zeros((len(tp), 3))
        path[:, :2] = [lead.evaluate(float(t), 0)[0, :2] for t in tp]
        # Floor under the path, the followers' nominal slots along it and the start poses.
        offs = [np.array(vehicles[i].offset, dtype=float) for i in followers]
        starts = np.array([v.eta0[:2] for v in vehicles])
        pts = np.concatenate([path[:, :2]] + [path[:, :2] + o for o in offs] + [starts])
        margin = 3.0 + max(float(np.max(np.abs(np.r_[h.lo, h.hi]))) for h in hulls)
        lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
        fr = scn.formation
        try:
            spacing = ApfParams(fr.a, fr.b, fr.c).equilibrium_distance() if followers else None
        except ValueError:
            spacing = None
        half_z = 0.02
        return cls(
            scenario=scn,
            text=text,
            names=names,
            roles=roles,
            leader=leader,
            followers=followers,
            colors=colors,
            hulls=hulls,
            path=path,
            floor_center=np.r_[0.5 * (lo + hi), floor_z - half_z],
            floor_half=np.r_[0.5 * (hi - lo), half_z],
            floor_z=floor_z,
            sample_dt=float(sc.timestep) * int(scn.output.log_every),
            spacing=spacing,
            notes=notes,
            thrusters=thrusters,
        )

    @property
    def link(self) -> bool:
        """The run has a ``[communication]`` link (and its ``(T, N)`` series)."""
        return self.scenario.communication is not None

    def fault_events(self) -> list[tuple[float, str]]:
        """Fault onsets within the run: ``(t, message)`` at the step time ``k h`` the loop
        applies them (:func:`auvform_mj.core.faults.fault_events`), identical events merged
        across vehicles."""
        h = float(self.scenario.scenario.timestep)
        n_steps = self.scenario.n_steps
        merged: dict[tuple, list[str]] = {}
        for e in fault_events(self.scenario.vehicles, h):
            if e.step >= n_steps:  # takes effect after the last step: never in this run
                continue
            what = tuple((k, v) for k, v in (("effectiveness", e.effectiveness), ("bias", e.bias)) if v is not None)
            merged.setdefault((e.step, e.channel, what), []).append(e.name)
        out = []
        for (step, channel, what), who in sorted(merged.items()):
            change = ", ".join(f"{k} -> {val:g}" for k, val in what)
            out.append(
                (
                    step * h,
                    f"fault onset (eq. 12): {channel} {change} on {', '.join(who)}, "
                    f"from step {step} (t = {step * h:g} s)",
                )
            )
        return out
