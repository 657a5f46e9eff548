"""The context indicator: how far the context sensor is from what the input alone explains.

The paper's context is the DC current: a load on the shaft raises it. But the current also
swings with every acceleration, which is no load at all. Subtracting what the identified
context model (input -> current) predicts from the input leaves the load's share: near zero
in nominal operation, transients included, and about T_load / Kt under load. Adaptive
estimation and adaptive thresholding both use this indicator; the IDS computes it the same way.
"""

from __future__ import annotations

import numpy as np

from .ident.lti import StateSpaceModel
from .system import SystemDescription

__all__ = ["context_loop", "either_way", "equilibrium", "indicator", "predicted"]


def context_loop(system: SystemDescription) -> str | None:
    """The loop that models the context sensor from the plant input, if the system has one."""
    if not system.roles.context:
        return None
    for name, loop in system.loops.items():
        if loop.kind == "context" and loop.outputs[0] == system.roles.context[0]:
            return name
    return None


def equilibrium(A: np.ndarray, B: np.ndarray) -> np.ndarray | None:
    """(I - A)^-1 B: the state a model rests at under a constant unit input, where the model has
    one (no pole at 1). The open-loop simulation starts there for its first input: the IDS may
    start while the plant runs, and a zero state would read as a load until it decays."""
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    eye = np.eye(A.shape[0])
    if not A.size or np.linalg.cond(eye - A) > 1e12:
        return None
    return np.linalg.solve(eye - A, B)


def predicted(model: StateSpaceModel, u: np.ndarray, start: str = "rest") -> np.ndarray:
    """Open-loop simulation of a SISO model (lfilter: linear in N), from a zero state ("rest":
    a log that begins where its recording began, as identify fits it) or from its equilibrium
    at the first input ("equilibrium": as the IDS starts, which may be while the plant runs;
    from rest where the model has none)."""
    import scipy.signal  # on use: 1.5 s that detect and check do not need

    num, den = scipy.signal.ss2tf(model.A, model.B, model.C, model.D)
    u = np.asarray(u, float)
    zi = None
    if start == "equilibrium" and len(u) and len(den) > 1 and equilibrium(model.A, model.B) is not None:
        zi = scipy.signal.lfilter_zi(num[0], den) * u[0]
    out = scipy.signal.lfilter(num[0], den, u) if zi is None else scipy.signal.lfilter(num[0], den, u, zi=zi)[0]
    return out + float(model.output_offset[0])


def indicator(model: StateSpaceModel | None, u: np.ndarray, c: np.ndarray, either_way: bool = False,
              start: str = "rest") -> np.ndarray:
    """Context minus its input-explained part; the raw context where no context model exists.
    `either_way` (a context loop with load_direction = "either": side wind from the left or the
    right): its magnitude, since a disturbance, not its side, is what the detectors adapt to."""
    c = np.asarray(c, float)
    out = c if model is None else c - predicted(model, u, start)
    return np.abs(out) if either_way else out


def either_way(system: SystemDescription) -> bool:
    """Whether the system's context indicator is a magnitude (see indicator)."""
    name = context_loop(system)
    return name is not None and system.loops[name].load_direction == "either"
