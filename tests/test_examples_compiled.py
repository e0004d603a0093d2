"""examples/compiled_controller.py: a law that is not built in, run compiled through its kernel (issue 17).

The example's PID has a kernel (``auvform_mj.laws.kernel``) with an integral as its state. Its kernel
does what its NumPy ``compute`` does, operation for operation, and both see the same observer: the
two engines differ only where NumPy's SIMD ``pow`` in the paper's observer differs from the C
library's by an ulp (tests/test_compiled.py), which over 2 s keeps positions within ~1e-15 m and the
control within ~1e-12 of its scale. The tolerances below (1e-9 m, 1e-6 of the control's scale, the
ones test_compiled.py gives a whole run) sit far above that and far below what the law's integral
changes (checked: dropping it moves both by more than 1e3 times the tolerance).
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import HANG_S, ROOT

pytest.importorskip("numba")

import auvform_mj as af  # noqa: E402
from auvform_mj.laws.kernel import why_python  # noqa: E402

sys.path.insert(0, str(ROOT / "examples"))
import compiled_controller as example  # noqa: E402

ETA_TOL, U_RTOL = 1e-9, 1e-6


@pytest.fixture(scope="module")
def scn():
    return af.load("paper_case1", {"scenario.duration": 2.0})


@pytest.fixture(scope="module")
def compiled(scn):
    return af.simulate(scn, controller=example.PID(), engine="compiled")


def gaps(a: af.Run, b: af.Run) -> tuple[float, float]:
    """Largest difference in ``eta`` (m) and in ``u`` relative to its largest value."""
    u = np.max(np.abs(a.series["u"]))
    return float(np.max(np.abs(a.series["eta"] - b.series["eta"]))), float(
        np.max(np.abs(a.series["u"] - b.series["u"])) / u
    )


def test_the_example_law_has_a_kernel_and_one_without_it_does_not(scn):
    assert why_python(example.PID(), "controller") is None

    class NoKernel(example.PID):
        kernel = None

    assert "has no compiled kernel" in why_python(NoKernel(), "controller")
    with pytest.raises(ValueError, match="engine 'compiled'"):
        af.simulate(scn, controller=NoKernel(), engine="compiled")


def test_the_compiled_kernel_agrees_with_the_numpy_law(scn, compiled):
    python = af.simulate(scn, controller=example.PID(), engine="python")
    assert compiled.diverged is None and python.diverged is None
    eta, u = gaps(compiled, python)
    assert eta <= ETA_TOL and u <= U_RTOL, (eta, u)
    # The integral matters at this tolerance: the same law without it is far outside.
    pd = af.simulate(scn, controller=example.PID(example.PIDGains(ki=0.0)), engine="compiled")
    eta, u = gaps(compiled, pd)
    assert eta > 1e3 * ETA_TOL and u > 1e3 * U_RTOL, (eta, u)


def test_each_run_starts_from_a_zero_integral(scn, compiled):
    """The compiled loop asks for a fresh Kernel (state z = 0) at each run: one law object, two runs, same numbers."""
    law = example.PID()
    first, second = (af.simulate(scn, controller=law, engine="compiled") for _ in range(2))
    np.testing.assert_array_equal(first.series["u"], second.series["u"])
    np.testing.assert_array_equal(first.series["u"], compiled.series["u"])


@pytest.mark.slow
def test_the_example_script_runs():
    proc = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "compiled_controller.py"), "--duration", "1.5", "--repeat", "1"],
        capture_output=True,
        text=True,
        timeout=HANG_S,
    )
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("PID settles in ") and lines[0].endswith(" s in NumPy"), proc.stdout
    ratio = [ln for ln in lines if ln.startswith("compiled loop ")]
    assert len(ratio) == 1 and float(ratio[0].rsplit(" ", 1)[1]) > 0, proc.stdout  # a number; no speed asserted
