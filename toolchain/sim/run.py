"""Which testbed simulates a system (`[simulator] model` of its description): the DC motor's
(sim/testbed.py, the default) or lane keeping's (sim/lane_keeping.py)."""

from __future__ import annotations

import numpy as np

from ..system import SystemDescription
from . import lane_keeping
from .scenarios import Scenario
from .testbed import SimulationResult, Testbed

__all__ = ["reference_models", "simulate"]


def _testbed_module(system: SystemDescription):
    """The module of the system's testbed (`[simulator] model`): None for the DC motor's, the
    default (its profile names the models it knows when given another)."""
    return lane_keeping if system.simulator.get("model") == "lane_keeping" else None


def simulate(system: SystemDescription, scenario: Scenario, duration: float, seed: int = 0) -> SimulationResult:
    """Run the system's testbed for `duration` seconds; same inputs and seed -> identical result."""
    module = _testbed_module(system)
    testbed = module.LaneKeepingTestbed if module is not None else Testbed
    return testbed(system, scenario, duration, seed).run()


def reference_models(system: SystemDescription) -> dict[str, tuple[np.ndarray, ...]]:
    """The testbed's own linear models per loop (A, B, C, D) where it has them in closed form:
    what identification from its logs is judged against. The DC-motor testbed has none (its
    encoder and anti-windup make the sampled loops only approximately linear)."""
    module = _testbed_module(system)
    return module.reference_models(system) if module is not None else {}
