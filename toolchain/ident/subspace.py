"""Subspace identification (PO-MOESP) for MIMO state-space models, memory linear in N.

The block-Hankel data matrix is never formed whole: its transpose is fed to a QR factorization
chunk by chunk (R of [R_prev; chunk]), so memory is that of one chunk plus a square R with
2 s (m + p) rows, whatever the log length. This is where nfoursid (full SVD of an N x N matrix)
and SIPPY (dense Hankel matrices) run out of memory on long logs.

After the LQ step: the column space of L32 is the extended observability matrix (order from the
singular values, or fixed); A and C follow from its shift invariance; B, D and each segment's
initial state are then a linear least-squares problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.signal

from ..errors import NumericalError

CHUNK = 20_000


@dataclass
class SubspaceModel:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    offset: np.ndarray  # output offset (p,)
    singular_values: np.ndarray

    def poles(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    def dc_gain(self) -> np.ndarray:
        n = self.A.shape[0]
        return self.C @ np.linalg.solve(np.eye(n) - self.A, self.B) + self.D

    def simulate(self, u: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        x = np.zeros(self.A.shape[0]) if x0 is None else x0
        out = np.empty((len(u), self.C.shape[0]))
        for k in range(len(u)):
            out[k] = self.C @ x + self.D @ u[k]
            x = self.A @ x + self.B @ u[k]
        return out + self.offset


def _hankel_rows(u: np.ndarray, y: np.ndarray, s: int, start: int, stop: int) -> np.ndarray:
    """Rows j in [start, stop) of H^T = [U_f; U_p; Y_p; Y_f]^T for horizon s."""
    j = np.arange(start, stop)
    def block(x, first):
        return np.hstack([x[j + first + i] for i in range(s)])
    return np.hstack([block(u, s), block(u, 0), block(y, 0), block(y, s)])


def _r_factor(segments, s: int) -> np.ndarray:
    R = None
    for u, y in segments:
        columns = len(u) - 2 * s + 1
        for start in range(0, columns, CHUNK):
            rows = _hankel_rows(u, y, s, start, min(start + CHUNK, columns))
            stacked = rows if R is None else np.vstack([R, rows])
            R = scipy.linalg.qr(stacked, mode="r", overwrite_a=True, check_finite=False)[0]
            R = R[: stacked.shape[1]]
    return R


def moesp(segments: list[tuple[np.ndarray, np.ndarray]], order: int | None = None, horizon: int = 10,
          max_order: int = 8) -> SubspaceModel:
    """PO-MOESP. segments: (u (N x m), y (N x p)) arrays, offsets removed inside (means)."""
    segments = [(np.atleast_2d(np.asarray(u, float).T).T, np.atleast_2d(np.asarray(y, float).T).T)
                for u, y in segments]
    m, p = segments[0][0].shape[1], segments[0][1].shape[1]
    s = horizon
    if sum(len(u) for u, _ in segments) < 10 * 2 * s * (m + p):
        raise NumericalError(None, "too few samples for subspace identification at this horizon")
    u_mean = np.mean(np.vstack([u for u, _ in segments]), axis=0)
    y_mean = np.mean(np.vstack([y for _, y in segments]), axis=0)
    centred = [(u - u_mean, y - y_mean) for u, y in segments]
    R = _r_factor(centred, s)
    L = R.T
    sm, sp = s * m, s * p
    L32 = L[2 * sm + sp:, sm: 2 * sm + sp]
    U, sv, _ = np.linalg.svd(L32, full_matrices=False)
    if order is None:
        limit = min(max_order, s - 1, len(sv) - 1)
        ratios = sv[:limit] / np.maximum(sv[1: limit + 1], 1e-300)
        order = int(np.argmax(ratios)) + 1
    n = order
    gamma = U[:, :n] * np.sqrt(sv[:n])
    C = gamma[:p]
    A = np.linalg.lstsq(gamma[:-p], gamma[p:], rcond=None)[0]
    B, D, offset = _input_matrices(A, C, segments, m, p)
    return SubspaceModel(A, B, C, D, offset, sv)


def _input_matrices(A, C, segments, m, p):
    """B, D, output offset and per-segment x0 by linear least squares, given A and C.

    The regressor of B[i, l] is the output of (A, e_i, C) driven by input l; that of x0[i] is
    C A^k e_i. Both come from transfer functions run through lfilter (C speed, linear in N)."""
    n = A.shape[0]
    tfs = [scipy.signal.ss2tf(A, np.eye(n)[:, [i]], C, np.zeros((p, 1))) for i in range(n)]
    n_seg = len(segments)
    width = n * m + p * m + p + n * n_seg
    gram = np.zeros((width, width))
    rhs = np.zeros(width)
    for idx, (u, y) in enumerate(segments):
        N = len(u)
        impulse = np.zeros(N + 1)
        impulse[0] = 1.0
        for out in range(p):
            cols = np.zeros((N, width))
            for i, (num, den) in enumerate(tfs):
                for l in range(m):
                    cols[:, i * m + l] = scipy.signal.lfilter(num[out], den, u[:, l])
                cols[:, n * m + p * m + p + idx * n + i] = scipy.signal.lfilter(num[out], den, impulse)[1:]
            cols[:, n * m + out * m: n * m + (out + 1) * m] = u
            cols[:, n * m + p * m + out] = 1.0
            gram += cols.T @ cols
            rhs += cols.T @ y[:, out]
    theta = np.linalg.lstsq(gram, rhs, rcond=None)[0]
    B = theta[: n * m].reshape(n, m)
    D = theta[n * m: n * m + p * m].reshape(p, m)
    offset = theta[n * m + p * m: n * m + p * m + p]
    return B, D, offset
