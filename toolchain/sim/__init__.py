"""The networked testbed simulator behind `idtool simulate`."""

from .outputs import OUTPUT_SUFFIXES, write_outputs
from .run import reference_models, simulate
from .scenarios import SCENARIO_NAMES, Attack, LoadEpisode, Scenario, parse_load, scenario
from .testbed import SimulationResult, TestbedProfile, sampled

__all__ = ["OUTPUT_SUFFIXES", "SCENARIO_NAMES", "Attack", "LoadEpisode", "Scenario", "SimulationResult",
           "TestbedProfile", "parse_load", "reference_models", "sampled", "scenario", "simulate", "write_outputs"]
