"""The event simulator's runs, many at once: the DC-motor testbed on any ECU clocks.

batch.py's lockstep replays the one sequence of events a period has on ideal clocks. Drifting
clocks, send jitter and lost frames give every run an order of its own: a sensor's frame waits
for another one's on the bus at instants of that run only, the setpoint drifts across the
sensors' instants, a lost frame leaves a hole. This module keeps, per run, the calendar the
event simulator (testbed.py and bus.py) keeps: the same events at the same microseconds, ties
broken by the order they were scheduled in, the bus's pending frames and its arbitration. A
step takes the kind of the earliest event of all and handles it, as arrays, for every run whose
next event is of that kind: each run still goes through its own events in its own order, and
the runs keep together in time. A run's draws (sensor noise, send loss and jitter) come from its
own streams in blocks (testbed.SendDraws), so they are those of the run simulated alone.

Its logs equal the event simulator's bit for bit (tests/test_event_batch.py). What it supports
(`supports`): closed-loop runs of the DC-motor testbed with ECUs that act on each frame
(controller_trigger and actuator_apply "each_frame"), no actuator_min_interval, at most one
attack. Elsewhere it raises batch.Unsupported and the caller runs the event simulator.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd

from ..can_codec import SignalCodec
from ..system import SystemDescription
from .batch import BatchMotors, SignalQuantizer, Unsupported, refuse_unless_one_kind, run_inputs, sampled_log
from .batch import supports as lockstep_supports
from .bus import frame_bits
from .scenarios import Scenario
from .testbed import RPM_PER_RAD_S, EcuClock, SendDraws, TestbedProfile, clock_stream

__all__ = ["MIN_RUNS", "EventBatch", "FramesByRaw", "supports"]

MIN_RUNS = 32  # a step costs about what one run's event does alone: fewer runs go faster one by one

NEVER = np.iinfo(np.int64).max
SEQ_BITS = 24  # a calendar key is (time << SEQ_BITS) + insertion number: heap order, as one integer
PENDING = 8  # frames a run's bus holds queued at once
# calendar slots: one per kind of event a run can have pending (a FIFO kind takes several)
TICK_SPEED, TICK_CURRENT, TICK_SETPOINT, INJECT, ARBITRATE, DELIVER = range(6)
COMPUTE = (6, 7, 8)  # PID runs due (a speed frame each; genuine and injected ones 300 us apart)
APPLY = (9, 10)  # commands the H-bridge takes 50 us after their frame
SLOTS = 11
# senders on the bus
SUPERVISOR, SPEED_SENSOR, CURRENT_SENSOR, CONTROLLER, ATTACKER = range(5)
SENDER_NAMES = ("supervisor", "speed_sensor", "current_sensor", "controller", "attacker")


def supports(system: SystemDescription, scenario: Scenario) -> str | None:
    """None when runs of `scenario` can be simulated here, else why not: the lockstep's
    conditions but its timing (batch.supports), with ECUs that act on each frame."""
    why = lockstep_supports(system, scenario)
    p = system.platform
    if why is None and (p.controller_trigger != "each_frame" or p.actuator_apply != "each_frame"):
        return "the event batch runs ECUs that act on each frame"
    return why


class _Draws:
    """Every run's SendDraws of one ECU as arrays: the i-th send of run r is lost where
    lost[r, i] and queued jitter[r, i] us late."""

    def __init__(self, clock: EcuClock, ecu: str, seeds: list[int]):
        self.draws = [SendDraws(clock, clock_stream(seed, ecu)) for seed in seeds]
        self.lost = np.zeros((len(seeds), 0), bool)
        self.jitter = np.zeros((len(seeds), 0), np.int64)
        self.used = np.zeros(len(seeds), np.int64)

    def take(self, runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The next send's (lost, jitter) of each of `runs`."""
        i = self.used[runs]
        if i.max() >= self.lost.shape[1]:
            blocks = [d.block() for d in self.draws]
            self.lost = np.hstack([self.lost, np.array([b[0] for b in blocks])])
            self.jitter = np.hstack([self.jitter, np.array([b[1] for b in blocks])])
        self.used[runs] = i + 1
        return self.lost[runs, i], self.jitter[runs, i]


class FramesByRaw:
    """SignalQuantizer by the raw field the codec puts on the bus: each raw's decoded value and frame
    bits looked up as arrays, each raw encoded once (the first time a run sends it)."""

    def __init__(self, codec: SignalCodec, name: str):
        self.codec, self.name = codec, name
        self.lo, self.hi = codec.limits(name)
        raw_lo, raw_hi = np.sort(codec.raw_of(name, [self.lo, self.hi]))
        self.raw_lo = int(raw_lo)
        self.decoded = np.full(int(raw_hi) - self.raw_lo + 1, np.nan)
        self.bits = np.zeros(len(self.decoded), np.int64)

    def __call__(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        at = self.codec.raw_of(self.name, np.clip(values, self.lo, self.hi)) - self.raw_lo
        new = self.bits[at] == 0
        if new.any():
            for value, i in zip(values[new].tolist(), at[new].tolist()):
                if not self.bits[i]:
                    can_id, data = self.codec.encode(self.name, value)
                    decoded = self.codec.decode_one(self.name, can_id, data)
                    if self.codec.raw(self.name, decoded) - self.raw_lo != i:
                        raise Unsupported(f"{self.name}: the codec's raw field of {value!r} is not raw_of's")
                    self.decoded[i], self.bits[i] = decoded, frame_bits(can_id, data)
        return self.decoded[at], self.bits[at]


def _frames_of(codec: SignalCodec, name: str):
    """The fastest exact quantizer of a signal: by raw field where its DBC bounds the field."""
    lo, hi = codec.limits(name)
    if lo is None or hi is None or abs(codec.raw(name, hi) - codec.raw(name, lo)) > 1 << 20:
        return SignalQuantizer(codec, name)
    return FramesByRaw(codec, name)


class EventBatch:
    """B closed-loop runs of one scenario's kind (same attack point and signal; windows,
    magnitudes, loads and seeds per run; runs without an attack may join a bias's), each on its
    own calendar."""

    def __init__(self, system: SystemDescription, scenarios: list[Scenario], duration: float, seeds: list[int]):
        refuse_unless_one_kind(supports, system, scenarios, unattacked=True)
        self.system, self.scenarios, self.seeds = system, scenarios, seeds
        self.profile = p = TestbedProfile.from_system(system)
        roles = system.roles
        self.signals = (roles.plant_outputs[0], roles.plant_inputs[0], roles.context[0], roles.setpoint)
        self.SPEED, self.COMMAND, self.CONTEXT, self.SETPOINT = range(4)
        self.can_ids = np.array([system.signals[n].can_id for n in self.signals], np.int64)
        self.period_us = T = int(round(system.sample_time * 1e6))
        self.n = int(round(duration / system.sample_time))
        self.end_us = self.n * T
        B = self.runs = len(scenarios)
        self.codec = SignalCodec(system)
        self.q = [_frames_of(self.codec, name) for name in self.signals]
        self.bit_us = 1e6 / system.platform.bus_bitrate

        def clock(ecu: str) -> EcuClock:
            return p.clocks.get(ecu, EcuClock())
        self.draws = [(_Draws(clock(e), e, seeds) if clock(e) != EcuClock() else None) for e in SENDER_NAMES]
        self.ticks = {slot: np.array([clock(ecu).tick_us(k, T, phase) for k in range(self.n)], np.int64)
                      for slot, ecu, phase in ((TICK_SPEED, "speed_sensor", p.sensor_phase_us),
                                               (TICK_CURRENT, "current_sensor", p.current_phase_us),
                                               (TICK_SETPOINT, "supervisor", p.setpoint_phase_us))}

        self.attack = next((s.attacks[0] for s in scenarios if s.attacks), None)
        attacks = []
        if self.attack is not None:  # a run without an attack (beside a bias): the bias, its window after the run's end
            idle = replace(self.attack, start=duration + 1.0, stop=duration + 1.0, magnitude=0.0)
            attacks = [s.attacks[0] if s.attacks else idle for s in scenarios]
            self.a_start = np.array([a.start for a in attacks])
            self.a_stop = np.array([a.stop for a in attacks])
            self.a_magnitude = np.array([a.magnitude for a in attacks])
        self.masquerade = self.attack is not None and self.attack.point == "masquerade"
        if self.masquerade:
            if self.attack.signal not in (self.signals[self.SPEED], self.signals[self.COMMAND]):
                raise Unsupported("the batch replays masquerades of the speed or the command only")
            rates = {a.rate or system.platform.injection_rate for a in attacks}
            if len(rates) != 1:
                raise Unsupported("one injection rate per batch")
            self.interval_us = max(1, int(round(T / rates.pop())))
            self.inj_start = np.array([int(round(a.start * 1e6)) for a in attacks], np.int64)
            self.inj_stop = np.array([int(round(a.stop * 1e6)) for a in attacks], np.int64)
            self.victim = self.SPEED if self.attack.signal == self.signals[self.SPEED] else self.COMMAND

        # the plant: the torque response at every sensor read (a whole run's reads are known)
        step = p.step_us
        n_cells = -(-self.end_us // step)
        reads = np.concatenate([self.ticks[TICK_SPEED], self.ticks[TICK_CURRENT]])
        read_cells, self.read_of = np.unique(np.minimum(reads // step, n_cells - 1), return_inverse=True)
        self.read_of = self.read_of.reshape(2, self.n)  # [speed, current] x k -> index of the read's cell
        self.motors = BatchMotors(p.motor, step, B, n_cells, read_cells)
        speed_ticks = self.ticks[TICK_SPEED]
        self.n_truth = int(np.count_nonzero(speed_ticks < self.end_us))  # the speed sensor's ticks in the run
        edges = np.append(speed_ticks[:self.n_truth], self.end_us)  # its windows' bounds, for the truth
        self.load_integral, self.noise, self.setpoints = run_inputs(p, self.motors, scenarios, seeds, duration,
                                                                    system.sample_time, self.n, edges)

    # --- the calendar -------------------------------------------------------------------------
    def _at(self, runs: np.ndarray, slot, t_us: np.ndarray) -> None:
        """Schedule an event of `slot` (one, or one per run) at t_us, after those already set
        for then (Scheduler.at). One insertion counter serves every run: it orders each run's
        insertions as the run's own counter would."""
        self.keys[runs, slot] = (t_us << SEQ_BITS) + self.seq
        self.seq += 1

    def _next_of(self, runs: np.ndarray, slots: tuple[int, ...], count: np.ndarray, what: str) -> np.ndarray:
        """The slot of each run's next event of a kind that comes due in the order it is
        scheduled (a PID run, a command): the slots in turn, as a ring."""
        number = count[runs]
        count[runs] = number + 1
        slot = np.asarray(slots)[number % len(slots)]
        if (self.keys[runs, slot] != NEVER).any():
            raise Unsupported(f"more {what} due at once than the batch holds")
        return slot

    # --- attacks ------------------------------------------------------------------------------
    def _attacked(self, point: str, signal: int, runs: np.ndarray, value: np.ndarray, t_us: np.ndarray) -> np.ndarray:
        a = self.attack
        if a is None or a.point != point or a.signal != self.signals[signal]:
            return value
        t = t_us * 1e-6
        on = (self.a_start[runs] <= t) & (t < self.a_stop[runs])
        if not on.any():
            return value
        return np.where(on, a.apply(value, self.a_magnitude[runs], t, self.a_start[runs]), value)

    # --- the bus ------------------------------------------------------------------------------
    def _send(self, sender: int, signal: int, runs: np.ndarray, value: np.ndarray, t_us: np.ndarray) -> None:
        """The sender's frame of `signal`, computed at t_us: queued after its jitter unless lost
        (BusTestbed.queued_at), then CanBus.send."""
        draws = self.draws[sender]
        if draws is not None and len(runs):
            lost, jitter = draws.take(runs)
            t_us = t_us + jitter
            if lost.any():
                keep = ~lost
                runs, value, t_us = runs[keep], value[keep], t_us[keep]
        if not len(runs):
            return
        decoded, bits = self.q[signal](value)
        number = self.bus_seq[runs]
        self.bus_seq[runs] = number + 1
        slot = number % PENDING  # a frame's place on the bus; free unless PENDING frames wait
        if (self.pend_key[runs, slot] != NEVER).any():
            raise Unsupported("more frames queued at once than the batch holds")
        self.pend_key[runs, slot] = (self.can_ids[signal] << 32) + number
        self.queued[runs] += 1
        self.pend_ready[runs, slot] = t_us
        self.pend_duration[runs, slot] = np.rint(bits * self.bit_us).astype(np.int64)
        self.pend_value[runs, slot] = decoded
        self.pend_what[runs, slot] = signal * len(SENDER_NAMES) + sender
        self._schedule_arbitration(runs, np.maximum(t_us, self.busy[runs]))

    def _schedule_arbitration(self, runs: np.ndarray, t_us: np.ndarray) -> None:
        if not len(runs):
            return
        need = ~self.arbitration[runs]
        if not need.all():
            runs, t_us = runs[need], t_us[need]
        self.arbitration[runs] = True
        self._at(runs, ARBITRATE, t_us)

    def _arbitrate(self, runs: np.ndarray, t_us: np.ndarray) -> None:
        """The lowest id of the frames ready goes on the wire (equal ids in queueing order);
        none ready: wait for the first (CanBus._arbitrate)."""
        self.arbitration[runs] = False
        key, ready_at = self.pend_key[runs], self.pend_ready[runs]
        ready_key = np.where(ready_at <= t_us[:, None], key, NEVER)
        winner = ready_key.argmin(axis=1)
        go = ready_key.min(axis=1) != NEVER
        if not go.all():
            wait = ~go & (key != NEVER).any(axis=1)
            if wait.any():
                self._schedule_arbitration(runs[wait], np.where(key[wait] != NEVER, ready_at[wait], NEVER).min(axis=1))
            runs, t_us, winner = runs[go], t_us[go], winner[go]
            if not len(runs):
                return
        end = t_us + self.pend_duration[runs, winner]
        self.busy[runs] = end
        self.wire_value[runs] = self.pend_value[runs, winner]
        self.wire_what[runs] = self.pend_what[runs, winner]
        self.pend_key[runs, winner] = NEVER
        queued = self.queued[runs] - 1
        self.queued[runs] = queued
        self._at(runs, DELIVER, end)
        more = queued > 0
        if more.any():
            self._schedule_arbitration(runs[more], end[more])

    def _deliver(self, runs: np.ndarray, t_us: np.ndarray) -> None:
        """The frame's end: the logger, then every node but its sender (CanBus._deliver)."""
        signal, sender = np.divmod(self.wire_what[runs], len(SENDER_NAMES))
        value = self.wire_value[runs]
        self.log.append((runs, t_us, signal, value))
        # the controller (which sends neither) takes setpoints and speeds
        m = signal == self.SETPOINT
        if m.any():
            self.setpoint[runs[m]] = value[m]
        m = signal == self.SPEED
        if m.any():  # the controller: the speed, and its PID compute_us later
            r, t = runs[m], t_us[m]
            self.measured[r] = self._attacked("controller_input", self.SPEED, r, value[m], t)
            self._at(r, self._next_of(r, COMPUTE, self.computes, "PID runs"), t + self.profile.controller_compute_us)
        m = signal == self.COMMAND
        if m.any():  # the actuator: the command, on the H-bridge latency_us later
            r, t = runs[m], t_us[m]
            command = self._attacked("actuator_input", self.COMMAND, r, value[m], t)
            slot = self._next_of(r, APPLY, self.applies, "commands")
            self.apply_value[r, slot - APPLY[0]] = np.clip(np.round(command), self.profile.output_min,
                                                            self.profile.output_max)
            self._at(r, slot, t + self.profile.actuator_latency_us)
        if self.masquerade:  # the attacker watches the genuine frames of its victim
            m = (signal == self.victim) & (sender != ATTACKER)
            self.last_genuine[runs[m]] = value[m]
        more = self.queued[runs] > 0
        if more.any():
            self._schedule_arbitration(runs[more], np.maximum(t_us[more], self.busy[runs[more]]))

    # --- the ECUs -----------------------------------------------------------------------------
    def _tick_speed(self, runs: np.ndarray, t_us: np.ndarray) -> None:
        """SpeedSensorEcu.sample and Testbed.record_sample, then the next tick."""
        p, ts = self.profile, self.system.sample_time
        k = self.k[runs, TICK_SPEED]
        state = self.motors.read(runs, self.read_of[0, k], t_us)
        pulses = np.floor(state[:, 2] * p.pulses_per_revolution / (2.0 * math.pi))
        count = pulses - self.last_pulses[runs]
        self.last_pulses[runs] = pulses
        speed = count * 60.0 / (p.pulses_per_revolution * ts)
        later = k > 0
        if later.any():
            self._close_window(runs[later], k[later] - 1, t_us[later])
        angle = state[:, 2]
        truth = self.truth
        truth["true_speed"][k, runs] = np.where(later, (angle - self.last_angle[runs]) / ts, 0.0) * RPM_PER_RAD_S
        truth["true_count"][k, runs] = count
        truth["true_current"][k, runs] = state[:, 3]
        self.last_angle[runs] = angle
        self.window_start[runs] = t_us
        speed = self._attacked("sensor_output", self.SPEED, runs, speed, t_us)
        self._send(SPEED_SENSOR, self.SPEED, runs, speed, t_us)
        self._next_tick(runs, TICK_SPEED, k)

    def _tick_current(self, runs: np.ndarray, t_us: np.ndarray) -> None:
        """CurrentSensorEcu.sample, then the next tick."""
        p = self.profile
        k = self.k[runs, TICK_CURRENT]
        state = self.motors.read(runs, self.read_of[1, k], t_us)
        raw = state[:, 3] + p.current_noise_std * self.noise[k, runs]
        if p.current_adc_lsb > 0:
            raw = np.round(raw / p.current_adc_lsb) * p.current_adc_lsb
        self._send(CURRENT_SENSOR, self.CONTEXT, runs, raw, t_us)
        self._next_tick(runs, TICK_CURRENT, k)

    def _tick_setpoint(self, runs: np.ndarray, t_us: np.ndarray) -> None:
        """SupervisorEcu.tick: the next sample's setpoint, then the next tick."""
        k = self.k[runs, TICK_SETPOINT]
        sends = k + 1 < self.n
        self._send(SUPERVISOR, self.SETPOINT, runs[sends], self.setpoints[k[sends] + 1, runs[sends]], t_us[sends])
        self._next_tick(runs, TICK_SETPOINT, k)

    def _next_tick(self, runs: np.ndarray, slot: int, k: np.ndarray) -> None:
        more = k + 1 < self.n
        runs, k = runs[more], k[more]
        self.k[runs, slot] = k + 1
        self._at(runs, slot, self.ticks[slot][k + 1])

    def _compute(self, runs: np.ndarray, t_us: np.ndarray) -> None:
        """ControllerEcu.compute: the PID on the latest setpoint and speed, its command sent."""
        p, ts = self.profile, self.system.sample_time
        lo, hi = p.output_min, p.output_max
        last_v = self.last_v[runs]
        e = self.setpoint[runs] - self.measured[runs]
        sat_last = np.minimum(np.maximum(last_v, lo), hi)
        integral = self.integral[runs] + ts * (p.ki * e + p.kb * (sat_last - last_v))
        derivative = np.where(self.computed[runs], p.kd * (e - self.last_e[runs]) / ts, 0.0)
        v = p.kp * e + integral + derivative
        self.integral[runs], self.last_v[runs], self.last_e[runs] = integral, v, e
        self.computed[runs] = True
        command = np.floor(np.minimum(np.maximum(v, lo), hi) + 0.5)
        command = self._attacked("controller_output", self.COMMAND, runs, command, t_us)
        self._send(CONTROLLER, self.COMMAND, runs, command, t_us)

    def _apply(self, runs: np.ndarray, t_us: np.ndarray, slot: np.ndarray) -> None:
        """The H-bridge takes a command (Testbed.apply_pwm); `slot`: each run's APPLY slot."""
        value = self.apply_value[runs, slot - APPLY[0]]
        changed = value != self.pwm[runs]
        r, t = runs[changed], t_us[changed]
        self.pwm_integral[r] += self.pwm[r] * (t - self.pwm_since[r])
        self.pwm_since[r] = t
        self.motors.set_voltage_of(r, t, self.profile.motor.supply_voltage / 255.0 * value[changed])
        self.pwm[runs] = value

    def _inject(self, runs: np.ndarray, t_us: np.ndarray) -> None:
        """MasqueradeAttacker.inject: a forged frame within the window, and the next one."""
        inside = (self.inj_start[runs] <= t_us) & (t_us < self.inj_stop[runs])
        runs, t_us = runs[inside], t_us[inside]
        last = self.last_genuine[runs]
        has = ~np.isnan(last)
        if has.any():
            r, t = runs[has], t_us[has]
            forged = self.attack.apply(last[has], self.a_magnitude[r], t * 1e-6, self.a_start[r])
            self._send(ATTACKER, self.victim, r, forged, t)
        nxt = t_us + self.interval_us
        more = nxt < self.n * self.period_us
        self._at(runs[more], INJECT, nxt[more])

    def _close_window(self, runs: np.ndarray, k: np.ndarray, t_us: np.ndarray) -> None:
        """Testbed._close_window: the mean PWM and load of sample k's period."""
        span = np.maximum(t_us - self.window_start[runs], 1)
        self.truth["true_pwm"][k, runs] = (self.pwm_integral[runs] + self.pwm[runs] * (t_us - self.pwm_since[runs])) / span
        self.truth["true_load"][k, runs] = (self.load_integral[runs, k + 1] - self.load_integral[runs, k]) / span
        self.pwm_integral[runs] = 0.0
        self.pwm_since[runs] = t_us

    # --- the run ------------------------------------------------------------------------------
    def run(self) -> list:
        """Every run's events, in its own order, all runs stepped together.

        Returns
        -------
        list of SampledLog
            One sampled log per run, as the one-run testbed writes them.
        """
        B, n = self.runs, self.n
        self.keys = np.full((B, SLOTS), NEVER, np.int64)
        self.seq = 0
        self.k = np.zeros((B, SLOTS), np.int64)
        self.pend_key = np.full((B, PENDING), NEVER, np.int64)
        self.pend_ready = np.zeros((B, PENDING), np.int64)
        self.pend_duration = np.zeros((B, PENDING), np.int64)  # on the wire, us
        self.pend_value = np.zeros((B, PENDING))  # as decoded
        self.pend_what = np.zeros((B, PENDING), np.int64)  # signal * senders + sender
        self.bus_seq = np.zeros(B, np.int64)
        self.queued = np.zeros(B, np.int64)  # frames pending on the bus
        self.computes, self.applies = np.zeros(B, np.int64), np.zeros(B, np.int64)  # scheduled so far
        self.busy = np.zeros(B, np.int64)
        self.arbitration = np.zeros(B, bool)
        self.wire_value = np.zeros(B)  # the frame on the wire
        self.wire_what = np.zeros(B, np.int64)
        self.log: list[tuple[np.ndarray, ...]] = []
        self.setpoint, self.measured = np.zeros(B), np.zeros(B)
        self.integral, self.last_v, self.last_e = np.zeros(B), np.zeros(B), np.zeros(B)
        self.computed = np.zeros(B, bool)
        self.apply_value = np.zeros((B, len(APPLY)))
        self.pwm, self.pwm_integral, self.pwm_since = np.zeros(B), np.zeros(B), np.zeros(B, np.int64)
        self.last_pulses, self.last_angle = np.zeros(B), np.zeros(B)
        self.window_start = np.zeros(B, np.int64)
        self.last_genuine = np.full(B, np.nan)
        self.truth = {c: np.zeros((n, B)) for c in ("true_speed", "true_count", "true_current", "true_pwm", "true_load")}

        # the testbed's construction, in its order: the sensors' first ticks, the supervisor's
        # first setpoint (sent at once) and its first tick, the attacker's first injection
        every = np.arange(B)
        zero = np.zeros(B, np.int64)
        self._at(every, TICK_SPEED, zero + self.ticks[TICK_SPEED][0])
        self._at(every, TICK_CURRENT, zero + self.ticks[TICK_CURRENT][0])
        self._send(SUPERVISOR, self.SETPOINT, every, self.setpoints[0].copy(), zero)
        self._at(every, TICK_SETPOINT, zero + self.ticks[TICK_SETPOINT][0])
        if self.masquerade:
            self._at(every, INJECT, self.inj_start.copy())

        handlers = {TICK_SPEED: self._tick_speed, TICK_CURRENT: self._tick_current,
                    TICK_SETPOINT: self._tick_setpoint, INJECT: self._inject, ARBITRATE: self._arbitrate,
                    DELIVER: self._deliver, COMPUTE[0]: self._compute, APPLY[0]: self._apply}
        kind_of = np.array([COMPUTE[0] if s in COMPUTE else APPLY[0] if s in APPLY else s for s in range(SLOTS)])
        end_key = self.end_us << SEQ_BITS
        keys = self.keys
        while True:
            if self.seq >= 1 << SEQ_BITS:
                raise Unsupported("more events than a calendar key holds")
            slot = keys.argmin(axis=1)
            first = keys[every, slot]
            earliest = first.argmin()
            if first[earliest] >= end_key:
                break
            # the kind of the earliest event of all, for every run whose next event it is: the
            # runs keep together in time, so one kind's step takes most of them
            kind = kind_of[slot[earliest]]
            runs = np.flatnonzero((kind_of[slot] == kind) & (first < end_key))
            t_us = first[runs] >> SEQ_BITS
            if kind == APPLY[0]:
                taken = slot[runs]
                keys[runs, taken] = NEVER
                self._apply(runs, t_us, taken)
                continue
            keys[runs, slot[runs] if kind == COMPUTE[0] else kind] = NEVER
            handlers[kind](runs, t_us)

        last = self.n_truth - 1  # Testbed.finish: the last sample's window closes at the run's end
        self._close_window(every, np.full(B, last), np.full(B, self.end_us, np.int64))
        return self._logs()

    def _logs(self) -> list:
        runs, t_us, signal, value = (np.concatenate(part) for part in zip(*self.log))
        order = np.argsort(runs, kind="stable")  # each run's frames in the order they ended
        runs, t_us, signal, value = runs[order], t_us[order], signal[order], value[order]
        bounds = np.searchsorted(runs, np.arange(self.runs + 1))
        out = []
        index = pd.Index(np.arange(self.n_truth), name="k")
        for r in range(self.runs):
            lo, hi = bounds[r], bounds[r + 1]
            per_signal = {}
            for s, name in enumerate(self.signals):
                mine = signal[lo:hi] == s
                if mine.any():
                    per_signal[name] = (t_us[lo:hi][mine], value[lo:hi][mine])
            table = pd.DataFrame({c: v[:self.n_truth, r] for c, v in self.truth.items()}, index=index)
            out.append(sampled_log(self.system, self.codec, self.scenarios[r], per_signal, table,
                                   self.profile.sensor_phase_us))
        return out
