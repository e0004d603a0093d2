from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(scope="session")
def root() -> Path:
    return ROOT


def short(name: str, duration: float) -> dict:
    """A shipped scenario, resolved, with a shorter duration."""
    from auvform_mj.config import scenario

    scn = scenario.load(SCENARIOS / f"{name}.toml").to_dict()
    scn["scenario"]["duration"] = duration
    return scn


def default_sigint() -> None:
    """``preexec_fn`` for children that a test interrupts: SIGINT back to its default.

    A child inherits an ignored SIGINT (some library in the test process may have
    left it so), and Python then installs no KeyboardInterrupt handler at all.
    """
    import signal

    signal.signal(signal.SIGINT, signal.SIG_DFL)
