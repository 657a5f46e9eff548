"""The paper's second system: automated lane keeping (Section III, eqs. 5-7), on a simulated CAN bus.

Plant: the linearized lateral bicycle model at a fixed speed Vx in lane-error coordinates
(Rajamani, *Vehicle Dynamics and Control*, 2nd ed., Springer 2012, Sect. 2.5; states: lateral
error e1, its rate, yaw error e2, its rate; input: front steering angle), with a lateral force
(side wind at a lever arm ahead of the centre of gravity, or banking: m g sin(phi) at the CG)
and wind turbulence, integrated exactly (matrix-exponential ZOH) between bus events.

ECUs: a camera (lateral and yaw error, noisy, DBC-quantized), a supervisor (the lane-centring
offset the driver or planner asks for), an LQG controller (LQR on a current-estimate Kalman
observer, both designed here from the true model), the electrically assisted steering (applies
each command after a latency, rejects commands closer than the platform's minimum interval, and
reports the steering motor torque: the aligning torque of the front tyres, which rises with side
wind and banking). The IDS only listens.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.signal

from ..errors import InputError
from ..system import SystemDescription, TomlTable
from .bus import Frame
from .scenarios import Scenario
from .testbed import (
    ActuatorEcu,
    BusTestbed,
    MasqueradeAttacker,
    ReplayAttacker,
    SimulatedEcu,
    SupervisorEcu,
    ecu_clocks,
    non_negative_number,
    positive_number,
    step_profile,
    timing_tables,
)

GRAVITY = 9.81


@dataclass(frozen=True)
class VehicleParameters:
    """The bicycle model's vehicle: mass, yaw inertia, axle distances and cornering stiffnesses."""

    mass: float  # kg
    yaw_inertia: float  # kg m^2
    lf: float  # m, centre of gravity to front axle
    lr: float  # m, centre of gravity to rear axle
    cornering_front: float  # N/rad per tyre (the paper's c_f; an axle has two)
    cornering_rear: float  # N/rad per tyre
    speed: float  # m/s, the fixed Vx the model is linearized at

    def continuous(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, E) of eq. (5): x' = A x + B delta + E F, F a lateral force at the CG (N) and
        E's second column the same force's yaw moment per metre of lever arm."""
        m, iz, lf, lr, cf, cr, vx = (self.mass, self.yaw_inertia, self.lf, self.lr,
                                     self.cornering_front, self.cornering_rear, self.speed)
        A = np.array([
            [0.0, 1.0, 0.0, 0.0],
            [0.0, -(2 * cf + 2 * cr) / (m * vx), (2 * cf + 2 * cr) / m, (-2 * cf * lf + 2 * cr * lr) / (m * vx)],
            [0.0, 0.0, 0.0, 1.0],
            [0.0, -(2 * cf * lf - 2 * cr * lr) / (iz * vx), (2 * cf * lf - 2 * cr * lr) / iz,
             -(2 * cf * lf ** 2 + 2 * cr * lr ** 2) / (iz * vx)],
        ])
        B = np.array([[0.0], [2 * cf / m], [0.0], [2 * cf * lf / iz]])
        E = np.array([[0.0, 0.0], [1.0 / m, 0.0], [0.0, 0.0], [0.0, 1.0 / iz]])
        return A, B, E

    def front_force(self, x: np.ndarray, delta: float) -> float:
        """Lateral force of the front axle (N): 2 c_f times its slip angle, straight road."""
        e1dot, e2, e2dot = x[1], x[2], x[3]
        slip = delta - (e1dot - self.speed * e2 + self.lf * e2dot) / self.speed
        return 2.0 * self.cornering_front * slip


@dataclass(frozen=True)
class LaneKeepingProfile:
    """The `[simulator]` section of the lane-keeping description, validated."""

    vehicle: VehicleParameters
    wind_lever_arm: float  # m ahead of the CG where a side wind's resultant acts
    gust_std: float  # N, turbulence: a new random lateral force each gust interval
    gust_interval_us: int
    lateral_noise_std: float  # m, camera
    yaw_noise_std: float  # rad, camera
    aligning_arm: float  # N m of steering motor torque per N of front lateral force
    torque_noise_std: float  # N m
    lqr_weights: tuple[float, float, float, float]  # state weights of the LQR
    lqr_input_weight: float
    design_force_std: float  # N, the process noise the observer is designed for
    steering_limit: float  # rad
    angle_unit: float  # rad per unit of the angle signals on the bus (0.001: the DBC carries mrad)
    setpoint_range: tuple[float, float]  # m, lane-centring offsets the supervisor asks for
    setpoint_hold: tuple[float, float]  # s
    setpoint_glide: float  # s: the supervisor glides to a new offset with this time constant (no jumps)
    camera_phase_us: int
    torque_phase_us: int
    setpoint_phase_us: int
    controller_phase_us: int
    controller_compute_us: int
    actuator_phase_us: int
    actuator_latency_us: int
    step_us: int
    clocks: dict = field(default_factory=dict)  # testbed.EcuClock per ECU

    @classmethod
    def from_system(cls, system: SystemDescription) -> "LaneKeepingProfile":
        """The testbed's parameters from the system's [simulator] table."""
        top = TomlTable(system.path, system.simulator, "simulator.")
        top.get("model", str)
        vt = top.table("vehicle")
        vehicle = VehicleParameters(**{f: positive_number(vt, f) for f in VehicleParameters.__dataclass_fields__})
        vt.reject_unknown()
        dist = top.table("disturbance")
        lever = dist.get("wind_lever_arm", float, 0.0)
        gust, gust_interval = non_negative_number(dist, "gust_std"), dist.get("gust_interval_us", int, 100_000)
        dist.reject_unknown()
        cam = top.table("camera")
        lat, yaw = non_negative_number(cam, "lateral_noise_std"), non_negative_number(cam, "yaw_noise_std")
        cam.reject_unknown()
        st = top.table("steering")
        arm, tnoise = positive_number(st, "aligning_arm"), non_negative_number(st, "torque_noise_std")
        limit = positive_number(st, "limit")
        st.reject_unknown()
        units = top.table("units", {})
        angle_unit = positive_number(units, "angle") if "angle" in units.data else 1.0
        units.reject_unknown()
        ctl = top.table("controller")
        weights = ctl.get("state_weights", list)
        if len(weights) != 4 or not all(isinstance(w, (int, float)) and w >= 0 for w in weights):
            raise ctl.fail("state_weights", "expected 4 non-negative numbers (e1, e1', e2, e2')")
        rw, design = positive_number(ctl, "input_weight"), positive_number(ctl, "design_force_std")
        ctl.reject_unknown()
        sp = top.table("setpoint")
        lo, hi = sp.get("min", float), sp.get("max", float)
        hold = sp.get("hold", list)
        if hi < lo or len(hold) != 2 or not 0 < hold[0] <= hold[1]:
            raise sp.fail("hold", "expected min <= max and hold = [shortest, longest] s, both positive")
        rate = positive_number(sp, "glide")
        sp.reject_unknown()
        timing, step = timing_tables(top, system, ("camera_phase_us", "torque_phase_us", "setpoint_phase_us",
                                                   "controller_phase_us", "controller_compute_us",
                                                   "actuator_phase_us", "actuator_latency_us"), 10_000)
        clocks = ecu_clocks(top, system)
        top.reject_unknown()
        return cls(vehicle, lever, gust, gust_interval, lat, yaw, arm, tnoise,
                   tuple(float(w) for w in weights), rw, design, limit, angle_unit, (lo, hi),
                   (float(hold[0]), float(hold[1])), rate, step_us=step, **timing, clocks=clocks)


@dataclass(frozen=True)
class LqgDesign:
    """The controller ECU's law, designed on the true discrete model: LQR gain K and the
    current-estimate observer gain L (x+ = x- + L (y - C x-); u = -K (x+ - x_ref); x- <- A x+ + B u)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    K: np.ndarray
    L: np.ndarray


def discrete_model(profile: LaneKeepingProfile, Ts: float, bus_units: bool = False) -> tuple[np.ndarray, ...]:
    """(A, B, C) of the plant at the loop's sample time, steering held (ZOH): the true model
    identification is compared against. `bus_units`: steering in and yaw error out in the bus's
    angle unit (what the logs hold) instead of radians."""
    A, B, _ = profile.vehicle.continuous()
    Ad, Bd = _zoh(A, B, Ts)
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    if bus_units:
        Bd, C = Bd * profile.angle_unit, np.diag([1.0, 1.0 / profile.angle_unit]) @ C
    return Ad, Bd, C


def lqg_design(profile: LaneKeepingProfile, Ts: float) -> LqgDesign:
    """The lane-keeping ECU's LQG controller for `profile` at sample time Ts: the LQR gain and
    the Kalman observer (python-control), discretized by zero-order hold.

    Returns
    -------
    LqgDesign
    """
    import control

    Ad, Bd, C = discrete_model(profile, Ts)
    A, _, E = profile.vehicle.continuous()
    force = E[:, [0]] + profile.wind_lever_arm * E[:, [1]]
    _, Ed = _zoh(A, force, Ts)
    K, _, _ = control.dlqr(Ad, Bd, np.diag(profile.lqr_weights), np.array([[profile.lqr_input_weight]]))
    Qw = (Ed @ Ed.T) * profile.design_force_std ** 2 + 1e-9 * np.eye(4)
    Rv = np.diag([max(profile.lateral_noise_std, 1e-4) ** 2, max(profile.yaw_noise_std, 1e-5) ** 2])
    L, _, _ = control.dlqe(Ad, np.eye(4), C, Qw, Rv)
    return LqgDesign(Ad, Bd, C, np.asarray(K), np.asarray(L))


def controller_model(law: LqgDesign, angle_unit: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The controller ECU's law as one state-space system from [offset, e1, e2] to the steering
    (its state: the predicted estimate): what identification of the controller should recover;
    e2 in and the steering out in units of angle_unit rad (the bus's).
    x+ = x- + L (y - C x-);  u = -K (x+ - [r, 0, 0, 0]);  x-' = A x+ + B u."""
    A, B, C, K, L = law.A, law.B, law.C, law.K, law.L
    n = A.shape[0]
    correct = np.eye(n) - L @ C
    closed = A - B @ K
    Ac = closed @ correct
    Bc = np.hstack([B * K[0, 0], closed @ L])
    Cc = -K @ correct
    Dc = np.hstack([K[:, :1], -K @ L])
    scale_in = np.diag([1.0, 1.0, angle_unit])
    return Ac, Bc @ scale_in, Cc / angle_unit, Dc @ scale_in / angle_unit


def reference_models(system: SystemDescription) -> dict[str, tuple[np.ndarray, ...]]:
    """The simulator's own models per loop, in the bus's units, as (A, B, C, D): what an
    identification from its logs is judged against (plant and controller; the torque loop's is
    not kept in closed form)."""
    profile = LaneKeepingProfile.from_system(system)
    out = {}
    for name, loop in system.loops.items():
        if loop.kind == "plant":
            A, B, C = discrete_model(profile, system.sample_time, bus_units=True)
            out[name] = (A, B, C, np.zeros((C.shape[0], B.shape[1])))
        elif loop.kind == "controller":
            out[name] = controller_model(lqg_design(profile, system.sample_time), profile.angle_unit)
    return out


def _zoh(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * dt, B * dt
    E = scipy.linalg.expm(M)
    return E[:n, :n], E[:n, n:]


class Vehicle:
    """The lateral dynamics, advanced on demand: steering held between actuations, the lateral
    force held per physics cell (step_us). Queries come in time order (the bus is causal)."""

    def __init__(self, profile: LaneKeepingProfile, cell_force: np.ndarray, cell_moment: np.ndarray):
        self.p = profile
        A, B, E = profile.vehicle.continuous()
        self._G = np.hstack([B, E])
        self._A = A
        self.cell_force, self.cell_moment = cell_force, cell_moment
        self.t_us, self.x, self.delta = 0, np.zeros(4), 0.0
        self._propagators: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _propagator(self, dt_us: int) -> tuple[np.ndarray, np.ndarray]:
        if dt_us not in self._propagators:
            self._propagators[dt_us] = _zoh(self._A, self._G, dt_us * 1e-6)
        return self._propagators[dt_us]

    def _advance(self, t_us: int) -> None:
        step = self.p.step_us
        while self.t_us < t_us:
            cell = self.t_us // step
            edge = min((cell + 1) * step, t_us)
            Phi, Gam = self._propagator(edge - self.t_us)
            c = min(cell, len(self.cell_force) - 1)
            self.x = Phi @ self.x + Gam @ np.array([self.delta, self.cell_force[c], self.cell_moment[c]])
            self.t_us = edge

    def state(self, t_us: int) -> np.ndarray:
        """The vehicle's state at t_us (the dynamics advanced to it)."""
        self._advance(t_us)
        return self.x

    def set_steering(self, t_us: int, delta: float) -> None:
        """Sets the steering angle from t_us on."""
        self._advance(t_us)
        self.delta = delta


class CameraEcu(SimulatedEcu):
    """Lateral and yaw error of the vehicle to the lane centre, each period, with noise."""

    def __init__(self, name, testbed, rng: np.random.Generator):
        super().__init__(name, testbed)
        self.rng = rng
        testbed.every_period(testbed.profile.camera_phase_us, self.sample, self.name)

    def sample(self, k: int, t_us: int) -> None:
        """Measures lateral error and yaw at sample k (its clock's t_us) and sends them."""
        tb, p = self.tb, self.tb.profile
        x = tb.vehicle.state(t_us)
        noise = self.rng.standard_normal(2) * (p.lateral_noise_std, p.yaw_noise_std)
        tb.record_sample(k, t_us, x)
        for signal, value in zip(tb.output_signals, (x[0] + noise[0], (x[2] + noise[1]) / p.angle_unit)):
            value = tb.attacked("sensor_output", signal, float(value), t_us)
            self.send(signal, value, t_us)


class TorqueSensorEcu(SimulatedEcu):
    """The steering motor torque the electrically assisted steering reports each period."""

    def __init__(self, name, testbed, rng: np.random.Generator):
        super().__init__(name, testbed)
        self.rng = rng
        testbed.every_period(testbed.profile.torque_phase_us, self.sample, self.name)

    def sample(self, k: int, t_us: int) -> None:
        """Measures the aligning torque at sample k and sends it."""
        tb, p = self.tb, self.tb.profile
        x = tb.vehicle.state(t_us)
        torque = p.aligning_arm * p.vehicle.front_force(x, tb.vehicle.delta)
        torque += p.torque_noise_std * self.rng.standard_normal()
        self.send(tb.context_signal, float(torque), t_us)


class LqgControllerEcu(SimulatedEcu):
    """LQR on a current-estimate Kalman observer; runs on each anchor (lateral error) frame
    once the period's camera frames are in (after its compute time), or on its own timer."""

    def __init__(self, name, testbed):
        super().__init__(name, testbed)
        self.law = testbed.lqg
        self.xhat = np.zeros(4)
        self.setpoint = 0.0
        self.measured = {s: 0.0 for s in testbed.output_signals}
        if testbed.system.platform.controller_trigger == "periodic_latest":
            testbed.every_period(testbed.profile.controller_phase_us, lambda k, t: self.compute(t), self.name)

    def on_frame(self, frame: Frame, t_us: int) -> None:
        """Takes the measurements and setpoint a frame carries."""
        tb = self.tb
        values = tb.codec.decode(frame.can_id, frame.data)
        if tb.setpoint_signal in values:
            self.setpoint = values[tb.setpoint_signal]
        for signal in tb.output_signals:
            if signal in values:
                self.measured[signal] = tb.attacked("controller_input", signal, values[signal], t_us)
        if tb.anchor_signal in values and tb.system.platform.controller_trigger == "each_frame":
            tb.scheduler.at(t_us + tb.profile.controller_compute_us, self.compute)

    def compute(self, t_us: int) -> None:
        """Runs the LQG law on what it last received and sends the steering command."""
        tb, law, unit = self.tb, self.law, self.tb.profile.angle_unit
        lateral, yaw = (self.measured[s] for s in tb.output_signals)
        y = np.array([lateral, yaw * unit])  # the law works in radians
        self.xhat = self.xhat + law.L @ (y - law.C @ self.xhat)
        reference = np.array([self.setpoint, 0.0, 0.0, 0.0])
        limit = tb.profile.steering_limit
        command = float(min(max(-(law.K @ (self.xhat - reference))[0], -limit), limit)) / unit
        command = tb.attacked("controller_output", tb.command_signal, command, t_us)
        # the observer predicts with the command it sent, as the ECU's own software does
        sent = tb.codec.decode_one(tb.command_signal, *tb.codec.encode(tb.command_signal, command)) * unit
        self.xhat = law.A @ self.xhat + law.B[:, 0] * sent
        self.send(tb.command_signal, command, t_us)


class LaneKeepingTestbed(BusTestbed):
    """Wires vehicle, ECUs and bus for one run of the lane-keeping system. Disturbances: side
    wind (the primary load, N, at the wind's lever arm) and road banking ("bank", degrees: the
    lateral share of gravity, m g sin(bank), at the centre of gravity)."""

    LOAD_CHANNELS = (None, "bank")

    def __init__(self, system: SystemDescription, scenario: Scenario, duration: float, seed: int):
        super().__init__(system, scenario, duration, seed)
        if scenario.mode != "closed_loop":
            raise InputError(None, f"scenario {scenario.name!r}: the lane-keeping testbed runs closed loop only "
                                   "(an open-loop vehicle leaves its lane); identify from closed-loop logs")
        self.profile = LaneKeepingProfile.from_system(system)
        self.anchor_phase_us = self.profile.camera_phase_us
        roles = system.roles
        if len(roles.plant_outputs) != 2 or len(roles.plant_inputs) != 1 or not roles.context or not roles.setpoint:
            raise InputError(system.path, "the lane-keeping testbed needs a setpoint, one plant input (steering), "
                                          "two plant outputs (lateral, yaw error) and a context signal", "roles")
        self.setpoint_signal = roles.setpoint
        self.output_signals = roles.plant_outputs
        self.anchor_signal = roles.sample_anchor
        self.command_signal = roles.plant_inputs[0]
        self.context_signal = roles.context[0]
        self.lqg = lqg_design(self.profile, system.sample_time)
        streams = np.random.SeedSequence(seed).spawn(4)
        rng_gust, rng_camera, rng_setpoint, rng_torque = (np.random.default_rng(s) for s in streams)
        step = self.profile.step_us
        n_cells = -(-self.end_us // step)
        starts = np.arange(n_cells) * step * 1e-6
        wind = scenario.load_torque(starts)  # lateral force of side wind, N
        bank = self.profile.vehicle.mass * GRAVITY * np.sin(np.radians(scenario.load_torque(starts, "bank")))
        self.cell_load = wind + bank
        gust_cells = max(1, self.profile.gust_interval_us // step)
        n_gusts = -(-n_cells // gust_cells)
        gusts = np.repeat(self.profile.gust_std * rng_gust.standard_normal(n_gusts), gust_cells)[:n_cells]
        self.vehicle = Vehicle(self.profile, wind + gusts + bank, (wind + gusts) * self.profile.wind_lever_arm)
        self.steering = 0.0
        self._steer_since, self._steer_integral = 0, 0.0
        self._window_start = 0
        setpoints = glided(step_profile(scenario.setpoints or _random_offsets(duration, self.profile, rng_setpoint),
                                        self.n_samples, system.sample_time),
                           float(np.exp(-system.sample_time / self.profile.setpoint_glide)))
        nodes = [CameraEcu("camera", self, rng_camera), TorqueSensorEcu("steering_torque", self, rng_torque),
                 LqgControllerEcu("controller", self), ActuatorEcu("steering_actuator", self)]
        # last, as on the DC-motor testbed: its first frame goes out at t = 0, after the camera's
        # first frames are queued, so that every sample's frames follow its anchor frame
        nodes.insert(0, SupervisorEcu("supervisor", self, setpoints))
        nodes += [MasqueradeAttacker(self, a) for a in scenario.attacks if a.point == "masquerade"]
        nodes += [ReplayAttacker(self, a) for a in scenario.attacks if a.point in ("replay", "relay")]
        for node in nodes:
            self.bus.attach(node)

    def actuator_value(self, command: float) -> float:
        """The steering takes the commanded angle (bus unit -> rad) within its travel."""
        limit = self.profile.steering_limit
        return float(min(max(command * self.profile.angle_unit, -limit), limit))

    def apply_command(self, delta: float) -> None:
        """The actuator applies a command (the steering angle)."""
        self.apply_steering(delta)

    def apply_steering(self, delta: float) -> None:
        """Sets the steering from now on, recording the actuation."""
        t_us = self.scheduler.now_us
        if delta != self.steering:
            self.actuations.append((t_us, delta))
            self._steer_integral += self.steering * (t_us - self._steer_since)
            self._steer_since = t_us
            self.vehicle.set_steering(t_us, delta)
        self.steering = delta

    def record_sample(self, k: int, t_us: int, x: np.ndarray) -> None:
        """At each camera instant: the true state (what the camera measures before noise)."""
        if k > 0:
            self._close_window(k - 1, t_us)
        unit = self.profile.angle_unit  # the truth in the bus's units, as the signals
        self._truth[k] = {"true_lateral_error": float(x[0]), "true_yaw_error": float(x[2]) / unit,
                          "true_lateral_rate": float(x[1]), "true_yaw_rate": float(x[3]) / unit}
        self._window_start = t_us

    def _close_window(self, k: int, t_us: int) -> None:
        span = max(t_us - self._window_start, 1)
        row = self._truth[k]
        row["true_steering"] = ((self._steer_integral + self.steering * (t_us - self._steer_since)) / span
                                / self.profile.angle_unit)
        step = self.profile.step_us
        cells = self.cell_load[self._window_start // step: max(t_us // step, self._window_start // step + 1)]
        row["true_load"] = float(np.mean(cells)) if len(cells) else 0.0
        self._steer_integral, self._steer_since = 0.0, t_us

    def finish(self) -> None:
        """Closes the last sample's ground truth at the run's end."""
        if self._truth:  # a sensor whose clock runs slow has its last ticks after the run's end
            self._close_window(max(self._truth), self.end_us)


def _random_offsets(duration: float, profile: LaneKeepingProfile, rng: np.random.Generator):
    """Lane-centring offsets the supervisor asks for, each held a few seconds."""
    lo, hi = profile.setpoint_range
    shortest, longest = profile.setpoint_hold
    t, steps = 0.0, []
    while t < duration:
        steps.append((round(t, 2), float(np.round(rng.uniform(lo, hi), 3))))
        t += float(rng.uniform(shortest, longest))
    return tuple(steps)


def glided(values: np.ndarray, pole: float) -> np.ndarray:
    """The step profile through a first-order lag (pole per sample): the supervisor glides to
    each new offset, so the steering never jumps, and the offset stays exciting at every
    frequency the controller's identification needs (a rate limit's ramps are not)."""
    start = np.full(1, values[0] * pole)
    return scipy.signal.lfilter([1.0 - pole], [1.0, -pole], values, zi=start)[0]


__all__ = ["LaneKeepingTestbed", "LaneKeepingProfile", "VehicleParameters", "controller_model", "discrete_model",
           "lqg_design", "reference_models"]
