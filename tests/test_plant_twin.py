"""The MuJoCo plant against an independent plain-NumPy integration (docs/model.md §3, §10).

The twin reads the coefficients straight from the model files (rigid body
from the MJCF's <inertial>, hydrodynamics from the .toml), writes eq. (11) out
by hand and integrates it with the same semi-implicit Euler scheme MuJoCo
uses (velocity first, then position with the new velocity). Agreement to
1e-9 m over 10 s (10^4 steps) leaves room for round-off only: the two routes
differ in rotation round-off (~1e-16 relative per step).
"""

import tomllib
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from auvform_mj.config.resources import load_vehicle_model, models_dir
from auvform_mj.sim.plant import FormationPlant, VehicleSpec


def twin_coefficients(model: str):
    root = ET.parse(models_dir() / f"{model}.xml").getroot()
    inertial = root.find(".//body/inertial")
    m = float(inertial.get("mass"))
    iz = float(inertial.get("diaginertia").split()[2])
    t = tomllib.loads((models_dir() / f"{model}.toml").read_text())
    am, dm = t["added_mass"], t["damping"]
    M = np.array([m - am["X_udot"], m - am["Y_vdot"], iz - am["N_rdot"]])
    Dl = -np.array([dm["X_u"], dm["Y_v"], dm["N_r"]])
    Dq = -np.array([dm["X_uu"], dm["Y_vv"], dm["N_rr"]])
    return M, Dl, Dq


def twin_accel(M, Dl, Dq, psi, eta_dot, tau, current):
    """Earth-frame acceleration of eq. (11) for one vehicle, written out by hand."""
    c, s = np.cos(psi), np.sin(psi)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    nu = R.T @ eta_dot
    nu_c = R.T @ np.array([current[0], current[1], 0.0])
    ur, vr, rr = nu - nu_c
    m11, m22, m33 = M
    C = np.array([[0, 0, -m22 * vr], [0, 0, m11 * ur], [m22 * vr, -m11 * ur, 0]])
    D = np.diag(Dl + Dq * np.abs(nu - nu_c))
    nur_dot = np.linalg.solve(np.diag(M), tau - C @ (nu - nu_c) - D @ (nu - nu_c))
    r = nu[2]
    S = np.array([[0, -r, 0], [r, 0, 0], [0, 0, 0]])
    nu_dot = nur_dot - S @ nu_c  # irrotational constant current
    return R @ (nu_dot + S @ nu)  # eta'' = R nu' + R S nu


def forces(t, scale):
    tau = scale * np.array([300 * np.sin(0.5 * t) + 50, 200 * np.cos(0.3 * t), 40 * np.sin(0.7 * t + 0.2)])
    tau_d = scale * np.array([20 * np.sin(0.1 * t), -15 * np.sin(0.2 * t), 5 * np.cos(0.05 * t)])
    return tau, tau_d


@pytest.mark.parametrize(
    "model, scale, current",
    [
        ("default_auv", 1.0, (0.0, 0.0)),
        ("remus100_virtual_sway", 0.05, (0.0, 0.0)),
        ("remus100_virtual_sway", 0.05, (0.3, -0.2)),
    ],
)
def test_mujoco_plant_matches_numpy_twin(model, scale, current):
    h, steps = 0.001, 10_000
    vm = load_vehicle_model(models_dir() / f"{model}.toml")
    plant = FormationPlant([VehicleSpec("a", vm)], h, current)
    eta0, etad0 = np.array([1.0, -2.0, 0.7]), np.array([0.3, -0.1, 0.05])
    plant.set_state(eta0[None], etad0[None])
    M, Dl, Dq = twin_coefficients(model)
    np.testing.assert_allclose(plant.hydro.mass[0], M, rtol=1e-15)
    eta, eta_dot = eta0.copy(), etad0.copy()
    for k in range(steps):
        tau, tau_d = forces(k * h, scale)
        plant.step(tau[None], tau_d[None])
        acc = twin_accel(M, Dl, Dq, eta[2], eta_dot, tau + tau_d, current)
        np.testing.assert_allclose(plant.acceleration()[0], acc, rtol=0, atol=1e-9 * (1 + np.abs(acc).max()))
        eta_dot = eta_dot + h * acc
        eta = eta + h * eta_dot
    q, qd = plant.state()
    travelled = np.linalg.norm(q[0, :2] - eta0[:2])
    assert travelled > 1.0  # the forces really moved it
    assert np.max(np.abs(q[0] - eta)) < 1e-9
    assert np.max(np.abs(qd[0] - eta_dot)) < 1e-9


@pytest.mark.parametrize(
    "model, axis", [("remus100_virtual_sway", 1), ("remus100_virtual_sway", 2), ("default_auv", 1), ("default_auv", 2)]
)
def test_lagged_added_mass_diverges_in_mujoco_where_added_exceeds_rigid(model, axis):
    """Why docs/model.md §10 solves for nu' exactly: REMUS's sway (35.5 > 30.48 kg) and yaw
    (4.88 > 3.45 kg m^2) added inertia exceed the rigid one.

    The classic scheme applies ``-M_A a`` with last step's acceleration. Run it in MuJoCo itself:
    from rest, a constant force ``f`` on one axis, and ``qfrc_applied = -M_A qacc`` of the previous
    step. MuJoCo's rigid dynamics then make ``a_k = (f - M_A a_{k-1}) / m``, so the error against
    the true ``a* = f / (m + M_A)`` is ``(f/m - a*) (-M_A/m)^k``: it diverges when ``M_A > m``.
    The exact plant gives ``a*`` from the first step, whatever the ratio.
    """
    h, f = 0.001, 2.0
    vm = load_vehicle_model(models_dir() / f"{model}.toml")
    plant = FormationPlant([VehicleSpec("a", vm)], h)
    m, ma = plant.hydro.rigid[0, axis], vm.added[axis]  # rigid from MuJoCo's mass matrix, added from the .toml
    a_star = f / (m + ma)
    tau = np.zeros((1, 3))
    tau[0, axis] = f
    zero = np.zeros((1, 3))

    # The project's plant: exactly a* at rest (no damping yet), and never more under damping.
    plant.set_state(zero, zero)
    for k in range(50):
        plant.step(tau, zero)
        acc = plant.acceleration()[0]
        if k == 0:
            assert acc[axis] == pytest.approx(a_star, rel=1e-12)
        assert 0 < acc[axis] <= a_star * (1 + 1e-12) and np.all(acc[np.arange(3) != axis] == 0.0)

    # The lagged scheme, stepped by MuJoCo: enough steps for the error to change 1e6-fold.
    ratio = ma / m
    steps = int(np.ceil(6 * np.log(10) / abs(np.log(ratio))))
    plant.set_state(zero, zero)
    prev = np.zeros((1, 3))
    for k in range(steps + 1):
        plant.advance(tau, -vm.added * prev)  # psi stays 0: body and earth frames agree
        prev = plant.acceleration().copy()
        predicted = a_star + (f / m - a_star) * (-ratio) ** k
        # Round-off grows with the same factor as the error: k ulps of relative error in each term.
        assert prev[0, axis] == pytest.approx(predicted, rel=1e-12 * (k + 1), abs=1e-15 * a_star), k
    assert not plant.diverged()
    growth = abs(prev[0, axis] - a_star) / abs(f / m - a_star)
    if ratio > 1:  # REMUS: the lagged acceleration blows up by 1e6 in ~90 steps (sway) or ~40 (yaw)
        assert growth > 1e6 and abs(prev[0, axis]) > 1e5 * a_star
    else:  # the default AUV (80 < 185 kg, 20 < 60 kg m^2): the lag only costs a short transient
        assert growth < 1e-6
