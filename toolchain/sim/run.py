"""Which testbed simulates a system (`[simulator] model` of its description): the DC motor's
(sim/testbed.py, the default) or lane keeping's (sim/lane_keeping.py)."""

from __future__ import annotations

import os

import numpy as np

from ..errors import InputError
from ..system import SystemDescription
from . import lane_keeping
from .scenarios import Scenario
from .testbed import SimulationResult, Testbed

__all__ = ["BYTES_PER_SAMPLE", "check_run", "reference_models", "simulate"]

# what a run holds per sample (its frames and signals; measured: a 600 s DC-motor run of 12,000
# samples took 53 MB more than a 60 s one); a run that would take more than half the memory free
# is refused before it starts
BYTES_PER_SAMPLE = 5_000


def _testbed_module(system: SystemDescription):
    """The module of the system's testbed (`[simulator] model`): None for the DC motor's, the
    default (its profile names the models it knows when given another)."""
    return lane_keeping if system.simulator.get("model") == "lane_keeping" else None


def check_run(system: SystemDescription, scenario: Scenario, duration: float, windows: bool = False) -> None:
    """Refuse, before anything is allocated, a run that cannot hold what it is asked for: a
    duration that is not finite and positive or beyond the memory free, and (with `windows`: a
    user's run) an attack or a load episode that starts outside it (a log without it)."""
    if not np.isfinite(duration) or duration <= 0:
        raise InputError("--duration", f"{duration!r}: a run lasts a finite, positive time")
    samples = duration / system.sample_time
    free = _free_memory()
    if free is not None and samples * BYTES_PER_SAMPLE > free / 2:
        raise InputError("--duration", f"{duration:g} s is {samples:.3g} samples of {system.sample_time * 1e3:g} ms, about "
                                       f"{samples * BYTES_PER_SAMPLE / 2**30:.3g} GiB, beyond half the memory free "
                                       f"({free / 2**30:.3g} GiB): simulate a shorter run")
    if not windows:
        return
    for attack in scenario.attacks:
        if not (np.isfinite(attack.start) and 0 <= attack.start < duration):
            raise InputError("--attack-window", f"the attack on {attack.signal} starts at {attack.start!r} s, outside the "
                                                f"run (0 to {duration:g} s): the log would hold no attack")
    for load in scenario.loads:
        if not (np.isfinite(load.start) and 0 <= load.start < duration):
            raise InputError("--load", f"a load episode starts at {load.start!r} s, outside the run (0 to {duration:g} s)")


def _free_memory() -> float | None:
    """Bytes of memory free (available) on this machine; None where the system does not say."""
    try:
        return float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (ValueError, OSError, AttributeError):
        return None


def simulate(system: SystemDescription, scenario: Scenario, duration: float, seed: int = 0) -> SimulationResult:
    """Run the system's testbed for `duration` seconds; same inputs and seed -> identical result."""
    check_run(system, scenario, duration)
    module = _testbed_module(system)
    testbed = module.LaneKeepingTestbed if module is not None else Testbed
    return testbed(system, scenario, duration, seed).run()


def reference_models(system: SystemDescription) -> dict[str, tuple[np.ndarray, ...]]:
    """The testbed's own linear models per loop (A, B, C, D) where it has them in closed form:
    what identification from its logs is judged against. The DC-motor testbed has none (its
    encoder and anti-windup make the sampled loops only approximately linear)."""
    module = _testbed_module(system)
    return module.reference_models(system) if module is not None else {}
