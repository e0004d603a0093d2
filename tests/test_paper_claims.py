"""The paper's claims (SPEC §8) on the three shipped paper scenarios, 100 s each.

Runs the three cases through the real command line (``auvform run``), two at a
time on two cores, and checks the run folders they write.
"""

import json
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from auvform_mj.core.reference import ApfParams

CASES = ("paper_case1", "paper_case2", "paper_case3")
SPACING = ApfParams(0.1, 2.5, 3.5).equilibrium_distance()  # 4.01653... m


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")

    def run(case):
        folder = out / case
        proc = subprocess.run(
            [sys.executable, "-m", "auvform_mj.cli", "run", case, "--out", str(folder)],
            capture_output=True, text=True, env={**os.environ, "PYTHONHASHSEED": "0"},
        )
        assert proc.returncode == 0, proc.stderr
        with np.load(folder / "timeseries.npz") as z:
            ts = {k: z[k] for k in z.files}
        return case, (json.loads((folder / "metrics.json").read_text()), ts, proc.stdout)

    with ThreadPoolExecutor(max_workers=2) as pool:
        return dict(pool.map(run, CASES))


@pytest.mark.parametrize("case", CASES)
def test_formation_spacing_and_isosceles_triangle(runs, case):
    met, ts, _ = runs[case]
    assert ts["t"][-1] == pytest.approx(100.0, abs=1e-12)
    d1 = met["vehicles"]["auv1"]["final_distance_to_leader_m"]
    d2 = met["vehicles"]["auv2"]["final_distance_to_leader_m"]
    # Claim 1: 4.0165 m by the APF equilibrium, within 1 mm at 100 s.
    assert abs(d1 - 4.0165) < 1e-3 and abs(d2 - 4.0165) < 1e-3
    assert abs(d1 - SPACING) < 1e-4 and abs(d2 - SPACING) < 1e-4
    # Isosceles: the two legs agree far better than the tracking error (< 1e-4).
    assert abs(d1 - d2) < 1e-5
    # The APF offsets live in the earth frame (SPEC §5): the followers sit mirror-
    # symmetric about the earth x axis through the leader, on the rays of their
    # initial offsets (-4, +-3), at the equilibrium spacing.
    eta = ts["eta"][-1]
    rel = eta[:2, :2] - eta[2, :2]
    np.testing.assert_allclose(rel[0], [-0.8 * SPACING, 0.6 * SPACING], atol=1e-4)
    np.testing.assert_allclose(rel[1], [-0.8 * SPACING, -0.6 * SPACING], atol=1e-4)


@pytest.mark.parametrize("case", CASES)
def test_fast_settling_within_the_fixed_time_bound(runs, case):
    met, ts, stdout = runs[case]
    bound = met["bounds_s"]["T"]
    assert bound == pytest.approx(191.435, abs=1e-3)
    for name in ("auv1", "auv2"):
        ts_settle = met["vehicles"][name]["settling_time_s"]
        # Claim 2: every follower settles to 0.01 in under 3 s, far inside the bound.
        assert ts_settle is not None and 0.1 < ts_settle < 3.0
        assert ts_settle < bound
    assert "settling" in stdout and "auv1" in stdout


@pytest.mark.parametrize("case", CASES)
def test_faults_do_not_break_the_formation(runs, case):
    _, ts, _ = runs[case]
    late = ts["t"] > 20.0  # the faults switch at 20, 28 and 30 s
    assert np.max(np.abs(ts["x1"][late])) < 1e-4
    # The faults really act: applied and commanded thrust differ by E and the bias.
    after = ts["t"] > 31.0
    ratio = ts["tau_applied"][after, :, 0] - 0.3
    np.testing.assert_allclose(ratio, 1.2 * ts["tau_cmd"][after, :, 0], rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize("case", CASES)
def test_observer_tracks_the_composite_disturbance(runs, case):
    met, ts, _ = runs[case]
    for name, v in met["vehicles"].items():
        assert max(v["observer_rms"]) < 1e-3, name
    # The disturbance is real (the paper's w(t) is O(1) m/s^2): the estimate is not trivially small.
    assert np.max(np.abs(ts["d_true"][ts["t"] > 10])) > 0.5
