"""Hull contacts and clearance (sim/hulls.py, plant.HullGeometry): MuJoCo collides the hulls of a formation,
every contact is an event with its impulse, and clearance is the surface-to-surface distance."""

import itertools

import mujoco
import numpy as np
import pytest

from auvform_mj.config.resources import load_vehicle_model, resolve_model_path
from auvform_mj.config.scenario import load
from auvform_mj.sim import plant as plant_mod
from auvform_mj.sim.hulls import HullMonitor
from auvform_mj.sim.plant import FormationPlant, PlantGroup, VehicleSpec
from auvform_mj.sim.recording import SERIES
from auvform_mj.sim.simulate import simulate

HALF, RADIUS, MASS = 0.8, 0.2, 100.0

CAPSULE_XML = f"""<mujoco model="capsule_auv">
  <worldbody>
    <body name="hull">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="{MASS}" diaginertia="1 20 20"/>
      <geom name="hull" type="capsule" fromto="-{HALF} 0 0 {HALF} 0 0" size="{RADIUS}"
            contype="0" conaffinity="0" mass="0"/>
      <site name="thrust" pos="0 0 0"/>
    </body>
  </worldbody>
  <actuator>
    <general name="surge" site="thrust" gear="1 0 0 0 0 0"/>
    <general name="sway" site="thrust" gear="0 1 0 0 0 0"/>
    <general name="yaw" site="thrust" gear="0 0 0 0 0 1"/>
  </actuator>
</mujoco>
"""
# No added mass and no damping: the hydrodynamic force is zero, so only contacts exchange momentum.
CAPSULE_TOML = """name = "capsule_auv"
mjcf = "capsule_auv.xml"
[added_mass]
X_udot = 0.0
Y_vdot = 0.0
N_rdot = 0.0
[damping]
X_u = 0.0
Y_v = 0.0
N_r = 0.0
X_uu = 0.0
Y_vv = 0.0
N_rr = 0.0
"""


@pytest.fixture(scope="module")
def capsule(tmp_path_factory):
    folder = tmp_path_factory.mktemp("capsule")
    (folder / "capsule_auv.xml").write_text(CAPSULE_XML)
    (folder / "capsule_auv.toml").write_text(CAPSULE_TOML)
    return folder / "capsule_auv.toml"


def _segment_distance_2d(p0, p1, q0, q1):
    """Distance between two planar segments: 0 if they cross, else the least endpoint-to-segment distance."""

    def point_seg(x, a, b):
        ab = b - a
        s = np.clip(np.dot(x - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        return np.linalg.norm(x - (a + s * ab))

    def cross(u, v):
        return u[0] * v[1] - u[1] * v[0]

    d1, d2 = cross(p1 - p0, q0 - p0), cross(p1 - p0, q1 - p0)
    d3, d4 = cross(q1 - q0, p0 - q0), cross(q1 - q0, p1 - q0)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return 0.0
    return min(point_seg(p0, q0, q1), point_seg(p1, q0, q1), point_seg(q0, p0, p1), point_seg(q1, p0, p1))


def _axis(pose):
    x, y, psi = pose
    u = HALF * np.array([np.cos(psi), np.sin(psi)])
    return np.array([x, y]) - u, np.array([x, y]) + u


@pytest.mark.parametrize(
    "pose_b",
    [
        (0.0, 1.0, 0.0),  # side by side, parallel: 1 - 2 r
        (2.5, 0.0, 0.0),  # nose to tail in line: 2.5 - 2 half - 2 r
        (1.5, 1.5, np.pi / 2),  # T-shape, B's end towards A's side
        (2.0, -0.9, 0.7),  # skewed
        (-1.3, 0.6, -2.4),
    ],
)
def test_clearance_is_the_analytic_capsule_distance(capsule, pose_b):
    model = load_vehicle_model(capsule)
    plant = FormationPlant([VehicleSpec("a", model), VehicleSpec("b", model)])
    pose_a = (0.1, -0.2, 0.3)
    plant.set_state(np.array([pose_a, pose_b]), np.zeros((2, 3)))
    expected = _segment_distance_2d(*_axis(pose_a), *_axis(pose_b)) - 2 * RADIUS
    assert expected > 0
    # MuJoCo's capsule-capsule distance is closed form: agreement to rounding (1e-9 m is 1e-6 mm).
    assert plant.hulls.clearance()[0] == pytest.approx(expected, abs=1e-9)


def test_pruned_clearance_equals_the_brute_force_minimum_over_every_geom_pair():
    """On the shipped default AUV (a cylinder, two ellipsoids, fins, shroud, mast: ten geoms), the bounded
    search of HullGeometry.clearance returns the minimum of mj_geomDistance over all 100 geom pairs."""
    model = load_vehicle_model(resolve_model_path("default_auv"))
    plant = FormationPlant([VehicleSpec("a", model), VehicleSpec("b", model), VehicleSpec("c", model)])
    m, d = plant.model, plant.data
    rows = plant.hulls.geom_row
    rng = np.random.default_rng(3)
    for _ in range(20):
        eta = np.column_stack([rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3), rng.uniform(-np.pi, np.pi, 3)])
        plant.set_state(eta, np.zeros((3, 3)))
        got = plant.hulls.clearance()
        for p, (i, j) in enumerate(plant.hulls.pairs):
            gi, gj = np.nonzero(rows == i)[0], np.nonzero(rows == j)[0]
            brute = min(mujoco.mj_geomDistance(m, d, int(a), int(b), 100.0, None) for a, b in itertools.product(gi, gj))
            assert got[p] == pytest.approx(brute, abs=1e-12)


def test_formations_of_a_batch_never_touch(capsule):
    model = load_vehicle_model(capsule)
    specs = [
        VehicleSpec("a", model, collision_group=0),
        VehicleSpec("b", model, collision_group=1),
        VehicleSpec("c", model, collision_group=1),
    ]
    plant = FormationPlant(specs)
    assert plant.hulls.pairs.tolist() == [[1, 2]]
    plant.set_state(np.array([[0.0, 0.0, 0.0], [0.0, 0.1, 0.0], [5.0, 0.0, 0.0]]), np.zeros((3, 3)))
    mujoco.mj_step(plant.model, plant.data)
    assert plant.data.ncon == 0  # a and b overlap, but belong to different formations


def _collide(capsule, v0=1.0, gap=0.2, seconds=1.0):
    model = load_vehicle_model(capsule)
    group = PlantGroup([FormationPlant([VehicleSpec("a", model), VehicleSpec("b", model)])])
    start = 2 * (HALF + RADIUS) + gap  # centre distance at which the capsule tips are `gap` apart
    group.set_state(np.array([[0.0, 0.0, 0.0], [start, 0.0, 0.0]]), np.array([[v0, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    h = group.plants[0].model.opt.timestep
    mon = HullMonitor(group, h, 1)
    zero = np.zeros((2, 3))
    for k in range(round(seconds / h)):
        group.advance(zero, zero)
        mon.after_step(k)
    return group, mon, h


def test_contacts_on_a_collision_course_are_one_event_with_the_momentum_exchanged(capsule):
    group, mon, h = _collide(capsule)
    arr = mon.arrays(np.arange(2), 0)
    assert arr["contacts"].shape == (1, 7)
    t0, t1, i, j, impulse, peak, depth = arr["contacts"][0]
    assert (i, j) == (0, 1)
    assert t0 == pytest.approx(0.2, abs=2 * h)  # 0.2 m gap closed at 1 m/s
    assert t1 > t0 and peak > 0 and depth > 0
    _, eta_dot = group.state()
    # Head-on and frictionless, the normal is the x axis; with Euler, v_{k+1} = v_k + h f_k / m exactly,
    # so the integrated normal force is the momentum each capsule lost or gained (to rounding).
    assert impulse == pytest.approx(MASS * (1.0 - eta_dot[0, 0]), rel=1e-9)
    assert impulse == pytest.approx(MASS * eta_dot[1, 0], rel=1e-9)
    assert eta_dot[1, 0] > 0.4  # the collision happened: b moves off


@pytest.fixture(scope="module")
def crash():
    """The follower's place is 4 m behind the leader (x = -4) but it starts 3 m ahead: it runs through the leader."""
    doc = {
        "scenario": {"name": "crash", "duration": 3.0},
        "vehicles": [
            {"name": "lead", "role": "leader"},
            {"name": "f", "role": "follower", "offset": [-4.0, 0.0], "eta0": [3.0, 0.0, 2.5]},
        ],
    }
    return simulate(load(doc))


def test_a_closed_loop_collision_is_in_metrics_and_raises_contact_warnings(crash):
    met = crash.metrics
    assert met["contacts"] and met["contacts"][0]["pair"] == ["lead", "f"]
    assert met["contacts"][0]["impulse_Ns"] > 0
    assert met["min_hull_clearance_m"] < 0  # recorded overlap during the contact
    codes = {w["code"] for w in met["warnings"]}
    assert {"hull_contact", "hull_clearance"} <= codes


def _legacy_build_spec(original):
    """The plant as it was before hull contacts: contacts disabled, no geom collides."""

    def build(*args, **kwargs):
        spec = original(*args, **kwargs)
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        for g in spec.geoms:
            g.contype = g.conaffinity = 0
        return spec

    return build


@pytest.mark.parametrize("name", ["paper_case1", "paper_case2", "paper_case3"])
def test_hull_contacts_leave_the_paper_runs_bit_identical(name, monkeypatch):
    scn = load(name, {"scenario.duration": 1.0})
    with_contacts = simulate(scn)
    monkeypatch.setattr(plant_mod, "build_spec", _legacy_build_spec(plant_mod.build_spec))
    without = simulate(scn)
    assert len(without.t) == 101
    for key in [*SERIES, "peak_acceleration"]:
        assert without.series[key].tobytes() == with_contacts.series[key].tobytes(), key


def test_the_video_overlay_says_contact_while_hulls_touch(crash):
    from auvform_mj.outputs.render.overlay import HullText

    text = HullText(crash.arrays(), crash.names)
    first = crash.metrics["contacts"][0]
    assert text.at(first["t"]) == "CONTACT lead-f"
    assert text.at(0.5 * (first["t"] + first["t_end"])) == "CONTACT lead-f"
    late = crash.metrics["contacts"][-1]
    after = max(late["t_end"], late["t"] + HullText.HOLD) + 0.05
    least = np.nanmin(crash.series["hull_clearance"], axis=1)
    k = int(np.searchsorted(crash.t, after))
    assert text.at(float(crash.t[k])) == f"{least[k]:.2f} m"  # afterwards, the least clearance again


def test_rerun_recording_carries_contacts_warnings_and_clearance(crash, tmp_path):
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from auvform_mj.outputs import rerun as rerun_out
    from auvform_mj.outputs import runfolder

    folder = runfolder.write_run(tmp_path / "crash", crash.scenario, crash.arrays(), crash.metrics)
    rrd = rerun_out.build_recording(folder)
    rows: dict = {}
    for chunk in RrdReader(rrd).stream():
        rb = chunk.to_record_batch()
        if "sim_time" in rb.schema.names:
            rows.setdefault(chunk.entity_path.lstrip("/"), []).append(rb)
    ns = lambda path: sorted(int(x) for rb in rows[path] for x in rb.column("sim_time").cast("int64").to_pylist())  # noqa: E731
    events = crash.metrics["contacts"]
    want = sorted(round(x * 1e9) for c in events for x in (c["t"], c["t_end"]))
    assert ns("world/contacts/lead-f") == want  # a point at each start, cleared at each end
    assert len(ns("log/warnings")) == len(crash.metrics["warnings"])
    got = [x[0] for rb in rows["plots/clearance/lead-f"] for x in rb.column("Scalars:scalars").to_pylist()]
    np.testing.assert_array_equal(np.sort(got), np.sort(crash.series["hull_clearance"][:, 0]))


CRASH = {
    "scenario": {"name": "crash", "duration": 3.0},
    "vehicles": [
        {"name": "lead", "role": "leader"},
        {"name": "f", "role": "follower", "offset": [-4.0, 0.0], "eta0": [3.0, 0.0, 2.5]},
    ],
}


def test_compiled_loop_switching_contact_search_off_where_hulls_cannot_touch_changes_nothing(monkeypatch):
    """The compiled loop turns MuJoCo's contact search off for a step where no two hulls' reach overlaps
    (auvform_mj.sim.compiled.steps); on the crash, searching at every step gives the very same bits."""
    pytest.importorskip("numba")
    from auvform_mj.sim.compiled import mjcall

    switched = simulate(load(CRASH), engine="compiled")
    monkeypatch.setattr(mjcall, "disableflags_address", lambda m: 0)  # 0: contacts searched at every step
    always = simulate(load(CRASH), engine="compiled")
    assert len(switched.metrics["contacts"]) >= 1
    a, b = switched.arrays(), always.arrays()
    for key in a:
        assert a[key].tobytes() == b[key].tobytes(), key


def test_compiled_and_numpy_loops_see_the_same_contacts_and_clearance():
    pytest.importorskip("numba")
    c, p = simulate(load(CRASH), engine="compiled"), simulate(load(CRASH), engine="python")
    # The engines differ by ulps (NumPy's SIMD exp/pow, tests/test_compiled.py); a crash at a peak force of
    # 1.7 MN amplifies that to ~1.4e-8 m in position and 3e-7 m in clearance, 2.4e-6 relative in the
    # contacts' impulse and depth (measured). Events still start and end at the same steps.
    assert c.arrays()["contacts"][:, :4].tolist() == p.arrays()["contacts"][:, :4].tolist()
    np.testing.assert_allclose(c.arrays()["contacts"][:, 4:], p.arrays()["contacts"][:, 4:], rtol=2e-5)
    np.testing.assert_allclose(c.arrays()["hull_clearance"], p.arrays()["hull_clearance"], rtol=0, atol=3e-6)


def test_disableflags_address_is_the_models_own_option_flags():
    pytest.importorskip("numba")
    import ctypes

    from auvform_mj.sim.compiled import mjcall

    plant = FormationPlant([VehicleSpec("a", load_vehicle_model(resolve_model_path("default_auv")))])
    m = plant.model
    addr = mjcall.disableflags_address(m)
    assert addr != 0 and ctypes.c_int.from_address(addr).value == m.opt.disableflags
    ctypes.c_int.from_address(addr).value = m.opt.disableflags | int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    assert m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_CONTACT)  # the bindings read what was written
