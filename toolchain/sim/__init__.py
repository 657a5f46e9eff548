"""The networked testbed simulator behind `idtool simulate`.

Its names are loaded from their modules on first use (PEP 562), so that a module that needs only
the scenarios' data (toolchain.sim.scenarios: Table I, the attack points) does not load the
simulators with them.
"""

from __future__ import annotations

from ..lazy import lazy_names

_HOME = {"OUTPUT_SUFFIXES": "outputs", "write_outputs": "outputs", "reference_models": "run", "simulate": "run",
         "SCENARIO_NAMES": "scenarios", "Attack": "scenarios", "LoadEpisode": "scenarios", "Scenario": "scenarios",
         "parse_load": "scenarios", "scenario": "scenarios", "SimulationResult": "testbed", "TestbedProfile": "testbed",
         "sampled": "testbed"}

__all__ = sorted(_HOME)
__getattr__ = lazy_names(__name__, _HOME)
