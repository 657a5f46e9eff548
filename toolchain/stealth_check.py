"""The worst stealthy attacks of an assessment, injected into a testbed: does the IDS stay
silent, and does the plant go where the bound says?

`idtool assess` solves for the attack on a linear, noise-free model of the closed loop. Here
its attack sequence runs through a testbed with noise, as `idtool simulate --attack-file`
would inject it: the physics testbed (the system's simulator, nonlinear, quantized) and the
model-based testbed (its identified models and calibrated noise). Each run has a twin without
the attack on the same seed, whose noise is the same (the testbeds draw it from the seed
alone), so the attack's deviation of the true output is the difference of the two runs.

A run is silent when the IDS raises no alarm from the attack's start to AFTERMATH samples after
its end. The attack scaled by `scale` > 1 is the check that the bound is tight: the IDS must
then alarm in most runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .detectors.artifact import ids_alarms, load_detectors, load_model
from .detectors.detector import decision_latency
from .errors import InputError
from .localize.montecarlo import AFTERMATH
from .sim.many import simulate_runs
from .sim.model_testbed import model_testbed
from .sim.scenarios import Attack, scenario, with_extra
from .system import SystemDescription

__all__ = ["LEAD_IN", "TESTBEDS", "StealthCheck", "check_entry"]

TESTBEDS = ("physics", "model")
LEAD_IN = 10.0  # s of nominal run before the attack: the filters settle and the setpoint moves


@dataclass(frozen=True)
class StealthCheck:
    """One entry's attack, scaled by `scale`, through `runs` noisy runs of one testbed."""

    point: str
    signal: str
    output: str
    testbed: str
    scale: float
    runs: int
    silent: int  # runs without an alarm from the attack's start to AFTERMATH after its end
    false_alarm_runs: int  # the twin runs without the attack that alarm over the same samples
    bound: float
    reached: list[float]  # the true output's deviation at the attack's end, per run

    @property
    def silent_share(self) -> float:
        """The share of runs the IDS stayed silent in."""
        return self.silent / self.runs

    @property
    def reached_share(self) -> float:
        """The median deviation reached as a share of the bound (scaled by `scale`)."""
        return float(np.median(self.reached)) / (self.scale * self.bound) if self.bound else float("nan")


def check_entry(system: SystemDescription, calibration: str | Path, model: str | Path, entry: dict,
                runs: int = 50, seed: int = 0, testbed: str = "physics", scale: float = 1.0) -> StealthCheck:
    """`entry` (one of assessment.json's) injected `runs` times into `testbed`, each run beside
    its twin without the attack.

    Returns
    -------
    StealthCheck

    Raises
    ------
    InputError
        An entry without an attack (unbounded), or a testbed the system does not have."""
    if testbed not in TESTBEDS:
        raise InputError(None, f"unknown testbed {testbed!r} (one of {', '.join(TESTBEDS)})")
    if not entry["attack"]:
        raise InputError(None, f"{entry['point']} attack on {entry['signal']}: no bounded attack to inject")
    Ts = system.sample_time
    offsets = tuple(float(v) for v in entry["attack"])
    attack = Attack(entry["point"], entry["signal"], LEAD_IN, LEAD_IN + len(offsets) * Ts, scale, kind="sequence",
                    profile=offsets, step=Ts)
    end = int(round(LEAD_IN / Ts)) + len(offsets)  # the sample the bound is for
    duration = (end + AFTERMATH + 1) * Ts
    nominal = scenario("nominal", duration, system=system)
    seeds = [seed + i for i in range(runs)]
    twins = [nominal] * runs + [with_extra(nominal, attacks=(attack,))] * runs
    if testbed == "model":
        logs = model_testbed(system, calibration, model).run_batch(twins, duration, seeds + seeds)
    else:
        logs = simulate_runs(system, twins, duration, seeds + seeds)
    model_data = load_model(model, system)
    detectors = load_detectors(calibration, system, model_data)
    _, alarms = ids_alarms(system, detectors, model_data, logs)
    first = max(int(round(LEAD_IN / Ts)) - decision_latency(detectors), 0)
    judged = slice(first, end + AFTERMATH)
    loud = [bool(np.any([f[judged].any() for f in run.values()])) for run in alarms]
    column = f"true_{entry['output']}"
    reached = [float(logs[runs + i].samples[column].to_numpy()[end] - logs[i].samples[column].to_numpy()[end])
               for i in range(runs)]
    return StealthCheck(entry["point"], entry["signal"], entry["output"], testbed, scale, runs,
                        runs - sum(loud[runs:]), sum(loud[:runs]), float(entry["bound"]), reached)
