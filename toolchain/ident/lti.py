"""Discrete-time state-space models as idtool stores them (model.json) and hands them on.

A model is x_{k+1} = A x_k + B u_k, y_k = C x_k + D u_k + output_offset, with named inputs and
outputs. Polynomial models become the observable canonical form, whose first state is the
(offset-free) output: for the paper's first-order speed model that is exactly
x_k = a x_{k-1} + b u_{k-1}, y = x. `to_control()` gives a python-control StateSpace.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

__all__ = ["StateSpaceModel", "impulse_response", "observable_canonical", "simulate_state_space"]

if TYPE_CHECKING:
    import control

    from .polynomial import PolyModel


@dataclass
class StateSpaceModel:
    """A discrete LTI model of one loop, x+ = A x + B u, y = C x + D u + output_offset, at sample
    time Ts, with the signal names of its inputs and outputs and how its input is formed (a
    controller's tracking error). `to_control` gives the python-control object.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Ts: float
    inputs: list[str]
    outputs: list[str]
    output_offset: np.ndarray = field(default_factory=lambda: np.zeros(1))
    input_transform: str = "identity"  # "error": the input is inputs[0] - inputs[1] (controllers)

    @property
    def n_states(self) -> int:
        """The model's order."""
        return self.A.shape[0]

    def poles(self) -> np.ndarray:
        """The eigenvalues of A (none for a static model)."""
        return np.linalg.eigvals(self.A) if self.n_states else np.zeros(0)

    def dc_gain(self) -> np.ndarray:
        """Steady-state gain C (I - A)^-1 B + D; inf where A has a pole at 1 (an integrator)."""
        eye = np.eye(self.n_states)
        if self.n_states and np.min(np.abs(np.linalg.eigvals(eye - self.A))) < 1e-9:
            return np.full((self.C.shape[0], self.B.shape[1]), np.inf)
        return self.C @ np.linalg.solve(eye - self.A, self.B) + self.D if self.n_states else self.D

    def to_control(self) -> "control.StateSpace":
        """The model as python-control's StateSpace (discrete, Ts, named signals)."""
        import control  # imported on use: it pulls in matplotlib.pyplot, 0.4 s on every command

        return control.ss(self.A, self.B, self.C, self.D, self.Ts, inputs=self.inputs, outputs=self.outputs)

    def simulate(self, u: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """Output for input u (N x m or N), from x0 (default zero)."""
        return simulate_state_space(self.A, self.B, self.C, self.D, u, x0) + self.output_offset

    def to_json(self) -> dict[str, Any]:
        """model.json's entry of the model."""
        return {
            "A": self.A.tolist(), "B": self.B.tolist(), "C": self.C.tolist(), "D": self.D.tolist(),
            "Ts": self.Ts, "inputs": list(self.inputs), "outputs": list(self.outputs),
            "output_offset": self.output_offset.tolist(), "input_transform": self.input_transform,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "StateSpaceModel":
        """The model of a model.json entry (checked by schema.check_model)."""
        arr = {k: np.atleast_2d(np.array(data[k], dtype=float)) for k in ("A", "B", "C", "D")}
        n = len(data["A"])
        if n == 0:
            arr["A"], arr["B"] = np.zeros((0, 0)), np.zeros((0, arr["D"].shape[1]))
            arr["C"] = np.zeros((arr["D"].shape[0], 0))
        return cls(Ts=float(data["Ts"]), inputs=list(data["inputs"]), outputs=list(data["outputs"]),
                   output_offset=np.array(data.get("output_offset", [0.0]), float),
                   input_transform=data.get("input_transform", "identity"), **arr)


def observable_canonical(model: PolyModel, Ts: float, inputs: list[str], outputs: list[str],
                         input_transform: str = "identity") -> StateSpaceModel:
    """SISO B(q)/F(q) (delay included) -> observable canonical state space."""
    num, den = model.num, model.den
    n = max(len(num), len(den)) - 1
    beta = np.zeros(n + 1)
    beta[: len(num)] = num
    alpha = np.zeros(n + 1)
    alpha[: len(den)] = den
    d = beta[0]
    A = np.zeros((n, n))
    if n:
        A[:, 0] = -alpha[1:]
        A[: n - 1, 1:] = np.eye(n - 1)
    B = (beta[1:] - alpha[1:] * d).reshape(n, 1)
    C = np.zeros((1, n))
    if n:
        C[0, 0] = 1.0
    return StateSpaceModel(A, B, C, np.array([[d]]), Ts, inputs, outputs,
                           np.array([model.offset]), input_transform)


def simulate_state_space(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, u: np.ndarray,
                         x0: np.ndarray | None = None) -> np.ndarray:
    """y_k = C x_k + D u_k, x_{k+1} = A x_k + B u_k from x_0 = x0 (default zero), for u (N x m or N).

    Returns
    -------
    ndarray (N x p)
        The outputs. Each state is run as the transfer functions from the inputs (and from its
        initial value) through scipy.signal.lfilter: linear in N at C speed, where a loop over
        the samples in Python costs microseconds each.
    """
    import scipy.signal  # on use: 1.5 s that detect and check do not need

    u = np.atleast_2d(np.asarray(u, float).T).T if np.ndim(u) == 1 else np.asarray(u, float)
    n, N = A.shape[0], len(u)
    y = u @ np.asarray(D, float).T
    if n == 0 or N == 0:
        return y
    den = np.poly(A)
    x = np.zeros((N, n))
    for j in range(u.shape[1]):  # the states' response to input j: num_i(z) / det(zI - A)
        num, _ = scipy.signal.ss2tf(A, B[:, [j]], np.eye(n), np.zeros((n, 1)))
        for i in range(n):
            x[:, i] += scipy.signal.lfilter(num[i], den, u[:, j])
    if x0 is not None and np.any(x0):  # A^k x0: the impulse response of (zI - A)^-1 x0, a sample on
        num, _ = scipy.signal.ss2tf(A, np.asarray(x0, float)[:, None], np.eye(n), np.zeros((n, 1)))
        for i in range(n):
            x[:, i] += impulse_response(num[i], den, N + 1)[1:]
    return y + x @ np.asarray(C, float).T


# an impulse response is computed until it falls below this share of 1 (then it is exactly 0):
# the rest would be subnormal numbers, on which the processor's arithmetic is tens of times slower
NEGLIGIBLE = 1e-30


def impulse_response(num: np.ndarray, den: np.ndarray, length: int) -> np.ndarray:
    """The first `length` samples of num(z) / den(z)'s response to a unit impulse at k = 0.

    Returns
    -------
    ndarray
        The response; for a stable den, 0 from where the slowest pole has decayed below
        NEGLIGIBLE (the samples past it would only be subnormal numbers).
    """
    import scipy.signal  # on use: 1.5 s that detect and check do not need

    out = np.zeros(length)
    radius = float(np.max(np.abs(np.roots(den)))) if len(den) > 1 else 0.0
    span = length if radius >= 1.0 else int(min(length, len(num) + len(den) + 10
                                                + np.log(NEGLIGIBLE) / np.log(max(radius, 1e-6))))
    impulse = np.zeros(span)
    impulse[:1] = 1.0
    out[:span] = scipy.signal.lfilter(num, den, impulse)
    return out

