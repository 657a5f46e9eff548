"""Attacks, load disturbances and the paper's scenarios S1-S13 (Table I), by name.

An :class:`Attack` is one primitive with a start, a stop and a magnitude (default: a bias of
+10 % of the signal's current value). Internal attacks modify a value inside an ECU; the
masquerade (external) attack is an extra node injecting frames under another ECU's id. A
:class:`Scenario` composes any number of attacks with a load-torque profile.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import InputError

# Where an internal attack modifies a value, and what the paper calls it (target, class).
ATTACK_POINTS = {
    "sensor_output": ("sensor", "internal"),  # at the sensor ECU, before transmission
    "controller_input": ("controller", "internal"),  # at the controller ECU, after reception
    "controller_output": ("controller", "internal"),  # at the controller ECU, before sending
    "actuator_input": ("actuator", "internal"),  # at the actuator ECU, before applying
    "masquerade": (None, "external"),  # an attacker node injecting frames; target = victim
}


@dataclass(frozen=True)
class Attack:
    """Bias `signal` by `magnitude` (relative: v * (1 + magnitude)) at `point` in [start, stop)."""

    point: str
    signal: str
    start: float
    stop: float
    magnitude: float = 0.10
    rate: float | None = None  # masquerade frames per period; None: the platform's injection_rate

    def active(self, t: float) -> bool:
        return self.start <= t < self.stop

    def apply(self, value: float) -> float:
        return value * (1.0 + self.magnitude)

    def target_and_class(self, victim_role: str) -> tuple[str, str]:
        target, klass = ATTACK_POINTS[self.point]
        return (target or victim_role), klass


@dataclass(frozen=True)
class LoadEpisode:
    """Load torque `torque` (N m) on the shaft in [start, stop), with linear ramps of `ramp` s."""

    start: float
    stop: float
    torque: float
    ramp: float = 0.0

    def at(self, t: np.ndarray) -> np.ndarray:
        """Torque at each time of t (s)."""
        t = np.asarray(t, float)
        out = np.where((t < self.start) | (t >= self.stop + self.ramp), 0.0, self.torque)
        if self.ramp > 0:
            rising = (t >= self.start) & (t < self.start + self.ramp)
            falling = (t >= self.stop) & (t < self.stop + self.ramp)
            out = np.where(falling, self.torque * (1.0 - (t - self.stop) / self.ramp), out)
            out = np.where(rising, self.torque * (t - self.start) / self.ramp, out)  # first, as ramps overlap
        return out


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    attacks: tuple[Attack, ...] = ()
    loads: tuple[LoadEpisode, ...] = ()
    mode: str = "closed_loop"  # or "open_loop": controller bypassed, PWM excitation sent instead
    setpoints: tuple[tuple[float, float], ...] | None = None  # (time, value) steps; None: from the seed
    excitation: tuple[tuple[float, float], ...] | None = None  # open loop: (time, PWM) steps; None: from the seed

    def load_torque(self, t: np.ndarray) -> np.ndarray:
        """Total load torque (N m) at each time of t (s)."""
        total = np.zeros(np.shape(t))
        for ep in self.loads:
            total = total + ep.at(t)
        return total


DEFAULT_DURATION = 30.0
DEFAULT_LOAD_TORQUE = 0.4  # N m: 1 A more current, 45 rpm less speed open-loop


def _window(duration: float) -> tuple[float, float]:
    """Default attack window: from 1/3 to 2/3 of the run."""
    return round(duration / 3.0, 3), round(2.0 * duration / 3.0, 3)


def _load_window(duration: float) -> LoadEpisode:
    """Default load episode: from 1/6 to 5/6 of the run, so it covers the attack window."""
    return LoadEpisode(round(duration / 6.0, 3), round(5.0 * duration / 6.0, 3), DEFAULT_LOAD_TORQUE, ramp=0.5)


# The base attack of each odd/even pair of Table I; the "with load" twin adds S1's load.
_TABLE_I = {
    "S2": ("Speed measurements biased at the sensor ECU before transmission", "sensor_output", "speed"),
    "S4": ("Biased speed measurements injected into the network by an attacker's ECU", "masquerade", "speed"),
    "S6": ("Actuation commands biased at the actuator ECU before driving the motor", "actuator_input", "pwm"),
    "S8": ("Biased actuation commands injected into the network by an attacker's ECU", "masquerade", "pwm"),
    "S10": ("Sensor measurements biased at the controller ECU after reception", "controller_input", "speed"),
    "S12": ("Actuation commands biased at the controller ECU before sending", "controller_output", "pwm"),
}
SCENARIO_NAMES = ("nominal", "openloop", "S1", "S2", "S3", "S4", "S5", "S6", "S7", "S8", "S9",
                  "S10", "S11", "S12", "S13")


def scenario(name: str, duration: float = DEFAULT_DURATION, magnitude: float = 0.10,
             attack_window: tuple[float, float] | None = None) -> Scenario:
    """The named scenario for a run of `duration` seconds."""
    start, stop = attack_window or _window(duration)
    if name == "nominal":
        return Scenario("nominal", "Closed loop, setpoint changes, no load, no attack")
    if name == "openloop":
        return Scenario("openloop", "Controller bypassed: multi-level PWM excitation for identification",
                        mode="open_loop")
    if name == "S1":
        return Scenario("S1", "Motor shaft loaded", loads=(_load_window(duration),))
    number = int(name[1:]) if name[:1] == "S" and name[1:].isdigit() else 0
    if 2 <= number <= 13:
        base = f"S{number - (number % 2 == 1)}"
        text, point, signal = _TABLE_I[base]
        attack = Attack(point, signal, start, stop, magnitude)
        if number % 2 == 1:
            return Scenario(name, f"Combination of S1 and {base}: {text}", (attack,), (_load_window(duration),))
        return Scenario(name, text, (attack,))
    raise InputError(None, f"unknown scenario {name!r} (known: {', '.join(SCENARIO_NAMES)})", None)


def with_extra(base: Scenario, attacks: tuple[Attack, ...] = (), loads: tuple[LoadEpisode, ...] | None = None) -> Scenario:
    """Compose: add attacks to a scenario, or replace its load profile."""
    return replace(base, attacks=base.attacks + tuple(attacks),
                   loads=base.loads if loads is None else tuple(loads))


def parse_load(text: str) -> LoadEpisode:
    """``START:STOP:TORQUE[:RAMP]`` in seconds and N m, as given to ``--load``."""
    parts = text.split(":")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (3, 4):
        raise InputError("--load", f"expected START:STOP:TORQUE[:RAMP], got {text!r}")
    episode = LoadEpisode(*values)
    if episode.stop <= episode.start or episode.ramp < 0:
        raise InputError("--load", f"need START < STOP and RAMP >= 0, got {text!r}")
    return episode
