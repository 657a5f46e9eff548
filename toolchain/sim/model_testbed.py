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
gives the plant their time-weighted mean over the period (of those it accepts, one per
`actuator_min_interval` at most), one that applies the latest the last; the IDS
samples the last frame or the first (`ids_sample`). Within a period the attacker's frames start
with the period, evenly spaced, and the genuine one comes right after its first: the frames'
timing is the model's, since samples carry none.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ..can_codec import SignalCodec
from ..detect.calibrate import Detector, _read_artifact, calibration_logs, context_of, load_detectors, load_model
from ..errors import InputError
from ..logs import SampledLog, read_log
from ..system import SystemDescription
from .scenarios import Attack, Scenario, scenario, scenario_defaults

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


def attack_points(system: SystemDescription) -> dict[str, str | None]:
    """Each attack point, and why it does not apply to this system (None: it applies)."""
    has_controller = any(loop.kind == "controller" for loop in system.loops.values())
    return {
        "sensor_output": None,
        "actuator_input": None,
        "controller_input": None if has_controller else "no controller loop: nothing reads the sensor but the IDS",
        "controller_output": None if has_controller else "no controller loop: no command is computed",
        "masquerade": None if system.dbc_path is not None else "no CAN: nothing to inject frames into",
    }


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
        roles = system.roles
        self.measured = list(roles.plant_outputs) + [c for c in roles.context if c not in roles.plant_outputs]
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
        candidates = [d for d in self.detectors.values()
                      if self.system.loops[d.name].kind in ("plant", "context") and signal in d.model.outputs]
        # the richest relation first: a loop that also reads measured signals generated before this
        # one (the DC motor's armature: pwm and speed -> current) carries a load's effect from
        # one sensor to the other as the physics does (the speed's dip raises the current)
        earlier = set(self.measured[:self.measured.index(signal)])
        coupled = [d for d in candidates if set(d.model.inputs) & set(self.measured) and
                   set(d.model.inputs) & set(self.measured) <= earlier]
        plain = [d for d in candidates if not set(d.model.inputs) & set(self.measured)]
        chosen = (coupled or plain or candidates or [None])[0]
        if chosen is None:
            raise InputError(self.system.path, f"no plant or context loop outputs {signal!r}: the model-based testbed "
                                               "cannot generate it")
        return chosen

    def _load_level(self, nominal: list[SampledLog], load: list[SampledLog]) -> tuple[dict[str, float], dict[str, float]]:
        """How the load logs' loads act on each measured signal, over their loaded stretches
        (the context indicator above its nominal spread): a plant output's as an input through
        its model (a torque, a side wind: the least-squares constant on the model's first input
        that the output's mismatch shows), a context signal's as the level it stands above its
        model. ({generating loop: input}, {signal: level})."""
        if not load or not self.system.roles.context:
            return {}, {}
        spread = np.concatenate([c for log in nominal
                                 if (c := context_of(self.system, self.model_data, log.samples)) is not None])
        centre = float(np.median(spread))
        sigma = 1.4826 * float(np.median(np.abs(spread - centre))) or 1e-12
        inputs: dict[str, list[float]] = {}
        levels: dict[str, list[float]] = {}
        for log in load:
            c = context_of(self.system, self.model_data, log.samples)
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
        system, rng = self.system, np.random.default_rng(seed)
        n = int(round(duration / system.sample_time))
        t = np.round(np.arange(n) * system.sample_time, 9)
        for attack in scenario.attacks:
            why = attack_points(system)[attack.point]
            if why is not None:
                raise InputError(None, f"scenario {scenario.name}: attack at {attack.point} does not apply: {why}")
        load = self._load_profile(scenario, t, self.load_level)
        load_input = self._load_profile(scenario, t, self.load_input)
        states = {g.detector.name: np.zeros(g.detector.model.n_states) for g in self.generators}
        xc = np.zeros(self.controller.model.n_states) if self.controller is not None else None
        seen = {name: np.zeros(n) for name in system.signals}  # what the IDS samples
        true_out = np.zeros(n)
        attacked = np.zeros(n, np.int8)
        applied_prev = {name: self._replayed(name, 0) for name in system.roles.plant_inputs}
        read_by_controller = set(self.controller.model.inputs) if self.controller is not None else set()
        platform = system.platform
        last_accepted: dict[str, float] = {}  # per command: when the actuator accepted a frame last ...
        held: dict[str, float] = {}  # ... and which
        for k in range(n):
            active = [a for a in scenario.attacks if a.active(t[k])]
            attacked[k] = bool(active)
            values = {name: self._replayed(name, k) for name in self.replayed}
            measured: dict[str, float] = {}

            def inputs_of(g: _Generator, commands: dict[str, float]) -> np.ndarray:
                u = np.array([commands[s] if s in commands else values.get(s, measured.get(s, 0.0))
                              for s in g.detector.model.inputs])  # a command as the plant got it
                if g.detector.name in load_input:
                    u[0] += load_input[g.detector.name][k]  # the load, through the plant
                return u

            def measure(g: _Generator, commands: dict[str, float]) -> None:
                m, x = g.detector.model, states[g.detector.name]
                y = m.C @ x + m.D @ inputs_of(g, commands) + m.output_offset
                for j, s in enumerate(m.outputs):
                    if s in g.signals:
                        noise = rng.normal(0.0, np.sqrt(g.noise_r[j]))
                        measured[s] = float(y[j]) + noise + load.get(s, np.zeros(n))[k]

            # what the controller reads comes first; a direct term on the command (no delay in
            # the model) takes the command applied the sample before: the loop is computed in order
            for g in self.generators:
                if set(g.signals) & read_by_controller:
                    measure(g, applied_prev)
            genuine = {s: self._quantized(s, self._attacked(s, "sensor_output", v, active)) for s, v in measured.items()}
            forged = {s: self._on_bus(s, v, active) for s, v in measured.items()}
            injected = self._injected(active, forged, genuine)
            bus = forged if not injected or platform.ids_sample == "last" else genuine
            plant_gets: dict[str, float] = {}
            if self.controller is not None:
                m = self.controller.model
                period = system.sample_time
                # this period's sensor frames as (time into the period, values): the genuine one, and
                # where an attacker injects, its frames from the period's start every period / rate
                # (the genuine right after its first); a controller that runs on each frame computes
                # on each, one on its own timer once on the latest
                timeline = [(FRAME_EPSILON, genuine)]
                if injected:
                    timeline += [(j * period / injected, forged) for j in range(injected)]
                    timeline.sort(key=lambda f: f[0])
                    if platform.controller_trigger != "each_frame":
                        timeline = [(FRAME_EPSILON, forged)]
                sent: dict[str, list[tuple[float, float]]] = {s: [] for s in m.outputs}
                for at, frame in timeline:
                    at_controller = {s: self._attacked(s, "controller_input", v, active) for s, v in frame.items()}
                    read = [values.get(s, at_controller.get(s)) for s in m.inputs]
                    e = np.array([read[0] - read[1]]) if m.input_transform == "error" else np.array(read, float)
                    command = m.C @ xc + m.D @ e + m.output_offset
                    if self.controller.limits is not None:
                        command = np.clip(command, *self.controller.limits)
                    xc = m.A @ xc + m.B @ e
                    for j, s in enumerate(m.outputs):
                        value = self._quantized(s, self._attacked(s, "controller_output", float(command[j]), active))
                        sent[s].append((at, value))
                for s, frames in sent.items():
                    rate = self._rate(s, active)
                    if rate:  # an attacker's commands, on the same schedule
                        forged_command = self._quantized(s, self._attacked(s, "masquerade", frames[-1][1], active))
                        frames = sorted(frames + [(j * period / rate, forged_command) for j in range(rate)],
                                        key=lambda f: f[0])
                    values[s] = frames[-1][1] if platform.ids_sample == "last" else frames[0][1]
                    plant_gets[s], last_accepted[s], held[s] = self._actuated(
                        frames, float(t[k]), last_accepted.get(s, -np.inf), held.get(s, frames[0][1]))
            applied = {s: self._attacked(s, "actuator_input", plant_gets.get(s, values[s]), active)
                       for s in system.roles.plant_inputs}
            for g in self.generators:  # the other sensors measure the plant as this command drives it
                if not set(g.signals) & read_by_controller:
                    measure(g, applied)
                    for s in g.signals:
                        bus[s] = self._on_bus(s, measured[s], active)
            true_out[k] = measured[system.roles.plant_outputs[0]]
            for g in self.generators:
                m = g.detector.model
                u = inputs_of(g, applied)
                w = rng.multivariate_normal(np.zeros(m.n_states), g.noise_q) if m.n_states else np.zeros(0)
                states[g.detector.name] = m.A @ states[g.detector.name] + m.B @ u + w
            applied_prev = applied
            for s in system.signals:
                seen[s][k] = bus[s] if s in bus else values[s]
        samples = pd.DataFrame({"t": t, **seen}, index=pd.RangeIndex(n, name="k"))
        samples[f"true_{system.roles.plant_outputs[0]}"] = true_out
        samples["true_attack"] = attacked
        return SampledLog(Path(f"<model testbed {scenario.name}>"), system, samples, None, 0.0)

    def _actuated(self, frames: list[tuple[float, float]], start: float, last: float, held: float
                  ) -> tuple[float, float, float]:
        """What the plant gets over the period from `start` of these (time into it, command)
        frames: the actuator accepts a frame `actuator_min_interval` after the last it accepted
        (at `last`, perhaps the period before, its value `held`) at the soonest, and applies each it
        accepts as it comes (the period's time-weighted mean, `held` before the first) or the
        latest on its own timer. (The value, and the time and value of the last frame accepted.)"""
        platform, period = self.system.platform, self.system.sample_time
        accepted = []
        for into, value in frames:
            at = start + into
            if at - last >= platform.actuator_min_interval - 1e-9:
                accepted.append((at, value))
                last = at
        if not accepted:
            return held, last, held
        if platform.actuator_apply != "each_frame":
            return accepted[-1][1], last, accepted[-1][1]
        ends = [t for t, _ in accepted[1:]] + [start + period]
        value = ((accepted[0][0] - start) * held + sum((end - t) * v for (t, v), end in zip(accepted, ends))) / period
        return float(value), last, accepted[-1][1]

    def _rate(self, signal: str, active: list[Attack]) -> int:
        """Frames an attacker injects per period on this signal's id (0: none)."""
        for a in active:
            if a.point == "masquerade" and a.signal == signal:
                return max(1, int(round(a.rate if a.rate is not None else self.system.platform.injection_rate)))
        return 0

    def _injected(self, active: list[Attack], forged: dict, genuine: dict) -> int:
        """Frames injected this period on a measured signal's id."""
        return max([self._rate(s, active) for s in forged if forged[s] != genuine[s]] + [0])

    def _replayed(self, name: str, k: int) -> float:
        series = self.replay.get(name)
        return 0.0 if series is None else float(series[k % len(series)])

    def _attacked(self, signal: str, point: str, value: float, active: list[Attack]) -> float:
        for a in active:
            if a.point == point and a.signal == signal:
                value = a.apply(value)
        return value

    def _on_bus(self, signal: str, value: float, active: list[Attack]) -> float:
        """A measured value as its sensor ECU sends it (attacked there, or by a masquerade)."""
        value = self._attacked(signal, "masquerade", self._attacked(signal, "sensor_output", value, active), active)
        return self._quantized(signal, value)

    def _quantized(self, signal: str, value: float) -> float:
        step = self.resolution.get(signal)
        return float(np.round(value / step) * step) if step else value

    def _load_profile(self, scenario: Scenario, t: np.ndarray, levels: dict[str, float]) -> dict[str, np.ndarray]:
        if not scenario.loads or not levels:
            return {}
        default = scenario_defaults(self.system).load or 1.0
        shape = scenario.load_torque(t) / default
        return {s: level * shape for s, level in levels.items()}


def _replayed_logs(system: SystemDescription, calibration: str | Path) -> dict[str, list[tuple[Path, str | None]]]:
    cal = _read_artifact(calibration, system, "calibration", "run `idtool calibrate` first")
    return calibration_logs(calibration, cal, "the model-based testbed replays it")


def model_testbed(system: SystemDescription, calibration: str | Path, model: str | Path) -> ModelTestbed:
    """The model-based testbed of a calibrated system, replaying the logs calibrate read."""
    read = {role: [read_log(p, system, require=[], channel=c) for p, c in entries]
            for role, entries in _replayed_logs(system, calibration).items()}
    return ModelTestbed(system, calibration, model, read["nominal"], read["load"])


def scenarios_not_run(system: SystemDescription, calibration: str | Path, scenarios) -> dict[str, str]:
    """The scenarios the model-based testbed cannot run on this system, and why."""
    points = attack_points(system)
    has_load = bool(_replayed_logs(system, calibration)["load"]) and bool(system.roles.context)
    out = {}
    for name in scenarios:
        scen = scenario(name, 30.0, system=system)
        why = next((points[a.point] for a in scen.attacks if points[a.point]), None)
        if why is None and scen.loads and not has_load:
            why = "no load log with a context sensor to replay a load from"
        if why is not None:
            out[name] = why
    return out
