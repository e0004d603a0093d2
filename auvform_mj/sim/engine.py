"""Which loop runs a setup: the compiled one (:mod:`auvform_mj.sim.compiled`) or the NumPy one
(:class:`~auvform_mj.sim.loop.Loop`), and the one call that runs it.

Both loops are :class:`~auvform_mj.sim.loop.Loop` objects with the same step order, advanced by the same
:meth:`~auvform_mj.sim.loop.Loop.advance`: a whole run (:meth:`~auvform_mj.sim.loop.Loop.run`), a batch of
formations (the same, over all their vehicles) and the Gymnasium environment (:mod:`auvform_mj.gym`) all
call it. ``engine="auto"`` (the default) runs the compiled loop whenever both laws have a compiled kernel
(:mod:`auvform_mj.laws.kernel`: every built-in law, and any plug-in that brings one) and the setup is one
it compiles, and the NumPy loop otherwise, saying once per process why; ``engine="python"`` (or the
environment variable ``AUVFORM_ENGINE=python``) always takes the NumPy loop; ``engine="compiled"``
refuses to fall back.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence

from auvform_mj.laws.protocols import Controller, Observer
from auvform_mj.sim.loop import Loop, Progress
from auvform_mj.sim.recording import ALL_SERIES, Recording, Sink
from auvform_mj.sim.setup import Setup

ENGINES = ("auto", "compiled", "python")

log = logging.getLogger("auvform_mj")
_said: set[str] = set()


def say_once(message: str) -> None:
    """Log ``message`` as a warning the first time this process sees it."""
    if message not in _said:
        _said.add(message)
        log.warning(message)


def select(controller, observer, engine: str | None = "auto", setup: Setup | None = None) -> type[Loop]:
    """The loop class to run ``setup`` with these laws.

    Raises:
        ValueError: an unknown ``engine``, or ``"compiled"`` where it cannot run.
    """
    engine = engine or "auto"
    if engine == "auto":
        engine = os.environ.get("AUVFORM_ENGINE", "auto") or "auto"
    if engine not in ENGINES:
        raise ValueError(f"engine {engine!r}: expected one of {', '.join(ENGINES)}")
    if engine == "python":
        return Loop
    from auvform_mj.sim import compiled

    why = compiled.unsupported(controller, observer, setup) or compiled.toolchain() or compiled.fin_blas(setup)
    if why is None:
        from auvform_mj.core.jit import CACHE_NOTE

        if CACHE_NOTE:
            say_once(CACHE_NOTE)
    if why is not None:
        if engine == "compiled":
            raise ValueError(f"engine 'compiled': {why}")
        say_once(f"auvform_mj: {why}: this loop runs in NumPy (the same results, tens of times slower)")
        return Loop
    from auvform_mj.sim.compiled.loop import CompiledLoop

    return CompiledLoop


def prepare(
    setup: Setup, controller: Controller, observer: Observer, keys: Sequence[str] = ALL_SERIES, engine: str = "auto"
) -> Loop:
    """The loop :func:`run_setup` runs, built and not stepped: the engine chosen, every stage made,
    the recording allocated and (compiled) the setup packed, nothing compiled.
    ``auvform check`` builds it too (:mod:`auvform_mj.sim.preflight`), so it fails where a run would."""
    return select(controller, observer, engine, setup)(setup, controller, observer, keys)


def run_setup(
    setup: Setup,
    controller: Controller,
    observer: Observer,
    progress: Progress | None = None,
    sinks: Sequence[Sequence[Sink]] = (),
    keys: Sequence[str] = ALL_SERIES,
    engine: str = "auto",
) -> list[Recording]:
    """Run a built setup with the given laws; one :class:`Recording` per formation.

    ``sinks`` holds one list of sinks per formation (or is empty); ``engine`` as :func:`select`.
    """
    sinks = list(sinks) or [[] for _ in setup.scenarios]
    return prepare(setup, controller, observer, keys, engine).run(progress, sinks)
