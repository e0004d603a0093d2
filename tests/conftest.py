from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
#: Seconds after which a wait on a subprocess (or on something it should do) means a hang. A bound on
#: what must not happen, never a speed: a loaded 2-core machine runs these waits 10-20x slower.
HANG_S = 300.0


def leaves(node, path: str = ""):
    """``(key path, value)`` of every scalar of a resolved scenario: ``("vehicles[0].eta0[1]", 3.0)``."""
    if isinstance(node, dict):
        for k, v in node.items():
            yield from leaves(v, f"{path}.{k}" if path else k)
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from leaves(v, f"{path}[{i}]")
    else:
        yield path, node


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


def short(name: str, duration: float) -> dict:
    """A shipped scenario, resolved, with a shorter duration."""
    from auvform_mj.config import scenario

    scn = scenario.load(SCENARIOS / f"{name}.toml").to_dict()
    scn["scenario"]["duration"] = duration
    return scn


def batch_variants(duration: float, faults: list | None = None) -> list[dict]:
    """Four resolved scenarios for batched runs, different in gains, model scale, disturbance, path (so the
    paths' batch form), vehicle model, thrust limit, current and sensor noise; ``faults``: ``faults.events``
    of every one (else each scenario's own)."""
    from auvform_mj.config import scenario

    out = []
    for i, case in enumerate(("paper_case1", "paper_case2", "paper_case3", "paper_case2")):
        s = short(case, duration)
        if faults is not None:
            s["faults"]["events"] = faults
        s["controller"]["lambda4"] = 2.0 + 0.25 * i
        s["observer"]["gamma1"] = 2.0 + 0.5 * i
        s["uncertainty"]["nominal_scale"] = 0.8 + 0.05 * i
        s["disturbance"]["x"][0]["sin"] = 2.0 - 0.3 * i
        if i == 3:  # another vehicle model, another path, a current, noise and a thrust limit
            for v in s["vehicles"]:
                v["model"] = "remus100_virtual_sway"
                v["thrust_limit"] = [300.0, 400.0, 80.0]
            s["leader_path"]["x"] = [{"cos": 15.0, "omega": 0.05}]
            s["disturbance"]["current"] = [0.2, -0.1]
            s["sensors"]["velocity_noise"] = [1e-5, 1e-5, 1e-5]
            s["scenario"]["seed"] = 7
        out.append(scenario.resolve(s))
    return out


def default_sigint() -> None:
    """``preexec_fn`` for children that a test interrupts: SIGINT back to its default.

    A child inherits an ignored SIGINT (some library in the test process may have
    left it so), and Python then installs no KeyboardInterrupt handler at all.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture
def no_simulation(monkeypatch) -> list:
    """Refusals that must come before any simulating: a run or a sweep that simulates anyway raises
    (and the calls it made are in the returned list). Structural, where a wall-clock bound would
    neither tell a 1 s compiled run from a refusal nor hold on a loaded machine."""
    from auvform_mj.sim import simulate as simulate_mod
    from auvform_mj.sweeps import sweep as sweep_mod

    calls: list = []

    def refuse(what):
        def called(*args, **kwargs):
            calls.append(what)
            raise AssertionError(f"{what} was called: the refusal did not come first")

        return called

    monkeypatch.setattr(simulate_mod, "simulate", refuse("simulate"))
    monkeypatch.setattr(sweep_mod, "_execute", refuse("the sweep's execution"))
    return calls


@pytest.fixture
def closed_workers(monkeypatch) -> list:
    """The processes of every sweep WorkerPool closed during the test, in order (their exit codes set)."""
    from auvform_mj.sweeps.workers import WorkerPool

    procs: list = []
    close = WorkerPool.close

    def spy(self, now=False):
        procs.extend(w.proc for w in self.workers)
        close(self, now)

    monkeypatch.setattr(WorkerPool, "close", spy)
    return procs
