"""Every shipped scenario, the dm_control suite way: same seed, same run; finite series; named parts.

Each scenario runs 0.3 s (300 physics steps; six runs each), so the whole file stays cheap
while still covering every shipped file, whatever is added to ``scenarios/``.
"""

import numpy as np
import pytest

import auvform_mj as af
from auvform_mj.config.resources import shipped_scenarios

SHIPPED = sorted(shipped_scenarios())
SHORT = {"scenario.duration": 0.3}


def test_there_are_shipped_scenarios():
    assert {"paper_case1", "paper_case2", "paper_case3", "five_circle"} <= set(SHIPPED)


def same(a: af.Run, b: af.Run) -> None:
    assert a.t.tobytes() == b.t.tobytes()
    assert a.series.keys() == b.series.keys()
    for key in a.series:
        assert a.series[key].tobytes() == b.series[key].tobytes(), key  # bit for bit, not approx
    assert a.metrics == b.metrics


@pytest.fixture(scope="module", params=SHIPPED)
def runs(request):
    """Six short runs of one shipped scenario, shared by the tests below."""
    scn = af.load(request.param, SHORT)
    # Velocity noise on the surge (x) axis only, small enough that the paper observer stays tame.
    noisy = af.load(request.param, {**SHORT, "sensors.velocity_noise": [1e-5, 0.0, 0.0]})
    return {
        "scenario": scn,
        "same_seed": [af.simulate(scn), af.simulate(af.load(request.param, SHORT))],
        "other_seed": af.simulate(scn.replace("scenario.seed", scn.scenario.seed + 1)),
        "noisy": [af.simulate(noisy), af.simulate(noisy), af.simulate(noisy.replace("scenario.seed", 7))],
    }


def test_same_seed_gives_a_bit_identical_run(runs):
    same(*runs["same_seed"])


def test_series_are_finite_and_named(runs):
    scn, run = runs["scenario"], runs["same_seed"][0]
    assert run.diverged is None and "diverged" not in run.metrics
    n, samples = len(scn.vehicles), scn.n_steps // scn.output.log_every + 1
    assert run.names == tuple(v.name for v in scn.vehicles) and run.roles == tuple(v.role for v in scn.vehicles)
    assert run.roles.count("leader") == 1
    assert set(af.SERIES) <= set(run.series)  # every per-vehicle series; hull and link records beside them
    np.testing.assert_allclose(
        run.t, np.arange(samples) * scn.output.log_every * scn.scenario.timestep, rtol=0, atol=1e-12
    )
    for key in af.SERIES:
        x = run.series[key]
        assert x.shape == (samples, n, 3), key
        assert np.all(np.isfinite(x)), key
    assert set(run.metrics["vehicles"]) == set(run.names)
    for name, v in run.metrics["vehicles"].items():
        assert v["role"] == run.roles[run.names.index(name)]
    # A bound is finite where the run flies the law it bounds, and null where it does not (los: none).
    bounds = run.metrics["bounds_s"]
    assert all(v is None or np.isfinite(v) for v in bounds.values())
    paper = scn.controller.kind == "nfftsm" and scn.observer.kind == "paper"
    assert (bounds["T"] is not None) == paper


def test_the_seed_acts_only_through_the_noisy_sensors(runs):
    scn, noisy = runs["scenario"], runs["noisy"]
    # Noise-free (as shipped): the seed has nothing to draw, so another seed is the same run;
    # except over a lossy or jittery acoustic link, whose losses the seed draws too.
    assert not (any(scn.sensors.pose_noise) or any(scn.sensors.velocity_noise))
    links = scn.communication.links if scn.communication is not None else ()
    if any(link.loss or link.jitter or link.bursts for link in links):
        assert not np.array_equal(runs["same_seed"][0].series["link_lost"], runs["other_seed"].series["link_lost"])
    else:
        same(runs["same_seed"][0], runs["other_seed"])
    same(noisy[0], noisy[1])
    for r in noisy:
        s = r.series
        assert np.array_equal(s["eta_sensed"], s["eta"])  # no pose noise
        err = s["eta_dot_sensed"] - s["eta_dot"]
        assert np.all(err[..., 1:] == 0.0) and np.all(err[..., 0] != 0.0)  # noise exactly where it is on
    # Another seed: other draws on the noisy channel, and so (through the loop) another trajectory.
    e0, e2 = (r.series["eta_dot_sensed"] - r.series["eta_dot"] for r in (noisy[0], noisy[2]))
    assert not np.any(e0[..., 0] == e2[..., 0])
    assert not np.array_equal(noisy[0].series["eta"], noisy[2].series["eta"])
