"""The simulated attacks calibrate judges its options on: the one module of calibration that
reaches the simulator (a system without a testbed simulator is calibrated without them)."""

from __future__ import annotations

import numpy as np

from ..logs import SampledLog
from ..sim import sampled, scenario, simulate
from ..sim.many import simulate_runs
from ..sim.scenarios import default_magnitude, scenarios_attacking_at
from ..system import SystemDescription

__all__ = ["SMALL_ATTACK_SHARE", "WINDOW_TRIAL_DURATION", "WINDOW_TRIAL_RUNS", "WINDOW_TRIAL_SCENARIOS", "attack_logs",
           "small_attack", "window_trial_logs"]

SMALL_ATTACK_SHARE = 0.3  # the "small" S2 bias the optional CUSUM is shown on: 30 % of the default
# the internal attacks at the sensor and at the actuator, without and with load: what a plant residual is there for
WINDOW_TRIAL_SCENARIOS = scenarios_attacking_at("sensor_output", "actuator_input")
WINDOW_TRIAL_RUNS = 24
WINDOW_TRIAL_DURATION = 24.0  # s


def small_attack(system: SystemDescription) -> float:
    """The small S2 bias (0.03 = 3 % for the DC motor's +10 %), printed to 6 digits."""
    return float(f"{SMALL_ATTACK_SHARE * default_magnitude('S2', system):.6g}")


def attack_logs(system: SystemDescription, seed: int) -> dict[str, SampledLog]:
    """Simulated S2 (internal sensor attack), S3 (the same under load) and a small S2 (+3 %)."""
    logs = {name: sampled(simulate(system, scenario(name, 30.0, system=system), 30.0, seed + 1000))
            for name in ("S2", "S3")}
    small = small_attack(system)
    logs["S2_small"] = sampled(simulate(system, scenario("S2", 30.0, magnitude=small, system=system), 30.0, seed + 1000))
    return logs


def window_trial_logs(system: SystemDescription, seed: int) -> dict[str, list[SampledLog]]:
    """WINDOW_TRIAL_RUNS runs of each of WINDOW_TRIAL_SCENARIOS (the internal attacks a plant
    residual is there for), their magnitudes within +-30 % of the default and their starts
    spread over 6 s: one run per attack decides too little between statistics a sample apart."""
    rng = np.random.default_rng(seed + 2000)
    out = {}
    for name in WINDOW_TRIAL_SCENARIOS:
        default = default_magnitude(name, system) or 0.10
        scens, seeds = [], []
        for _ in range(WINDOW_TRIAL_RUNS):
            start = float(np.round(rng.uniform(7.0, 13.0), 2))
            scens.append(scenario(name, WINDOW_TRIAL_DURATION, magnitude=float(np.round(default * rng.uniform(0.7, 1.3), 4)),
                                  attack_window=(start, start + 10.0), system=system))
            seeds.append(int(rng.integers(2 ** 31)))
        out[name] = simulate_runs(system, scens, WINDOW_TRIAL_DURATION, seeds)
    return out
