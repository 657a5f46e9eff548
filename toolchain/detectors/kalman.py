"""Steady-state Kalman filters and their residuals (innovations), vectorized.

Filter form, as the paper writes it: x_pred = A x_prev + B u_prev; r_k = y_k - C x_pred - D u_k;
x_k = x_pred + K r_k with K = P C' (C P C' + R)^-1 and P the prior covariance from the discrete
algebraic Riccati equation (scipy.linalg.solve_discrete_are). python-control's dlqe returns the
*predictor* gain L = A K, not K: tests check both.

The steady-state filter is an LTI system from (u, y) to r: x_{k+1} = (A - L C) x + (B - L D) u + L y,
r = y - C x - D u. Residuals of a whole log therefore come from lfilter (C speed), one transfer
function per (input, output) pair, instead of a per-sample loop. Adaptive estimation (B depends
on a context signal c: B(c) = B0 (slope c + intercept)) keeps this form: the gain does not depend
on B, and B(c_k) u_k = B0 v_k with the modified input v_k = (slope c_k + intercept) u_k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal

from ..errors import NumericalError

__all__ = ["SteadyStateFilter", "as_columns", "per_sample_residuals", "scheduled_residuals",
           "scheduled_residuals_batch", "steady_state", "step_signature"]


@dataclass
class SteadyStateFilter:
    """A steady-state Kalman filter of a model (A, B, C, D) with noise (Q, R): prior covariance P,
    gain K (L = A K, the predictor gain) and innovation covariance Sigma; its residuals over a
    whole log come from lfilter.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray  # prior (predicted) error covariance
    K: np.ndarray  # filter gain
    Sigma: np.ndarray  # innovation covariance C P C' + R

    @property
    def L(self) -> np.ndarray:
        """Predictor gain A K (what python-control's dlqe returns)."""
        return self.A @ self.K

    @property
    def Sigma_inv(self) -> np.ndarray:
        """Sigma^-1: the weight of the residual power r' Sigma^-1 r."""
        return np.linalg.inv(self.Sigma)

    @property
    def dof(self) -> int:
        """Outputs of the filter: the residual power's chi-square degrees of freedom."""
        return self.C.shape[0]

    def residuals(self, u: np.ndarray, y: np.ndarray, offset: np.ndarray | None = None) -> np.ndarray:
        """Innovations r (N x p) of the steady-state filter from a zero initial state."""
        u = as_columns(u)
        y = as_columns(y) - (0.0 if offset is None else np.asarray(offset, float))
        n, m, p = self.A.shape[0], u.shape[1], y.shape[1]
        inputs = np.hstack([u, y])
        out = np.zeros((len(u), p))
        transfers, Df = self._transfers()
        for j in range(m + p):
            if not np.any(inputs[:, j]):
                continue
            if n:
                num, den = transfers[j]
                for i in range(p):
                    out[:, i] += scipy.signal.lfilter(num[i], den, inputs[:, j])
            else:
                out += np.outer(inputs[:, j], Df[:, j])
        return out

    def _transfers(self) -> tuple[list, np.ndarray]:
        """The filter from each input of (u, y) to r as a transfer function (ss2tf), and its
        feedthrough; worked out once per set of matrices (a campaign filters thousands of logs
        with one filter), again if they change."""
        key = b"".join(np.ascontiguousarray(a, float).tobytes() for a in (self.A, self.B, self.C, self.D, self.K))
        cached = self.__dict__.get("_transfer_cache")
        if cached is None or cached[0] != key:
            p = self.C.shape[0]
            Af = self.A - self.L @ self.C
            Bf = np.hstack([self.B - self.L @ self.D, self.L])
            Df = np.hstack([-self.D, np.eye(p)])
            transfers = ([scipy.signal.ss2tf(Af, Bf[:, [j]], -self.C, Df[:, [j]]) for j in range(Bf.shape[1])]
                         if self.A.shape[0] else [])
            cached = self.__dict__["_transfer_cache"] = (key, (transfers, Df))
        return cached[1]

    def power(self, r: np.ndarray) -> np.ndarray:
        """Residual power r' Sigma^-1 r per sample (chi-square with p dof when the model holds)."""
        r = as_columns(r)
        return np.einsum("ki,ij,kj->k", r, self.Sigma_inv, r)


def step_signature(f: SteadyStateFilter, input_index: int, length: int, lead_in: int = 50) -> np.ndarray:
    """The first `length` normalized innovations r_k / sqrt(Sigma) after a unit step on input
    `input_index` that the filter does not see (one output): the shape a bias on that input
    gives the residual, the samples before it first reaches 1 % of its largest value left out
    (the model's input delay; an identified D leaves a trace there), scaled to unit norm. This is
    the signal a matched window looks for (Willsky and Jones' GLR
    of a jump with its onset at the window's start)."""
    if f.dof != 1:
        raise ValueError("a step signature is defined here for one output")
    n = lead_in + length + 8
    u = np.zeros((n, f.B.shape[1]))
    u[:, input_index] = 1.0
    x, y = np.zeros(f.A.shape[0]), np.zeros((n, 1))
    for k in range(n):  # the plant's response to the step, which the filter sees only in y
        y[k] = f.C @ x + f.D @ u[k]
        x = f.A @ x + f.B @ u[k]
    r = f.residuals(np.zeros_like(u), y)[:, 0] / np.sqrt(f.Sigma[0, 0])
    peak = np.max(np.abs(r))
    if not peak > 0:  # also NaN
        raise NumericalError(None, f"input {input_index} does not reach the residual: no step signature")
    moved = np.flatnonzero(np.abs(r) >= 0.01 * peak)
    s = r[moved[0]:moved[0] + length]
    return s / np.linalg.norm(s)


def as_columns(x: np.ndarray) -> np.ndarray:
    """A signal as a 2-D array, one column per channel (a 1-D signal becomes one column)."""
    x = np.asarray(x, float)
    return x[:, None] if x.ndim == 1 else x


def steady_state(A, B, C, D, Q, R) -> SteadyStateFilter:
    """Steady-state filter for x+ = A x + B u + w (cov Q), y = C x + D u + v (cov R)."""
    A, B, C, D = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, C, D))
    Q, R = np.atleast_2d(np.asarray(Q, float)), np.atleast_2d(np.asarray(R, float))
    n = A.shape[0]
    if n == 0:
        P = np.zeros((0, 0))
        return SteadyStateFilter(A, B, C, D, Q, R, P, np.zeros((0, C.shape[0])), R.copy())
    if np.min(np.linalg.eigvalsh(R)) <= 0:
        raise NumericalError(None, "measurement noise covariance R is not positive definite: the innovation "
                                   "covariance would be singular")
    try:
        P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise NumericalError(None, f"no stabilizing Kalman filter for this model and Q, R: {exc}") from None
    P = 0.5 * (P + P.T)
    Sigma = C @ P @ C.T + R
    K = P @ C.T @ np.linalg.inv(Sigma)
    if np.max(np.abs(np.linalg.eigvals(A - A @ K @ C))) >= 1.0 + 1e-9:
        raise NumericalError(None, "the Kalman filter is not stable for this model and Q, R")
    return SteadyStateFilter(A, B, C, D, Q, R, P, K, Sigma)


def scheduled_residuals(nominal: SteadyStateFilter, loaded_filter: SteadyStateFilter, u: np.ndarray, y: np.ndarray,
                        offset: np.ndarray | None, loaded: np.ndarray) -> np.ndarray:
    """Innovations of a filter whose gain is scheduled by context: the nominal steady-state gain
    where `loaded` is False, the load gain (same model, a larger Q) where it is True; the state
    carries over at a switch. Each loaded-context residual is rescaled to the nominal innovation
    covariance, r <- L_nom L_load^-1 r (Sigma = L L'), so that nominal.power() stays chi-square
    in both contexts. One run: scheduled_residuals_batch with a batch of one."""
    return scheduled_residuals_batch(nominal, loaded_filter, as_columns(u)[None], as_columns(y)[None], offset,
                                     np.asarray(loaded)[None])[0]


def scheduled_residuals_batch(nominal: SteadyStateFilter, loaded_filter: SteadyStateFilter, u: np.ndarray,
                              y: np.ndarray, offset: np.ndarray | None, loaded: np.ndarray) -> np.ndarray:
    """scheduled_residuals of B runs of equal length at once: u (B, N, m), y (B, N, p), loaded
    (B, N) -> (B, N, p). A per-sample recursion (the filter is time-varying), vectorized over the
    runs; stacked matmul does each run's products exactly as one run's would."""
    u = np.asarray(u, float)
    y = np.asarray(y, float) - (0.0 if offset is None else np.asarray(offset, float))
    loaded = np.asarray(loaded, bool)
    A, B, C, D = nominal.A, nominal.B, nominal.C, nominal.D
    to_nominal = np.linalg.cholesky(nominal.Sigma) @ np.linalg.inv(np.linalg.cholesky(loaded_filter.Sigma))
    gains = np.stack([nominal.K, loaded_filter.K])
    runs, n_samples = u.shape[:2]
    x = np.zeros((runs, A.shape[0], 1))
    out = np.empty((runs, n_samples, C.shape[0]))
    some, every = loaded.any(axis=0), loaded.all(axis=0)
    for k in range(n_samples):
        if k:
            x = np.matmul(A, x) + np.matmul(B, u[:, k - 1, :, None])
        r = y[:, k, :, None] - np.matmul(C, x) - np.matmul(D, u[:, k, :, None])
        if not some[k]:  # every run in nominal context (the common case: no gather, no select)
            x = x + np.matmul(nominal.K, r)
            out[:, k] = r[:, :, 0]
        elif every[k]:
            x = x + np.matmul(loaded_filter.K, r)
            out[:, k] = np.matmul(to_nominal, r)[:, :, 0]
        else:
            x = x + np.matmul(gains[loaded[:, k].astype(int)], r)
            out[:, k] = np.where(loaded[:, k, None], np.matmul(to_nominal, r)[:, :, 0], r[:, :, 0])
    return out


def per_sample_residuals(f: SteadyStateFilter, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The same innovations by the paper's two-step recursion, one sample at a time: the
    reference the vectorized path is checked (and benchmarked) against."""
    u, y = as_columns(u), as_columns(y)
    x = np.zeros(f.A.shape[0])
    out = np.empty((len(u), f.C.shape[0]))
    u_prev = np.zeros(u.shape[1])
    for k in range(len(u)):
        x_pred = f.A @ x + f.B @ u_prev if k else x
        r = y[k] - f.C @ x_pred - f.D @ u[k]
        x = x_pred + f.K @ r
        out[k] = r
        u_prev = u[k]
    return out
