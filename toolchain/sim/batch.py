"""Many runs of the DC-motor testbed at once, in lockstep: the Monte Carlo campaign's simulator.

The event simulator (testbed.py) is the reference and stays the only one `idtool simulate` uses.
It spends its time in Python per event: a 60 s run is some 10 000 events. Under the platform
semantics most campaigns use, though, every period of every run is the same short sequence of
events, with only times and values differing between runs:

    t_k       plant read; speed and current frames queued (and an injected frame, if any);
              they go out back to back, lowest id first
    + frame   controller receives the speed; 300 us later its PID runs and queues the command
    + frame   actuator receives the command; 50 us later the H-bridge takes it
    t_k + j T/rate   (masquerade) an injected frame, and what it triggers as above
    t_k + 45 ms      setpoint for the next period
    (with ECU timers: the PID at t_k + 2 ms on the latest values, the H-bridge at t_k + 4 ms)

This module replays that sequence with numpy arrays over the runs: each event of the event
simulator becomes one vectorized step, masked where a run does not have it (an injection outside
its attack window), with the same floating-point operations in the same order. Its logs equal the
event simulator's bit for bit (tests/test_batch.py: every scenario, samples and ground truth).

What it supports (`supports`): the DC-motor testbed under every controller_trigger,
actuator_apply and ids_sample (an ECU on its own timer is one more slot of the period); no
actuator_min_interval; at most one attack, not active in the first period; a masquerade whose
injection interval divides the period, starting and stopping on its grid. Where a run's timing
leaves the sequence above (a frame still on the bus when another is queued, an injection slot
overlapping the next, a timer at the instant of another event), the batch raises `Unsupported`
rather than guess, and the caller falls back to the event simulator.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.signal import lfilter

from ..can_codec import SignalCodec
from ..frameclock import (
    changed_after_anchor,
    guard_us,
    interpolated,
    sampled_before,
    samples_of,
    taken_frames,
    unsure_after_anchor,
)
from ..logs import SampledLog, filled, resampled_at
from ..system import SystemDescription
from .bus import frame_bits
from .plant import MotorParameters, modal_form, phi1
from .scenarios import NETWORK_POINTS, Scenario
from .testbed import RPM_PER_RAD_S, TestbedProfile, attack_truth_columns, ideal_clocks, random_setpoints, step_profile

__all__ = ["BatchMotors", "BatchTestbed", "SignalQuantizer", "Unsupported", "attack_kind", "refuse_unless_one_kind",
           "run_inputs", "sampled_log", "supports", "takes_unattacked"]


class Unsupported(Exception):
    """The batch cannot reproduce the event simulator for these runs; run them one by one."""


def supports(system: SystemDescription, scenario: Scenario) -> str | None:
    """None when runs of `scenario` can be simulated in a batch, else why not."""
    if system.simulator.get("model") != "dc_motor":
        return "only the DC-motor testbed has a batch simulator"
    p = system.platform
    if p.actuator_min_interval > 0:
        return "the batch does not model the actuator's minimum command interval"
    if scenario.mode != "closed_loop":
        return "open-loop runs are simulated one by one"
    if len(scenario.attacks) > 1:
        return "the batch replays at most one attack"
    if any(a.point in NETWORK_POINTS for a in scenario.attacks):
        return "network tactics run on the event simulator"
    return None


def attack_kind(scenario: Scenario) -> tuple[tuple[str, str, str], ...]:
    """What runs of one batch share: their attacks' points, signals and kinds (windows,
    magnitudes, loads and seeds may differ from run to run)."""
    return tuple((a.point, a.signal, a.kind) for a in scenario.attacks)


def takes_unattacked(kind: tuple[tuple[str, str, str], ...]) -> bool:
    """Whether runs without an attack may share an event batch with runs of this attack_kind: a
    bias is applied only where a run's window is open, so a run without one is simulated as it
    would be alone; a masquerade's injections are events of every run of its batch."""
    return bool(kind) and all(point != "masquerade" for point, _, _ in kind)


def refuse_unless_one_kind(supports, system: SystemDescription, scenarios: list[Scenario],
                           unattacked: bool = False) -> None:
    """Raise Unsupported unless `supports` takes every scenario and they share one attack_kind;
    with `unattacked`, runs without an attack may go beside those of a kind that takes_unattacked."""
    for scen in scenarios:
        why = supports(system, scen)
        if why:
            raise Unsupported(why)
    kinds = {attack_kind(s) for s in scenarios}
    attacked = kinds - {()}
    if unattacked and len(attacked) == 1 and takes_unattacked(next(iter(attacked))):
        return
    if len(kinds) != 1:
        raise Unsupported("a batch runs one kind of attack" + (" (and runs without an attack beside a bias)"
                                                               if unattacked else ""))


def run_inputs(p: TestbedProfile, motors: "BatchMotors", scenarios: list[Scenario], seeds: list[int], duration: float,
               sample_time: float, n: int, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What each run draws before it starts, from its streams as Testbed draws them: its torque
    (load and ripple, put in `motors`), the load's integral at `edges` (us), the current sensor's
    noise and the setpoints per sample ((n, B) each)."""
    step, n_cells = motors.step_us, motors.n_cells
    cell_starts = np.arange(n_cells) * step * 1e-6
    edge_cells = np.minimum(edges // step, n_cells - 1)
    load_integral = np.zeros((len(scenarios), len(edges)))
    noise, setpoints = [], []
    for r, (scen, seed) in enumerate(zip(scenarios, seeds)):
        streams = np.random.SeedSequence(seed).spawn(4)
        rng_plant, rng_current, rng_setpoint, _ = (np.random.default_rng(s) for s in streams)
        load = scen.load_torque(cell_starts)
        ripple = p.motor.torque_noise_std * rng_plant.standard_normal(n_cells)
        motors.set_torque(r, load + ripple)
        energy = np.concatenate([[0.0], np.cumsum(load * step)])
        load_integral[r] = energy[edge_cells] + load[edge_cells] * (edges - edge_cells * step)
        noise.append(rng_current.standard_normal(n))
        setpoints.append(step_profile(scen.setpoints or random_setpoints(duration, rng_setpoint), n, sample_time))
    return load_integral, np.array(noise).T, np.array(setpoints).T


class SignalQuantizer:
    """One signal through the codec, as a frame on the bus: the value a receiver decodes and the
    frame's length in bits. Memoized per value, as the simulator's codec and bus are."""

    def __init__(self, codec: SignalCodec, name: str):
        self.codec, self.name = codec, name
        self.cache: dict[float, tuple[float, int]] = {}

    def __call__(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not len(values):
            return np.zeros(0), np.zeros(0, np.int64)
        cache = self.cache
        out = [cache.get(v) or self._add(v) for v in values.tolist()]
        decoded, bits = zip(*out)
        return np.array(decoded), np.array(bits, np.int64)

    def _add(self, value: float) -> tuple[float, int]:
        can_id, data = self.codec.encode(self.name, value)
        self.cache[value] = found = (self.codec.decode_one(self.name, can_id, data), frame_bits(can_id, data))
        return found


class BatchMotors:
    """DCMotor (plant.py) for B runs: the same modal arithmetic, element for element."""

    def __init__(self, params: MotorParameters, step_us: int, runs: int, n_cells: int, read_cells: np.ndarray):
        lam, V, b_voltage, b_torque = modal_form(params)
        self.lam, self.V, self._b_voltage, self._b_torque = lam, V, b_voltage, b_torque
        self.step_us, self.n_cells = step_us, n_cells
        # the torque response only where the plant is read (at whole cells: every sample instant)
        self.read_cells = read_cells
        self._q_torque = np.zeros((runs, len(read_cells), len(lam)), lam.dtype)
        self._torque_at_read = np.zeros((runs, len(read_cells)))
        self._q_voltage = np.zeros((runs, len(lam)), lam.dtype)
        self._t_us = np.zeros(runs, np.int64)
        self._voltage = np.zeros(runs)

    def set_torque(self, run: int, cell_torque: np.ndarray) -> None:
        """Run `run`'s torque (load plus ripple) per integration step, filtered per mode as
        DCMotor does; only its values at the reads are kept."""
        lam, h = self.lam, self.step_us * 1e-6
        a, g = np.exp(lam * h), h * phi1(lam * h) * self._b_torque
        torque = cell_torque.astype(lam.dtype)
        for i in range(len(lam)):
            q = np.zeros(self.n_cells + 1, lam.dtype)
            q[1:] = lfilter([g[i]], [1.0, -a[i]], torque)
            self._q_torque[run, :, i] = q[self.read_cells]
        self._torque_at_read[run] = cell_torque[np.minimum(self.read_cells, self.n_cells - 1)]

    def _propagator(self, dt_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        dt = dt_us * 1e-6
        x = self.lam[None, :] * dt[:, None]
        return np.exp(x), dt[:, None] * phi1(x)

    def _voltage_response(self, t_us: np.ndarray, runs=slice(None)) -> np.ndarray:
        """The modal voltage response at t_us of `runs` (all by default)."""
        decay, gain = self._propagator(t_us - self._t_us[runs])
        return decay * self._q_voltage[runs] + gain * (self._b_voltage[None, :] * self._voltage[runs][:, None])

    def set_voltage(self, mask: np.ndarray, t_us: np.ndarray, voltage: np.ndarray) -> None:
        """The runs of `mask` see `voltage` from `t_us` on (each advanced to that instant first)."""
        if not mask.any():
            return
        q = self._voltage_response(t_us)
        self._q_voltage = np.where(mask[:, None], q, self._q_voltage)
        self._t_us = np.where(mask, t_us, self._t_us)
        self._voltage = np.where(mask, voltage, self._voltage)

    def set_voltage_of(self, runs: np.ndarray, t_us: np.ndarray, voltage: np.ndarray) -> None:
        """DCMotor.set_voltage for `runs`, each at its own t_us."""
        self._q_voltage[runs] = self._voltage_response(t_us, runs)
        self._t_us[runs] = t_us
        self._voltage[runs] = voltage

    def read(self, runs: np.ndarray, reads: np.ndarray, t_us: np.ndarray) -> np.ndarray:
        """DCMotor.state for `runs`, each at its own t_us within its read's cell (read_cells[reads])."""
        dt = t_us - self.read_cells[reads] * self.step_us
        decay, gain = self._propagator(dt[:1] if (dt == dt[0]).all() else dt)  # one tick, one propagator
        q_torque = (decay * self._q_torque[runs, reads]
                    + gain * (self._b_torque[None, :] * self._torque_at_read[runs, reads][:, None]))
        q = self._voltage_response(t_us, runs) + q_torque
        return np.matmul(self.V[None], q[:, :, None])[:, :, 0].real

    def state(self, k: int, t_us: int) -> np.ndarray:
        """(B, 4) states at the k-th read, at t_us (a whole cell: the torque propagator is the identity)."""
        t = np.full(len(self._t_us), t_us, np.int64)
        if (t < self._t_us).any():
            raise Unsupported("plant read before the last command")
        cell = min(t_us // self.step_us, self.n_cells - 1)
        decay, gain = self._propagator(t - cell * self.step_us)
        q_torque = decay * self._q_torque[:, k] + gain * (self._b_torque[None, :] * self._torque_at_read[:, k][:, None])
        q = self._voltage_response(t) + q_torque
        return np.matmul(self.V[None], q[:, :, None])[:, :, 0].real


class BatchTestbed:
    """B closed-loop runs of one scenario's kind (same attack point and signal; windows,
    magnitudes, loads and seeds per run), period by period."""

    def __init__(self, system: SystemDescription, scenarios: list[Scenario], duration: float, seeds: list[int]):
        refuse_unless_one_kind(supports, system, scenarios)
        self.system, self.scenarios, self.seeds = system, scenarios, seeds
        self.profile = p = TestbedProfile.from_system(system)
        if not ideal_clocks(system):
            raise Unsupported("the batch runs ideal clocks (no drift, jitter or loss)")
        roles = system.roles
        self.speed, self.command = roles.plant_outputs[0], roles.plant_inputs[0]
        self.setpoint_signal, self.context = roles.setpoint, roles.context[0]
        self.period_us = int(round(system.sample_time * 1e6))
        self.n = int(round(duration / system.sample_time))
        self.end_us = self.n * self.period_us
        self.runs = len(scenarios)
        codec = self.codec = SignalCodec(system)
        self.q = {name: SignalQuantizer(codec, name) for name in (self.speed, self.command, self.setpoint_signal, self.context)}
        self.bit_us = 1e6 / system.platform.bus_bitrate
        if p.sensor_phase_us or p.current_phase_us:
            raise Unsupported("the batch samples speed and current at the period's start")
        ids = [system.signals[n].can_id for n in (self.speed, self.command, self.context, self.setpoint_signal)]
        if ids != sorted(ids) or len(set(ids)) < 4:
            raise Unsupported("the batch assumes ids ordered speed < command < context < setpoint")

        attacks = [s.attacks[0] if s.attacks else None for s in scenarios]
        self.attack = attacks[0]
        self.inj_start = self.inj_stop = np.zeros(self.runs, np.int64)  # no injection
        self.interval_us = self.period_us
        if self.attack is not None:
            self.a_start = np.array([a.start for a in attacks])
            self.a_stop = np.array([a.stop for a in attacks])
            self.a_magnitude = np.array([a.magnitude for a in attacks])
            if self.attack.point == "masquerade":
                rates = {a.rate or system.platform.injection_rate for a in attacks}
                if len(rates) != 1:
                    raise Unsupported("one injection rate per batch")
                self.interval_us = max(1, int(round(self.period_us / rates.pop())))
                self.inj_start = np.array([int(round(a.start * 1e6)) for a in attacks])
                self.inj_stop = np.array([int(round(a.stop * 1e6)) for a in attacks])
                if self.period_us % self.interval_us or (self.inj_start % self.interval_us).any() \
                        or (self.inj_stop % self.interval_us).any():
                    raise Unsupported("injections off a grid that divides the period")
                if (self.inj_start < self.period_us).any():
                    raise Unsupported("an injection in the first period")
            elif (self.a_start < 2 * system.sample_time).any():
                raise Unsupported("an attack in the first periods")

        step = p.step_us
        n_cells = -(-self.end_us // step)
        if self.period_us % step:
            raise Unsupported("sample instants off the integration grid")
        read_cells = np.arange(self.n) * (self.period_us // step)
        self.motors = BatchMotors(p.motor, step, self.runs, n_cells, read_cells)
        # the load's integral at each sample instant and the run's end (Testbed._load_integral)
        edges = np.append(np.arange(self.n) * self.period_us, self.end_us)
        self.load_integral, self.noise, self.setpoints = run_inputs(p, self.motors, scenarios, seeds, duration,
                                                                    system.sample_time, self.n, edges)

    # --- attacks ------------------------------------------------------------------------------
    def _active(self, point: str, signal: str, t_us) -> np.ndarray:
        """Testbed.attacked's test, per run: is the attack at `point` on `signal` on at t_us?"""
        a = self.attack
        if a is None or a.point != point or a.signal != signal:
            return np.zeros(self.runs, bool)
        t = np.asarray(t_us) * 1e-6
        return (self.a_start <= t) & (t < self.a_stop)

    def _apply(self, value: np.ndarray, t_us) -> np.ndarray:
        """Attack.apply with each run's magnitude and start."""
        return self.attack.apply(value, self.a_magnitude, np.asarray(t_us) * 1e-6, self.a_start)

    def _attacked(self, point: str, signal: str, value: np.ndarray, t_us) -> np.ndarray:
        on = self._active(point, signal, t_us)
        return np.where(on, self._apply(value, t_us), value) if on.any() else value

    # --- the run ------------------------------------------------------------------------------
    def run(self) -> list[SampledLog]:
        """Steps every run of the batch together over the scenario.

        Returns
        -------
        list of SampledLog
            One sampled log per run, as the one-run testbed writes them.
        """
        p, B = self.profile, self.runs
        lo, hi = p.output_min, p.output_max
        ts = self.system.sample_time
        T = self.period_us
        masq = self.attack is not None and self.attack.point == "masquerade"
        masq_speed = masq and self.attack.signal == self.speed
        masq_command = masq and self.attack.signal == self.command
        if masq and not (masq_speed or masq_command):
            raise Unsupported(f"the batch replays masquerades of {self.speed} or {self.command} only")

        # controller, actuator and attacker state
        setpoint, measured = np.zeros(B), np.zeros(B)
        integral, last_v, last_e = np.zeros(B), np.zeros(B), np.zeros(B)
        computed = np.zeros(B, bool)
        pwm = np.zeros(B)
        pwm_integral, pwm_since = np.zeros(B), np.zeros(B, np.int64)
        last_genuine = np.full(B, np.nan)
        last_pulses = np.zeros(B)
        last_angle = np.zeros(B)
        window_start = np.zeros(B, np.int64)
        busy = np.zeros(B, np.int64)  # the bus is busy until
        last_event = np.zeros(B, np.int64)  # the latest action of the current slot, per run
        frames: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {n: [] for n in self.q}
        truth = {c: np.zeros((self.n, B)) for c in ("true_speed", "true_count", "true_current", "true_pwm", "true_load")}
        always = np.ones(B, bool)
        each_frame = self.system.platform.controller_trigger == "each_frame"
        apply_latest = self.system.platform.actuator_apply == "latest"
        latest = np.full(B, np.nan)  # the command an actuator with its own timer applies next

        def transmit(name, mask, queued, values):
            """Frames of `name` queued at `queued` where `mask`: (decoded values, end times)."""
            decoded, bits = np.zeros(B), np.zeros(B, np.int64)
            decoded[mask], bits[mask] = self.q[name](values[mask])
            start = np.maximum(queued, busy)
            end = start + np.rint(bits * self.bit_us).astype(np.int64)
            busy[:] = np.where(mask, end, busy)
            frames[name].append((mask.copy(), end, decoded))
            return decoded, end

        def apply_pwm(mask, t, value):
            nonlocal pwm
            if not mask.any():
                return
            if (mask & (t < last_event)).any():
                raise Unsupported("commands applied out of order")
            changed = mask & (value != pwm)
            pwm_integral[:] = np.where(changed, pwm_integral + pwm * (t - pwm_since), pwm_integral)
            pwm_since[:] = np.where(changed, t, pwm_since)
            self.motors.set_voltage(changed, t, p.motor.supply_voltage / 255.0 * value)
            pwm = np.where(mask, value, pwm)
            last_event[:] = np.where(mask, t, last_event)

        def actuate(mask, received, end):
            """The actuator: every command received, attacked and rounded, applied 50 us later
            or, on its own timer, kept as the latest."""
            command = self._attacked("actuator_input", self.command, received, end)
            value = np.clip(np.round(command), lo, hi).astype(float)
            if apply_latest:
                latest[:] = np.where(mask, value, latest)
                last_event[:] = np.where(mask, np.maximum(last_event, end), last_event)
            else:
                apply_pwm(mask, end + p.actuator_latency_us, value)

        def send_command(mask, t):
            """The PID runs at t and its command goes on the bus to the actuator."""
            command = compute(mask, t)
            received, end = transmit(self.command, mask, t, command)
            if masq_command:
                last_genuine[:] = np.where(mask, received, last_genuine)
            actuate(mask, received, end)

        def compute(mask, t):
            """The PID, where `mask`, at t: returns the command it sends."""
            nonlocal integral, last_v, last_e
            e = setpoint - measured
            sat_last = np.minimum(np.maximum(last_v, lo), hi)
            new_integral = integral + ts * (p.ki * e + p.kb * (sat_last - last_v))
            derivative = np.where(computed, p.kd * (e - last_e) / ts, 0.0)
            v = p.kp * e + new_integral + derivative
            command = np.floor(np.minimum(np.maximum(v, lo), hi) + 0.5)
            integral = np.where(mask, new_integral, integral)
            last_v, last_e = np.where(mask, v, last_v), np.where(mask, e, last_e)
            computed[:] |= mask
            return self._attacked("controller_output", self.command, command, t)

        def controller_round(mask, speed_ends, compute_order):
            """The PID runs compute_us after each speed frame (in compute_order) and each command
            goes to the actuator; every frame the PIDs read must have arrived first."""
            times = [end + p.controller_compute_us for end in speed_ends]
            if (mask & (times[0] < busy)).any():
                raise Unsupported("a command queued while another ECU's frame is on the bus")
            for m, t in zip(compute_order, times):
                m = m & mask
                if m.any():
                    send_command(m, t)

        # the slots of a period after its first frames: injections, the ECUs' own timers, the setpoint
        phases = set(range(self.interval_us, T, self.interval_us)) if masq else set()
        timers = {}
        if not each_frame:
            timers[p.controller_phase_us] = "controller"
        if apply_latest:
            timers[p.actuator_phase_us] = "actuator"
        if len(timers) < (not each_frame) + apply_latest or set(timers) & (phases | {p.setpoint_phase_us, 0}):
            raise Unsupported("an ECU's timer coincides with another event of the period")
        last_slots = sorted(phases | set(timers))  # the last period sends no setpoint
        slots = sorted(phases | set(timers) | {p.setpoint_phase_us})

        for k in range(self.n):
            t_k = k * T
            last_event[:] = t_k
            if (busy > t_k).any():
                raise Unsupported("a frame still on the bus at a sample instant")
            state = self.motors.state(k, t_k)
            # the speed sensor: encoder count over the period, and the truth of the period just closed
            pulses = np.floor(state[:, 2] * p.pulses_per_revolution / (2.0 * math.pi))
            count = pulses - last_pulses
            last_pulses = pulses
            speed = count * 60.0 / (p.pulses_per_revolution * ts)
            tk = np.full(B, t_k, np.int64)
            if k > 0:
                self._close_window(truth, k - 1, tk, window_start, pwm, pwm_integral, pwm_since)
            angle = state[:, 2]
            truth["true_speed"][k] = ((angle - last_angle) / ts if k > 0 else np.zeros(B)) * RPM_PER_RAD_S
            truth["true_count"][k] = count
            truth["true_current"][k] = state[:, 3]
            last_angle, window_start[:] = angle, tk
            speed = self._attacked("sensor_output", self.speed, speed, t_k)
            raw = state[:, 3] + p.current_noise_std * self.noise[k]
            if p.current_adc_lsb > 0:
                raw = np.round(raw / p.current_adc_lsb) * p.current_adc_lsb
            inject = (self.inj_start <= t_k) & (t_k < self.inj_stop) if masq else np.zeros(B, bool)
            first = inject & (self.inj_start == t_k)
            injected = self._apply(last_genuine, t_k) if masq else None

            # the period's first frames, back to back, lowest id first (equal ids: queueing order)
            if masq_speed:
                # the first injection is queued before the sensor's frame, later ones after it
                decoded_i1, end_i1 = transmit(self.speed, first, tk, injected)
                decoded_g, end_g = transmit(self.speed, always, tk, speed)
                decoded_i2, end_i2 = transmit(self.speed, inject & ~first, tk, injected)
                last_genuine[:] = decoded_g
                end_i = np.where(first, end_i1, end_i2)
                decoded_i = np.where(first, decoded_i1, decoded_i2)
                got_g = self._attacked("controller_input", self.speed, decoded_g, end_g)
                got_i = self._attacked("controller_input", self.speed, decoded_i, end_i)
                # deliveries in time order; the PIDs (compute_us later) read the latest
                measured = np.where(inject & (end_i > end_g), got_i, got_g)
                first_end = np.where(inject, np.minimum(end_g, end_i), end_g)
                last_end = np.where(inject, np.maximum(end_g, end_i), end_g)
                speed_ends, speed_masks = [first_end, last_end], [always, inject]
            else:
                decoded_g, end_g = transmit(self.speed, always, tk, speed)
                last_end = first_end = end_g
                measured = self._attacked("controller_input", self.speed, decoded_g, end_g)
                speed_ends, speed_masks = [end_g], [always]
                if masq_command:
                    decoded_i, end_i = transmit(self.command, inject, tk, injected)
                    actuate(inject, decoded_i, end_i)
            transmit(self.context, always, tk, raw)
            if k == 0:
                sp, sp_end = transmit(self.setpoint_signal, always, tk, self.setpoints[0])
                first_run = first_end + p.controller_compute_us if each_frame else t_k + p.controller_phase_us
                if (sp_end >= first_run).any():
                    raise Unsupported("the first setpoint arrives after the first PID run")
                setpoint = sp
            if each_frame:
                if (last_end >= first_end + p.controller_compute_us).any():
                    raise Unsupported("a speed frame arrives after the PID run it would feed")
                controller_round(always, speed_ends, speed_masks)

            # masquerade slots within the period, the ECUs' own timers, then the setpoint for the next one
            setpoint_phase = p.setpoint_phase_us if k + 1 < self.n else None
            for phase in slots if setpoint_phase is not None else last_slots:
                t = t_k + phase
                if (last_event >= t).any() or (busy > t).any():
                    raise Unsupported("a slot of the period overlaps the next")
                if timers.get(phase) == "controller":
                    send_command(always, t)
                    continue
                if timers.get(phase) == "actuator":
                    apply_pwm(~np.isnan(latest), np.full(B, t, np.int64), latest)
                    continue
                tv = np.full(B, t, np.int64)
                inject = (self.inj_start <= t) & (t < self.inj_stop) if masq and phase in phases else np.zeros(B, bool)
                injected = self._apply(last_genuine, t) if inject.any() else None
                if inject.any():
                    decoded_i, end_i = transmit(self.attack.signal, inject, tv, injected)
                if phase == setpoint_phase:
                    sp, sp_end = transmit(self.setpoint_signal, always, tv, self.setpoints[k + 1])
                else:
                    sp_end = None
                if not inject.any():
                    setpoint = sp if sp_end is not None else setpoint
                    continue
                if masq_command:
                    actuate(inject, decoded_i, end_i)
                    if sp_end is not None:
                        setpoint = sp
                    continue
                got = self._attacked("controller_input", self.speed, decoded_i, end_i)
                measured = np.where(inject, got, measured)
                if sp_end is not None:
                    if each_frame and (inject & (sp_end >= end_i + p.controller_compute_us)).any():
                        raise Unsupported("a setpoint arrives after the PID run it would feed")
                    setpoint = sp
                if each_frame:
                    controller_round(inject, [end_i], [inject])
            if (last_event >= t_k + T).any():
                raise Unsupported("a command applied after the period's end")

        self._close_window(truth, self.n - 1, np.full(B, self.end_us, np.int64), window_start, pwm,
                           pwm_integral, pwm_since)
        stacked = {name: tuple(np.array(part) for part in zip(*events)) for name, events in frames.items() if events}
        return [self._log(r, stacked, truth) for r in range(B)]

    def _close_window(self, truth, k, t_us, window_start, pwm, pwm_integral, pwm_since) -> None:
        """Testbed._close_window for every run: the mean PWM and load of sample k's period."""
        span = np.maximum(t_us - window_start, 1)
        truth["true_pwm"][k] = (pwm_integral + pwm * (t_us - pwm_since)) / span
        truth["true_load"][k] = (self.load_integral[:, k + 1] - self.load_integral[:, k]) / span
        pwm_integral[:] = 0.0
        pwm_since[:] = t_us

    def _log(self, r: int, frames, truth) -> SampledLog:
        """Run r's log as `sampled(simulate(...))` gives it (logs.frames_to_samples' windows)."""
        per_signal = {}
        for name, (mask, end, decoded) in frames.items():
            keep = mask[:, r]
            per_signal[name] = (np.asarray(end[keep, r], dtype=np.int64), decoded[keep, r])
        table = pd.DataFrame({c: truth[c][:, r] for c in truth}, index=pd.Index(np.arange(self.n), name="k"))
        return sampled_log(self.system, self.codec, self.scenarios[r], per_signal, table,
                           self.profile.sensor_phase_us)


def sampled_log(system: SystemDescription, codec: SignalCodec, scen: Scenario,
                per_signal: dict[str, tuple[np.ndarray, np.ndarray]], table: pd.DataFrame,
                anchor_phase_us: int) -> SampledLog:
    """A run's log as `sampled(simulate(...))` gives it (logs.frames_to_samples' windows), from
    each signal's frames on the bus (end times in us, decoded values) and its ground truth per
    sample (true_ columns, indexed by k)."""
    period = system.sample_time
    t0 = float(per_signal[system.roles.sample_anchor][0][0]) / 1e6
    starts, _, ks, window_anchor_us = samples_of({name: t for name, (t, _) in per_signal.items()},
                                             system.roles.sample_anchor, int(round(period * 1e6)),
                                             sampled_before(system))  # the reader's frame clock
    unsure = unsure_after_anchor(system)
    n_samples = len(starts)
    columns, lost = {}, {}
    resampled = interpolated(system)
    period_us = int(round(period * 1e6))
    anchor_first = per_signal[system.roles.sample_anchor][0][0]
    for name in system.signals:
        if name not in per_signal:
            continue
        if name in resampled:  # the reader's resampling at each sample's instant
            at = resampled_at(codec, name, *per_signal[name], anchor_first, starts + guard_us(period_us),
                              period_us)
            columns[name] = filled(system, name, at)
            lost[name] = np.isnan(at)
            continue
        v, k = per_signal[name][1], ks[name]
        keep = (k >= 0) & (k < n_samples)
        k, v = k[keep], v[keep]
        pick = taken_frames(k, system.platform.ids_sample == "first")
        col = np.full(n_samples, np.nan)
        col[k[pick]] = v[pick]
        if name in unsure:  # a value the controller may not have read: missing, as the reader marks it
            col[changed_after_anchor(per_signal[name][0], codec.raw_of(name, per_signal[name][1]), ks[name],
                                      window_anchor_us)] = np.nan
        lost[name] = np.isnan(col)
        columns[name] = filled(system, name, col)
    index = pd.RangeIndex(n_samples, name="k")
    samples = pd.DataFrame({"t": np.round(index.to_numpy() * period, 9), **columns}, index=index)
    first_complete = int(np.logical_and.reduce([~np.isnan(c) for c in columns.values()]).argmax())
    samples = samples.iloc[first_complete:]
    attack_truth_columns(table, scen, system.sample_time, anchor_phase_us * 1e-6)
    missing = pd.DataFrame(lost, index=index).iloc[first_complete:]  # as the reader marks them
    return SampledLog(Path(f"<simulation {scen.name}>"), system, samples.join(table), None, t0,
                      missing=missing)
