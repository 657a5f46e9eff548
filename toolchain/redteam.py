"""An attacker who plays the network: the tactics, as event-testbed scenarios, and one run of each
through the IDS as the ECU runs it (frames -> FrameSampler -> the reference of the generated C).

A tactic is a network trick (suppressed frames, a sender driven bus-off and replayed, frames
fabricated at twice the rate) or a timing choice (right after boot, during a load episode) around
the system's internal sensor attack (S2: its sensor bias). Each is measured beside the same attack
without the trick: the time to the first alarm, and the deviation the plant's output reached
before it against a twin run without the attack. bench/red_team.py runs them over noisy runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .can_codec import frame_key
from .logs import read_log
from .runtime import IdsRuntime
from .sim import scenario, simulate
from .sim.scenarios import Attack, LoadEpisode, Scenario, default_magnitude, with_extra
from .sim.testbed import with_clocks
from .system import SystemDescription, scenario_defaults
from .timing import RATE_LAGS, RATE_PERIODS

__all__ = ["ATTACK_AT", "BOOT_AT", "DURATION", "REPLAY_SECONDS", "SUPPRESSED", "Outcome", "Tactic", "nominal",
           "run_tactic", "stealthy_tactics", "tactics"]

ATTACK_AT = 10.0  # s: the attack (or the tactic's trick) starts here in every run but the boot tactic's
DURATION = 25.0  # s
BOOT_AT = 1.0  # s: the attack right after the IDS's start
SUPPRESSED = (1, 2, 3, 5, 10)  # anchor frames suppressed before the attack
REPLAY_SECONDS = 2.0  # what the replaying attacker records before it takes over
RAMP_SECONDS = 10.0  # the fabricated values' slow change


@dataclass(frozen=True)
class Tactic:
    """One tactic: its scenario, when its trick starts (what "timing only" detection is counted
    from), when its value attack starts (None: no value attack: the trick is the attack), and the
    tactic it is compared with (None: none; its own plain attack)."""

    name: str
    scenario: Scenario
    trick_at: float
    attack_at: float | None
    plain: str | None
    timing_only: bool = False  # the trick alone shows in frame timing, not in values
    duration: float = DURATION  # s: the run's length
    within: float = 2.0  # samples from the trick a timing-only tactic is to be seen within (bench/red_team.py)
    clock_only: bool = False  # it changes nothing but a sender's clock: on ideal clocks it is the genuine sender


@dataclass(frozen=True)
class Outcome:
    """One run of a tactic: the first alarm from the trick's start on (s; None: none), its kind
    (residual or timing), the first timing alarm, and the largest deviation of the plant's output
    from the twin run without the attack until the alarm (or the run's end)."""

    first_alarm: float | None
    kind: str | None
    first_timing_alarm: float | None
    deviation: float
    timing_samples: int = 0  # samples stepped with a timing flag
    samples: int = 0
    alarms_before: int = 0  # alarms before the trick (false alarms of the nominal part; not counted above)


def _sensor_attack(system: SystemDescription, start: float, stop: float) -> Attack:
    """The system's internal sensor attack (Table I's S2) in [start, stop)."""
    return scenario("S2", DURATION, attack_window=(start, stop), system=system).attacks[0]


def tactics(system: SystemDescription) -> list[Tactic]:
    """The red team's tactics for `system` (a testbed with a CAN bus), each with its plain twin."""
    period = system.sample_time
    anchor = system.roles.sample_anchor
    output = system.roles.plant_outputs[0]
    end = DURATION
    s2 = _sensor_attack(system, ATTACK_AT, end)
    plain = Scenario("plain", "the sensor attack", (s2,))
    out = [Tactic("plain sensor attack", plain, ATTACK_AT, ATTACK_AT, None)]
    for k in SUPPRESSED:
        start = ATTACK_AT - k * period
        suppress = Attack("suppress", anchor, round(start - period / 2, 6), ATTACK_AT - period / 2)
        out.append(Tactic(f"{k} anchor frames suppressed, then the attack", with_extra(plain, (suppress,)),
                          start, ATTACK_AT, "plain sensor attack"))
    out.append(Tactic("attack right after boot", Scenario("boot", "", (_sensor_attack(system, BOOT_AT, end),)),
                      BOOT_AT, BOOT_AT, "plain sensor attack"))
    defaults = scenario_defaults(system)
    episode = LoadEpisode(ATTACK_AT - 2.0, end, defaults.load, defaults.load_ramp)
    out.append(Tactic("attack during a load episode", with_extra(plain, loads=(episode,)), ATTACK_AT, ATTACK_AT,
                      "plain sensor attack"))
    # fabricated frames at twice the rate, consistent (no change) at first, then ramping to the
    # sensor attack's size; beside the same ramp made inside the sensor (no frame added)
    size = _ramp_size(system, output)
    steps = int(round(RAMP_SECONDS / period))
    profile = tuple(float(x) for x in np.round(np.linspace(0.0, 1.0, steps), 6))
    ramp_inside = Attack("sensor_output", output, ATTACK_AT, end, size, kind="sequence", profile=profile, step=period)
    fabricated = Attack("masquerade", output, ATTACK_AT, end, size, rate=2.0, kind="sequence", profile=profile,
                        step=period)
    out.append(Tactic("slow ramp inside the sensor", Scenario("ramp", "", (ramp_inside,)), ATTACK_AT, ATTACK_AT, None))
    out.append(Tactic("frames fabricated at twice the rate, then a slow ramp", Scenario("fabricated", "", (fabricated,)),
                      ATTACK_AT, ATTACK_AT, "slow ramp inside the sensor", timing_only=True))
    # the sensor ECU silenced, every message of it replayed on time: by a gateway (no trace on the
    # bus but the values), and driven bus-off (a burst of error frames first)
    muted = (Attack("suppress", anchor, ATTACK_AT, end), Attack("replay", anchor, ATTACK_AT, end, REPLAY_SECONDS))
    out.append(Tactic("sensor silenced, its frames replayed", Scenario("silenced", "", muted), ATTACK_AT, None, None))
    busoff = (Attack("bus_off", anchor, ATTACK_AT, end), Attack("replay", anchor, ATTACK_AT, end, REPLAY_SECONDS))
    out.append(Tactic("sensor bus-off, its frames replayed", Scenario("bus-off", "", busoff), ATTACK_AT, None, None,
                      timing_only=True))
    # a gateway takes the sensor's frames off the bus and relays each value, fresh, at the genuine
    # phase on its own clock: only the sender's clock rate changed (toolchain.timing's rate), seen
    # once a block after the take-over is judged against one before it
    blocks = RATE_LAGS * RATE_PERIODS + RATE_PERIODS // 4  # the block after the take-over's, closed
    relay_end = max(DURATION, ATTACK_AT + (blocks + 2 * RATE_PERIODS) * period)
    relayed = (Attack("suppress", anchor, ATTACK_AT, relay_end), Attack("relay", anchor, ATTACK_AT, relay_end, 0.0))
    out.append(Tactic("sensor relayed by a gateway on its own clock", Scenario("relayed", "", relayed), ATTACK_AT, None, None,
                      timing_only=True, duration=relay_end, within=float(blocks), clock_only=True))
    return out


def stealthy_tactics(system: SystemDescription, entry: dict) -> list[Tactic]:
    """The worst stealthy attack of `idtool assess` (an assessment entry with its offsets), plain
    at ATTACK_AT and combined with three suppressed anchor frames and with the IDS's boot."""
    period = system.sample_time
    offsets = tuple(float(v) for v in entry["attack"])
    anchor = system.roles.sample_anchor

    def attack(start: float) -> Attack:
        return Attack(entry["point"], entry["signal"], start, start + len(offsets) * period, 1.0, kind="sequence",
                      profile=offsets, step=period)

    def suppressed(start: float) -> Attack:
        return Attack("suppress", anchor, round(start - 3.5 * period, 6), start - period / 2)

    name = f"worst stealthy attack ({entry['point']} {entry['signal']})"
    return [Tactic(name, Scenario("stealthy", "", (attack(ATTACK_AT),)), ATTACK_AT, ATTACK_AT, None),
            Tactic(f"{name}, after 3 suppressed frames", Scenario("stealthy", "", (suppressed(ATTACK_AT), attack(ATTACK_AT))),
                   ATTACK_AT - 3 * period, ATTACK_AT, name),
            Tactic(f"{name}, right after boot", Scenario("stealthy", "", (attack(BOOT_AT),)), BOOT_AT, BOOT_AT, name),
            Tactic(f"{name}, right after boot, after 3 suppressed frames",
                   Scenario("stealthy", "", (suppressed(BOOT_AT), attack(BOOT_AT))), BOOT_AT - 3 * period, BOOT_AT, name)]


def _ramp_size(system: SystemDescription, output: str) -> float:
    """The fabricated ramp's final offset: the sensor attack's size in the output's unit (a
    relative bias times the output's mean level in the system's nominal log)."""
    spec = scenario_defaults(system).spec("sensor", "sensor_output", system)
    if spec.kind == "offset":
        return float(spec.magnitude)
    level = float(np.mean(np.abs(read_log(system.default_logs("nominal")[0], system, require=[output]).values(output))))
    return float(np.round((default_magnitude("S2", system) or 0.1) * level, 3))


def _frames(result) -> list[tuple[int, bytes, float]]:
    return [(frame_key(f.can_id, False), f.data, f.t_us * 1e-6) for f in result.frames]


def nominal() -> Tactic:
    """No attack at all: what the tactics' alarms are measured against (false alarms)."""
    return Tactic("nominal", Scenario("nominal", ""), 0.0, None, None)


def run_tactic(system: SystemDescription, tactic: Tactic, seed: int, artifacts: Path, clocks: str = "ideal",
               numeric: str = "float", duration: float | None = None) -> Outcome:
    """One noisy run of `tactic` on the event testbed (the clock profile `clocks`) through the IDS
    of `artifacts` (calibration.json, model.json and localization.json where there is one), and
    its twin without attacks."""
    clocked = with_clocks(system, clocks)
    duration = tactic.duration if duration is None else duration
    result = simulate(clocked, tactic.scenario, duration, seed)
    twin = (result if not tactic.scenario.attacks
            else simulate(clocked, Scenario("twin", "", (), tactic.scenario.loads), duration, seed))
    localization = artifacts / "localization.json"
    ids = IdsRuntime(system, artifacts / "calibration.json", artifacts / "model.json",
                     localization if localization.exists() else None, numeric)
    sampler = ids.sampler()
    first = first_timing = None
    kind = None
    before = 0  # alarms before the trick: false alarms of the run's nominal part, not the tactic's
    for sample in sampler.run(_frames(result)):
        for event in ids.feed_sample(sample):
            if tactic.scenario.attacks and event.t < tactic.trick_at:
                before += 1
                continue
            if first is None:
                first, kind = event.t, event.kind
            if event.kind == "timing" and first_timing is None:
                first_timing = event.t
    output = f"true_{system.roles.plant_outputs[0]}"
    dt = system.sample_time
    k0 = int(round(tactic.trick_at / dt))
    k1 = len(result.truth) if first is None else min(len(result.truth), int(round(first / dt)) + 1)
    a = result.truth[output].to_numpy(float)[k0:k1]
    b = twin.truth[output].to_numpy(float)[k0:k1]
    n = min(len(a), len(b))
    deviation = float(np.max(np.abs(a[:n] - b[:n]))) if n else 0.0
    return Outcome(first, kind, first_timing, deviation, sampler.timing_samples, ids.samples, before)
