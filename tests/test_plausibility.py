"""Plausibility warnings (sim/plausibility.py): each code fires on a case built to trip it, and only then;
each threshold is the scenario's [warnings] key."""

import numpy as np
import pytest

from auvform_mj.config.scenario import load
from auvform_mj.sim import plausibility

T = 101  # samples, 0..1 s at 100 Hz
BOUNDS = {"T0": 0.25, "T1": 0.25, "T2": 0.25, "T": 0.5}


def scenario(**warnings):
    doc = {
        "scenario": {"name": "w", "duration": 1.0},
        "vehicles": [
            {"name": "lead", "role": "leader"},
            {"name": "f", "role": "follower", "offset": [-4.0, 0.0], "thrust_limit": [100.0, 100.0, 50.0]},
        ],
    }
    if warnings:
        doc["warnings"] = warnings
    return load(doc)


def quiet_run():
    """A run that trips nothing: leader swimming forwards, follower on its place, hulls 3 m apart."""
    nu = np.zeros((T, 2, 3))
    nu[:, :, 0] = 0.5
    return {
        "t": np.linspace(0.0, 1.0, T),
        "names": np.array(["lead", "f"]),
        "roles": np.array(["leader", "follower"]),
        "x1": np.zeros((T, 2, 3)),
        "nu": nu,
        "tau_applied": np.full((T, 2, 3), 10.0),
        "hull_pairs": np.array([[0, 1]]),
        "hull_clearance": np.full((T, 1), 3.0),
        "contacts": np.zeros((0, 7)),
        "peak_acceleration": np.array([[1.0, 0.0], [2.0, 0.1]]),
    }


def codes(arrays, scn=None):
    return [w["code"] for w in plausibility.check(arrays, scn or scenario(), BOUNDS)]


def test_a_plausible_run_raises_nothing():
    assert codes(quiet_run()) == []


def test_actuator_saturated_per_channel_above_its_share():
    a = quiet_run()
    a["tau_applied"][:6, 1, 1] = -100.0  # sway at its limit in 6 of 101 samples: 5.9 % > 5 %
    ws = plausibility.check(a, scenario(), BOUNDS)
    assert [(w["code"], w["vehicle"], w["t"]) for w in ws] == [("actuator_saturated", "f", 0.0)]
    assert "sway" in ws[0]["message"]
    a["tau_applied"][5, 1, 1] = 99.0  # 5 of 101: 4.95 %, under the default 5 %
    assert codes(a) == []
    assert codes(a, scenario(saturation_share=0.04)) == ["actuator_saturated"]


def test_hull_contact_one_warning_per_event():
    a = quiet_run()
    a["contacts"] = np.array([[0.2, 0.3, 0, 1, 5.0, 100.0, 0.01], [0.6, 0.61, 0, 1, 1.0, 10.0, 0.001]])
    ws = plausibility.check(a, scenario(), BOUNDS)
    assert [(w["code"], w["vehicle"], w["t"]) for w in ws] == [
        ("hull_contact", "lead-f", 0.2),
        ("hull_contact", "lead-f", 0.6),
    ]


def test_hull_clearance_below_its_threshold_at_the_closest_sample():
    a = quiet_run()
    a["hull_clearance"][40, 0] = 0.3
    ws = plausibility.check(a, scenario(), BOUNDS)
    assert [(w["code"], w["vehicle"], w["t"]) for w in ws] == [("hull_clearance", "lead-f", 0.4)]
    assert codes(a, scenario(min_clearance=0.25)) == []


def test_formation_lost_only_after_the_bound_or_the_given_time():
    a = quiet_run()
    a["x1"][30, 1, :2] = [0.6, 0.0]  # t = 0.3 s: before the bound T = 0.5 s, allowed
    assert codes(a) == []
    assert codes(a, scenario(formation_after=0.2)) == ["formation_lost"]
    a["x1"][70, 1, :2] = [0.3, 0.4]  # 0.5 m: not beyond the 0.5 m threshold
    assert codes(a) == []
    a["x1"][80, 1, :2] = [0.4, 0.4]  # 0.566 m at t = 0.8 s
    ws = plausibility.check(a, scenario(), BOUNDS)
    assert [(w["code"], w["vehicle"], w["t"]) for w in ws] == [("formation_lost", "f", 0.8)]
    assert codes(a, scenario(formation_error=0.6)) == []
    a["x1"][90, 0, :2] = [5.0, 0.0]  # the leader is not a follower: its own path error is not this code
    assert codes(a) == ["formation_lost"]


def test_peak_acceleration_beyond_half_a_g():
    a = quiet_run()
    a["peak_acceleration"][1] = [0.6 * 9.80665, 0.02]
    ws = plausibility.check(a, scenario(), BOUNDS)
    assert [(w["code"], w["vehicle"], w["t"]) for w in ws] == [("peak_acceleration", "f", 0.02)]
    assert codes(a, scenario(max_acceleration=9.80665)) == []


def test_leader_backwards_and_sideways_for_most_of_the_run():
    a = quiet_run()
    a["nu"][:60, 0, 0] = -0.5  # tail first 60 % of the samples
    assert codes(a) == ["leader_backwards"]
    assert codes(a, scenario(backwards_share=0.7)) == []
    a = quiet_run()
    a["nu"][:, 0] = [0.1, 0.3, 0.0]  # crabbing
    assert codes(a) == ["leader_sideways"]
    a["nu"][:, 0] = [0.01, 0.03, 0.0]  # hovering: slower than min_speed, not judged
    assert codes(a) == []
    a["nu"][:, 1, 0] = -0.5  # a follower tail first is not this code
    assert codes(a) == []


def test_missing_series_skip_their_checks():
    a = quiet_run()
    for key in ("x1", "nu", "tau_applied", "hull_pairs", "hull_clearance", "contacts", "peak_acceleration"):
        a.pop(key)
    assert codes(a) == []


def test_a_bad_threshold_is_one_line():
    with pytest.raises(ValueError, match=r"warnings.saturation_share = 1.5: must be a share between 0 and 1"):
        scenario(saturation_share=1.5)
    with pytest.raises(ValueError, match=r"warnings.formation_after = 'soon': expected 'bound' or a time in s"):
        scenario(formation_after="soon")


# ------------------------------------------------------------------ the command line
def _short_case(tmp_path, extra=""):
    from conftest import SCENARIOS

    text = (SCENARIOS / "paper_case1.toml").read_text().replace("duration = 100.0", "duration = 0.5")
    p = tmp_path / "short.toml"
    p.write_text(text + extra)
    return p


def test_run_prints_the_warnings_after_the_summary_and_strict_exits_3(tmp_path, capsys):
    from auvform_mj import cli

    scn = _short_case(tmp_path)
    assert cli.main(["run", str(scn), "--out", str(tmp_path / "a")]) == 0
    out = capsys.readouterr().out
    # Paper case 1: the leader swims tail first, the followers' first steps exceed 0.5 g.
    assert out.index("min hull clearance") < out.index("warnings (thresholds") < out.index("simulated 0.5 s")
    assert "warning leader_backwards: leader auv3 swam tail first" in out
    assert "warning peak_acceleration: auv1" in out
    assert cli.main(["run", str(scn), "--out", str(tmp_path / "b"), "--strict"]) == cli.EXIT_WARNINGS == 3


def test_strict_exits_0_when_the_thresholds_let_the_run_pass(tmp_path, capsys):
    from auvform_mj import cli

    scn = _short_case(tmp_path, "\n[warnings]\nmax_acceleration = 20.0\nbackwards_share = 1.0\n")
    assert cli.main(["run", str(scn), "--out", str(tmp_path / "c"), "--strict"]) == 0
    assert "warning" not in capsys.readouterr().out
