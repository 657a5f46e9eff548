"""The paper's networked DC-motor testbed: each ECU a component exchanging frames on a CAN bus.

Supervisor -> setpoint frame; speed sensor ECU -> encoder speed frame; current sensor ECU ->
DC current frame; controller ECU (parallel PID with back-calculation anti-windup) -> PWM frame;
actuator ECU -> H-bridge. The IDS only listens, so the bus log is exactly what it sees.
Attack primitives hook into the ECUs (internal) or add an attacker node (masquerade).

Every random draw comes from a stream of its own (plant torque ripple, current-sensor noise,
setpoint profile, excitation) spawned from the seed, and is drawn on a fixed schedule, so the
same seed gives the same noise whatever attacks a scenario adds: a nominal run and an attacked
run with one seed differ only by what the attack causes.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, field, replace

import numpy as np
import pandas as pd

from ..can_codec import CAN_ERR_FLAG, SignalCodec
from ..errors import InputError
from ..logs import SampledLog, frames_to_samples
from ..system import SystemDescription, TomlTable
from .bus import CanBus, Frame, Scheduler
from .plant import DCMotor, MotorParameters
from .scenarios import Attack, Scenario

__all__ = ["ERROR_BURST", "MAX_DRIFT_PPM", "RPM_PER_RAD_S", "SEND_DRAW_BLOCK", "ActuatorEcu", "BusTestbed", "ControllerEcu",
           "CurrentSensorEcu", "EcuClock", "MasqueradeAttacker", "ReplayAttacker", "SendDraws", "SimulatedEcu",
           "SimulationResult", "SpeedSensorEcu", "SupervisorEcu", "Testbed", "TestbedProfile", "attack_truth_columns",
           "clock_stream", "ecu_clocks", "ideal_clocks", "multilevel_excitation", "non_negative_number", "positive_number",
           "random_setpoints", "sampled", "step_profile", "timing_tables", "with_clocks"]

ERROR_BURST = 32  # error frames of a bus-off: each failed transmission adds 8 to the victim's error counter, 256 is bus-off
CAN_ERR_BUSERROR = 0x80  # SocketCAN's error class of a bus error (what python-can writes an error frame as)

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


@dataclass(frozen=True)
class TestbedProfile:
    """The `[simulator]` section of a system description, validated."""

    __test__ = False  # not a pytest class, despite the name

    motor: MotorParameters
    pulses_per_revolution: int
    current_noise_std: float
    current_adc_lsb: float
    kp: float
    ki: float
    kd: float
    kb: float
    output_min: int
    output_max: int
    sensor_phase_us: int
    current_phase_us: int
    setpoint_phase_us: int
    controller_phase_us: int
    controller_compute_us: int
    actuator_phase_us: int
    actuator_latency_us: int
    step_us: int
    clocks: dict[str, EcuClock] = field(default_factory=dict)

    @classmethod
    def from_system(cls, system: SystemDescription) -> "TestbedProfile":
        """The testbed's parameters from the system's [simulator] table."""
        top = TomlTable(system.path, system.simulator, "simulator.")
        model = top.get("model", str)
        if model != "dc_motor":
            raise top.fail("model", f"no simulator for model {model!r} (known: dc_motor, lane_keeping)")
        motor_t = top.table("motor")
        motor = MotorParameters(**{f: positive_number(motor_t, f) for f in MotorParameters.__dataclass_fields__
                                   if f != "torque_noise_std"},
                                torque_noise_std=non_negative_number(motor_t, "torque_noise_std"))
        motor_t.reject_unknown()
        enc = top.table("encoder")
        ppr = enc.get("pulses_per_revolution", int)
        if ppr <= 0:
            raise enc.fail("pulses_per_revolution", "must be positive")
        enc.reject_unknown()
        cs = top.table("current_sensor")
        noise, lsb = non_negative_number(cs, "noise_std"), non_negative_number(cs, "adc_lsb")
        cs.reject_unknown()
        ctl = top.table("controller")
        gains = {k: non_negative_number(ctl, k) for k in ("kp", "ki", "kd", "kb")}
        out_min, out_max = ctl.get("output_min", int), ctl.get("output_max", int)
        if out_max <= out_min:
            raise ctl.fail("output_max", "must exceed output_min")
        ctl.reject_unknown()
        timing, step_us = timing_tables(top, system, ("sensor_phase_us", "current_phase_us", "setpoint_phase_us",
                                                      "controller_phase_us", "controller_compute_us",
                                                      "actuator_phase_us", "actuator_latency_us"), 1000)
        clocks = ecu_clocks(top, system)
        top.reject_unknown()
        return cls(
            motor=motor, pulses_per_revolution=ppr, current_noise_std=noise, current_adc_lsb=lsb,
            output_min=out_min, output_max=out_max, step_us=step_us, **gains, **timing, clocks=clocks)


def timing_tables(top: TomlTable, system: SystemDescription, phases: tuple[str, ...],
                  default_step_us: int) -> tuple[dict[str, int], int]:
    """A testbed profile's `[simulator.timing]` (each offset within one period, in microseconds)
    and `[simulator.physics] step_us` (the integration step, at most one period), validated."""
    period_us = int(round(system.sample_time * 1e6))
    tim = top.table("timing")
    timing = {}
    for key in phases:
        timing[key] = tim.get(key, int)
        if not 0 <= timing[key] < period_us:
            raise tim.fail(key, f"must lie in [0, {period_us}) microseconds (one period)")
    tim.reject_unknown()
    phys = top.table("physics")
    step_us = phys.get("step_us", int, default_step_us)
    if not 0 < step_us <= period_us:
        raise phys.fail("step_us", f"must lie in (0, {period_us}] microseconds")
    phys.reject_unknown()
    return timing, step_us


@dataclass(frozen=True)
class EcuClock:
    """One ECU's clock in the testbed: its drift against true time (its periodic actions, and what
    it samples, run on it), the delay its frames take to be queued after it computed them (task
    and queueing jitter, uniform in [0, jitter_us]; what it sampled is not moved), and the share
    of its frames lost on the bus (for every receiver and the logger alike). Ideal: all zero."""

    ppm: float = 0.0
    jitter_us: int = 0
    loss: float = 0.0

    def tick_us(self, k: int, period_us: int, phase_us: int) -> int:
        """When the ECU's k-th periodic action runs."""
        return int(round(k * period_us * (1.0 + self.ppm * 1e-6))) + phase_us


def clock_stream(seed: int, ecu: str) -> np.random.Generator:
    """An ECU clock's random stream in a run: seeded by the run's seed and the ECU's name, so one
    ECU's draws never shift another's."""
    return np.random.default_rng([seed, zlib.crc32(ecu.encode())])


SEND_DRAW_BLOCK = 1024  # sends whose loss and jitter an ECU draws at once


class SendDraws:
    """One ECU's per-send draws from its clock's stream: whether each send is lost and how late
    it is queued. They come SEND_DRAW_BLOCK sends at a time (the losses, then the jitters), so
    the i-th send of a run gets the i-th pair however the run went, and many runs' draws can be
    made as arrays (sim/event_batch.py) with the same values."""

    def __init__(self, clock: EcuClock, rng: np.random.Generator):
        self.clock, self.rng = clock, rng
        self._lost, self._jitter, self._next = np.zeros(0, bool), np.zeros(0, np.int64), 0

    def block(self) -> tuple[np.ndarray, np.ndarray]:
        """The next SEND_DRAW_BLOCK sends' (lost, jitter_us)."""
        c, n = self.clock, SEND_DRAW_BLOCK
        lost = self.rng.random(n) < c.loss if c.loss else np.zeros(n, bool)
        jitter = self.rng.integers(0, c.jitter_us + 1, n) if c.jitter_us else np.zeros(n, np.int64)
        return lost, jitter

    def next(self) -> tuple[bool, int]:
        """The next send's (lost, jitter_us)."""
        i = self._next % SEND_DRAW_BLOCK
        if i == 0:
            self._lost, self._jitter = self.block()
        self._next += 1
        return bool(self._lost[i]), int(self._jitter[i])


MAX_DRIFT_PPM = 1000.0  # a CAN ECU's clock (quartz or a trimmed RC oscillator) drifts less


def ecu_clocks(top: TomlTable, system: SystemDescription) -> dict[str, EcuClock]:
    """`[simulator.clocks.<ecu>]` (ppm, jitter_us, loss per testbed ECU), validated; absent: ideal.
    `[simulator.clock_profiles.<name>]` holds named alternatives (`with_clocks` selects one)."""
    period_us = int(round(system.sample_time * 1e6))
    profiles = top.table("clock_profiles", {})
    for name in profiles.data:
        _parse_clocks(profiles.table(name), period_us)
    return _parse_clocks(top.table("clocks", {}), period_us)


def _parse_clocks(table: TomlTable, period_us: int) -> dict[str, EcuClock]:
    clocks = {}
    for ecu in table.data:
        t = table.table(ecu)
        ppm = t.get("ppm", float, 0.0)
        jitter = t.get("jitter_us", int, 0)
        loss = t.get("loss", float, 0.0)
        if not abs(ppm) <= MAX_DRIFT_PPM:
            raise t.fail("ppm", f"must lie within +-{MAX_DRIFT_PPM:g}, got {ppm}")
        if not 0 <= jitter <= period_us // 4:
            raise t.fail("jitter_us", f"must lie in [0, {period_us // 4}] (a quarter period), got {jitter}")
        if not 0.0 <= loss <= 0.2:
            raise t.fail("loss", f"must lie in [0, 0.2], got {loss}")
        t.reject_unknown()
        clocks[ecu] = EcuClock(ppm, jitter, loss)
    return clocks


def ideal_clocks(system: SystemDescription) -> bool:
    """Whether every ECU clock of the system's testbed is exact (no drift, jitter or loss)."""
    table = TomlTable(system.path, system.simulator.get("clocks", {}), "simulator.clocks.")
    return all(c == EcuClock() for c in _parse_clocks(table, int(round(system.sample_time * 1e6))).values())


def with_clocks(system: SystemDescription, name: str) -> SystemDescription:
    """The system whose testbed runs the named clock profile ("ideal": every clock exact)."""
    simulator = dict(system.simulator)
    if name == "ideal":
        simulator["clocks"] = {}
    else:
        profiles = simulator.get("clock_profiles", {})
        if name not in profiles:
            raise InputError("--clocks", f"no clock profile {name!r} in {system.path.name} (it has: "
                                         f"{', '.join(['ideal', *profiles])})")
        simulator["clocks"] = profiles[name]
    return replace(system, simulator=simulator)


def positive_number(table: TomlTable, key: str) -> float:
    """`key` of a testbed table, refused (naming the key) unless a finite number above 0."""
    value = table.get(key, float)
    if not math.isfinite(value) or value <= 0:
        raise table.fail(key, f"must be a positive number, got {value}")
    return value


def non_negative_number(table: TomlTable, key: str) -> float:
    """`key` of a testbed table, refused (naming the key) unless a finite number of at least 0."""
    value = table.get(key, float)
    if not math.isfinite(value) or value < 0:
        raise table.fail(key, f"must be a non-negative number, got {value}")
    return value


@dataclass
class SimulationResult:
    """A simulated run: the frames on the bus and the ground truth per sample (true_ columns)."""

    system: SystemDescription
    scenario: Scenario
    seed: int
    samples: int
    frames: list[Frame]
    truth: pd.DataFrame  # one row per sample k: ground truth, columns prefixed true_
    actuations: list[tuple[int, float]]  # (t_us, PWM) each time the H-bridge duty changed


class SimulatedEcu:
    """Common plumbing: a name on the bus and the attacks that hook into this ECU."""

    def __init__(self, name: str, testbed: "Testbed"):
        self.name = name
        self.tb = testbed

    def on_frame(self, frame: Frame, t_us: int) -> None:
        """A frame on the bus reached this ECU at `t_us` (most ECUs read none)."""

    def send(self, signal: str, value: float, t_us: int) -> None:
        """Queue `signal`'s frame at `t_us`, unless an attack keeps this ECU off the bus."""
        if self.name != "attacker" and self.tb.suppressed(signal, t_us):
            self.tb.intercepted[signal] = value  # what a gateway that keeps it off the bus saw of it (`relay`)
            return  # the frame never reaches the bus: no receiver, the controller included, gets it
        if self.name != "attacker" and self.tb.driven_off(self.name, t_us):
            return
        can_id, data = self.tb.codec.encode(signal, value)
        queued = self.tb.queued_at(self.name, t_us)
        if queued is not None:
            self.tb.bus.send(self.name, can_id, data, queued)


class SpeedSensorEcu(SimulatedEcu):
    """Counts encoder pulses over each period and sends the speed they imply."""

    def __init__(self, name, testbed):
        super().__init__(name, testbed)
        self.last_pulses = 0
        testbed.every_period(testbed.profile.sensor_phase_us, self.sample, self.name)

    def sample(self, k: int, t_us: int) -> None:
        """Counts the encoder's pulses at sample k and sends the speed."""
        tb = self.tb
        ppr = tb.profile.pulses_per_revolution
        pulses = math.floor(tb.plant_state(t_us)[2] * ppr / (2.0 * math.pi))
        count = pulses - self.last_pulses
        self.last_pulses = pulses
        speed = count * 60.0 / (ppr * tb.system.sample_time)
        tb.record_sample(k, count, t_us)
        speed = tb.attacked("sensor_output", tb.speed_signal, speed, t_us)
        self.send(tb.speed_signal, speed, t_us)


class CurrentSensorEcu(SimulatedEcu):
    """Samples the filtered shunt-amplifier voltage with noise and ADC quantization."""

    def __init__(self, name, testbed, rng: np.random.Generator):
        super().__init__(name, testbed)
        self.rng = rng
        testbed.every_period(testbed.profile.current_phase_us, self.sample, self.name)

    def sample(self, k: int, t_us: int) -> None:
        """Measures the current (noise, ADC quantization) at sample k and sends it."""
        p = self.tb.profile
        raw = self.tb.plant_state(t_us)[3] + p.current_noise_std * self.rng.standard_normal()
        if p.current_adc_lsb > 0:
            raw = round(raw / p.current_adc_lsb) * p.current_adc_lsb
        self.send(self.tb.context_signal, raw, t_us)


class SupervisorEcu(SimulatedEcu):
    """Sends the setpoint for each coming period ahead of it (and the first one at t = 0)."""

    def __init__(self, name, testbed, per_sample: np.ndarray):
        super().__init__(name, testbed)
        self.per_sample = per_sample
        self.send(testbed.setpoint_signal, float(per_sample[0]), 0)
        testbed.every_period(testbed.profile.setpoint_phase_us, self.tick, self.name)

    def tick(self, k: int, t_us: int) -> None:
        """Sends the next sample's setpoint."""
        if k + 1 < self.tb.n_samples:
            self.send(self.tb.setpoint_signal, float(self.per_sample[k + 1]), t_us)


class ControllerEcu(SimulatedEcu):
    """Parallel PID with back-calculation anti-windup; integer output clamped to 0..255.

    e_k = r_k - y_k
    I_k = I_{k-1} + Ts (Ki e_k + Kb (sat(v_{k-1}) - v_{k-1}))
    v_k = Kp e_k + I_k + Kd (e_k - e_{k-1}) / Ts,    u_k = round(sat(v_k))
    so the controller is x_k = x_{k-1} + e_k (scaled), u_k = Ki Ts x_k + ... : D = Kp + Ki Ts.
    In open loop the PID is bypassed and the excitation sequence is sent instead.
    """

    def __init__(self, name, testbed, excitation: np.ndarray | None):
        super().__init__(name, testbed)
        self.excitation = excitation
        self.setpoint = 0.0
        self.measured = 0.0
        self.integral = 0.0
        self.last_v = 0.0
        self.last_e = 0.0
        self.runs = 0
        if testbed.system.platform.controller_trigger == "periodic_latest":
            testbed.every_period(testbed.profile.controller_phase_us, lambda k, t: self.compute(t), self.name)

    def on_frame(self, frame: Frame, t_us: int) -> None:
        """Takes the measurement and setpoint a frame carries."""
        tb = self.tb
        values = tb.codec.decode(frame.can_id, frame.data)
        if tb.setpoint_signal in values:
            self.setpoint = values[tb.setpoint_signal]
        if tb.speed_signal in values:
            self.measured = tb.attacked("controller_input", tb.speed_signal, values[tb.speed_signal], t_us)
            if tb.system.platform.controller_trigger == "each_frame":
                tb.scheduler.at(t_us + tb.profile.controller_compute_us, self.compute)

    def compute(self, t_us: int) -> None:
        """Runs the control law (or the open-loop excitation) and sends the command."""
        tb, p = self.tb, self.tb.profile
        if self.excitation is not None:
            k = min(max((t_us - p.sensor_phase_us) // tb.period_us, 0), len(self.excitation) - 1)
            command = float(self.excitation[k])
        else:
            ts = tb.system.sample_time
            e = self.setpoint - self.measured
            sat_last = min(max(self.last_v, p.output_min), p.output_max)
            self.integral += ts * (p.ki * e + p.kb * (sat_last - self.last_v))
            derivative = p.kd * (e - self.last_e) / ts if self.runs else 0.0
            v = p.kp * e + self.integral + derivative
            self.last_v, self.last_e = v, e
            command = float(math.floor(min(max(v, p.output_min), p.output_max) + 0.5))
        self.runs += 1
        command = tb.attacked("controller_output", tb.command_signal, command, t_us)
        self.send(tb.command_signal, command, t_us)


class ActuatorEcu(SimulatedEcu):
    """Applies each received command after its latency, or the latest one on its own timer;
    rejects commands closer than the platform's minimum interval. What a command becomes at the
    plant is the testbed's: `actuator_value(command)`, then `apply_command(value)` (the DC
    motor's H-bridge duty; the lane keeper's road-wheel angle)."""

    def __init__(self, name, testbed):
        super().__init__(name, testbed)
        self.latest: float | None = None
        self.last_accepted_us: int | None = None
        if testbed.system.platform.actuator_apply == "latest":
            testbed.every_period(testbed.profile.actuator_phase_us, self.tick, self.name)

    def on_frame(self, frame: Frame, t_us: int) -> None:
        """Takes a command frame, as the platform's actuator semantics accept it."""
        tb = self.tb
        values = tb.codec.decode(frame.can_id, frame.data)
        if tb.command_signal not in values:
            return
        min_gap = int(round(tb.system.platform.actuator_min_interval * 1e6))
        if self.last_accepted_us is not None and t_us - self.last_accepted_us < min_gap:
            return
        self.last_accepted_us = t_us
        command = tb.attacked("actuator_input", tb.command_signal, values[tb.command_signal], t_us)
        command = tb.actuator_value(command)
        if tb.system.platform.actuator_apply == "each_frame":
            tb.scheduler.at(t_us + tb.profile.actuator_latency_us, lambda t: tb.apply_command(command))
        else:
            self.latest = command

    def tick(self, k: int, t_us: int) -> None:
        """Applies the latest accepted command at the period's start."""
        if self.latest is not None:
            self.tb.apply_command(self.latest)


class MasqueradeAttacker(SimulatedEcu):
    """An extra node sending frames with the victim's id: (1 + magnitude) x the last genuine value."""

    def __init__(self, testbed, attack: Attack):
        super().__init__("attacker", testbed)
        self.attack = attack
        self.last_genuine: float | None = None
        rate = attack.rate or testbed.system.platform.injection_rate
        self.interval_us = max(1, int(round(testbed.period_us / rate)))
        self.can_id = testbed.system.signals[attack.signal].can_id
        # the window in whole microseconds: 12.48 s * 1e6 * 1e-6 is 12.479999..., so a float test
        # at the first injection instant would end the injection chain before it began
        self.start_us, self.stop_us = int(round(attack.start * 1e6)), int(round(attack.stop * 1e6))
        testbed.scheduler.at(self.start_us, self.inject)

    def on_frame(self, frame: Frame, t_us: int) -> None:
        """Watches the genuine frames of the attacked signal."""
        if frame.can_id == self.can_id:
            self.last_genuine = self.tb.codec.decode_one(self.attack.signal, frame.can_id, frame.data)

    def inject(self, t_us: int) -> None:
        """Sends a forged frame at t_us within the attack window."""
        if not self.start_us <= t_us < self.stop_us:
            return
        if self.last_genuine is not None:
            self.send(self.attack.signal, self.attack.apply(self.last_genuine, t=t_us * 1e-6), t_us)
        if t_us + self.interval_us < self.tb.n_samples * self.tb.period_us:
            self.tb.scheduler.at(t_us + self.interval_us, self.inject)


class ReplayAttacker(SimulatedEcu):
    """An extra node that records the genuine frames of `signal` and of every other signal the
    scenario silences (`suppress`: that signal; `bus_off`: every message of its sender ECU), for
    `magnitude` seconds before its start, then sends those values again, each once per period at
    its genuine frames' phase (its last genuine frame plus whole periods), over and over until its
    stop: the take-over of a sender with plausible values, every silenced message of it on time.
    As a `relay` it sends instead the last value its gateway kept off the bus (the genuine
    sender's own, fresh), on the same grid: its clock is all that changed."""

    def __init__(self, testbed, attack: Attack):
        super().__init__("attacker", testbed)
        self.attack = attack
        silenced = {attack.signal}
        for a in testbed.scenario.attacks:
            victim = testbed.victim_of(a.signal)
            if a.point == "suppress":
                silenced.add(a.signal)
            elif a.point == "bus_off" and victim:
                silenced |= set(testbed.system.ecus[victim].sends)
        self.signals = [n for n in testbed.system.signals if n in silenced]
        self.by_id = {testbed.system.signals[n].can_id: n for n in self.signals}
        self.start_us, self.stop_us = int(round(attack.start * 1e6)), int(round(attack.stop * 1e6))
        self.record_from_us = self.start_us - int(round(attack.magnitude * 1e6))
        self.recorded: dict[str, list[float]] = {n: [] for n in self.signals}
        self.last_genuine_us: dict[str, int] = {}
        self.sent: dict[str, int] = {n: 0 for n in self.signals}
        testbed.scheduler.at(self.start_us, self.begin)

    def on_frame(self, frame: Frame, t_us: int) -> None:
        """Records the genuine frames of the victim's signals before the start."""
        name = self.by_id.get(frame.can_id)
        if name is not None and frame.sender != "attacker" and t_us < self.start_us:
            self.last_genuine_us[name] = t_us
            if t_us >= self.record_from_us:
                self.recorded[name].append(self.tb.codec.decode_one(name, frame.can_id, frame.data))

    def begin(self, t_us: int) -> None:
        """Each signal's first replayed frame: the next of its periods after the start."""
        period = self.tb.period_us
        for name in self.signals:
            last = self.last_genuine_us.get(name)
            if (self.recorded[name] or self.attack.point == "relay") and last is not None:
                at = last + period * max(1, -(-(t_us - last) // period))
                self.tb.scheduler.at(at, lambda t, n=name: self.replay(n, t))

    def replay(self, name: str, t_us: int) -> None:
        """Sends a signal's next recorded value and schedules the one after."""
        if t_us >= self.stop_us or t_us >= self.tb.end_us:
            return
        if self.attack.point == "relay":
            if name in self.tb.intercepted:
                self.send(name, self.tb.intercepted[name], t_us)
            self.tb.scheduler.at(t_us + self.tb.period_us, lambda t: self.replay(name, t))
            return
        values = self.recorded[name]
        self.send(name, values[self.sent[name] % len(values)], t_us)
        self.sent[name] += 1
        self.tb.scheduler.at(t_us + self.tb.period_us, lambda t: self.replay(name, t))


class BusTestbed:
    """What every simulated testbed shares: the run's clock and bus, the period ticks, the
    attack hooks and the ground-truth table. A model subclass wires its plant and ECUs."""

    __test__ = False
    LOAD_CHANNELS: tuple[str | None, ...] = (None,)  # the disturbances this testbed knows

    def __init__(self, system: SystemDescription, scenario: Scenario, duration: float, seed: int):
        self.system, self.scenario, self.seed = system, scenario, seed
        for ep in scenario.loads:
            if ep.channel not in self.LOAD_CHANNELS:
                known = ", ".join(c for c in self.LOAD_CHANNELS if c) or "none but the primary load"
                raise InputError("--load", f"this testbed has no disturbance {ep.channel!r} (known: {known})")
        for attack in scenario.attacks:
            if attack.signal not in system.signals:
                raise InputError(None, f"attack on unknown signal {attack.signal!r}")
        self.period_us = int(round(system.sample_time * 1e6))
        self.n_samples = int(round(duration / system.sample_time))
        if self.n_samples < 2:
            raise InputError("--duration", f"{duration} s is shorter than two sample periods")
        self.codec = SignalCodec(system)
        self.intercepted: dict[str, float] = {}  # each suppressed signal's last value kept off the bus
        self.scheduler = Scheduler()
        self.bus = CanBus(self.scheduler, system.platform.bus_bitrate)
        self.end_us = self.n_samples * self.period_us
        self.actuations: list[tuple[int, float]] = []
        self._truth: dict[int, dict[str, float]] = {}
        self._clock_rngs: dict[str | None, tuple] = {}
        self._send_draws: dict[str, SendDraws] = {}
        self._driven_off: set = set()  # the bus_off attacks whose burst of error frames is sent
        # an error frame: the failed frame up to its error (about its arbitration and control
        # fields) and the error flag and delimiter, about 50 bits
        self.error_frame_us = max(1, int(round(50 / system.platform.bus_bitrate * 1e6)))

    def clock(self, ecu: str | None) -> tuple[EcuClock, np.random.Generator | None]:
        """An ECU's clock (the profile's `clocks`; ideal when absent) and its own random stream
        (seeded by the run's seed and the ECU's name, so one ECU's draws never shift another's)."""
        clocks = getattr(getattr(self, "profile", None), "clocks", {})
        if ecu not in self._clock_rngs:
            c = clocks.get(ecu, EcuClock())
            rng = clock_stream(self.seed, ecu) if ecu and c != EcuClock() else None
            self._clock_rngs[ecu] = (c, rng)
        return self._clock_rngs[ecu]

    def every_period(self, phase_us: int, action, ecu: str | None = None) -> None:
        """Run action(k, t) at the ECU's k-th tick (k*T + phase on an ideal clock) for every
        sample k of the run."""
        clock, _ = self.clock(ecu)

        def tick(t_us: int, k: int = 0) -> None:
            action(k, t_us)
            if k + 1 < self.n_samples:
                self.scheduler.at(clock.tick_us(k + 1, self.period_us, phase_us), lambda t: tick(t, k + 1))
        self.scheduler.at(clock.tick_us(0, self.period_us, phase_us), tick)

    def queued_at(self, ecu: str, t_us: int) -> int | None:
        """When the ECU's frame computed at t_us is queued on the bus (its send jitter), or None
        where it is lost (its loss rate): its next send's draws (SendDraws)."""
        clock, rng = self.clock(ecu)
        if rng is None:
            return t_us
        draws = self._send_draws.get(ecu)
        if draws is None:
            draws = self._send_draws[ecu] = SendDraws(clock, rng)
        lost, jitter = draws.next()
        return None if lost else t_us + jitter

    def suppressed(self, signal: str, t_us: int) -> bool:
        """Whether a genuine frame of `signal` computed at t_us is kept off the bus (a `suppress` attack)."""
        return any(a.point == "suppress" and a.signal == signal and a.active(t_us * 1e-6) for a in self.scenario.attacks)

    def victim_of(self, signal: str) -> str | None:
        """The ECU that sends `signal` (None: the system names none)."""
        return next((name for name, ecu in self.system.ecus.items() if signal in ecu.sends), None)

    def driven_off(self, ecu: str, t_us: int) -> bool:
        """Whether the ECU is bus-off at t_us (a `bus_off` attack on a signal it sends): its first
        frame in the window fails in a burst of error frames (each retransmission collides with
        the attacker's frame) and none of its frames reaches the bus after it."""
        for a in self.scenario.attacks:
            if a.point == "bus_off" and self.victim_of(a.signal) == ecu and a.active(t_us * 1e-6):
                if a not in self._driven_off:
                    self._driven_off.add(a)
                    for i in range(ERROR_BURST):
                        at = t_us + i * self.error_frame_us
                        self.scheduler.at(at, lambda t: self.bus.log.append(Frame(t, CAN_ERR_FLAG | CAN_ERR_BUSERROR,
                                                                                  bytes(8), "bus")))
                return True
        return False

    def attacked(self, point: str, signal: str, value: float, t_us: int) -> float:
        """`value` after the attacks at `point` on `signal` active at t_us."""
        for attack in self.scenario.attacks:
            if attack.point == point and attack.signal == signal and attack.active(t_us * 1e-6):
                value = attack.apply(value, t=t_us * 1e-6)
        return value

    def finish(self) -> None:
        """Called when the bus has run to the end: close the last truth window."""

    def run(self) -> SimulationResult:
        """Runs the scenario to its end.

        Returns
        -------
        SimulationResult
            The frames and the ground truth.
        """
        self.scheduler.run_until(self.end_us)
        self.finish()
        truth = pd.DataFrame.from_dict(self._truth, orient="index").sort_index()
        truth.index.name = "k"
        attack_truth_columns(truth, self.scenario, self.system.sample_time, self.anchor_phase_us * 1e-6)
        return SimulationResult(self.system, self.scenario, self.seed, self.n_samples,
                                list(self.bus.log), truth, self.actuations)


def attack_truth_columns(truth: pd.DataFrame, scenario: Scenario, sample_time: float, t0: float) -> None:
    """Add true_attack (1 where an attack is on during the sample's period) and true_label
    (which, as point/signal) to a truth table indexed by sample; t0: sample 0's instant."""
    starts = t0 + truth.index.to_numpy() * sample_time
    active = []
    for a in scenario.attacks:
        active.append(((starts + sample_time > a.start) & (starts < a.stop), f"{a.point}/{a.signal}"))
    truth["true_attack"] = np.any([m for m, _ in active], axis=0).astype(int) if active else 0
    labels = np.full(len(truth), "", dtype=object)
    for m, lbl in active:  # each row's attacks joined by ";", in the scenario's order
        labels[m] = np.where(labels[m] == "", lbl, labels[m] + ";" + lbl)
    truth["true_label"] = labels


class Testbed(BusTestbed):
    """Wires plant, ECUs and bus for one run; the plant is evaluated when an ECU reads it."""

    def __init__(self, system: SystemDescription, scenario: Scenario, duration: float, seed: int):
        super().__init__(system, scenario, duration, seed)
        self.profile = TestbedProfile.from_system(system)
        self.anchor_phase_us = self.profile.sensor_phase_us
        roles = system.roles
        self.setpoint_signal = roles.setpoint
        self.speed_signal = roles.plant_outputs[0]
        self.command_signal = roles.plant_inputs[0]
        self.context_signal = roles.context[0] if roles.context else None
        if self.context_signal is None:
            raise InputError(system.path, "the DC-motor testbed needs a context (current) signal", "roles.context")
        streams = np.random.SeedSequence(seed).spawn(4)
        self.rng_plant, rng_current, rng_setpoint, rng_excitation = (np.random.default_rng(s) for s in streams)
        step = self.profile.step_us
        n_cells = -(-self.end_us // step)
        cell_starts = np.arange(n_cells) * step * 1e-6
        # drawn in one go, the ripple is the same sequence one draw per step would give
        self.cell_load = scenario.load_torque(cell_starts)
        ripple = self.profile.motor.torque_noise_std * self.rng_plant.standard_normal(n_cells)
        self.motor = DCMotor(self.profile.motor, step, self.cell_load + ripple)
        self._load_energy = np.concatenate([[0.0], np.cumsum(self.cell_load * step)])  # N m us at step edges
        self.pwm = 0.0
        self._pwm_since = 0
        self._pwm_integral = 0.0
        self._window_start = 0
        self._last_angle = 0.0

        open_loop = scenario.mode == "open_loop"
        setpoints = step_profile(scenario.setpoints or random_setpoints(duration, rng_setpoint),
                                 self.n_samples, system.sample_time)
        excitation = None
        if open_loop:
            excitation = (step_profile(scenario.excitation, self.n_samples, system.sample_time)
                          if scenario.excitation else multilevel_excitation(self.n_samples, rng_excitation))
        nodes = [
            SpeedSensorEcu("speed_sensor", self),
            CurrentSensorEcu("current_sensor", self, rng_current),
            ControllerEcu("controller", self, excitation),
            ActuatorEcu("actuator", self),
        ]
        if not open_loop:
            nodes.insert(0, SupervisorEcu("supervisor", self, setpoints))
        nodes += [MasqueradeAttacker(self, a) for a in scenario.attacks if a.point == "masquerade"]
        nodes += [ReplayAttacker(self, a) for a in scenario.attacks if a.point in ("replay", "relay")]
        for node in nodes:
            self.bus.attach(node)

    # --- physics -------------------------------------------------------------------------
    def actuator_value(self, command: float) -> float:
        """The H-bridge takes whole duty counts within its range."""
        return float(min(max(round(command), self.profile.output_min), self.profile.output_max))

    def apply_command(self, pwm: float) -> None:
        """The actuator applies a command (the PWM duty)."""
        self.apply_pwm(pwm)

    def apply_pwm(self, pwm: float) -> None:
        """Sets the PWM from now on, recording the actuation."""
        t_us = self.scheduler.now_us
        if pwm != self.pwm:
            self.actuations.append((t_us, pwm))
            self._pwm_integral += self.pwm * (t_us - self._pwm_since)
            self._pwm_since = t_us
            self.motor.set_voltage(t_us, self.profile.motor.supply_voltage / 255.0 * pwm)
        self.pwm = pwm

    def plant_state(self, t_us: int) -> np.ndarray:
        """[current, speed, angle, filtered_current] of the motor at t_us."""
        return self.motor.state(t_us)

    def _load_integral(self, t_us: int) -> float:
        """Integral of the load torque from 0 to t_us (N m us)."""
        step = self.profile.step_us
        cell = min(t_us // step, len(self.cell_load) - 1)
        return float(self._load_energy[cell] + self.cell_load[cell] * (t_us - cell * step))

    def record_sample(self, k: int, count: int, t_us: int) -> None:
        """Called by the speed sensor at each sample instant: closes the previous window.

        true_speed is the mean shaft speed over the period just counted (what the encoder
        quantizes: speed - true_speed is pure quantization error); true_current is the
        current-sense filter output before noise and ADC (what the current sensor measures)."""
        if k > 0:
            self._close_window(k - 1, t_us)
        state = self.plant_state(t_us)
        angle = float(state[2])
        mean_rad_s = (angle - self._last_angle) / self.system.sample_time if k > 0 else 0.0
        self._last_angle = angle
        self._truth[k] = {"true_speed": mean_rad_s * RPM_PER_RAD_S, "true_count": float(count),
                          "true_current": float(state[3])}
        self._window_start = t_us

    def _close_window(self, k: int, t_us: int) -> None:
        span = max(t_us - self._window_start, 1)
        row = self._truth[k]
        pwm_energy = self._pwm_integral + self.pwm * (t_us - self._pwm_since)
        row["true_pwm"] = pwm_energy / span
        row["true_load"] = (self._load_integral(t_us) - self._load_integral(self._window_start)) / span
        self._pwm_integral, self._pwm_since = 0.0, t_us

    def finish(self) -> None:
        """Closes the last sample's ground truth at the run's end."""
        if self._truth:  # a sensor whose clock runs slow has its last ticks after the run's end
            self._close_window(max(self._truth), self.end_us)


def random_setpoints(duration: float, rng: np.random.Generator) -> tuple[tuple[float, float], ...]:
    """Setpoint steps between 80 and 180 rpm, each held 3 to 8 s (below saturation under load)."""
    t, steps = 0.0, []
    while t < duration:
        steps.append((round(t, 2), float(rng.integers(80, 181))))
        t += float(rng.uniform(3.0, 8.0))
    return tuple(steps)


def step_profile(steps: tuple[tuple[float, float], ...], n: int, period: float) -> np.ndarray:
    """Per-sample values of a (time, value) step profile."""
    t = np.arange(n) * period
    out = np.full(n, float(steps[0][1]))
    for start, value in steps:
        out[t >= start - 1e-9] = value
    return out


def multilevel_excitation(n: int, rng: np.random.Generator) -> np.ndarray:
    """Random PWM levels 30..240, each held 1 to 40 samples: rich in both fast and slow content."""
    out = np.empty(n)
    k = 0
    while k < n:
        hold = int(rng.integers(1, 41))
        out[k:k + hold] = rng.integers(30, 241)
        k += hold
    return out


def sampled(result: SimulationResult) -> SampledLog:
    """What the IDS sees (the bus, sampled exactly as a CAN log of the run would be read),
    joined with the ground truth columns."""
    data_frames = [f for f in result.frames if not f.can_id & CAN_ERR_FLAG]  # a bus-off's error frames are no data
    frames = pd.DataFrame({"t": [f.t_us / 1e6 for f in data_frames],
                           "can_id": [f.can_id for f in data_frames],
                           "data": [f.data for f in data_frames]})
    sent = {f.can_id for f in data_frames}
    present = [n for n, s in result.system.signals.items() if s.can_id in sent]
    log = frames_to_samples(frames, result.system, f"<simulation {result.scenario.name}>", present)
    log.samples = log.samples.join(result.truth)
    return log
