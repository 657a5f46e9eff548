"""Q and R from data: autocovariance least squares (ALS) with PSD constraints in cvxpy, and
innovation maximum likelihood as the cross-check.

ALS (Odelson, Rajamani, Rawlings 2006): run a filter with some gain L; its innovations e have
autocovariances that are linear in (Q, R):
    C_0 = C P C' + R,   C_j = C Abar^j P C' - C Abar^(j-1) L R  (j >= 1),
    P = Abar P Abar' + Q + L R L',   Abar = A - L C.
Q is a combination of basis matrices (its shape is a modelling choice: `shape`), R is diagonal;
the stacked sample autocovariances are fitted by least squares subject to Q >= 0, R >= 0. A
rank-deficient regression means Q and R cannot both be told apart from these data: reported.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar

from ..detectors.kalman import steady_state

__all__ = ["LAGS", "NoiseEstimate", "als", "innovation_mle", "q_basis", "quantization_step"]

LAGS = 15


@dataclass
class NoiseEstimate:
    """A loop's estimated process and measurement noise (Q, R), the method that gave them, and
    whether the logs could identify them at all (otherwise the priors stand, said in `notes`).
    """

    Q: np.ndarray
    R: np.ndarray
    method: str
    identifiable: bool = True
    notes: list[str] = field(default_factory=list)


def q_basis(A: np.ndarray, B: np.ndarray, shape: str) -> list[np.ndarray]:
    """'input': noise enters where the input does (Q = q B B' / |B|^2, one parameter);
    'diagonal': independent noise on each state; 'full': any symmetric Q."""
    n = A.shape[0]
    if shape == "input":
        b = B[:, :1]
        return [b @ b.T / float((b.T @ b)[0, 0])]
    if shape == "diagonal":
        return [np.outer(e, e) for e in np.eye(n)]
    basis = []
    for i in range(n):
        for j in range(i, n):
            E = np.zeros((n, n))
            E[i, j] = E[j, i] = 1.0
            basis.append(E)
    return basis


def quantization_step(y: np.ndarray) -> float | None:
    """The grid a quantized measurement lies on (an encoder's counts), or None.

    The smallest positive difference between distinct values, accepted when every value is a
    whole multiple of it (to 1e-6) and there are at least 20 distinct levels."""
    values = np.unique(np.round(np.asarray(y, float).ravel(), 9))
    if values.size < 20:
        return None
    step = float(np.min(np.diff(values)))
    if step <= 0:
        return None
    ratios = (values - values[0]) / step
    return step if np.max(np.abs(ratios - np.round(ratios))) < 1e-6 else None


def _autocov(e: np.ndarray, lags: int) -> np.ndarray:
    e = e - e.mean(axis=0)
    n = len(e)
    return np.stack([e[j:].T @ e[: n - j] / (n - j) for j in range(lags)])  # (lags, p, p)


def _theory(A, C, L, Qs: list[np.ndarray], Rs: list[np.ndarray], lags: int) -> np.ndarray:
    """Columns: the autocovariance stack implied by each basis matrix of Q, then of R."""
    n, p = A.shape[0], C.shape[0]
    Abar = A - L @ C
    lyap = np.linalg.inv(np.eye(n * n) - np.kron(Abar, Abar))
    cols = []
    for kind, M in [("Q", Q) for Q in Qs] + [("R", R) for R in Rs]:
        src = M if kind == "Q" else L @ M @ L.T
        P = (lyap @ src.reshape(-1)).reshape(n, n)
        R = M if kind == "R" else np.zeros((p, p))
        stack = [C @ P @ C.T + R]
        Aj = np.eye(n)
        for j in range(1, lags):
            stack.append(C @ (Abar @ Aj) @ P @ C.T - C @ Aj @ L @ R)
            Aj = Abar @ Aj
        cols.append(np.concatenate([s.reshape(-1) for s in stack]))
    return np.column_stack(cols)


def als(A, B, C, D, u, y, offset, shape: str = "input", fixed_R: np.ndarray | None = None,
        start: tuple[np.ndarray, np.ndarray] | None = None, lags: int = LAGS,
        basis: list[np.ndarray] | None = None, R_floor: np.ndarray | None = None) -> NoiseEstimate:
    """ALS estimate of Q (and R unless fixed by a physical prior). `basis` (nonnegative weights)
    overrides `shape`. u, y may be lists of segments: autocovariances are pooled over them."""
    import cvxpy as cp  # on use: 0.5 s that the commands without a convex program do not need

    A, B, C = (np.atleast_2d(M) for M in (A, B, C))
    n, p = A.shape[0], C.shape[0]
    Q0, R0 = start or (np.eye(n) * 1e-2, np.eye(p))
    if fixed_R is not None:
        R0 = fixed_R
    initial = steady_state(A, B, C, D, Q0, R0)
    segments = list(zip(u, y)) if isinstance(u, list) else [(u, y)]
    parts = [initial.residuals(us, ys, offset)[200:] for us, ys in segments]
    weights = np.array([len(p) for p in parts], float)
    measured = sum(w * _autocov(p, lags).reshape(-1) for w, p in zip(weights, parts)) / weights.sum()
    Qs = basis if basis is not None else q_basis(A, B, shape)
    Rs = [] if fixed_R is not None else [np.outer(v, v) for v in np.eye(p)]
    M = _theory(A, C, initial.L, Qs, Rs, lags)
    target = measured.copy()
    if fixed_R is not None:
        target -= _theory(A, C, initial.L, [], [fixed_R], lags)[:, 0]
    if p > 1:
        # outputs in different units (m and rad): weight each autocovariance entry (i, j) by
        # 1 / (s_i s_j), s the channel's innovation scale, or the largest channel alone is fitted
        s = np.sqrt(np.maximum(np.diag(measured[: p * p].reshape(p, p)), 1e-300))
        w = np.tile(np.outer(1.0 / s, 1.0 / s).reshape(-1), lags)
        M, target = M * w[:, None], target * w
    scale = np.linalg.norm(M, axis=0)
    scale[scale == 0] = 1.0
    Ms = M / scale
    rank = np.linalg.matrix_rank(Ms, tol=1e-8 * max(1.0, np.linalg.norm(Ms)))
    theta = cp.Variable(M.shape[1])
    q_part = sum(theta[i] / scale[i] * Qs[i] for i in range(len(Qs)))
    constraints = [q_part >> 0] if shape == "full" and basis is None else [theta[: len(Qs)] >= 0]
    r_min = np.zeros(len(Rs)) if R_floor is None else np.diag(np.atleast_2d(R_floor)) * scale[len(Qs):]
    constraints.append(theta[len(Qs):] >= r_min)  # a physical floor: quantization noise cannot be absent
    problem = cp.Problem(cp.Minimize(cp.sum_squares(Ms @ theta - target)), constraints)
    problem.solve(solver=cp.CLARABEL)
    values = np.asarray(theta.value, float) / scale
    Q = sum(v * Qi for v, Qi in zip(values[: len(Qs)], Qs))
    R = fixed_R if fixed_R is not None else np.diag(values[len(Qs):])
    est = NoiseEstimate(np.atleast_2d(0.5 * (Q + Q.T)), np.atleast_2d(R), "als", rank == M.shape[1])
    if not est.identifiable:
        est.notes.append(f"Q and R are not identifiable from these data (ALS regression rank {rank} of "
                         f"{M.shape[1]}): the result is one of many that fit equally well")
    return est


def innovation_mle(A, B, C, D, u, y, offset, Q_shape: np.ndarray, start: tuple[float, float],
                   fixed_R: np.ndarray | None = None, R_shape: np.ndarray | None = None) -> NoiseEstimate:
    """Maximum likelihood of the innovations over Q = q Q_shape, R = r R_shape (the cross-check;
    R_shape defaults to I, and is ALS's diagonal where the outputs have different units).

    The steady-state gain depends on q / r only, and for a given ratio the likelihood's best
    common scale is closed-form, so the search is one-dimensional: a grid over six decades
    around the start, refined by a bounded scalar minimization. (A plain simplex search from a
    poor start slides to the q -> 0 plateau.)"""
    p = np.atleast_2d(C).shape[0]
    skip = 200
    R_unit = np.eye(p) if R_shape is None else np.atleast_2d(R_shape)

    def fit(log_x):
        x = float(np.exp(log_x))
        try:
            if fixed_R is not None:  # search q directly
                f = steady_state(A, B, C, D, x * Q_shape, fixed_R)
                r = f.residuals(u, y, offset)[skip:]
                _, logdet = np.linalg.slogdet(f.Sigma)
                return 0.5 * (len(r) * logdet + float(np.sum(f.power(r)))), x, 1.0
            f = steady_state(A, B, C, D, x * Q_shape, R_unit)  # ratio x = q / r, unit scale
            r = f.residuals(u, y, offset)[skip:]
            scale = float(np.mean(f.power(r))) / p
            _, logdet = np.linalg.slogdet(scale * f.Sigma)
            return 0.5 * len(r) * (logdet + p), x * scale, scale
        except Exception:
            return np.inf, np.nan, np.nan

    centre = np.log(max(start[0], 1e-12)) - (0.0 if fixed_R is not None else np.log(max(start[1], 1e-12)))
    grid = centre + np.linspace(-7.0, 7.0, 29)
    costs = [fit(g)[0] for g in grid]
    best = int(np.argmin(costs))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    res = minimize_scalar(lambda g: fit(g)[0], bounds=(lo, hi), method="bounded", options={"xatol": 1e-4})
    _, q, r = fit(res.x)
    R = fixed_R if fixed_R is not None else r * R_unit
    return NoiseEstimate(q * Q_shape, np.atleast_2d(R), "innovation-mle")
