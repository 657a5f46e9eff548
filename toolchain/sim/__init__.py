"""The networked testbed simulator behind `idtool simulate`."""

from .outputs import OUTPUT_SUFFIXES, write_outputs
from .scenarios import SCENARIO_NAMES, Attack, LoadEpisode, Scenario, parse_load, scenario
from .testbed import SimulationResult, TestbedProfile, sampled, simulate

__all__ = ["OUTPUT_SUFFIXES", "SCENARIO_NAMES", "Attack", "LoadEpisode", "Scenario", "SimulationResult",
           "TestbedProfile", "parse_load", "sampled", "scenario", "simulate", "write_outputs"]
