"""What a frame adds to the model's own geoms: ghosts, trails, edges, floor grid, beacon, arrows.

Everything here is an extra geom appended to the ``mjvScene`` after
``mjv_updateScene``; the model's physics is untouched. Lines are pixel-wide
``mjGEOM_LINE`` connectors rather than capsules: under software GL a capsule
costs about 100 times a line.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from auvform_mj.outputs import style

_f32 = np.float32
LEADER_BEACON = np.array(style.LEADER_BEACON, dtype=_f32)
PLUMB = np.array(style.PLUMB, dtype=_f32)
SHADOW = np.array(style.SHADOW, dtype=_f32)
FOLLOWER_EDGE = np.array(style.FOLLOWER_EDGE, dtype=_f32)
WATER = np.array(style.WATER)
_EYE = np.eye(3).ravel()
_ZERO = np.zeros(3)


def shape_errors(
    eta: np.ndarray, eta_d: np.ndarray, leader: int, followers: Sequence[int], r_eq: float | None
) -> np.ndarray:
    """Formation-shape error of each follower, m, ``(len(followers),)``.

    The planar distance of the follower from the place the formation's shape
    gives it around the leader's *actual* position: ``p_l + r_eq d / |d|``, with
    ``d = p_d,i - p_d,l`` the APF offset its reference carries (docs/model.md
    §5; the offset's direction, at the equilibrium radius, where the APF
    converges). Without an equilibrium (``r_eq`` ``None``) the shape is the
    offset itself, ``p_l + d``. Unlike the tracking error ``x1`` (against the
    moving reference), it is large while the APF is still drawing a follower in.

    Args:
        eta, eta_d: poses and desired poses ``(N, 3)``, earth frame, m m rad.
        leader: the leader's row; followers: the followers' rows.
        r_eq: the APF equilibrium radius, m, or ``None``.
    """
    f = list(followers)
    d = eta_d[f, :2] - eta_d[[leader], :2]
    if r_eq is not None:
        n = np.linalg.norm(d, axis=1, keepdims=True)
        d = np.where(n > 0, d * (r_eq / np.where(n > 0, n, 1.0)), d)
    return np.linalg.norm(eta[f, :2] - eta[[leader], :2] - d, axis=1)


#: A leader-follower edge is fully red at this shape error, as a share of the APF radius.
EDGE_RED_SHARE = 0.25


def edge_rgba(shape_error: float, r_eq: float | None) -> np.ndarray:
    """Colour of a leader-follower edge whose follower has the formation-shape error
    ``shape_error``, m (:func:`shape_errors`): green on its place, red from
    :data:`EDGE_RED_SHARE` of the APF radius ``r_eq`` off it (light grey without an equilibrium)."""
    if r_eq is None:
        return np.array([0.9, 0.9, 0.9, 1.0], dtype=_f32)
    x = min(shape_error / (EDGE_RED_SHARE * r_eq), 1.0)
    return np.array([0.2 + 0.8 * x, 0.95 - 0.6 * x, 0.3, 1.0], dtype=_f32)


def trail_index(t: np.ndarray, eta: np.ndarray) -> list[np.ndarray]:
    """Per vehicle, the recorded samples kept as trail vertices.

    A vertex is kept once the path has turned by 4 degrees, or run 0.5 m, or
    1 s has passed since the last one: a smooth path needs few segments, and
    each line costs the software renderer more than its Python call.

    Args:
        t: sample times ``(T,)``, s; eta: poses ``(T, N, 3)``.
    """
    out = []
    tl = t.tolist()
    turn = math.radians(4.0)
    for i in range(eta.shape[1]):
        p = eta[:, i, :2]
        d = np.diff(p, axis=0)
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(d, axis=1))]).tolist()  # path length, m
        course = np.unwrap(np.arctan2(d[:, 1], d[:, 0])).tolist()  # direction of each step, rad
        keep, last = [0], 0
        for k in range(1, len(p)):
            moved = arc[k] - arc[last]
            turned = abs(course[k - 1] - course[last]) if moved > 1e-6 else 0.0
            if turned >= turn or moved >= 0.5 or tl[k] - tl[last] >= 1.0:
                keep.append(k)
                last = k
        out.append(np.array(keep, dtype=np.intp))
    return out


class SceneHandles(NamedTuple):
    """The MuJoCo objects the decorations draw with.

    Attributes:
        mj: the ``mujoco`` module; model: the compiled model; ghost: an
            ``MjData`` of it used for the desired poses' kinematics.
        qadr: ``qpos`` addresses of each vehicle's ``(x, y, yaw)`` joints, ``(N, 3)``.
        ghost_geoms: per vehicle, the geom ids drawn as its ghost.
    """

    mj: Any
    model: Any
    ghost: Any
    qadr: np.ndarray
    ghost_geoms: Sequence[np.ndarray]


class Fleet(NamedTuple):
    """The vehicles as drawn.

    Attributes:
        colours: per vehicle RGB in ``[0, 1]``.
        roles: per vehicle; leader: its index.
        radius: hull reach from the body origin, m; nose: each hull's forward reach along body x ``(N,)``, m.
        r_eq: APF equilibrium distance, m, or ``None``.
    """

    colours: Sequence[tuple[float, float, float]]
    roles: Sequence[str]
    leader: int
    radius: float
    nose: np.ndarray
    r_eq: float | None


class View(NamedTuple):
    """What the camera shows around the vehicles.

    Attributes:
        floor_z: sea-floor height, m; grid_rgba: the floor grid colour.
        top: the camera looks straight down.
        fovy: vertical field of view, rad; aspect: width / height; trail_s: trail length, s.
    """

    floor_z: float
    grid_rgba: np.ndarray
    top: bool
    fovy: float
    aspect: float
    trail_s: float


class Decorations:
    """Appends one frame's decorative geoms to a scene.

    Args:
        handles: the model and its kinematics; fleet: the vehicles' colours, roles and sizes.
        t, eta: the recording ``(T,)`` s and ``(T, N, 3)`` (trails).
        view: floor, grid, camera and trail settings.
    """

    def __init__(self, handles: SceneHandles, fleet: Fleet, t: np.ndarray, eta: np.ndarray, view: View):
        self.handles, self.fleet, self.view = handles, fleet, view
        self.mj = handles.mj
        self.t, self.eta = t, eta
        self.trail = trail_index(t, eta)
        n = len(fleet.colours)
        self.followers = [i for i in range(n) if i != fleet.leader and fleet.roles[i] == "follower"]
        self.scene: Any = None  # the mjvScene being decorated (set per frame)

    # ------------------------------------------------------------ primitives
    def geom(self, gtype, size, pos, mat, rgba, emission: float = 0.0, specular: float = 0.3):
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
        scn.ngeom += 1
        return g

    def line(self, a, b, rgba, width: float) -> None:
        g = self.geom(self.mj.mjtGeom.mjGEOM_LINE, _ZERO, _ZERO, _EYE, rgba)
        if g is not None:
            self.mj.mjv_connector(g, self.mj.mjtGeom.mjGEOM_LINE, width, a, b)

    # ------------------------------------------------------------ one frame
    def decorate(self, scene, cam, t: float, eta: np.ndarray, eta_d: np.ndarray) -> None:
        """Ghosts, trails, edges, floor grid, beacon, depth cues and heading arrows at ``t``, s.

        Args:
            scene: the ``mjvScene`` just updated; cam: the frame's :class:`~.camera.CameraPose`.
            eta, eta_d: pose and desired pose ``(N, 3)`` at ``t``.
        """
        self.scene = scene
        self.floor_grid(cam)
        self.ghosts(eta, eta_d)
        self.trails(t, eta)
        self.edges(eta, eta_d)
        if self.view.top:
            self.heading_arrows(eta)
        else:
            self.depth_cues(eta)
        self.beacon(eta)

    def ghosts(self, eta: np.ndarray, eta_d: np.ndarray) -> None:
        """Ghost hulls at the desired poses: the model's own geoms placed by forward
        kinematics, 6 % larger so that they never z-fight with the hull. A ghost
        fades out as its vehicle reaches it (fully gone within 2 cm): a shell over
        a settled hull would only wash out its colour."""
        mj, m, ghost = self.mj, self.handles.model, self.handles.ghost
        ghost.qpos[self.handles.qadr] = eta_d
        mj.mj_kinematics(m, ghost)
        off = np.hypot(eta[:, 0] - eta_d[:, 0], eta[:, 1] - eta_d[:, 1]) + self.fleet.radius * np.abs(
            np.angle(np.exp(1j * (eta[:, 2] - eta_d[:, 2])))
        )
        for i in range(len(self.fleet.colours)):
            alpha = 0.32 * min(max((off[i] - 0.02) / 0.3, 0.0), 1.0)
            if alpha <= 0.0:
                continue
            r, g_, b = self.fleet.colours[i]
            rgba = np.array([0.5 + 0.5 * r, 0.5 + 0.5 * g_, 0.5 + 0.5 * b, alpha], dtype=_f32)
            for gid in self.handles.ghost_geoms[i]:
                self.geom(
                    m.geom_type[gid],
                    m.geom_size[gid] * 1.06,
                    ghost.geom_xpos[gid],
                    ghost.geom_xmat[gid],
                    rgba,
                    0.4,
                )

    def trails(self, t: float, eta: np.ndarray) -> None:
        """The last ``trail_s`` seconds of recorded path, fading with age."""
        for i in range(len(self.fleet.colours)):
            idx = self.trail[i]
            sel = idx[(self.t[idx] >= t - self.view.trail_s) & (self.t[idx] <= t)]
            pts = np.column_stack([self.eta[sel, i, :2], np.zeros(len(sel))])
            pts = np.vstack([pts, [eta[i, 0], eta[i, 1], 0.0]])
            # Fade by mixing toward the water colour, not by alpha: MuJoCo draws
            # every transparent geom twice (front-to-back and back-to-front).
            age = np.clip((t - self.t[sel]) / self.view.trail_s, 0.0, 1.0)[:, None]
            rgba = np.ones((len(sel), 4), dtype=_f32)
            rgba[:, :3] = (1.0 - 0.75 * age) * np.array(self.fleet.colours[i]) + 0.75 * age * WATER
            for k in range(len(pts) - 1):
                self.line(pts[k], pts[k + 1], rgba[k], 2.0)

    def edges(self, eta: np.ndarray, eta_d: np.ndarray) -> None:
        """Formation edges at hull height (hidden inside the hulls near their ends): leader-follower
        by :func:`edge_rgba` of the follower's :func:`shape_errors` (the number the overlay shows),
        follower-follower in :data:`FOLLOWER_EDGE`."""
        n, L = len(eta), self.fleet.leader
        p3 = np.column_stack([eta[:, :2], np.zeros(n)])
        errs = shape_errors(eta, eta_d, L, self.followers, self.fleet.r_eq)
        for f, e in zip(self.followers, errs):
            self.line(p3[L], p3[f], edge_rgba(float(e), self.fleet.r_eq), 3.0)
        for a, b in zip(self.followers[:-1], self.followers[1:]):
            self.line(p3[a], p3[b], FOLLOWER_EDGE, 2.0)

    def depth_cues(self, eta: np.ndarray) -> None:
        """Oblique views: a shadow on the floor under each hull and a faint plumb line
        (the top view looks along them; there the fog on the floor is the cue). The
        shadow is opaque, a darker sand, for the same reason as the trails."""
        G = self.mj.mjtGeom
        zf = self.view.floor_z + 0.01
        for i in range(len(eta)):
            c, s = math.cos(eta[i, 2]), math.sin(eta[i, 2])
            mat = np.array([c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0])
            size = np.array([self.fleet.radius * 0.65, self.fleet.radius * 0.18, 0.005])
            # specular 0: a highlight from the headlight would make it paler than the floor
            self.geom(G.mjGEOM_ELLIPSOID, size, np.array([eta[i, 0], eta[i, 1], zf]), mat, SHADOW, specular=0.0)
            self.line(np.array([eta[i, 0], eta[i, 1], -0.2]), np.array([eta[i, 0], eta[i, 1], zf]), PLUMB, 1.0)

    def heading_arrows(self, eta: np.ndarray) -> None:
        """Top views: an arrow ahead of each nose along the heading, in a light tint of the
        vehicle's colour, so the headings read where the hulls are small."""
        length, z = 0.6 * self.fleet.radius, 0.3
        for i in range(len(eta)):
            c, s = math.cos(eta[i, 2]), math.sin(eta[i, 2])
            fwd = np.array([c, s, 0.0])
            base = np.array([eta[i, 0], eta[i, 1], z]) + (float(self.fleet.nose[i]) + 0.1) * fwd
            tip = base + length * fwd
            rgba = np.ones(4, dtype=_f32)
            rgba[:3] = 0.5 + 0.5 * np.array(self.fleet.colours[i])
            self.line(base, tip, rgba, 3.0)
            for side in (1.0, -1.0):  # the head: two strokes 25 deg off the shaft
                a = eta[i, 2] + math.pi - side * math.radians(25.0)
                self.line(tip, tip + 0.4 * length * np.array([math.cos(a), math.sin(a), 0.0]), rgba, 3.0)

    def beacon(self, eta: np.ndarray) -> None:
        """The leader's gold beacon: a mast and a glowing ball."""
        x, y = eta[self.fleet.leader, 0], eta[self.fleet.leader, 1]
        mast = 1.0 + 0.3 * self.fleet.radius
        self.line(np.array([x, y, 0.2]), np.array([x, y, mast]), LEADER_BEACON, 3.0)
        self.geom(
            self.mj.mjtGeom.mjGEOM_SPHERE,
            np.array([0.16, 0.16, 0.16]),
            np.array([x, y, mast]),
            np.eye(3).ravel(),
            LEADER_BEACON,
            0.8,
        )

    def floor_grid(self, cam, spacing: float = 1.0) -> None:
        """Grid lines on the floor around the camera's lookat, ``spacing`` m apart.

        The square covered reaches the frame's corners for the top views and the
        fog's end for the others (beyond it everything is fog colour).
        """
        z = self.view.floor_z + 0.005
        if self.view.top:
            hy = (cam.distance - self.view.floor_z) * math.tan(self.view.fovy / 2) + spacing
            hx = hy * self.view.aspect + spacing
        else:
            hx = hy = 25.0  # the fog has all but swallowed the floor there
            spacing *= 2.0
        cx, cy = cam.lookat[0], cam.lookat[1]
        for x in np.arange(math.ceil((cx - hx) / spacing), math.floor((cx + hx) / spacing) + 1) * spacing:
            self.line(np.array([x, cy - hy, z]), np.array([x, cy + hy, z]), self.view.grid_rgba, 1.0)
        for y in np.arange(math.ceil((cy - hy) / spacing), math.floor((cy + hy) / spacing) + 1) * spacing:
            self.line(np.array([cx - hx, y, z]), np.array([cx + hx, y, z]), self.view.grid_rgba, 1.0)
