"""The batched engine: many formations in one vectorised loop equal their single runs."""

import copy

import numpy as np
import pytest
from conftest import batch_variants, short

from auvform_mj.config import scenario
from auvform_mj.config.scenario import as_scenario
from auvform_mj.sim.recording import SERIES
from auvform_mj.sim.setup import build
from auvform_mj.sim.simulate import simulate, simulate_many


def variants(duration=2.0):
    return batch_variants(duration)


@pytest.mark.slow
def test_batched_runs_equal_single_runs():
    scns = variants()
    assert len(build([as_scenario(s) for s in scns], chunk_bodies=6).plant.plants) == 2
    runs = simulate_many(scns, chunk_bodies=6)  # 2 formations per MuJoCo model
    for scn, run in zip(scns, runs):
        alone = simulate(scn)
        assert run.diverged is None and len(run.t) == len(alone.t)
        np.testing.assert_array_equal(run.t, alone.t)
        for key in SERIES:
            a, b = run.series[key], alone.series[key]
            # Same arithmetic element by element; 1e-9 leaves room for SIMD lanes vs scalar tails.
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-9 * (1 + np.abs(b).max()), err_msg=key)


def test_a_diverging_formation_stops_alone():
    scns = variants(3.0)[:3]
    bad = copy.deepcopy(scns[1])
    bad["controller"]["lambda6"] = 1e9  # absurd reaching gain: the command blows up at once
    bad = scenario.resolve(bad)
    runs = simulate_many([scns[0], bad, scns[2]])
    alone = simulate(bad)
    assert alone.diverged is not None
    assert runs[1].diverged == alone.diverged and len(runs[1].t) == len(alone.t)
    for i in (0, 2):
        single = simulate(scns[i])
        assert runs[i].diverged is None
        np.testing.assert_allclose(runs[i].series["eta"], single.series["eta"], atol=1e-9)
    # Frozen at the origin, the ended formation's vehicles overlap; their hulls collide no more, so its
    # record has the contacts of its run alone (none) and no warning about them.
    assert runs[1].metrics["contacts"] == alone.metrics["contacts"] == []
    assert not {w["code"] for w in runs[1].metrics["warnings"]} & {"hull_contact"}


def test_an_ended_formations_hulls_collide_again_in_the_next_run_of_the_same_setup():
    from auvform_mj.sim.engine import run_setup
    from auvform_mj.sim.setup import build
    from auvform_mj.sim.simulate import default_laws

    scns = variants(0.5)[:2]
    bad = copy.deepcopy(scns[1])
    bad["controller"]["lambda6"] = 1e9
    setup = build([scenario.as_scenario(scns[0]), scenario.as_scenario(scenario.resolve(bad))])
    contype = [p.model.geom_contype.copy() for p in setup.plant.plants]
    run_setup(setup, *default_laws(setup))
    assert any((p.model.geom_contype != c).any() for p, c in zip(setup.plant.plants, contype))  # retired
    run_setup(setup, *default_laws(setup))  # restored at the start, retired again at the divergence
    setup.plant.restore_hulls()
    assert all((p.model.geom_contype == c).all() for p, c in zip(setup.plant.plants, contype))


def test_one_loop_refuses_incompatible_scenarios_and_simulate_many_groups_them():
    a, b = variants(0.2)[:2]
    b = copy.deepcopy(b)
    b["scenario"]["timestep"] = 0.002
    b = scenario.resolve(b)
    with pytest.raises(ValueError, match="must share timestep"):
        build([as_scenario(a), as_scenario(b)])
    with pytest.raises(ValueError, match="follower repulsion"):
        build([as_scenario(short("five_circle", 0.1))] * 2)
    # simulate_many runs each compatible group as its own loop: equal to single runs.
    runs = simulate_many([a, b])
    for scn, run in zip((a, b), runs):
        np.testing.assert_array_equal(run.series["eta"], simulate(scn).series["eta"])


def test_simulate_many_gives_each_run_its_own_sinks():
    scns = variants(0.05)[:3]
    seen: dict[int, list] = {0: [], 1: [], 2: []}

    def sinks_for(i, scn):
        return [lambda j, t, sample, i=i: seen[i].append((j, t, sample["eta"].copy()))]

    runs = simulate_many(scns, sinks=sinks_for)
    for i, run in enumerate(runs):
        assert [j for j, _, _ in seen[i]] == list(range(len(run.t)))
        np.testing.assert_array_equal(np.array([e for _, _, e in seen[i]]), run.series["eta"])
