"""Attacks, load disturbances and the paper's scenarios S1-S13 (Table I), by name.

An :class:`Attack` is one primitive with a start, a stop and a magnitude (default: a bias of
+10 % of the signal's current value). Internal attacks modify a value inside an ECU; the
masquerade (external) attack is an extra node injecting frames under another ECU's id. A
:class:`Scenario` composes any number of attacks with a load-torque profile.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..system import ScenarioDefaults, SystemDescription, scenario_defaults

__all__ = ["ATTACK_FILE_COLUMNS", "ATTACK_POINTS", "DEFAULT_DURATION", "NETWORK_POINTS", "SCENARIO_NAMES", "Attack",
           "LoadEpisode", "Scenario", "attack_file_text", "attack_points", "declared_magnitude", "default_magnitude",
           "parse_load", "read_attack_file", "scenario", "scenarios_attacking_at", "scenarios_ruled_out", "with_extra"]

# Where an internal attack modifies a value, and what the paper calls it (target, class).
ATTACK_POINTS = {
    "sensor_output": ("sensor", "internal"),  # at the sensor ECU, before transmission
    "controller_input": ("controller", "internal"),  # at the controller ECU, after reception
    "controller_output": ("controller", "internal"),  # at the controller ECU, before sending
    "actuator_input": ("actuator", "internal"),  # at the actuator ECU, before applying
    "masquerade": (None, "external"),  # an attacker node injecting frames; target = victim
    # the network tactics (bench/red_team.py), on the event testbed only: the genuine sender's
    # frames of the signal never reach the bus (suppressed, or the sender driven bus-off), and an
    # attacker node that sends, once per period at the genuine frames' phase, the values it
    # recorded in the `magnitude` seconds before its start, over and over (a replay)
    "suppress": (None, "external"),
    "replay": (None, "external"),
    # a gateway the attacker owns keeps the genuine frames of the signal off the bus (with a
    # `suppress` attack) and sends each one's value again, once per period at the genuine phase
    # on its own clock: a take-over that changes nothing but the sender's clock
    "relay": (None, "external"),
    # the genuine sender driven bus-off: its first frame in the window collides with the
    # attacker's and fails, ERROR_BURST error frames on the bus, then its frames are suppressed
    "bus_off": (None, "external"),
}
NETWORK_POINTS = ("suppress", "replay", "relay", "bus_off")  # what the batched simulators refuse



@dataclass(frozen=True)
class Attack:
    """Change `signal` at `point` in [start, stop): by `kind`, v * (1 + magnitude) (the paper's
    +10 % bias), v + magnitude (a bias in the signal's unit: 0.2 m of lateral position), the
    constant magnitude (an attacker steering its own way, whatever the controller commands), or
    v + magnitude * profile[i] over the i-th `step` from the start (a sequence: the worst
    stealthy attack `idtool assess` writes, scaled by the magnitude)."""

    point: str
    signal: str
    start: float
    stop: float
    magnitude: float = 0.10
    rate: float | None = None  # masquerade frames per period; None: the platform's injection_rate
    kind: str = "relative"
    profile: tuple[float, ...] = ()  # a sequence's offsets, one per step
    step: float = 0.0  # s

    def active(self, t: float) -> bool:
        """Whether the attack runs at time t."""
        return self.start <= t < self.stop

    def apply(self, value, magnitude=None, t=None, start=None):
        """The attacked value at time t (s; a sequence needs it); `magnitude` and `start` stand in
        for the attack's own (arrays of one per run where runs are stepped together)."""
        magnitude = self.magnitude if magnitude is None else magnitude
        if self.kind == "sequence":
            return value + magnitude * self.profile_at(t, start)
        if self.kind == "offset":
            return value + magnitude
        if self.kind == "constant":
            return magnitude
        return value * (1.0 + magnitude)

    def profile_at(self, t, start=None):
        """A sequence's offset at time t (s), its rows counted from `start` (per run where runs
        are stepped together; default its own start)."""
        start = self.start if start is None else start
        i = np.floor((np.asarray(t, float) - start) / self.step + 1e-9).astype(int)
        return np.asarray(self.profile)[np.clip(i, 0, len(self.profile) - 1)]

    def target_and_class(self, victim_role: str) -> tuple[str, str]:
        """(target, class) of the attack as the paper's Table I names them, the victim's role filling an unnamed target."""
        target, klass = ATTACK_POINTS[self.point]
        return (target or victim_role), klass


@dataclass(frozen=True)
class LoadEpisode:
    """Load torque `torque` (N m) on the shaft in [start, stop), with linear ramps of `ramp` s;
    in general the system's disturbance in its unit (lane keeping: side-wind force, N). `channel`
    names another disturbance a testbed knows (lane keeping: "bank", the road's bank angle in
    degrees); None is the primary one."""

    start: float
    stop: float
    torque: float
    ramp: float = 0.0
    channel: str | None = None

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
    """A testbed run's attacks and loads (Table I's S1-S13, or a user's), its mode and setpoints."""

    name: str
    description: str
    attacks: tuple[Attack, ...] = ()
    loads: tuple[LoadEpisode, ...] = ()
    mode: str = "closed_loop"  # or "open_loop": controller bypassed, PWM excitation sent instead
    setpoints: tuple[tuple[float, float], ...] | None = None  # (time, value) steps; None: from the seed
    excitation: tuple[tuple[float, float], ...] | None = None  # open loop: (time, PWM) steps; None: from the seed

    def load_torque(self, t: np.ndarray, channel: str | None = None) -> np.ndarray:
        """Total load torque (N m) at each time of t (s), of one disturbance channel."""
        total = np.zeros(np.shape(t))
        for ep in self.loads:
            if ep.channel == channel:
                total = total + ep.at(t)
        return total


DEFAULT_DURATION = 30.0
def _window(duration: float) -> tuple[float, float]:
    """Default attack window: from 1/3 to 2/3 of the run."""
    return round(duration / 3.0, 3), round(2.0 * duration / 3.0, 3)


def _load_window(duration: float, defaults: ScenarioDefaults) -> LoadEpisode:
    """Default load episode: from 1/6 to 5/6 of the run, so it covers the attack window."""
    return LoadEpisode(round(duration / 6.0, 3), round(5.0 * duration / 6.0, 3), defaults.load, ramp=defaults.load_ramp)


# The base attack of each odd/even pair of Table I; the "with load" twin adds S1's load.
_TABLE_I = {
    "S2": ("Sensor measurements biased at the sensor ECU before transmission", "sensor_output", "sensor"),
    "S4": ("Biased sensor measurements injected into the network by an attacker's ECU", "masquerade", "sensor"),
    "S6": ("Actuation commands biased at the actuator ECU before driving the plant", "actuator_input", "command"),
    "S8": ("Actuation commands injected into the network by an attacker's ECU", "masquerade", "command"),
    "S10": ("Sensor measurements biased at the controller ECU after reception", "controller_input", "sensor"),
    "S12": ("Actuation commands biased at the controller ECU before sending", "controller_output", "command"),
}
SCENARIO_NAMES = ("nominal", "openloop", "S1", "S2", "S3", "S4", "S5", "S6", "S7", "S8", "S9",
                  "S10", "S11", "S12", "S13")


def _point_and_role(name: str) -> tuple[str, str] | None:
    number = int(name[1:]) if name[:1] == "S" and name[1:].isdigit() else 0
    if not 2 <= number <= 13:
        return None
    _, point, role = _TABLE_I[f"S{number - (number % 2 == 1)}"]
    return point, role


def default_magnitude(name: str, system=None) -> float | None:
    """The attack magnitude a scenario uses unless told otherwise (None: no attack)."""
    where = _point_and_role(name)
    return None if where is None else scenario_defaults(system).spec(where[1], where[0], system).magnitude


def declared_magnitude(name: str, system) -> float | None:
    """The magnitude the system's description declares (`[scenarios]`) for scenario `name`'s
    attack; None: no attack, or the built-in default (+10 %), not the user's."""
    where = _point_and_role(name)
    if where is None:
        return None
    point, role = where
    defaults = scenario_defaults(system)
    declared = defaults.sensor if role == "sensor" else defaults.command
    if declared is None:
        return None
    spec = defaults.spec(role, point, system)  # a masquerade's injection override included
    return spec.magnitude


def attack_points(system: SystemDescription) -> dict[str, str | None]:
    """Each attack point, and why it does not apply to this system (None: it applies)."""
    has_controller = any(loop.kind == "controller" for loop in system.loops.values())
    return {
        "sensor_output": None,
        "actuator_input": None,
        "controller_input": None if has_controller else "no controller loop: nothing reads the sensor but the IDS",
        "controller_output": None if has_controller else "no controller loop: no command is computed",
        "masquerade": None if system.dbc_path is not None else "no CAN: nothing to inject frames into",
        **{point: None if system.dbc_path is not None and system.simulator.get("model") in ("dc_motor", "lane_keeping")
           else "a network tactic runs on the event testbeds only" for point in NETWORK_POINTS},
    }


def scenarios_ruled_out(system: SystemDescription, names, load_why: str | None = None) -> dict[str, str]:
    """The scenarios of `names` an attack point of this system's topology rules out, and why; a
    scenario with a load, where `load_why` is given, for that reason."""
    points = attack_points(system)
    out = {}
    for name in names:
        scen = scenario(name, 30.0, system=system)
        why = next((points[a.point] for a in scen.attacks if points[a.point]), None)
        if why is None and scen.loads and load_why is not None:
            why = load_why
        if why is not None:
            out[name] = why
    return out


def scenarios_attacking_at(*points: str) -> tuple[str, ...]:
    """The scenarios of Table I whose attack acts at one of these points, each without and with
    its load twin, in Table I's order ("sensor_output", "actuator_input": S2, S3, S6, S7)."""
    out = []
    for base, (_, point, _) in _TABLE_I.items():
        if point in points:
            number = int(base[1:])
            out += [base, f"S{number + 1}"]
    return tuple(out)


def scenario(name: str, duration: float = DEFAULT_DURATION, magnitude: float | None = None,
             attack_window: tuple[float, float] | None = None, system=None) -> Scenario:
    """The named scenario for a run of `duration` seconds, attacking what the system's
    `[scenarios]` table names (magnitude None: its default)."""
    defaults = scenario_defaults(system)
    start, stop = attack_window or _window(duration)
    if name == "nominal":
        return Scenario("nominal", "Closed loop, setpoint changes, no load, no attack")
    if name == "openloop":
        return Scenario("openloop", "Controller bypassed: multi-level PWM excitation for identification",
                        mode="open_loop")
    if name == "S1":
        return Scenario("S1", "Plant under load (disturbance)", loads=(_load_window(duration, defaults),))
    number = int(name[1:]) if name[:1] == "S" and name[1:].isdigit() else 0
    if 2 <= number <= 13:
        base = f"S{number - (number % 2 == 1)}"
        text, point, role = _TABLE_I[base]
        spec = defaults.spec(role, point, system)
        attack = Attack(point, spec.signal, start, stop, spec.magnitude if magnitude is None else magnitude,
                        kind=spec.kind)
        if number % 2 == 1:
            return Scenario(name, f"Combination of S1 and {base}: {text}", (attack,),
                            (_load_window(duration, defaults),))
        return Scenario(name, text, (attack,))
    raise InputError(None, f"unknown scenario {name!r} (known: {', '.join(SCENARIO_NAMES)})", None)


def with_extra(base: Scenario, attacks: tuple[Attack, ...] = (), loads: tuple[LoadEpisode, ...] | None = None) -> Scenario:
    """Compose: add attacks to a scenario, or replace its load profile."""
    return replace(base, attacks=base.attacks + tuple(attacks),
                   loads=base.loads if loads is None else tuple(loads))


def parse_load(text: str) -> LoadEpisode:
    """``START:STOP:TORQUE[:RAMP[:CHANNEL]]`` in seconds and N m (or the system's unit), as given
    to ``--load``; CHANNEL names another disturbance the testbed knows (lane keeping: bank)."""
    parts = text.split(":")
    channel = parts.pop() if len(parts) == 5 else None
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (3, 4) or (channel is not None and not channel.isidentifier()):
        raise InputError("--load", f"expected START:STOP:TORQUE[:RAMP[:CHANNEL]], got {text!r}")
    episode = LoadEpisode(*values, channel=channel)
    if episode.stop <= episode.start or episode.ramp < 0:
        raise InputError("--load", f"need START < STOP and RAMP >= 0, got {text!r}")
    return episode


# an attack file: one row per sample of the sequence, t_s from the attack's start (the sample's
# instant), the offset added to the signal at the point from then to the next row
ATTACK_FILE_COLUMNS = ("point", "signal", "t_s", "offset")


def attack_file_text(point: str, signal: str, offsets, step: float) -> str:
    """The CSV `idtool simulate --attack-file` reads: the sequence `offsets`, one per `step` s."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(ATTACK_FILE_COLUMNS)
    for i, value in enumerate(offsets):
        writer.writerow([point, signal, f"{i * step:.9g}", repr(float(value))])
    return out.getvalue()


def read_attack_file(path: str | Path, system: SystemDescription, start: float, scale: float = 1.0
                     ) -> tuple[Attack, ...]:
    """The sequence attacks of an attack file (ATTACK_FILE_COLUMNS), from `start` s on, their
    offsets times `scale`: one per (point, signal), its rows evenly spaced by the system's sample
    time from 0.

    Raises
    ------
    InputError
        Naming the file and line: a missing column, an unknown point or signal, a value that is
        not a finite number, rows off the sample grid."""
    if Path(path).is_dir():
        raise InputError(path, "is a directory, not an attack file")
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(path, f"cannot read the attack file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        line = Path(path).read_bytes()[:exc.start].count(b"\n") + 1
        raise InputError(path, f"not UTF-8 text (byte {exc.object[exc.start]:#04x}): an attack file is a CSV",
                         f"line {line}") from None
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or tuple(c.strip() for c in rows[0]) != ATTACK_FILE_COLUMNS:
        raise InputError(path, f"expected the header {','.join(ATTACK_FILE_COLUMNS)}", "line 1")
    points = attack_points(system)
    sequences: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        if len(row) != len(ATTACK_FILE_COLUMNS):
            raise InputError(path, f"expected {len(ATTACK_FILE_COLUMNS)} fields, got {len(row)}", f"line {line}")
        point, signal, t_text, value_text = (c.strip() for c in row)
        if point not in points:
            raise InputError(path, f"unknown attack point {point!r} (one of {', '.join(points)})", f"line {line}")
        if points[point] is not None:
            raise InputError(path, f"attack point {point} does not apply: {points[point]}", f"line {line}")
        if signal not in system.signals:
            raise InputError(path, f"unknown signal {signal!r} of system {system.name}", f"line {line}")
        try:
            t, value = float(t_text), float(value_text)
        except ValueError:
            raise InputError(path, f"t_s and offset must be numbers, got {t_text!r} and {value_text!r}",
                             f"line {line}") from None
        if not (np.isfinite(t) and np.isfinite(value)):
            raise InputError(path, "t_s and offset must be finite", f"line {line}")
        seq = sequences.setdefault((point, signal), [])
        expected = len(seq) * system.sample_time
        if abs(t - expected) > 1e-6 * max(1.0, expected):
            raise InputError(path, f"t_s must step by the sample time {system.sample_time:g} s from 0: "
                                   f"expected {expected:.9g}, got {t_text}", f"line {line}")
        seq.append((t, value))
    if not sequences:
        raise InputError(path, "no attack rows")
    return tuple(Attack(point, signal, start, start + len(seq) * system.sample_time, scale, kind="sequence",
                        profile=tuple(v for _, v in seq), step=system.sample_time)
                 for (point, signal), seq in sequences.items())
