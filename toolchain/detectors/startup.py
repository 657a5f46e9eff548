"""The start-up allowance: how the IDS judges the first samples after it starts, without a blind window.

A filter started from x = 0 carries the plant's true state as its initial error; that error
decays as (A - L C)^k, and while it lasts it adds a transient to the residual. The IDS does not
mute its alarms for a fixed time: each detector's threshold is raised by what that transient can
explain, and lowered as the filter's own error dynamics say it decays.

Derivation (per detector, at calibrate time; the ECU reads the result from calibration.json):
- the initial error is a state the filter's predicted state takes on the calibration logs
  (nominal and load: the IDS may boot in either; `filter_states`);
- its whitened residual transient at judged sample k is W C M^k x0 (M = A - L C, W' W = Sigma^-1;
  a statistic's window takes the windowed sum of its power, a matched window the weighted one),
  and E_k is the largest over those states, BOUND_MARGIN larger;
- the statistic z = |noise + transient|^2 is then at most (sqrt(z_noise) + E_k)^2, so the
  threshold (sqrt(G) + E_k)^2 keeps the false-alarm bound of G: the allowance is
  2 sqrt(G) E_k + E_k^2 (G: the largest the threshold is on the calibration logs);
- `samples` (the detector's warm-up) ends where the allowance stays below 1 % of the threshold;
- the ECU holds a staircase above it: `excess`, halved every `halve_every` samples (exact in
  float32 and in fixed point), and nothing from `samples` on.

A residual far beyond what the start-up can explain alarms from the first sample. A controller
replica needs no allowance: it starts as after a saturation, its time-varying filter from an
unknown state (replica.resync_schedule), whose residuals are scaled to stay chi-square; its
warm-up is that table's length.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.signal

from ..errors import NumericalError

__all__ = ["MAX_STARTUP", "SETTLED_SHARE", "Startup", "filter_states", "startup_allowance"]

SETTLED_SHARE = 0.01  # the warm-up ends where the start-up allowance stays below this share of the threshold
MAX_STARTUP = 65534  # samples a warm-up may take (the ECU's ages are uint16_t)
BOUND_MARGIN = 1.25  # the transient's amplitude over the largest one a calibration log's state gives
MAX_STATES = 4000  # the calibration logs' states the transient is computed from, evenly spaced


@dataclass(frozen=True)
class Startup:
    """A detector's start-up allowance: `excess` (a power) added to its threshold at its first
    judged sample, halved every `halve_every` samples, for `samples` samples (its warm-up)."""

    excess: float = 0.0
    halve_every: int = 1
    samples: int = 0

    def values(self, n: int) -> np.ndarray:
        """The allowance at each of n judged samples (float64; the ECU's float32 or counts halve exactly)."""
        k = np.arange(n)
        out = self.excess * np.exp2(-(k // max(self.halve_every, 1)).astype(float))
        out[k >= self.samples] = 0.0
        return out

    def to_json(self) -> dict[str, Any]:
        """calibration.json's `startup` (the detector's `warmup_samples` beside it is `samples`)."""
        return {"excess": self.excess, "halve_every": self.halve_every,
                "form": "for judged samples k < warmup_samples the threshold is raised by "
                        "excess * 2^-floor(k / halve_every): at least what the filter's initial error "
                        "(a state within the calibration logs' range) adds to the statistic; none after"}

    @classmethod
    def from_fields(cls, d: Any) -> "Startup":
        """A detector's start-up from its calibration.json entry (`d`: a schema.Fields of it:
        `warmup_samples` and `startup`), checked.

        Raises
        ------
        InputError
            Naming the artifact and the key (a calibration made before the start-up allowance
            has none: calibrate again)."""
        if not d.has("startup"):
            raise d.fail("startup", "missing: this calibration predates the start-up allowance; run `idtool "
                                    "calibrate` again")
        su = d.obj("startup")
        return cls(su.number("excess", lo=0.0), su.integer("halve_every", 1, MAX_STARTUP),
                   d.integer("warmup_samples", 0, MAX_STARTUP))


def filter_states(A, B, C, D, K, offset, runs) -> np.ndarray:
    """The steady filter's predicted states over `runs` (each (v, y): the filter's input and the
    measured output), at most MAX_STATES of them, evenly spaced: where the IDS may find the plant
    when it starts."""
    A, B, C, D, K = (np.atleast_2d(np.asarray(m, float)) for m in (A, B, C, D, K))
    n = A.shape[0]
    L = A @ K
    system = (A - L @ C, np.hstack([B - L @ D, L]), np.eye(n), np.zeros((n, B.shape[1] + C.shape[0])), 1.0)
    states = [np.zeros((1, n))]
    for v, y in runs:
        v = np.asarray(v, float).reshape(len(v), -1)
        y = np.asarray(y, float).reshape(len(y), -1) - np.asarray(offset, float).ravel()
        ok = np.isfinite(v).all(axis=1) & np.isfinite(y).all(axis=1)
        v, y = v[ok], y[ok]
        if len(v) >= 2:
            states.append(scipy.signal.dlsim(system, np.hstack([v, y]))[2])
    X = np.vstack(states)
    return X[np.linspace(0, len(X) - 1, min(len(X), MAX_STATES)).astype(int)]


def startup_allowance(filters, states: np.ndarray, g_high: float, g: float, window: int = 1,
                      weights: tuple[float, ...] = (), name: str = "loop") -> Startup:
    """The Startup of a detector whose filter copies are `filters` (SteadyStateFilter: the
    nominal one, and a scheduled detector's load filter, its residual on its own scale); its
    initial error one of `states` (filter_states), its transient's amplitude taken BOUND_MARGIN
    larger; `g_high` the largest threshold, `g` the lowest.

    Raises
    ------
    NumericalError
        When the allowance does not fall below SETTLED_SHARE of the threshold within MAX_STARTUP samples."""
    X = np.atleast_2d(np.asarray(states, float))
    if not X.any():
        return Startup()
    lags = max(len(weights), window)
    envelope = np.zeros(0)
    for f in filters:
        M = f.A - f.L @ f.C
        W = np.linalg.cholesky(np.linalg.inv(f.Sigma)).T  # W' W = Sigma^-1
        T, recent, amp = W @ f.C, [], []
        for k in range(MAX_STARTUP + lags):
            recent = (recent + [X @ T.T])[-lags:]  # (states, p): each initial error's whitened transient, the last `lags`
            T = T @ M
            if weights:  # the matched window: w . [r(k - W + 1) .. r(k)] (before sample 0: nothing)
                m = sum(w * e for w, e in zip(weights[len(weights) - len(recent):], recent))
                power = m[:, 0] ** 2
            else:  # the window's sum of powers
                power = sum((e ** 2).sum(axis=1) for e in recent[len(recent) - window:])
            amp.append(BOUND_MARGIN * float(np.sqrt(power.max())))
            if k >= lags and amp[-1] < 1e-3 * np.sqrt(SETTLED_SHARE * g):
                break
        amp = np.array(amp)
        size = max(len(amp), len(envelope))
        envelope = np.maximum(np.pad(envelope, (0, size - len(envelope))), np.pad(amp, (0, size - len(amp))))
    excess = 2.0 * np.sqrt(g_high) * envelope + envelope ** 2
    above = np.flatnonzero(excess > SETTLED_SHARE * g)
    if not above.size:
        return Startup()
    samples = int(above[-1]) + 1
    if samples > MAX_STARTUP:
        raise NumericalError(None, f"loop {name!r}: its filter's initial error does not settle within {MAX_STARTUP} "
                                   "samples (the error dynamics A - L C are too slow)")
    excess = excess[:samples]
    x0 = float(excess.max()) * (1.0 + 1e-6)
    halvings = np.floor(np.log2(x0 / np.maximum(excess, 1e-300)))  # the staircase may have halved this often by k
    k = np.arange(samples)
    halve_every = int(np.max(k // (halvings + 1.0))) + 1
    return Startup(x0, min(halve_every, MAX_STARTUP), samples)
