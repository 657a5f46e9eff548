"""Continuous-time DC motor physics, integrated exactly between events.

State x = [i, w, theta, i_f]: armature current (A), shaft speed (rad/s), shaft angle (rad) and
the output of the current sensor's analog RC low-pass filter (A). Inputs u = [V, T_load]:
H-bridge voltage (V) and load torque (N m).

    L di/dt   = V - R i - Ke w
    J dw/dt   = Kt i - b w - T_load - T_noise
    dtheta/dt = w
    tau_f di_f/dt = i - i_f

The model is linear, so each step uses the exact zero-order-hold discretization (matrix
exponential) rather than an explicit integrator: a 1 ms step stays exact even though the
electrical time constant (L/R) is a few ms. T_noise is torque ripple, white at the step size.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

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


@dataclass
class DCMotor:
    """The plant: holds the state and advances it under piecewise-constant inputs."""

    params: MotorParameters
    state: np.ndarray = field(default_factory=lambda: np.zeros(4))
    _steps: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    def _discretization(self, dt_us: int) -> tuple[np.ndarray, np.ndarray]:
        """Exact ZOH (Phi, Gamma) for a step of dt_us microseconds, cached per step length."""
        cached = self._steps.get(dt_us)
        if cached is None:
            A, B = self.params.continuous()
            n, m = B.shape
            block = np.zeros((n + m, n + m))
            block[:n, :n] = A
            block[:n, n:] = B
            exp = expm(block * (dt_us * 1e-6))
            cached = (exp[:n, :n].copy(), exp[:n, n:].copy())
            self._steps[dt_us] = cached
        return cached

    def step(self, dt_us: int, voltage: float, load_torque: float) -> None:
        phi, gamma = self._discretization(dt_us)
        self.state = phi @ self.state + gamma @ np.array([voltage, load_torque])

    @property
    def current(self) -> float:
        return float(self.state[0])

    @property
    def speed(self) -> float:
        return float(self.state[1])

    @property
    def angle(self) -> float:
        return float(self.state[2])

    @property
    def filtered_current(self) -> float:
        return float(self.state[3])
