"""The batched engine: many formations in one vectorised loop equal their single runs."""

import copy

import numpy as np
import pytest

from auvform_mj.config import scenario
from auvform_mj.sim.loop import SERIES, simulate, simulate_many

from conftest import short


def variants(duration=2.0):
    out = []
    for i, case in enumerate(("paper_case1", "paper_case2", "paper_case3", "paper_case2")):
        s = short(case, duration)
        s["controller"]["lambda4"] = 2.0 + 0.25 * i
        s["observer"]["gamma1"] = 2.0 + 0.5 * i
        s["uncertainty"]["nominal_scale"] = 0.8 + 0.05 * i
        s["disturbance"]["x"][0]["sin"] = 2.0 - 0.3 * i
        if i == 3:  # another vehicle model, another path, a current, noise and a thrust limit
            for v in s["vehicles"]:
                v["model"] = "remus100"
                v["thrust_limit"] = [300.0, 400.0, 80.0]
            s["leader_path"]["x"] = [{"cos": 15.0, "omega": 0.05}]
            s["disturbance"]["current"] = [0.2, -0.1]
            s["sensors"]["velocity_noise"] = [1e-5, 1e-5, 1e-5]
            s["scenario"]["seed"] = 7
        out.append(scenario.resolve(s))
    return out


def test_batched_runs_equal_single_runs():
    scns = variants()
    recs, setup = simulate_many(scns, chunk_bodies=6)  # 2 formations per MuJoCo model
    assert len(setup.plant.plants) == 2
    for scn, rec in zip(scns, recs):
        alone, _ = simulate(scn)
        assert rec.diverged is None and rec.count == alone.count
        np.testing.assert_array_equal(rec.t, alone.t[: alone.count])
        for key in SERIES:
            a, b = rec.series[key], alone.series[key][: alone.count]
            # Same arithmetic element by element; 1e-9 leaves room for SIMD lanes vs scalar tails.
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * (1 + np.abs(b).max()), err_msg=key)


def test_a_diverging_formation_stops_alone():
    scns = variants(3.0)[:3]
    bad = copy.deepcopy(scns[1])
    bad["controller"]["lambda6"] = 1e9  # absurd reaching gain: the command blows up at once
    bad = scenario.resolve(bad)
    recs, _ = simulate_many([scns[0], bad, scns[2]])
    alone, _ = simulate(bad)
    assert alone.diverged is not None
    assert recs[1].diverged == alone.diverged and recs[1].count == alone.count
    for i in (0, 2):
        single, _ = simulate(scns[i])
        assert recs[i].diverged is None
        np.testing.assert_allclose(recs[i].series["eta"], single.series["eta"][: single.count], atol=1e-9)


def test_incompatible_scenarios_are_refused():
    a, b = variants()[:2]
    b = copy.deepcopy(b)
    b["scenario"]["timestep"] = 0.002
    with pytest.raises(ValueError, match="must share scenario.timestep"):
        simulate_many([a, scenario.resolve(b)])
    with pytest.raises(ValueError, match="follower repulsion"):
        simulate_many([short("five_circle", 0.1), short("five_circle", 0.1)])
