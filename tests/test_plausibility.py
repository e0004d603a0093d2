"""Plausibility warnings (sim/plausibility.py): each code fires on a case built to trip it, and only then;
each threshold is the scenario's [warnings] key."""

import numpy as np
import pytest

from auvform_mj.config.scenario import load
from auvform_mj.sim import plausibility

T = 101  # samples, 0..1 s at 100 Hz
BOUNDS = {"T0": 0.25, "T1": 0.25, "T2": 0.25, "T": 0.5}


def scenario(lead_limit="none", communication=None, **warnings):
    """Leader and follower on default_auv (model limits 1000 N, 1000 N, 400 N m); the follower's thrust
    limited (within the model's), the leader's ``lead_limit``."""
    doc = {
        "scenario": {"name": "w", "duration": 1.0},
        "vehicles": [
            {"name": "lead", "role": "leader", "thrust_limit": lead_limit},
            {"name": "f", "role": "follower", "offset": [-4.0, 0.0], "thrust_limit": [100.0, 100.0, 50.0]},
        ],
    }
    if warnings:
        doc["warnings"] = warnings
    if communication is not None:
        doc["communication"] = communication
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
        "tau_cmd": np.full((T, 2, 3), 10.0),
        "hull_pairs": np.array([[0, 1]]),
        "hull_clearance": np.full((T, 1), 3.0),
        "contacts": np.zeros((0, 7)),
        "peak_acceleration": np.array([[1.0, 0.0], [2.0, 0.1]]),
    }


def codes(arrays, scn=None, bounds=BOUNDS):
    return [w["code"] for w in plausibility.check(arrays, scn or scenario(), bounds)]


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


def test_formation_lost_covers_the_leader_and_reads_followers_against_the_true_leader():
    a = quiet_run()
    a["x1"][90, 0, :2] = [5.0, 0.0]  # t = 0.9 s: the leader 5 m off its path, the follower on its reference
    ws = plausibility.check(a, scenario(), BOUNDS)
    # The leader is off its path, and so the follower 5 m from its place beside the true leader.
    assert [(w["code"], w["vehicle"], w["t"]) for w in ws] == [
        ("formation_lost", "lead", 0.9),
        ("formation_lost", "f", 0.9),
    ]
    assert ws[0]["message"].startswith("leader lead 5 m from its path at t = 0.90 s")
    assert ws[1]["message"].startswith("follower f 5 m from its place around the leader at t = 0.90 s")
    a["x1"][90, 1, :2] = [5.0, 0.0]  # both displaced together: the formation holds, the leader's path does not
    assert [(w["code"], w["vehicle"]) for w in plausibility.check(a, scenario(), BOUNDS)] == [
        ("formation_lost", "lead")
    ]


def test_formation_lost_is_judged_on_the_second_half_when_the_bound_lies_beyond_the_run_or_there_is_none():
    a = quiet_run()
    a["x1"][60:, 1, :2] = [0.0, 0.6]  # 0.6 m from t = 0.6 s to the end of the 1 s run
    for bounds in ({**BOUNDS, "T": 191.4}, {k: None for k in BOUNDS}):  # a loose bound; a law without one
        ws = plausibility.check(a, scenario(), bounds)
        assert [(w["code"], w["vehicle"], w["t"]) for w in ws] == [("formation_lost", "f", 0.6)]
        assert "after t = 0.5 s" in ws[0]["message"]  # the second half of the 1 s run
    a["x1"][60:, 1, :2] = 0.0
    a["x1"][40, 1, :2] = [0.0, 0.6]  # t = 0.4 s: in the first half, allowed
    assert codes(a, scenario(), {**BOUNDS, "T": 191.4}) == []


def test_formation_lost_over_a_link_reads_the_formation_error_not_the_stale_reference():
    # loss = 1: the follower tracks the leader's last message perfectly (x1 = 0) while 3.5 m from its place.
    scn = scenario(communication={"loss": 1.0})
    a = quiet_run()
    a.update(link_age=np.zeros((T, 2)), link_lost=np.zeros((T, 2)), formation_error=np.zeros((T, 2)))
    assert codes(a, scn) == []
    a["formation_error"][50:, 1] = 3.5
    ws = plausibility.check(a, scn, BOUNDS)
    assert [(w["code"], w["vehicle"], w["t"]) for w in ws] == [("formation_lost", "f", 0.5)]
    a.pop("formation_error")  # a series the run did not record: the followers' check is skipped
    assert codes(a, scn) == []


def test_command_beyond_limits_under_ideal_actuation_names_each_channel():
    a = quiet_run()
    a["tau_cmd"][:6, 0, 2] = 1800.0  # leader yaw 4.5x its model's 400 N m in 6 of 101 samples: 5.9 % > 5 %
    ws = plausibility.check(a, scenario(), BOUNDS)
    assert [(w["code"], w["vehicle"], w["t"]) for w in ws] == [("command_beyond_limits", "lead", 0.0)]
    assert ws[0]["message"] == (
        "lead commanded beyond its model's max_thrust: yaw in 5.9 % of the samples "
        "(peak 1.8e+03 N m = 4.5x its 400) (threshold 5 %)"
    )
    a["tau_cmd"][10:20, 0, 1] = -3500.0  # and sway, 3.5x, in 10 more
    (w,) = plausibility.check(a, scenario(), BOUNDS)
    assert w["message"].startswith("lead commanded beyond its model's max_thrust: sway in 9.9 % of the samples")
    assert "; yaw in 5.9 %" in w["message"]
    assert codes(a, scenario(command_share=0.1)) == []
    a["tau_cmd"][:, 0] = [1000.0, -1000.0, 400.0]  # at the limits, not beyond
    assert codes(a) == []
    # A channel the run limits to within the model's is actuator_saturated's, not this code's ...
    a["tau_cmd"][:, 1] = 1e6
    assert codes(a) == []
    # ... while a limit above the model's does not hold the vehicle to what it can do.
    assert codes(a, scenario(lead_limit=[2000.0, 2000.0, 800.0])) == []
    a["tau_cmd"][:, 0] = [1500.0, 0.0, 0.0]
    assert codes(a, scenario(lead_limit=[2000.0, 2000.0, 800.0])) == ["command_beyond_limits"]
    assert codes(a, scenario(lead_limit=[1000.0, 2000.0, 800.0])) == []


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
    for key in ("x1", "nu", "tau_applied", "tau_cmd", "hull_pairs", "hull_clearance", "contacts", "peak_acceleration"):
        a.pop(key)
    assert codes(a) == []


def test_a_bad_threshold_is_one_line():
    with pytest.raises(ValueError, match=r"warnings.saturation_share = 1.5: must be a share between 0 and 1"):
        scenario(saturation_share=1.5)
    with pytest.raises(ValueError, match=r"warnings.formation_after = 'soon': expected 'bound' or a time in s"):
        scenario(formation_after="soon")


# ------------------------------------------------------------------ shipped scenarios
def test_shipped_scenarios_that_were_impossible_without_a_word_now_say_so():
    import auvform_mj as af

    # five_circle's virtual-sway REMUS hulls have 20 N of sway; the circle asks 3x that of the leader all along.
    run = af.simulate(af.load("five_circle", {"scenario.duration": 2.0}))
    cmd = {w["vehicle"]: w["message"] for w in run.metrics["warnings"] if w["code"] == "command_beyond_limits"}
    assert set(cmd) == {"lead", "f1", "f2", "f3", "f4"} and "sway in 99" in cmd["lead"]
    peak = np.abs(run.series["tau_cmd"][:, 0, 1]).max()
    assert peak > 3 * 20.0 and f"peak {peak:.3g} N = {peak / 20.0:.3g}x its 20" in cmd["lead"]
    # Over a link that loses every message the followers track a stale reference (|x1| ~ 2 cm) while
    # drifting from their places by the leader: judged on the run's second half, the bound T (191 s) aside.
    run = af.simulate(af.load("paper_case1_link", {"scenario.duration": 6.0, "communication.loss": 1.0}))
    assert np.abs(run.series["x1"][-1]).max() < 0.05 and run.series["formation_error"][-1, :2].min() > 0.6
    lost = [w for w in run.metrics["warnings"] if w["code"] == "formation_lost"]
    assert [w["vehicle"] for w in lost] == ["auv1", "auv2"] and all(3.0 <= w["t"] <= 6.0 for w in lost)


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
