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

from ..errors import NumericalError

__all__ = ["BOOT_PRIOR", "BOOT_SCALE", "BOOT_TOLERANCE", "MAX_BOOT", "SteadyStateFilter", "as_columns", "boot_normalizers",
           "booted_residuals_batch", "per_sample_residuals", "scheduled_residuals", "scheduled_residuals_batch",
           "start_covariance", "steady_state", "step_signature", "time_varying_start"]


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
        import scipy.signal  # on use: 1.5 s that detect and check do not need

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
        import scipy.signal  # on use: 1.5 s that detect and check do not need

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

    def start(self, P0: np.ndarray | None = None, scale: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(gains K_j, normalizers N_j) of the filter's time-varying start from covariance P0
        (time_varying_start), its residuals onto covariance `scale` (None: its own Sigma; a
        scheduled detector's load filter starts on the nominal scale), worked out once per set of matrices."""
        scale = self.Sigma if scale is None else np.atleast_2d(np.asarray(scale, float))
        key = b"".join(np.ascontiguousarray(a, float).tobytes()
                       for a in (self.A, self.C, self.Q, self.R, self.Sigma, scale, np.zeros(0) if P0 is None else P0))
        cached = self.__dict__.get("_start_cache")
        if cached is None or cached[0] != key:
            gains, sigmas = time_varying_start(self.A, self.C, self.Q, self.R, self.Sigma, P0)
            cached = self.__dict__["_start_cache"] = (key, (gains, boot_normalizers(scale, sigmas)))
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
    import scipy.linalg  # on use: the IDS reads its filters' gains from calibration.json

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


MAX_BOOT = 250  # samples the start may take (the ECU's index into its table is 8 bits)
# the start's state covariance: BOOT_PRIOR times the second moment of the states the filter takes on
# the calibration logs (the IDS may boot at any of them: an error of twice their RMS is one sigma),
# plus the steady P; without logs (a controller's resynchronization) BOOT_SCALE times the
# measurement noise, every state
BOOT_PRIOR = 4.0
BOOT_SCALE = 1e6
# ... and the filter is steady once its next innovation covariance is within 5 % of the steady
# one: past the table the statistic's false-alarm probability is then at most exp(g/2 (1 - 1/1.05))
# times the target (1.9 at 1e-6 with 2 degrees of freedom), falling to it as P converges. Lane
# keeping's lateral filter takes 73 samples to be within 1 % and 11 to be within 5 %: its table's
# flash decides (the fixed-point build no longer fit the ATmega328P's 32 KB at 1 %)
BOOT_TOLERANCE = 1.05


def time_varying_start(A, C, Q, R, Sigma_ss, P0=None, name: str = "loop",
                       tolerance: float = BOOT_TOLERANCE) -> tuple[np.ndarray, np.ndarray]:
    """(gains K_j (J, n, p), innovation covariances Sigma_j (J, p, p)) of the Kalman filter
    started from an unknown state of covariance P0 (None: BOOT_SCALE mean(diag R) I): sample j's
    gain K_j = P C' Sigma_j^-1, up to the sample after which the next innovation covariance is
    within `tolerance` of the steady one (every eigenvalue of Sigma_ss^-1 Sigma_j+1). This is the
    observer initialisation from the first measurements: no fixed blind time, no zero state taken
    for the plant's. The table depends on the matrices and P0 only, so the batch detectors, the
    reference and the ECU read one table.

    Raises
    ------
    NumericalError
        When the filter is not steady within MAX_BOOT samples."""
    A, C, Q, R = (np.atleast_2d(np.asarray(m, float)) for m in (A, C, Q, R))
    Sigma_ss = np.atleast_2d(np.asarray(Sigma_ss, float))
    single = C.shape[0] == 1
    P = (np.eye(A.shape[0]) * BOOT_SCALE * max(float(np.mean(np.diag(R))), 1e-12) if P0 is None
         else np.atleast_2d(np.asarray(P0, float)).copy())
    steady_inv = np.linalg.inv(Sigma_ss)
    gains, sigmas = [], []
    for j in range(MAX_BOOT):
        if j:
            P = A @ P @ A.T + Q
        sigma = C @ P @ C.T + R
        gain = P @ C.T / sigma[0, 0] if single else P @ C.T @ np.linalg.inv(sigma)
        gains.append(gain)
        sigmas.append(sigma)
        P = P - gain @ (C @ P)
        following = C @ (A @ P @ A.T + Q) @ C.T + R  # the next sample's innovation covariance
        if (following[0, 0] <= tolerance * Sigma_ss[0, 0] if single else
                np.max(np.linalg.eigvals(steady_inv @ following).real) <= tolerance):
            return np.array(gains), np.array(sigmas)
    raise NumericalError(None, f"loop {name!r}: its filter started from an unknown state is not steady within "
                               f"{MAX_BOOT} samples (its Riccati recursion converges too slowly)")


def start_covariance(f: "SteadyStateFilter", runs, offset=None) -> np.ndarray:
    """The start's P0: BOOT_PRIOR times the second moment of the filter's predicted states over
    `runs` (each (v, y): its input and the measured output; a zero state never taken), plus the
    steady P. A state's error at the start is the state itself: the filter starts from 0."""
    import scipy.signal  # on use: 1.5 s that detect and check do not need

    n = f.A.shape[0]
    system = (f.A - f.L @ f.C, np.hstack([f.B - f.L @ f.D, f.L]), np.eye(n), np.zeros((n, f.B.shape[1] + f.C.shape[0])), 1.0)
    moment, count = np.zeros((n, n)), 0
    for v, y in runs:
        v, y = as_columns(np.asarray(v, float)), as_columns(np.asarray(y, float))
        y = y - (0.0 if offset is None else np.asarray(offset, float).ravel())
        ok = np.isfinite(v).all(axis=1) & np.isfinite(y).all(axis=1)
        if ok.sum() >= 2:
            x = scipy.signal.dlsim(system, np.hstack([v[ok], y[ok]]))[2]
            moment, count = moment + x.T @ x, count + len(x)
    P0 = BOOT_PRIOR * moment / max(count, 1) + f.P
    return 0.5 * (P0 + P0.T)


def boot_normalizers(Sigma_ss, sigmas) -> np.ndarray:
    """N_j = chol(Sigma_ss) chol(Sigma_j)^-1 per start sample: N_j r has the steady innovation
    covariance, so every statistic stays chi-square from the first sample (one output: sqrt(Sigma_ss / Sigma_j))."""
    L = np.linalg.cholesky(np.atleast_2d(Sigma_ss))
    return np.array([L @ np.linalg.inv(np.linalg.cholesky(s)) for s in sigmas])


def booted_residuals_batch(f: "SteadyStateFilter", us: list[np.ndarray], ys: list[np.ndarray],
                           offset: np.ndarray | None = None, start: tuple | None = None) -> list[np.ndarray]:
    """Each run's innovations as the IDS computes them from its start: the time-varying start
    (`start`, default f.start(): gains K_j, residuals scaled by N_j) for its first samples, the steady filter
    after. The steady part comes from lfilter (f.residuals, from a zero state at sample 0) less
    the response of the state difference at the table's end, which decays by A - L C. The start
    and that correction run for all runs at once."""
    gains, norms = start if start is not None else f.start()
    A, B, C, D, M = f.A, f.B, f.C, f.D, f.A - f.L @ f.C
    us = [as_columns(u) for u in us]
    ys = [as_columns(y) - (0.0 if offset is None else np.asarray(offset, float)) for y in ys]
    out = [f.residuals(u, y) for u, y in zip(us, ys)]
    if not out:
        return out
    runs, n, J = len(out), A.shape[0], min(len(gains), max(len(u) for u in us))
    lengths = np.array([len(u) for u in us])
    u0 = np.zeros((runs, J, us[0].shape[1]))
    y0 = np.zeros((runs, J, C.shape[0]))
    for i, (u, y) in enumerate(zip(us, ys)):
        u0[i, :min(J, len(u))], y0[i, :min(J, len(y))] = u[:J], y[:J]
    x, xz = np.zeros((runs, n, 1)), np.zeros((runs, n, 1))
    start = np.zeros((runs, J, C.shape[0]))
    for k in range(J):
        if k:
            bu = np.matmul(B, u0[:, k - 1, :, None])
            x, xz = np.matmul(A, x) + bu, np.matmul(A, xz) + bu
        du = np.matmul(D, u0[:, k, :, None])
        rk = y0[:, k, :, None] - np.matmul(C, x) - du
        x = x + np.matmul(gains[k], rk)
        xz = xz + np.matmul(f.K, y0[:, k, :, None] - np.matmul(C, xz) - du)
        start[:, k] = np.matmul(norms[k], rk)[:, :, 0]
    for i, r in enumerate(out):
        r[:min(J, len(r))] = start[i, :min(J, len(r))]
    if J < len(gains) or not (lengths > J).any():
        return out
    bu = np.matmul(B, u0[:, J - 1, :, None])
    d = ((np.matmul(A, x) + bu) - (np.matmul(A, xz) + bu))[:, :, 0]  # (runs, n): the states' difference at J
    scale, deltas = float(np.max(np.abs(d))), []
    for _ in range(J, int(lengths.max())):
        if not scale or float(np.max(np.abs(d))) <= 1e-13 * scale:
            break
        deltas.append(d @ C.T)  # (runs, p): the residual the zero-started steady filter has in excess
        d = d @ M.T
    if deltas:
        delta = np.stack(deltas, axis=1)  # (runs, K, p)
        for i, r in enumerate(out):
            tail = r[J:J + delta.shape[1]]
            tail -= delta[i, :len(tail)]
    return out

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
                              y: np.ndarray, offset: np.ndarray | None, loaded: np.ndarray,
                              start: tuple | None = None) -> np.ndarray:
    """scheduled_residuals of B runs of equal length at once: u (B, N, m), y (B, N, p), loaded
    (B, N) -> (B, N, p). A per-sample recursion (the filter is time-varying), vectorized over the
    runs; stacked matmul does each run's products exactly as one run's would. Its first samples
    are the time-varying start `start` (default: the load filter's, on the nominal scale), in
    either context: started with the load's Q, it follows a load the IDS boots into, and its
    residuals under no load are only smaller."""
    u = np.asarray(u, float)
    y = np.asarray(y, float) - (0.0 if offset is None else np.asarray(offset, float))
    loaded = np.asarray(loaded, bool)
    A, B, C, D = nominal.A, nominal.B, nominal.C, nominal.D
    to_nominal = np.linalg.cholesky(nominal.Sigma) @ np.linalg.inv(np.linalg.cholesky(loaded_filter.Sigma))
    gains = np.stack([nominal.K, loaded_filter.K])
    boot_gains, boot_norms = start if start is not None else loaded_filter.start(scale=nominal.Sigma)
    runs, n_samples = u.shape[:2]
    x = np.zeros((runs, A.shape[0], 1))
    out = np.empty((runs, n_samples, C.shape[0]))
    some, every = loaded.any(axis=0), loaded.all(axis=0)
    for k in range(n_samples):
        if k:
            x = np.matmul(A, x) + np.matmul(B, u[:, k - 1, :, None])
        r = y[:, k, :, None] - np.matmul(C, x) - np.matmul(D, u[:, k, :, None])
        if k < len(boot_gains):  # the start, whatever the context: the time-varying filter from an unknown state
            x = x + np.matmul(boot_gains[k], r)
            out[:, k] = np.matmul(boot_norms[k], r)[:, :, 0]
        elif not some[k]:  # every run in nominal context (the common case: no gather, no select)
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
