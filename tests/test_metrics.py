"""metrics.json keys that say what they measure: the late-window error beside the one after settling,
and fixed-time bounds only for the laws they belong to (sim/metrics.py, laws/bounds.py)."""

import numpy as np
import pytest

import auvform_mj as af
from auvform_mj.sim import metrics


def test_max_abs_x1_late_is_the_second_half_and_after_settling_is_just_under_the_tolerance():
    scn = af.load("paper_case1", {"scenario.duration": 4.0})
    run = af.simulate(scn)
    met, t, x1 = run.metrics, run.t, run.series["x1"]
    tol = scn.output.settle_tol
    assert met["late_from_s"] == 2.0  # metrics.LATE_SHARE = 0.5 of the 4 s
    for i, name in enumerate(run.names):
        v = met["vehicles"][name]
        # The independent computation: the largest |x1| component at t >= duration / 2.
        assert v["max_abs_x1_late"] == float(np.abs(x1[t >= 2.0, i]).max())
        if v["role"] == "follower":
            # After settling starts at the first sample below the tolerance: by construction just under it
            # (the error falls ~1 mm per 10 ms sample there), while the steady state is four orders below.
            assert 0.5 * tol < v["max_abs_x1_after_settling"] < tol
            assert v["max_abs_x1_late"] < 1e-4 * tol
    # A record that stops in the first half (a run that diverged there) has no late sample: None.
    first = run.t < 2.0
    per_sample = {k: s[first] for k, s in run.series.items() if len(s) == len(run.t) and k != "peak_acceleration"}
    short = metrics.compute({**run.arrays(), "t": run.t[first], **per_sample}, scn, run.bounds)
    assert all(v["max_abs_x1_late"] is None for v in short["vehicles"].values())


@pytest.mark.parametrize(
    "overrides, given, want",
    [
        ({}, {}, {"T0": 95.7175, "T1": 95.7175, "T2": 95.7175, "T": 191.4350}),
        ({"controller.kind": "pd"}, {}, {"T0": 95.7175, "T1": None, "T2": None, "T": None}),
        ({"observer.kind": "accel_free"}, {}, {"T0": None, "T1": 95.7175, "T2": 95.7175, "T": None}),
        ({}, {"controller": "smc"}, {"T0": 95.7175, "T1": None, "T2": None, "T": None}),
        ({}, {"observer": "none"}, {"T0": None, "T1": 95.7175, "T2": 95.7175, "T": None}),
    ],
)
def test_a_bound_is_recorded_and_printed_only_for_the_laws_it_belongs_to(overrides, given, want):
    run = af.simulate(af.load("paper_case1", {"scenario.duration": 0.05, **overrides}), **given)
    got = run.metrics["bounds_s"]
    assert set(got) == set(want) and run.bounds == got
    for k, v in want.items():
        assert got[k] == (None if v is None else pytest.approx(v, abs=1e-4)), k
    line = [ln for ln in metrics.summary_table(run.metrics).splitlines() if "min pairwise distance" in ln][0]
    assert ("fixed-time bound T = 191.4 s" in line) == (want["T"] is not None), line
