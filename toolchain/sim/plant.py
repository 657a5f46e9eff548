"""Continuous-time DC motor physics, integrated exactly between events.

State x = [i, w, theta, i_f]: armature current (A), shaft speed (rad/s), shaft angle (rad) and
the output of the current sensor's analog RC low-pass filter (A). Inputs u = [V, T_load]:
H-bridge voltage (V) and load torque (N m).

    L di/dt   = V - R i - Ke w
    J dw/dt   = Kt i - b w - T_load - T_noise
    dtheta/dt = w
    tau_f di_f/dt = i - i_f

The model is linear and its inputs piecewise constant, so the state is computed exactly (in
modal coordinates) rather than by an explicit integrator: exact even though the electrical time
constant (L/R) is a few ms. T_noise is torque ripple, constant over each step of `step_us` and
white across steps; the load torque is sampled on the same grid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm
from scipy.signal import lfilter

from ..errors import NumericalError

__all__ = ["MAX_MODAL_CONDITION", "PROPAGATOR_CACHE_SIZE", "STATE_NAMES", "DCMotor", "MotorParameters", "modal_form", "phi1",
           "reference_states"]

STATE_NAMES = ("current", "speed", "angle", "filtered_current")


@dataclass(frozen=True)
class MotorParameters:
    """Physical constants of the motor, drive and current-sense front end (SI units)."""

    resistance: float  # R, ohm
    inductance: float  # L, H
    back_emf: float  # Ke, V s/rad
    torque_constant: float  # Kt, N m/A
    inertia: float  # J, kg m^2
    viscous_friction: float  # b, N m s/rad
    supply_voltage: float  # V at PWM 255
    current_filter_tau: float  # s, RC low-pass of the shunt amplifier output
    torque_noise_std: float  # N m, torque ripple per integration step

    def continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """(A, B) of dx/dt = A x + B u with u = [V, T_load]."""
        R, L, Ke, Kt = self.resistance, self.inductance, self.back_emf, self.torque_constant
        J, b, tf = self.inertia, self.viscous_friction, self.current_filter_tau
        A = np.array(
            [
                [-R / L, -Ke / L, 0.0, 0.0],
                [Kt / J, -b / J, 0.0, 0.0],
                [0.0, 1.0, 0.0, 0.0],
                [1.0 / tf, 0.0, 0.0, -1.0 / tf],
            ]
        )
        B = np.array([[1.0 / L, 0.0], [0.0, -1.0 / J], [0.0, 0.0], [0.0, 0.0]])
        return A, B

    def steady_state_speed(self, voltage: float, load_torque: float = 0.0) -> float:
        """Shaft speed (rad/s) once transients die out, for checks and documentation."""
        R, Ke, Kt, b = self.resistance, self.back_emf, self.torque_constant, self.viscous_friction
        return (Kt * voltage - R * load_torque) / (R * b + Kt * Ke)


class DCMotor:
    """The plant, advanced lazily: its state is computed only when an ECU reads it.

    The model is linear, so the state is the sum of two responses, each exact in modal
    coordinates (A = V diag(lambda) V^-1, so exp(A dt) is diagonal there):
    - the voltage response, which changes only when the H-bridge duty does (a few times per
      period), propagated from one duty change or read to the next in closed form;
    - the torque response (load plus ripple, piecewise constant on the step grid), known before
      the run starts and computed for the whole run at once as one first-order filter per mode.
    A 60 s run then costs a few thousand small updates instead of 60 000 matrix steps.
    """

    def __init__(self, params: MotorParameters, step_us: int, cell_torque: np.ndarray):
        lam, V, self._b_voltage, b_torque = modal_form(params)
        self.lam, self.V = lam, V
        self.step_us = step_us
        self.cell_torque = np.asarray(cell_torque, float)
        # modal torque response at each step boundary: q[c+1] = a q[c] + g T[c], q[0] = 0
        h = step_us * 1e-6
        a, g = np.exp(lam * h), h * phi1(lam * h) * b_torque
        self._q_torque = np.zeros((len(self.cell_torque) + 1, len(lam)), lam.dtype)
        for i in range(len(lam)):
            self._q_torque[1:, i] = lfilter([g[i]], [1.0, -a[i]], self.cell_torque.astype(lam.dtype))
        self._b_torque = b_torque
        self._q_voltage = np.zeros(len(lam), lam.dtype)
        self._t_us = 0
        self._voltage = 0.0
        # shared by every motor with these modes: a campaign's runs repeat one another's intervals
        self._propagators = _PROPAGATORS.setdefault(lam.tobytes(), {})
        self._read: tuple[int, np.ndarray] | None = None

    def _propagator(self, dt_us: int) -> tuple[np.ndarray, np.ndarray]:
        """(exp(lambda dt), dt phi1(lambda dt)) per mode; cached, as a periodic schedule
        repeats the same few intervals (and jittered clocks the same few thousand)."""
        found = self._propagators.get(dt_us)
        if found is None:
            if len(self._propagators) > PROPAGATOR_CACHE_SIZE:
                self._propagators.clear()
            dt = dt_us * 1e-6
            x = self.lam * dt
            found = self._propagators[dt_us] = (np.exp(x), dt * phi1(x))
        return found

    def _voltage_response(self, t_us: int) -> np.ndarray:
        decay, gain = self._propagator(t_us - self._t_us)
        return decay * self._q_voltage + gain * (self._b_voltage * self._voltage)

    def set_voltage(self, t_us: int, voltage: float) -> None:
        """The H-bridge voltage from t_us on (t_us never decreases)."""
        self._q_voltage = self._voltage_response(t_us)
        self._t_us, self._voltage = t_us, voltage
        self._read = None

    def state(self, t_us: int) -> np.ndarray:
        """[current, speed, angle, filtered_current] at t_us (not before the last set_voltage)."""
        if t_us < self._t_us:
            raise ValueError(f"plant read in the past: {t_us} < {self._t_us}")
        if self._read is not None and self._read[0] == t_us:
            return self._read[1]  # several ECUs sample at one instant
        cell = min(t_us // self.step_us, len(self.cell_torque) - 1)
        decay, gain = self._propagator(t_us - cell * self.step_us)
        q_torque = decay * self._q_torque[cell] + gain * (self._b_torque * self.cell_torque[cell])
        state = (self.V @ (self._voltage_response(t_us) + q_torque)).real
        self._read = (t_us, state)
        return state


def modal_form(params: MotorParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(lambda, V, V^-1 B_voltage, V^-1 B_torque): the motor in modal coordinates, A = V diag(lambda) V^-1."""
    A, B = params.continuous()
    lam, V = np.linalg.eig(A)
    if np.linalg.cond(V) > MAX_MODAL_CONDITION:
        raise NumericalError(None, "the motor parameters give a plant whose modes are (nearly) "
                             "repeated; its modal form is ill-conditioned")
    Vinv = np.linalg.inv(V)
    return lam, V, Vinv @ B[:, 0], Vinv @ B[:, 1]


def phi1(x: np.ndarray) -> np.ndarray:
    """(exp(x) - 1) / x, with its limit 1 at x = 0 (the angle's integrator mode)."""
    x = np.asarray(x)
    small = np.abs(x) < 1e-10
    return np.where(small, 1.0 + x / 2.0, np.expm1(x) / np.where(small, 1.0, x))


MAX_MODAL_CONDITION = 1e8
PROPAGATOR_CACHE_SIZE = 100_000
_PROPAGATORS: dict[bytes, dict[int, tuple[np.ndarray, np.ndarray]]] = {}  # per motor's modes, by interval


def reference_states(params: MotorParameters, step_us: int, cell_torque: np.ndarray,
                     voltage_changes: list[tuple[int, float]], reads: list[int]) -> np.ndarray:
    """The same trajectory by exact ZOH steps of the full state (matrix exponential per piece):
    slow, kept as the reference DCMotor is tested against."""
    A, B = params.continuous()
    n = A.shape[0]
    block = np.zeros((n + 2, n + 2))
    block[:n, :n], block[:n, n:] = A, B
    x, t, voltage, out = np.zeros(n), 0, 0.0, []
    events = sorted([(tc, 0, v) for tc, v in voltage_changes] + [(tr, 1, None) for tr in reads],
                    key=lambda e: (e[0], e[1]))
    for t_event, kind, value in events:
        while t < t_event:
            cell = t // step_us
            end = min((cell + 1) * step_us, t_event)
            exp = expm(block * ((end - t) * 1e-6))
            x = exp[:n, :n] @ x + exp[:n, n:] @ np.array([voltage, cell_torque[cell]])
            t = end
        if kind == 0:
            voltage = value
        else:
            out.append(x.copy())
    return np.array(out)
