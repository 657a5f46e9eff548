"""Subspace identification (PO-MOESP) for MIMO state-space models, memory linear in N.

The block-Hankel data matrix is never formed whole: its transpose is a strided view of the
signals, whose Gram matrix is summed chunk by chunk and factored by Cholesky (or, where that is
too ill-conditioned, a QR of [R_prev; chunk] chunk by chunk), so memory is that of one chunk
plus a square R with 2 s (m + p) rows, whatever the log length. This is where nfoursid (full SVD
of an N x N matrix) and SIPPY (dense Hankel matrices) run out of memory on long logs.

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
from .lti import impulse_response, simulate_state_space

__all__ = ["CHUNK", "PREDICTION_HORIZON", "PredictorModel", "SubspaceModel", "moesp", "pbsid", "predict_ahead"]

CHUNK = 2_000  # rows of the block-Hankel data per Gram update: a chunk stays in cache


@dataclass
class SubspaceModel:
    """A state-space model from PO-MOESP with its output offset and the singular values that
    chose its order.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    offset: np.ndarray  # output offset (p,)
    singular_values: np.ndarray

    def poles(self) -> np.ndarray:
        """The eigenvalues of A."""
        return np.linalg.eigvals(self.A)

    def dc_gain(self) -> np.ndarray:
        """C (I - A)^-1 B + D: the static gain."""
        n = self.A.shape[0]
        return self.C @ np.linalg.solve(np.eye(n) - self.A, self.B) + self.D

    def simulate(self, u: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """Output for input u (N x m) from x0 (default zero), offset included."""
        return simulate_state_space(self.A, self.B, self.C, self.D, u, x0) + self.offset


def _hankel_view(z: np.ndarray, s: int) -> np.ndarray:
    """H^T of one segment as a read-only view, without a copy: row j is z[j: j + 2 s] flattened,
    for z = [u y] (N x (m + p), C order), so its columns run lag by lag, each lag's signals
    together (u then y). `_hankel_order` takes them to PO-MOESP's [U_f; U_p; Y_p; Y_f]."""
    z = np.ascontiguousarray(z)  # the strides below read row-major data (hstack keeps Fortran order)
    width = z.shape[1]
    rows = max(len(z) - 2 * s + 1, 0)  # a segment shorter than the window adds no row
    return np.lib.stride_tricks.as_strided(z, shape=(rows, 2 * s * width), strides=(z.strides[0], z.strides[1]),
                                           writeable=False)


def _hankel_order(s: int, m: int, p: int) -> np.ndarray:
    """The view's columns in the order of H^T = [U_f; U_p; Y_p; Y_f]^T, each block lag-major."""
    w = m + p
    blocks = ((range(s, 2 * s), range(m)), (range(s), range(m)), (range(s), range(m, w)), (range(s, 2 * s), range(m, w)))
    return np.array([lag * w + j for lags, signals in blocks for lag in lags for j in signals])


def _r_factor(segments: list[np.ndarray], s: int, m: int) -> np.ndarray:
    """The triangular factor R of H^T = Q R, from H H^T accumulated chunk by chunk (memory
    linear in the horizon, not in N) and its Cholesky factor; where H H^T is too ill-conditioned
    for that, from the QR of the data itself, chunk by chunk. segments: [u y] per segment.

    The Gram matrix is summed in the view's column order and reordered once: a chunk of the
    view is a copy of contiguous rows, where gathering [U_f; U_p; Y_p; Y_f] per chunk was not."""
    order = _hankel_order(s, m, segments[0].shape[1] - m)
    gram = np.zeros((len(order), len(order)))
    for z in segments:
        view = _hankel_view(z, s)
        for start in range(0, len(view), CHUNK):
            rows = np.ascontiguousarray(view[start: start + CHUNK])
            gram += rows.T @ rows
    try:
        return scipy.linalg.cholesky(gram[np.ix_(order, order)], lower=False, check_finite=False)
    except np.linalg.LinAlgError:
        pass
    R = None
    for z in segments:
        view = _hankel_view(z, s)
        for start in range(0, len(view), CHUNK):
            rows = view[start: start + CHUNK][:, order]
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
    total = sum(len(u) for u, _ in segments)
    u_mean = sum(u.sum(axis=0) for u, _ in segments) / total
    y_mean = sum(y.sum(axis=0) for _, y in segments) / total
    R = _r_factor([np.hstack([u - u_mean, y - y_mean]) for u, y in segments], s, m)  # the centred copies live only here
    L = R.T
    sm, sp = s * m, s * p
    L32 = L[2 * sm + sp:, sm: 2 * sm + sp]
    U, sv, _ = np.linalg.svd(L32, full_matrices=False)
    # R's row signs are the factorization's choice: each singular vector's largest entry made
    # positive gives the same state basis whichever factorization made R
    U = U * np.where(U[np.argmax(np.abs(U), axis=0), np.arange(U.shape[1])] < 0, -1.0, 1.0)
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
        for out in range(p):
            cols = np.zeros((N, width), order="F")  # filled column by column
            for i, (num, den) in enumerate(tfs):
                for j in range(m):
                    cols[:, i * m + j] = scipy.signal.lfilter(num[out], den, u[:, j])
                cols[:, n * m + p * m + p + idx * n + i] = impulse_response(num[out], den, N + 1)[1:]
            cols[:, n * m + out * m: n * m + (out + 1) * m] = u
            cols[:, n * m + p * m + out] = 1.0
            gram += cols.T @ cols
            rhs += cols.T @ y[:, out]
    theta = np.linalg.lstsq(gram, rhs, rcond=None)[0]
    B = theta[: n * m].reshape(n, m)
    D = theta[n * m: n * m + p * m].reshape(p, m)
    offset = theta[n * m + p * m: n * m + p * m + p]
    return B, D, offset


@dataclass
class PredictorModel(SubspaceModel):
    """A closed-loop subspace model in innovation form: x+ = A x + B u + K e, y = C x + e."""

    K: np.ndarray = None  # type: ignore[assignment]
    order_scores: dict | None = None


def _past_rows(u: np.ndarray, y: np.ndarray, past: int) -> tuple[np.ndarray, np.ndarray]:
    """Z: rows [z_{k-p} ... z_{k-1}] (z = [u, y]) for k = p .. N-1, with the targets y_k."""
    z = np.hstack([u, y])
    rows = len(u) - past
    return np.hstack([z[i: i + rows] for i in range(past)]), y[past:]


def _predictor_states(segments, n_max: int, past: int):
    """PBSID-opt's state sequences: the VARX predictor y_k = sum_i Xi_i z_{k-p+i} + e_k fitted
    by least squares (consistent under feedback: the innovations are white and the plant has
    no direct feed-through), its Markov parameters stacked into Gamma K_p, and the states as
    the dominant right singular vectors of Gamma K_p Z."""
    Zs, Ys = zip(*(_past_rows(u, y, past) for u, y in segments))
    Z, Y = np.vstack(Zs), np.vstack(Ys)
    Xi = np.linalg.lstsq(Z, Y, rcond=None)[0].T
    p, q = Y.shape[1], Z.shape[1] // past
    future = past
    LK = np.zeros((future * p, past * q))
    for j in range(future):
        for i in range(j, past):
            LK[j * p:(j + 1) * p, i * q:(i + 1) * q] = Xi[:, (i - j) * q:(i - j + 1) * q]
    U, sv, _ = np.linalg.svd(LK @ Z.T, full_matrices=False)
    # states of every order from one SVD: x_k = S^-1/2 U^T (Gamma K_p) z_past (the same for new data)
    return U[:, :n_max], sv, LK


def _innovation_fit(segments, T: np.ndarray, LK: np.ndarray, past: int):
    """A, B, C, K by least squares on the reconstructed states of each segment: y = C x + e,
    then x+ = A x + B u + K e."""
    states, inputs, outputs = [], [], []
    for u, y in segments:
        Z, Y = _past_rows(u, y, past)
        states.append(Z @ LK.T @ T)
        inputs.append(u[past:])
        outputs.append(Y)
    C = np.linalg.lstsq(np.vstack(states), np.vstack(outputs), rcond=None)[0].T
    rows, targets = [], []
    for x, u, y in zip(states, inputs, outputs):
        e = y - x @ C.T
        rows.append(np.hstack([x[:-1], u[:-1], e[:-1]]))
        targets.append(x[1:])
    theta = np.linalg.lstsq(np.vstack(rows), np.vstack(targets), rcond=None)[0].T
    n, m = C.shape[1], inputs[0].shape[1]
    return theta[:, :n], theta[:, n:n + m], C, theta[:, n + m:]


def _prediction_errors(A, B, C, K, u, y) -> np.ndarray:
    x = np.zeros(A.shape[0])
    e = np.empty_like(y)
    for k in range(len(u)):
        e[k] = y[k] - C @ x
        x = A @ x + B @ u[k] + K @ e[k]
    return e


def pbsid(segments: list[tuple[np.ndarray, np.ndarray]], validation: list[tuple[np.ndarray, np.ndarray]],
          order: int | None = None, past: int = 20, max_order: int = 8, centre: bool = True) -> PredictorModel:
    """Closed-loop subspace identification (predictor-based, PBSID-opt; Chiuso 2007). PO-MOESP
    is biased under feedback (future inputs correlate with past noise); the predictor form is
    not. The order, unless fixed, minimizes the held-out one-step prediction error with a BIC
    penalty. `centre`: remove the means first (False for an integrating plant, whose output
    level is a state, not an offset)."""
    segments = [(np.atleast_2d(np.asarray(u, float).T).T, np.atleast_2d(np.asarray(y, float).T).T)
                for u, y in segments]
    validation = [(np.atleast_2d(np.asarray(u, float).T).T, np.atleast_2d(np.asarray(y, float).T).T)
                  for u, y in validation]
    m, p = segments[0][0].shape[1], segments[0][1].shape[1]
    if sum(len(u) - past for u, _ in segments) < 20 * past * (m + p):
        raise NumericalError(None, "too few samples for closed-loop subspace identification at this horizon")
    if centre:
        u_mean = np.mean(np.vstack([u for u, _ in segments]), axis=0)
        y_mean = np.mean(np.vstack([y for _, y in segments]), axis=0)
    else:
        u_mean, y_mean = np.zeros(m), np.zeros(p)
    est = [(u - u_mean, y - y_mean) for u, y in segments]
    val = [(u - u_mean, y - y_mean) for u, y in validation] or est
    U, sv, LK = _predictor_states(est, max_order, past)
    scores = {}
    candidates = [order] if order else range(1, min(max_order, len(sv)) + 1)
    best = None
    n_val = sum(len(u) for u, _ in val)
    for n in candidates:
        T = U[:, :n] / np.sqrt(sv[:n])
        A, B, C, K = _innovation_fit(est, T, LK, past)
        with np.errstate(all="ignore"):  # an order whose predictor diverges is scored out, not warned about
            errors = np.vstack([_prediction_errors(A, B, C, K, u, y)[past:] for u, y in val])
        if not np.all(np.isfinite(errors)):
            continue
        if not np.all(np.abs(np.linalg.eigvals(A - K @ C)) < 1.0):
            continue  # the predictor must be stable for its errors to be innovations
        cov = np.atleast_2d(np.cov(errors.T))
        n_params = n * (n + m + 2 * p)
        score = float(n_val * np.linalg.slogdet(cov)[1] + n_params * np.log(n_val))
        scores[n] = score
        if best is None or score < best[0]:
            best = (score, A, B, C, K)
    if best is None:
        raise NumericalError(None, "closed-loop subspace identification: every order's predictor diverged")
    _, A, B, C, K = best
    return PredictorModel(A, B, C, np.zeros((p, m)), y_mean - C @ np.zeros(A.shape[0]), sv, K=K,
                          order_scores=scores)


PREDICTION_HORIZON = 10  # samples: how far ahead the closed-loop fit predicts


def predict_ahead(model: PredictorModel, u: np.ndarray, y: np.ndarray, horizon: int = PREDICTION_HORIZON) -> np.ndarray:
    """y_{k+h} predicted from the data up to k (the innovation filter's state) and the inputs
    that followed: the fit of a model whose open-loop simulation is meaningless (an integrating
    plant drifts from any initial error). Rows before `horizon` are NaN."""
    u = np.atleast_2d(np.asarray(u, float).T).T
    y = np.atleast_2d(np.asarray(y, float).T).T - model.offset
    A, B, C, K = model.A, model.B, model.C, model.K
    n, N = A.shape[0], len(u)
    states = np.empty((N, n))
    x = np.zeros(n)
    for k in range(N):
        states[k] = x
        x = A @ x + B @ u[k] + K @ (y[k] - C @ x)
    X = states[: N - horizon].copy()
    for h in range(horizon):
        X = X @ A.T + u[h: N - horizon + h] @ B.T
    out = np.full((N, C.shape[0]), np.nan)
    out[horizon:] = X @ C.T + model.offset
    return out
