"""A testbed for any system description, built from what every user has: the identified models
(model.json), the noise calibrate measured (calibration.json), the exogenous signals of the
user's own logs and the system's topology. No physics, no simulator written for the system.

One sample at a time, in the order the ECUs compute:
1. each measured signal (plant output, context) from the loop that generates it: a plant or
   context loop that outputs it, the one that also reads measured signals generated before
   it where there is one (the DC motor's current from the armature loop, pwm and speed ->
   current, so that a load's dip of the speed raises the current as the physics does), else
   one that reads commands only; its state noise and measurement noise the calibrated Q and R
   of that loop's filter;
2. the command from the controller loop's model on [setpoint, measured output], clamped at the
   calibrated command limits; without a controller the plant inputs replay the nominal log;
3. every value on the bus quantized to its DBC resolution (encoder counts, integer commands:
   the non-Gaussian part of the residuals), and the states stepped.

The setpoint (and any input no loop generates) replays the first nominal log, tiled. A load
episode acts as the load logs show it, over their loaded stretches (where the context indicator
is above its nominal spread), scaled by the episode's magnitude against the system's default
load, with its ramps: on a plant output through its model, as the least-squares constant on
the model's first input that explains the output's mismatch (a torque, a side wind enter the
plant, and the controller answers them); on a signal whose generator reads no such path, as
the level it stands above its model.

Attacks (toolchain.sim.scenarios) at the points the topology has: a sensor's output (seen by
every receiver), the controller's input (seen by the controller only), the controller's output
(the command sent), the actuator's input (applied to the plant only). A masquerade adds the
attacker's frames (its injection rate per period) to the genuine one, and the platform
semantics decide what each receiver makes of them: a controller that computes on each frame
computes once on its sensor's and once on each forged one; an actuator that applies each frame
holds each it accepts (one per `actuator_min_interval` at most) until the next, and the plant
steps through them by its model's continuous-time equivalent under that zero-order hold (where
the model has none, a pole at z = 0, it gets their time-weighted mean); one that applies the
latest gives it the last; the IDS samples the last frame or the first (`ids_sample`). The
attacker sends every period / rate from the attack's start, as the physics testbeds' attacker
does (so the first attacked period may hold only some of its frames); a genuine frame comes at
its period's start, right after an attacker's frame there. An attack on during any of a period
marks its sample attacked, as the physics testbeds do.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import scipy.linalg

from ..can_codec import SignalCodec
from ..detectors.artifact import calibration_logs, context_of, load_detectors, load_model, read_artifact
from ..detectors.detector import Detector, generating_loops
from ..errors import InputError
from ..logs import SampledLog, read_log
from ..system import SystemDescription, measured_signals, scenario_defaults
from .batch import attack_kind
from .scenarios import Scenario, attack_points, scenarios_ruled_out

__all__ = ["FRAME_EPSILON", "LOADED_SIGMAS", "BatchAttacks", "ModelTestbed", "model_testbed", "scenarios_not_run"]

# Context indicator values above this many robust standard deviations of the nominal logs' are
# the load log's loaded stretch.
LOADED_SIGMAS = 4.0
# Into its period, the time of a genuine frame beside an attacker's that starts with the period:
# right after the attacker's first.
FRAME_EPSILON = 1e-6


@dataclass
class _Generator:
    """The source of measured signals: one loop's model, driven by its inputs, with its noise
    (one state for all the signals it generates: a MIMO model's outputs stay correlated)."""

    signals: list[str]
    detector: Detector
    noise_q: np.ndarray  # state noise covariance
    noise_r: np.ndarray  # measurement noise variance of each of its outputs


class ModelTestbed:
    """Closed-loop runs of a system from its models; `run` gives what `sampled(simulate(...))`
    gives for a physics testbed: the IDS's samples, true_<plant output> and true_attack."""

    def __init__(self, system: SystemDescription, calibration: str | Path, model: str | Path,
                 nominal: list[SampledLog], load: list[SampledLog] = ()):
        if not nominal:
            raise InputError(system.path, "the model-based testbed replays a nominal log: give one")
        self.system = system
        self.model_data = load_model(model, system)
        self.detectors = load_detectors(calibration, system, self.model_data)
        self.measured = measured_signals(system)
        self.generators = self._generators()
        self.controller = next((d for d in self.detectors.values() if system.loops[d.name].kind == "controller"), None)
        self.commands = list(self.controller.model.outputs) if self.controller is not None else []
        self.replayed = [n for n in system.signals if n not in self.measured and n not in self.commands]
        table = nominal[0].samples
        absent = [n for n in self.replayed if n not in table]
        if absent:
            raise InputError(nominal[0].source, f"the model-based testbed replays {absent[0]!r} from the nominal log, "
                                                "which lacks it")
        self.replay = {n: table[n].to_numpy(float) for n in self.replayed}
        codec = SignalCodec(system) if system.dbc_path is not None else None
        self.resolution = {name: codec.resolution(name) for name in system.signals} if codec is not None else {}
        self.load_input, self.load_level = self._load_level(nominal, list(load))
        self._continuous_cache: dict = {}
        self._hold_cache: dict = {}

    def _generators(self) -> list[_Generator]:
        chosen: dict[str, Detector] = {}
        signals: dict[str, list[str]] = {}
        for signal in self.measured:
            det = self._generator_of(signal)
            chosen.setdefault(det.name, det)
            signals.setdefault(det.name, []).append(signal)
        out = []
        for name, det in chosen.items():
            n = det.model.n_states
            Q, R = det.nominal_tuning or (det.filt.Q[:n, :n], det.filt.R)
            out.append(_Generator(signals[name], det, np.atleast_2d(Q)[:n, :n], np.diag(np.atleast_2d(R)).copy()))
        return out

    def _generator_of(self, signal: str) -> Detector:
        return generating_loops(self.system, self.detectors)[signal]

    def _load_level(self, nominal: list[SampledLog], load: list[SampledLog]) -> tuple[dict[str, float], dict[str, float]]:
        """How the load logs' loads act on each measured signal, over their loaded stretches
        (the context indicator above its nominal spread): a plant output's as an input through
        its model (a torque, a side wind: the least-squares constant on the model's first input
        that the output's mismatch shows), a context signal's as the level it stands above its
        model. ({generating loop: input}, {signal: level})."""
        if not load or not self.system.roles.context:
            return {}, {}
        spread = np.concatenate([c for log in nominal
                                 if (c := context_of(self.system, self.model_data, log)) is not None])
        centre = float(np.median(spread))
        sigma = 1.4826 * float(np.median(np.abs(spread - centre))) or 1e-12
        inputs: dict[str, list[float]] = {}
        levels: dict[str, list[float]] = {}
        for log in load:
            c = context_of(self.system, self.model_data, log)
            loaded = c is not None and (c - centre > LOADED_SIGMAS * sigma)
            if c is None or not np.any(loaded):
                continue
            for g in self.generators:
                m = g.detector.model
                u = log.samples[list(m.inputs)].to_numpy(float)
                free = m.simulate(u)
                plant = [s for s in g.signals if s in self.system.roles.plant_outputs]
                if plant:  # through the plant: one input constant for all its outputs, fitted on the first
                    i = list(m.outputs).index(plant[0])
                    mismatch = log.samples[plant[0]].to_numpy(float) - free[:, i]
                    mismatch = mismatch - np.median(mismatch[~loaded])
                    step = np.zeros_like(u)
                    step[loaded, 0] = 1.0
                    response = m.simulate(step)[:, i] - m.simulate(np.zeros_like(u))[:, i]
                    if response @ response > 0:
                        inputs.setdefault(g.detector.name, []).append(float(response @ mismatch / (response @ response)))
                        continue
                for s in g.signals:
                    i = list(m.outputs).index(s)
                    mismatch = log.samples[s].to_numpy(float) - free[:, i]
                    mismatch = mismatch - np.median(mismatch[~loaded])
                    levels.setdefault(s, []).append(float(np.median(mismatch[loaded])))
        return ({k: float(np.mean(v)) for k, v in inputs.items()}, {k: float(np.mean(v)) for k, v in levels.items()})

    def run(self, scenario: Scenario, duration: float, seed: int = 0) -> SampledLog:
        """One run: what `sampled(simulate(...))` gives for a physics testbed."""
        return self.run_batch([scenario], duration, [seed])[0]

    def run_batch(self, scenarios: list[Scenario], duration: float, seeds: list[int]) -> list[SampledLog]:
        """Runs of one kind of attack (alike but for their windows and magnitudes, with loads of
        their own or none), stepped together: the same logs as `run` of each, at a
        fraction of the cost (the arrays hold one row per run)."""
        def shape(s: Scenario) -> tuple:  # the physics batches' attack_kind, and one injection rate
            return attack_kind(s), tuple(a.rate for a in s.attacks)
        if any(shape(s) != shape(scenarios[0]) for s in scenarios):
            return [log for s, seed in zip(scenarios, seeds) for log in self.run_batch([s], duration, [seed])]
        system, platform, period = self.system, self.system.platform, self.system.sample_time
        for attack in scenarios[0].attacks:
            why = attack_points(system)[attack.point]
            if why is not None:
                raise InputError(None, f"scenario {scenarios[0].name}: attack at {attack.point} does not apply: {why}")
        runs, n = len(scenarios), int(round(duration / period))
        t = np.round(np.arange(n) * period, 9)
        attacks = BatchAttacks(scenarios)
        load = [self._load_profile(s, t, self.load_level) for s in scenarios]
        load = {name: np.array([lp.get(name, np.zeros(n)) for lp in load]) for name in self.load_level}
        load_input = [self._load_profile(s, t, self.load_input) for s in scenarios]
        load_input = {name: np.array([lp.get(name, np.zeros(n)) for lp in load_input]) for name in self.load_input}
        noise = [self._noise(np.random.default_rng(seed), n) for seed in seeds]
        noise_v = {g.detector.name: np.stack([v[g.detector.name] for v, _ in noise], axis=1) for g in self.generators}
        noise_w = {g.detector.name: np.stack([w[g.detector.name] for _, w in noise], axis=1) for g in self.generators}
        states = {g.detector.name: np.zeros((runs, g.detector.model.n_states)) for g in self.generators}
        xc = np.zeros((runs, self.controller.model.n_states)) if self.controller is not None else None
        seen = {name: np.zeros((runs, n)) for name in system.signals}  # what the IDS samples
        true_out = np.zeros((runs, n))
        attacked = np.zeros((runs, n), np.int8)
        full = lambda v: np.full(runs, float(v))  # noqa: E731
        applied_prev = {name: full(self._replayed(name, 0)) for name in system.roles.plant_inputs}
        read_by_controller = set(self.controller.model.inputs) if self.controller is not None else set()
        last_accepted = {s: full(-np.inf) for s in self.commands}  # per command: when the actuator accepted last ...
        held: dict[str, np.ndarray] = {}  # ... and which
        for k in range(n):
            # an attack on during any of the period is on for the sample (as the physics testbeds
            # mark it); a masquerade then sends its frames of the period, an internal attack acts
            # on the values of the sample's instant
            active = attacks.active(float(t[k]), period)
            attacked[:, k] = attacks.during(float(t[k]), period)
            values = {name: full(self._replayed(name, k)) for name in self.replayed}
            measured: dict[str, np.ndarray] = {}

            def inputs_of(g: _Generator, commands: dict[str, np.ndarray]) -> np.ndarray:
                u = np.stack([commands[s] if s in commands else values.get(s, measured.get(s, full(0.0)))
                              for s in g.detector.model.inputs], axis=1)  # a command as the plant got it
                if g.detector.name in load_input:
                    u[:, 0] = u[:, 0] + load_input[g.detector.name][:, k]  # the load, through the plant
                return u

            def measure(g: _Generator, commands: dict[str, np.ndarray]) -> None:
                m, x = g.detector.model, states[g.detector.name]
                y = x @ m.C.T + inputs_of(g, commands) @ m.D.T + m.output_offset
                for j, s in enumerate(m.outputs):
                    if s in g.signals:
                        measured[s] = y[:, j] + noise_v[g.detector.name][k, :, j] + (
                            load[s][:, k] if s in load else 0.0)

            # what the controller reads comes first; a direct term on the command (no delay in
            # the model) takes the command applied the sample before: the loop is computed in order
            for g in self.generators:
                if set(g.signals) & read_by_controller:
                    measure(g, applied_prev)
            genuine = {s: self._quantized(s, attacks.apply(s, "sensor_output", v, active)) for s, v in measured.items()}
            forged = {s: self._on_bus(s, v, attacks, active) for s, v in measured.items()}
            injected = attacks.injected(forged, genuine, active, float(t[k]), period, platform.injection_rate)
            if platform.ids_sample == "last":
                bus = forged
            else:
                any_injected = np.isfinite(injected).any(axis=1)
                bus = {s: np.where(any_injected, genuine[s], forged[s]) for s in forged}
            plant_gets: dict[str, np.ndarray] = {}
            segments: dict[str, tuple[np.ndarray, np.ndarray]] = {}
            if self.controller is not None:
                m = self.controller.model
                # this period's sensor frames as (time into the period, forged?): the genuine one, and
                # where an attacker injects, its frames from the attack's start every period / rate
                # (the genuine right after one at the period's start); a controller that runs on
                # each frame computes on each, one on its own timer once on the latest
                times = np.concatenate([full(FRAME_EPSILON)[:, None], injected], axis=1)
                is_forged = np.zeros(times.shape, bool)
                is_forged[:, 1:] = True
                if platform.controller_trigger != "each_frame":
                    latest = np.isfinite(injected).any(axis=1)
                    times[latest, 1:] = np.inf
                    is_forged[latest, 0] = True
                order = np.argsort(times, axis=1, kind="stable")
                times, is_forged = np.take_along_axis(times, order, 1), np.take_along_axis(is_forged, order, 1)
                sent = {s: np.full(times.shape, np.nan) for s in m.outputs}
                for j in range(times.shape[1]):
                    present = np.isfinite(times[:, j])
                    if not present.any():
                        break
                    frame = {s: np.where(is_forged[:, j], forged[s], genuine[s]) for s in genuine}
                    at_controller = {s: attacks.apply(s, "controller_input", v, active) for s, v in frame.items()}
                    read = np.stack([values[s] if s in values else at_controller[s] for s in m.inputs], axis=1)
                    e = read[:, :1] - read[:, 1:2] if m.input_transform == "error" else read
                    command = xc @ m.C.T + e @ m.D.T + m.output_offset
                    if self.controller.replica is not None:
                        command = np.clip(command, *self.controller.replica.command_limits)
                    xc = np.where(present[:, None], xc @ m.A.T + e @ m.B.T, xc)
                    for i, s in enumerate(m.outputs):
                        value = self._quantized(s, attacks.apply(s, "controller_output", command[:, i], active))
                        sent[s][:, j] = np.where(present, value, np.nan)
                for s in m.outputs:
                    frame_times, frame_values = times, sent[s]
                    forged_at = attacks.frames(s, active, float(t[k]), period, platform.injection_rate)
                    if np.isfinite(forged_at).any():  # an attacker's commands, on the same schedule
                        last_sent = frame_values[np.arange(runs), np.isfinite(frame_times).sum(axis=1) - 1]
                        forged_command = self._quantized(s, attacks.apply(s, "masquerade", last_sent, active))
                        frame_times = np.concatenate([frame_times, forged_at], axis=1)
                        frame_values = np.concatenate([frame_values, np.where(np.isfinite(forged_at),
                                                                              forged_command[:, None], np.nan)], axis=1)
                        order = np.argsort(frame_times, axis=1, kind="stable")
                        frame_times = np.take_along_axis(frame_times, order, 1)
                        frame_values = np.take_along_axis(frame_values, order, 1)
                    count = np.isfinite(frame_times).sum(axis=1)
                    values[s] = (frame_values[np.arange(runs), count - 1] if platform.ids_sample == "last"
                                 else frame_values[:, 0])
                    plant_gets[s], last_accepted[s], held[s], segments[s] = self._actuated(
                        frame_times, frame_values, float(t[k]), last_accepted[s], held.get(s, frame_values[:, 0]))
            applied = {s: attacks.apply(s, "actuator_input", plant_gets.get(s, values[s]), active)
                       for s in system.roles.plant_inputs}
            for g in self.generators:  # the other sensors measure the plant as this command drives it
                if not set(g.signals) & read_by_controller:
                    measure(g, applied)
                    for s in g.signals:
                        bus[s] = self._on_bus(s, measured[s], attacks, active)
            true_out[:, k] = measured[system.roles.plant_outputs[0]]
            for g in self.generators:
                m = g.detector.model
                x = states[g.detector.name]
                stepped = x @ m.A.T + inputs_of(g, applied) @ m.B.T
                within = self._within_period(g, segments, x, lambda cmds: inputs_of(g, {
                    **applied, **{s: attacks.apply(s, "actuator_input", v, active) for s, v in cmds.items()}}))
                if within is not None:
                    rows, x_within = within
                    stepped[rows] = x_within
                states[g.detector.name] = stepped + noise_w[g.detector.name][k]
            applied_prev = applied
            for s in system.signals:
                seen[s][:, k] = bus[s] if s in bus else values[s]
        out = []
        for r, scen in enumerate(scenarios):
            samples = pd.DataFrame({"t": t, **{s: v[r] for s, v in seen.items()}}, index=pd.RangeIndex(n, name="k"))
            samples[f"true_{system.roles.plant_outputs[0]}"] = true_out[r]
            samples["true_attack"] = attacked[r]
            out.append(SampledLog(Path(f"<model testbed {scen.name}>"), system, samples, None, 0.0))
        return out

    def _noise(self, rng: np.random.Generator, n: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """A run's measurement and state noise, drawn at once: per generating loop, (n, outputs)
        and (n, states)."""
        v, w = {}, {}
        for g in self.generators:
            m = g.detector.model
            v[g.detector.name] = rng.standard_normal((n, len(m.outputs))) * np.sqrt(g.noise_r)
            w[g.detector.name] = (rng.multivariate_normal(np.zeros(m.n_states), g.noise_q, size=n) if m.n_states
                                  else np.zeros((n, 0)))
        return v, w

    def _actuated(self, times: np.ndarray, values: np.ndarray, start: float, last: np.ndarray, held: np.ndarray):
        """What the plant gets over the period from `start` of each run's frames (time into the
        period, inf where none; command): the actuator accepts a frame `actuator_min_interval`
        after the last it accepted (at `last`, perhaps the period before, its value `held`) at the
        soonest, and holds each it accepts until the next (`held` before the first), or applies
        the latest on its own timer. (The period's time-weighted mean of what it held, the time
        and value of the last frame accepted, and the held commands as (durations, values).)"""
        platform, period = self.system.platform, self.system.sample_time
        runs, width = times.shape
        accepted = np.zeros(times.shape, bool)
        for j in range(width):
            at = start + times[:, j]
            ok = np.isfinite(times[:, j]) & (at - last >= platform.actuator_min_interval - 1e-9)
            last = np.where(ok, at, last)
            accepted[:, j] = ok
        count = accepted.sum(axis=1)
        order = np.argsort(~accepted, axis=1, kind="stable")  # the accepted frames first, in time order
        into = np.where(np.take_along_axis(accepted, order, 1), np.take_along_axis(times, order, 1), np.inf)
        value_of = np.take_along_axis(values, order, 1)
        latest = np.where(count > 0, value_of[np.arange(runs), np.maximum(count - 1, 0)], held)
        if platform.actuator_apply != "each_frame":
            return latest, last, latest, (np.full((runs, 1), period), latest[:, None])
        ends = np.concatenate([into[:, 1:], np.full((runs, 1), np.inf)], axis=1)
        ends = np.where(np.isfinite(ends), ends, period)
        durations = np.concatenate([np.where(count > 0, into[:, 0], period)[:, None],
                                    np.where(np.isfinite(into), ends - into, 0.0)], axis=1)
        held_values = np.concatenate([held[:, None], np.where(np.isfinite(into), value_of, 0.0)], axis=1)
        durations[durations <= 1e-12] = 0.0
        mean = (durations * held_values).sum(axis=1) / period
        return mean, last, latest, (durations, held_values)

    def _within_period(self, g: _Generator, segments: dict[str, tuple[np.ndarray, np.ndarray]], x: np.ndarray,
                       inputs_for) -> tuple[np.ndarray, np.ndarray] | None:
        """The state step of the runs whose commands changed within the period, as the plant
        holds each (zero-order hold of the model's continuous-time equivalent, each command for
        its share of the period): (those runs, their next states). None where no run's command
        changed, or the model has no real continuous-time equivalent (a pole at z = 0: then the
        period's mean drives it)."""
        m = g.detector.model
        changing = {s: seg for s, seg in segments.items() if s in m.inputs}
        rows = np.zeros(len(x), bool)
        for durations, _ in changing.values():
            rows |= (durations > 0).sum(axis=1) > 1
        if not rows.any() or not m.n_states:
            return None
        continuous = self._continuous(g)
        if continuous is None:
            return None
        n, period = m.n_states, self.system.sample_time
        ends = {s: np.cumsum(d, axis=1) for s, (d, _) in changing.items()}
        cuts = np.sort(np.concatenate([np.zeros((len(x), 1))] + [np.round(e, 12) for e in ends.values()], axis=1), axis=1)
        cuts = np.minimum(cuts, period)
        x = x.copy()
        for i in range(cuts.shape[1] - 1):
            a, b = cuts[:, i], cuts[:, i + 1]
            tau = np.round(b - a, 12)
            mid = (a + b) / 2
            cmds = {}
            for s, (durations, held_values) in changing.items():
                index = np.minimum((ends[s] <= mid[:, None]).sum(axis=1), durations.shape[1] - 1)
                cmds[s] = held_values[np.arange(len(x)), index]
            u = inputs_for(cmds)
            for value in np.unique(tau[rows & (tau > 1e-12)]):
                these = rows & (tau == value)
                phi = self._hold_step(continuous, float(value))
                x[these] = x[these] @ phi[:n, :n].T + u[these] @ phi[:n, n:].T
        return rows, x[rows]

    def _continuous(self, g: _Generator):
        key = g.detector.name
        if key not in self._continuous_cache:
            m = g.detector.model
            n, p = m.n_states, m.B.shape[1]
            aug = np.block([[m.A, m.B], [np.zeros((p, n)), np.eye(p)]])
            with warnings.catch_warnings():  # a pole at z = 0 (a sample's delay) has no logarithm
                warnings.simplefilter("ignore")
                try:
                    log = scipy.linalg.logm(aug) / self.system.sample_time
                except (ValueError, np.linalg.LinAlgError):
                    log = None
            real = log is not None and np.all(np.isfinite(log)) and (
                np.max(np.abs(np.imag(log))) <= 1e-8 * max(1.0, np.max(np.abs(log))))
            if not real:
                log = None
            self._continuous_cache[key] = None if log is None else np.real(log)
        return self._continuous_cache[key]

    def _hold_step(self, continuous: np.ndarray, tau: float) -> np.ndarray:
        key = (id(continuous), tau)
        if key not in self._hold_cache:
            self._hold_cache[key] = scipy.linalg.expm(continuous * tau)
        return self._hold_cache[key]

    def _replayed(self, name: str, k: int) -> float:
        series = self.replay.get(name)
        return 0.0 if series is None else float(series[k % len(series)])

    def _on_bus(self, signal: str, value: np.ndarray, attacks: "BatchAttacks", active: list[np.ndarray]) -> np.ndarray:
        """A measured value as its sensor ECU sends it (attacked there, or by a masquerade)."""
        value = attacks.apply(signal, "masquerade", attacks.apply(signal, "sensor_output", value, active), active)
        return self._quantized(signal, value)

    def _quantized(self, signal: str, value: np.ndarray) -> np.ndarray:
        step = self.resolution.get(signal)
        return np.round(value / step) * step if step else value

    def _load_profile(self, scenario: Scenario, t: np.ndarray, levels: dict[str, float]) -> dict[str, np.ndarray]:
        if not scenario.loads or not levels:
            return {}
        default = scenario_defaults(self.system).load or 1.0
        shape = scenario.load_torque(t) / default
        return {s: level * shape for s, level in levels.items()}


class BatchAttacks:
    """A scenario's attacks over runs alike but for their windows and magnitudes: per attack,
    arrays over the runs."""

    def __init__(self, scenarios: list[Scenario]):
        self.attacks, self.runs = scenarios[0].attacks, len(scenarios)
        self.start = [np.array([s.attacks[i].start for s in scenarios]) for i in range(len(self.attacks))]
        self.stop = [np.array([s.attacks[i].stop for s in scenarios]) for i in range(len(self.attacks))]
        self.magnitude = [np.array([s.attacks[i].magnitude for s in scenarios]) for i in range(len(self.attacks))]

    def during(self, t: float, period: float) -> np.ndarray:
        """Runs whose attack is on during any of the period from t."""
        out = np.zeros(self.runs, bool)
        for start, stop in zip(self.start, self.stop):
            out = out | ((start < t + period) & (stop > t))
        return out

    def active(self, t: float, period: float) -> list[np.ndarray]:
        """Per attack, the runs it acts in for the sample at t: a masquerade during the period,
        an internal attack at the sample's instant. The sample's t is kept for a sequence's
        offsets (apply)."""
        self.t = t
        return [((start < t + period) & (stop > t)) if a.point == "masquerade" else ((start <= t) & (t < stop))
                for a, start, stop in zip(self.attacks, self.start, self.stop)]

    def apply(self, signal: str, point: str, value: np.ndarray, active: list[np.ndarray]) -> np.ndarray:
        """`value` after the attacks at `point` on `signal` in the runs they act in (`active`,
        at the sample's t)."""
        for a, on, magnitude, start in zip(self.attacks, active, self.magnitude, self.start):
            if a.point == point and a.signal == signal and on.any():
                value = np.where(on, a.apply(value, magnitude, self.t, start), value)
        return value

    def frames(self, signal: str, active: list[np.ndarray], t: float, period: float, default_rate: float) -> np.ndarray:
        """When into the period from t an attacker sends frames on this signal's id, per run (inf:
        none): every period / rate from the attack's start on, within its window."""
        out = np.full((self.runs, 1), np.inf)
        for a, on, start, stop in zip(self.attacks, active, self.start, self.stop):
            if a.point != "masquerade" or a.signal != signal or not on.any():
                continue
            rate = max(1, int(round(a.rate if a.rate is not None else default_rate)))
            interval = period / rate
            first = np.maximum(0, np.ceil((t - start) / interval - 1e-9))
            at = start[:, None] + (first[:, None] + np.arange(rate + 1)) * interval
            valid = on[:, None] & (at < t + period - 1e-9) & (at < stop[:, None] - 1e-9) & (at >= t - 1e-9)
            these = np.where(valid, np.maximum(0.0, at - t), np.inf)
            if out.shape[1] < these.shape[1]:
                out = np.pad(out, ((0, 0), (0, these.shape[1] - out.shape[1])), constant_values=np.inf)
            free = np.isinf(out).all(axis=1) & on  # the first masquerade on the id that acts in a run
            out[free, :these.shape[1]] = these[free]
        return out

    def injected(self, forged: dict, genuine: dict, active: list[np.ndarray], t: float, period: float,
                 default_rate: float) -> np.ndarray:
        """When into the period an attacker sends frames on a measured signal's id, per run (inf:
        none; the id with most frames where several differ from their genuine values)."""
        out, count = np.full((self.runs, 1), np.inf), np.zeros(self.runs, int)
        for s in forged:
            these = self.frames(s, active, t, period, default_rate)
            these[forged[s] == genuine[s]] = np.inf
            more = np.isfinite(these).sum(axis=1) > count
            if out.shape[1] < these.shape[1]:
                out = np.pad(out, ((0, 0), (0, these.shape[1] - out.shape[1])), constant_values=np.inf)
            out[more, :these.shape[1]] = these[more]
            out[more, these.shape[1]:] = np.inf
            count = np.where(more, np.isfinite(these).sum(axis=1), count)
        return out


def _replayed_logs(system: SystemDescription, calibration: str | Path) -> dict[str, list[tuple[Path, str | None]]]:
    cal = read_artifact(calibration, system, "calibration", "run `idtool calibrate` first")
    return calibration_logs(calibration, cal, "the model-based testbed replays it")


def model_testbed(system: SystemDescription, calibration: str | Path, model: str | Path) -> ModelTestbed:
    """The model-based testbed of a calibrated system, replaying the logs calibrate read."""
    read = {role: [read_log(p, system, require=[], channel=c) for p, c in entries]
            for role, entries in _replayed_logs(system, calibration).items()}
    return ModelTestbed(system, calibration, model, read["nominal"], read["load"])


def scenarios_not_run(system: SystemDescription, calibration: str | Path, scenarios) -> dict[str, str]:
    """The scenarios the model-based testbed cannot run on this system, and why."""
    has_load = bool(_replayed_logs(system, calibration)["load"]) and bool(system.roles.context)
    return scenarios_ruled_out(system, scenarios,
                               None if has_load else "no load log with a context sensor to replay a load from")
