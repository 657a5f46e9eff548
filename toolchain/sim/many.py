"""Many runs of the DC-motor testbed at once, the fastest way that gives the event simulator's
logs bit for bit: the lockstep of one period's sequence (batch.py) where the runs keep to it
(ideal clocks), else each run on its own calendar (event_batch.py), else one by one."""

from __future__ import annotations

from ..logs import SampledLog
from ..system import SystemDescription
from .batch import BatchTestbed, Unsupported, supports
from .event_batch import MIN_RUNS, EventBatch
from .run import simulate
from .scenarios import Scenario
from .testbed import sampled

__all__ = ["simulate_batch", "simulate_runs"]


def simulate_batch(system: SystemDescription, scenarios: list[Scenario], duration: float,
                   seeds: list[int]) -> list[SampledLog]:
    """`sampled(simulate(system, s, duration, seed))` for each (s, seed), in one run of many:
    the lockstep of one period's sequence where the runs' timing keeps to it (ideal clocks),
    else each run on its own calendar (event_batch.py, any clocks); raises Unsupported where
    neither reproduces the event simulator exactly."""
    try:
        return BatchTestbed(system, scenarios, duration, seeds).run()
    except Unsupported as lockstep:
        if len(scenarios) < MIN_RUNS:
            raise Unsupported(f"{lockstep}; fewer than {MIN_RUNS} runs on their own calendars go faster one by one")
        return EventBatch(system, scenarios, duration, seeds).run()


def simulate_runs(system: SystemDescription, scenarios: list[Scenario], duration: float,
                  seeds: list[int]) -> list[SampledLog]:
    """`sampled(simulate(system, s, duration, seed))` for each (s, seed): in one lockstep run
    where the batch reproduces them, else one by one (the same logs either way)."""
    if all(supports(system, s) is None for s in scenarios):
        try:
            return simulate_batch(system, scenarios, duration, seeds)
        except Unsupported:
            pass
    return [sampled(simulate(system, s, duration, seed)) for s, seed in zip(scenarios, seeds)]
