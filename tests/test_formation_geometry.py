"""Formation geometry options: offsets in the leader's frame (formation.frame = "leader") and a leader
heading along its course (leader_path.heading = "course")."""

import numpy as np
import pytest

from auvform_mj.config.scenario import load
from auvform_mj.core.reference import ApfParams, HarmonicSeries, course_heading, leader_frame_offsets
from auvform_mj.sim.simulate import simulate

PAPER = HarmonicSeries.from_terms([[{"c1": 0.1}], [{"c0": -2.0, "cos": 2.0, "omega": 0.1}], [{"c0": 2.5, "c1": 0.01}]])
# A figure of eight: the course turns both ways and through +-pi.
EIGHT = HarmonicSeries.from_terms([[{"sin": 10.0, "omega": 0.2}], [{"sin": 5.0, "omega": 0.4}], []])


def _course(series, t):
    return course_heading(series.evaluate(t, 3))


@pytest.mark.parametrize("series", [PAPER, EIGHT], ids=["paper", "eight"])
def test_course_heading_is_atan2_of_the_velocity_and_its_derivatives_match_finite_differences(series):
    ts = np.linspace(0.0, 40.0, 81)
    h = 1e-4
    for t in ts:
        d = series.evaluate(t, 1)
        out = _course(series, t)
        assert out[0, 2] == pytest.approx(np.arctan2(d[1, 1], d[1, 0]), abs=1e-15)
        np.testing.assert_array_equal(out[:, :2], series.evaluate(t, 2)[:, :2])  # x, y untouched
        psi = [np.arctan2(*series.evaluate(t + k * h, 1)[1, 1::-1]) for k in (-1, 0, 1)]
        psi = np.unwrap(psi)
        # Central differences err by O(h^2) ~ 1e-8 times the third/fourth derivative; rounding 1e-16/h^2 ~ 1e-8.
        assert out[1, 2] == pytest.approx((psi[2] - psi[0]) / (2 * h), abs=1e-6)
        assert out[2, 2] == pytest.approx((psi[2] - 2 * psi[1] + psi[0]) / h**2, abs=1e-5)


def test_course_heading_of_a_circle_is_the_tangent():
    circle = HarmonicSeries.from_terms([[{"cos": 15.0, "omega": 0.05}], [{"sin": 15.0, "omega": 0.05}], []])
    prev = None
    for t in np.linspace(0.0, 200.0, 401):  # more than one turn: the heading is unwrapped, continuous
        out = course_heading(circle.evaluate(t, 3), prev)
        prev = out[0, 2]
        assert out[0, 2] == pytest.approx(np.pi / 2 + 0.05 * t, abs=1e-12)
        assert out[1, 2] == pytest.approx(0.05, abs=1e-15) and out[2, 2] == pytest.approx(0.0, abs=1e-15)


def test_a_stopped_path_holds_its_heading():
    still = HarmonicSeries.from_terms([[{"c0": 1.0}], [{"c0": 2.0}], []])
    out = course_heading(still.evaluate(3.0, 3), np.array(0.7))
    assert out[0, 2] == 0.7 and out[1, 2] == 0.0 and out[2, 2] == 0.0


def test_leader_frame_offset_derivatives_match_finite_differences():
    psi = lambda t: np.array([0.3 + 0.4 * t + 0.1 * t**2, 0.4 + 0.2 * t, 0.2])  # noqa: E731
    delta = lambda t: np.array([[3.0 + np.sin(t), -2.0 + 0.5 * t * t], [-1.0, 4.0 * np.cos(t)]])  # noqa: E731
    d1 = lambda t: np.array([[np.cos(t), t], [0.0, -4.0 * np.sin(t)]])  # noqa: E731
    d2 = lambda t: np.array([[-np.sin(t), 1.0], [0.0, -4.0 * np.cos(t)]])  # noqa: E731

    def earth(t):
        p = psi(t)
        return leader_frame_offsets(np.repeat(p[:, None], 2, axis=1), delta(t), d1(t), d2(t))

    t, h = 1.3, 1e-4
    e0, e1, e2 = earth(t)
    minus, plus = earth(t - h)[0], earth(t + h)[0]
    np.testing.assert_allclose(e1, (plus - minus) / (2 * h), atol=1e-6)  # O(h^2) truncation
    np.testing.assert_allclose(e2, (plus - 2 * e0 + minus) / h**2, atol=1e-4)  # plus 1e-16/h^2 rounding
    c, s = np.cos(psi(t)[0]), np.sin(psi(t)[0])
    np.testing.assert_allclose(e0, delta(t) @ np.array([[c, s], [-s, c]]), atol=1e-15)  # R(psi) delta


def _circle_doc(frame):
    r_eq = ApfParams(0.1, 2.5, 3.5).equilibrium_distance()
    return {
        "scenario": {"name": "turning", "duration": 2.0},
        "leader_path": {"x": [{"cos": 15.0, "omega": 0.05}], "y": [{"sin": 15.0, "omega": 0.05}], "heading": "course"},
        "formation": {"frame": frame},
        "vehicles": [
            {"name": "lead", "role": "leader"},
            {"name": "f", "role": "follower", "offset": [-r_eq, 0.0]},
        ],  # at the APF equilibrium
    }


def test_leader_frame_offsets_rotate_with_the_leader():
    run = simulate(load(_circle_doc("leader")))
    eta_d = run.series["eta_d"]
    psi = eta_d[:, 0, 2]
    assert psi[-1] - psi[0] == pytest.approx(0.05 * 2.0, abs=1e-9)  # the course turns at the circle's rate
    rel = eta_d[:, 1, :2] - eta_d[:, 0, :2]
    c, s = np.cos(psi), np.sin(psi)
    in_leader = np.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], axis=1)
    r_eq = ApfParams(0.1, 2.5, 3.5).equilibrium_distance()
    # At the APF equilibrium delta stays put (to the bisection's ~1e-15 m): the offset is fixed in the leader frame,
    np.testing.assert_allclose(in_leader, np.tile([-r_eq, 0.0], (len(psi), 1)), atol=1e-9)
    # so, seen from the earth, it turns with the leader (by 0.1 rad: ~0.4 m of arc).
    assert np.linalg.norm(rel[-1] - rel[0]) == pytest.approx(2 * r_eq * np.sin(0.05), rel=1e-6)
    # The follower starts on its desired pose and velocity, and the leader heads along its path.
    x1 = run.series["x1"]
    assert np.abs(x1[0]).max() < 1e-12 and np.abs(run.series["x2"][0]).max() < 1e-12


def test_earth_frame_offsets_stay_fixed_in_the_earth():
    run = simulate(load(_circle_doc("earth")))
    rel = run.series["eta_d"][:, 1, :2] - run.series["eta_d"][:, 0, :2]
    np.testing.assert_allclose(rel, np.tile(rel[0], (len(rel), 1)), atol=1e-9)


def test_an_ideal_link_carries_the_course_heading_bit_for_bit():
    """Over an every-step, zero-latency, lossless link the followers' leader reference is the one they read
    themselves: the link's messages carry the same course heading (its own unwrapped CourseHeading)."""
    from auvform_mj.sim.recording import SERIES

    scn = load(_circle_doc("leader")).replace("scenario.duration", 1.0)
    alone, linked = simulate(scn), simulate(scn.replace("communication", {"predict": "hold"}))
    for key in SERIES:
        np.testing.assert_array_equal(alone.series[key], linked.series[key], err_msg=key)
