"""SISO polynomial models y = B(q)/F(q) u + d, estimated from one or more data segments.

Three estimators, because they fail differently:
- least-squares ARX: fast and linear, but biased when the output is noisy (the noise enters the
  regressor); used only as a starting point;
- instrumental variables: linear and consistent under output noise; with the setpoint as the
  instrument it stays consistent on closed-loop data, where the input is correlated with the
  noise through the feedback;
- output error (prediction error with H = 1): Gauss-Newton / Levenberg-Marquardt on the
  simulation error, gradients computed by filtering, each segment's initial conditions and a
  common output offset estimated with the parameters. The default: consistent under white
  output noise, and its cost is the simulation fit users judge the model by.

Every filter runs once per segment over the whole segment (scipy.signal.lfilter, C speed), so
the cost is linear in the number of samples.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

from ..errors import NumericalError

__all__ = ["PolyModel", "Structure", "arx", "arx_regressors", "chunk_steps", "iv", "output_error"]


@dataclass(frozen=True)
class Structure:
    """nb numerator terms after a delay of nk samples, nf denominator terms."""

    nb: int
    nf: int
    nk: int

    @property
    def n_init(self) -> int:
        """Initial-condition terms per segment: enough to represent any start-up transient."""
        return max(self.nf, self.nk + self.nb - 1, 1)

    def label(self) -> str:
        """The structure as the report prints it, e.g. 'nb=1 nf=1 nk=1'."""
        return f"nb={self.nb} nf={self.nf} nk={self.nk}"


@dataclass
class PolyModel:
    """An output-error polynomial model y = q^-nk B(q)/F(q) u + offset, with the covariance of its
    parameters where the fit gives one.
    """

    structure: Structure
    b: np.ndarray  # b_1..b_nb (coefficients of q^-nk .. q^-(nk+nb-1))
    f: np.ndarray  # f_1..f_nf (F = 1 + f_1 q^-1 + ...)
    offset: float = 0.0
    method: str = ""
    covariance: np.ndarray | None = None  # of [b, f] (the rest are nuisance parameters)
    noise_variance: float = float("nan")
    iterations: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def num(self) -> np.ndarray:
        """Numerator in powers of q^-1, delay included."""
        return np.concatenate([np.zeros(self.structure.nk), self.b])

    @property
    def den(self) -> np.ndarray:
        """F(q)'s coefficients, [1, f_1, ...]."""
        return np.concatenate([[1.0], self.f])

    def poles(self) -> np.ndarray:
        """The roots of F (none for an FIR model)."""
        return np.roots(self.den) if self.structure.nf else np.zeros(0)

    def dc_gain(self) -> float:
        """B(1) / F(1): the static gain."""
        return float(np.sum(self.b) / np.sum(self.den))

    def std(self) -> np.ndarray:
        """The standard deviations of [b, f] (NaN where the fit gave no covariance)."""
        if self.covariance is None:
            return np.full(self.structure.nb + self.structure.nf, np.nan)
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None))

    def simulate(self, u: np.ndarray, y_init: np.ndarray | None = None) -> np.ndarray:
        """Simulated output; with y_init (measured output) the initial conditions are fitted to it."""
        forced = lfilter(self.num, self.den, u) + self.offset
        if y_init is None:
            return forced
        basis = _init_basis(self.den, len(u), self.structure.n_init)
        L = len(basis)
        coef, *_ = np.linalg.lstsq(basis, (y_init - forced)[:L], rcond=None)
        out = forced.copy()
        out[:L] += basis @ coef
        return out


def _shift(x: np.ndarray, n: int) -> np.ndarray:
    if n == 0:
        return x
    out = np.zeros_like(x)
    out[n:] = x[:-n]
    return out


def _shift_into(out: np.ndarray, x: np.ndarray, n: int, sign: float = 1.0) -> None:
    """out = sign * _shift(x, n), written in place (out starts zeroed)."""
    if n == 0:
        np.multiply(x, sign, out=out)
    else:
        np.multiply(x[:-n], sign, out=out[n:])


def _init_basis(den: np.ndarray, n: int, n_init: int) -> np.ndarray:
    """Responses of 1/F to unit impulses at k = 0..n_init-1: they span every start-up transient.

    Only as long as they are not negligible (below 1e-15 of their start): an n x n_init block
    of almost all zeros would cost as much as the model itself."""
    radius = float(np.max(np.abs(np.roots(den)))) if len(den) > 1 else 0.0
    length = n if radius >= 1.0 else int(min(n, n_init + 10 + (np.log(1e-15) / np.log(max(radius, 1e-3)))))
    impulse = np.zeros(length)
    impulse[0] = 1.0
    h = lfilter([1.0], den, impulse)
    return np.column_stack([_shift(h, j) for j in range(n_init)])


def arx_regressors(u: np.ndarray, y: np.ndarray, s: Structure, constant: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """ARX regression y_k = -f.y_{k-1..} + b.u_{k-nk..} (+ c with `constant`), dropping the first
    samples (those whose regressors would reach before the data). One array, each column written
    once from a slice: the regressors of a long log are its largest copies."""
    start = max(s.nf, s.nk + s.nb - 1)
    n = len(y)
    phi = np.empty((n - start, s.nf + s.nb + constant))
    for i in range(1, s.nf + 1):
        np.negative(y[start - i: n - i], out=phi[:, i - 1])
    for i in range(s.nb):
        lag = s.nk + i
        phi[:, s.nf + i] = u[start - lag: n - lag]
    if constant:
        phi[:, -1] = 1.0
    return phi, y[start:]


def arx(segments: list[tuple[np.ndarray, np.ndarray]], s: Structure) -> PolyModel:
    """Least-squares ARX with a constant term; biased under output noise (a starting point)."""
    return _arx_of([arx_regressors(u, y, s, constant=True) for u, y in segments], s)


def _arx_of(designs: list[tuple[np.ndarray, np.ndarray]], s: Structure) -> PolyModel:
    """ARX from each segment's (regressors with the constant, target)."""
    theta = _solve(np.vstack([phi for phi, _ in designs]), np.concatenate([t for _, t in designs]), "ARX")
    return _from_theta(theta, s, "arx")


def iv(segments: list[tuple[np.ndarray, np.ndarray]], s: Structure,
       instruments: list[np.ndarray] | None = None, iterations: int = 2) -> PolyModel:
    """Instrumental variables. Without `instruments` (open loop): the classic IV with the
    output simulated from the previous estimate as instrument, started from ARX. With one
    instrument signal per segment (closed loop: the setpoint), its delayed copies are used."""
    designs = [arx_regressors(u, y, s, constant=True) for u, y in segments]  # ARX's, and the same in every iteration
    model = _arx_of(designs, s)
    for _ in range(iterations if instruments is None else 1):
        ZtP, Zty, ZtZ, pieces = [], [], [], []
        for idx, ((u, y), (phi, target)) in enumerate(zip(segments, designs)):
            if instruments is None:
                x = lfilter(model.num, model.den, u) if _stable(model.den) else y
                zeta, _ = arx_regressors(u, x, s, constant=True)
            else:
                r = instruments[idx]
                zeta = np.column_stack([_shift(r, i) for i in range(1, s.nf + s.nb + 1)] + [np.ones(len(r))])[-len(target):]
            ZtP.append(zeta.T @ phi)
            Zty.append(zeta.T @ target)
            ZtZ.append(zeta.T @ zeta)
            pieces.append((phi, target))
        A = np.sum(ZtP, axis=0)
        theta = _solve(A, np.sum(Zty, axis=0), "IV", square=True)
        model = _from_theta(theta, s, "iv" if instruments is None else "iv-setpoint")
    # asymptotic covariance sigma^2 (Z'P)^-1 (Z'Z) (P'Z)^-1, sigma^2 from the equation error
    n = sum(len(t) for _, t in pieces)
    sigma2 = sum(float(np.sum((t - p @ theta) ** 2)) for p, t in pieces) / max(n - theta.size, 1)
    Ainv = np.linalg.inv(A)
    cov = sigma2 * Ainv @ np.sum(ZtZ, axis=0) @ Ainv.T
    order = list(range(s.nf, s.nf + s.nb)) + list(range(s.nf))  # [f, b, c] -> [b, f]
    model.covariance = cov[np.ix_(order, order)]
    model.noise_variance = sigma2
    return model


def _solve(A: np.ndarray, b: np.ndarray, what: str, square: bool = False) -> np.ndarray:
    if not np.all(np.isfinite(A)) or not np.all(np.isfinite(b)):
        raise NumericalError(None, f"{what} estimate: data contain non-finite values")
    if square:
        cond = np.linalg.cond(A)
        if not np.isfinite(cond) or cond > 1e12:
            raise NumericalError(None, f"{what} estimate: singular normal equations (condition {cond:.3g}): "
                                       "the input does not excite this model structure")
        return np.linalg.solve(A, b)
    theta, _, rank, _ = np.linalg.lstsq(A, b, rcond=None)
    if rank < A.shape[1]:
        raise NumericalError(None, f"{what} estimate: rank-deficient regression ({rank} of {A.shape[1]}): "
                                   "the input does not excite this model structure")
    return theta


def _from_theta(theta: np.ndarray, s: Structure, method: str) -> PolyModel:
    f, b, c = theta[: s.nf], theta[s.nf: s.nf + s.nb], theta[-1]
    den_sum = 1.0 + np.sum(f)
    offset = c / den_sum if abs(den_sum) > 1e-9 else 0.0  # ARX constant -> output offset
    return PolyModel(s, np.array(b, float), np.array(f, float), float(offset), method)


def _stable(den: np.ndarray) -> bool:
    return len(den) == 1 or bool(np.all(np.abs(np.roots(den)) < 1.0))


def _stabilize(den: np.ndarray) -> np.ndarray:
    """Reflect poles on or outside the unit circle inside it: a valid start for output error."""
    if _stable(den):
        return den
    roots = np.roots(den)
    outside = np.abs(roots) >= 0.999
    roots[outside] = 0.98 / np.conj(roots[outside])
    return np.real(np.poly(roots))


def _sensitivities(uf: np.ndarray, yhat: np.ndarray, den: np.ndarray, s: Structure, offset: float) -> np.ndarray:
    """The simulation error's sensitivities to b, f and the offset, one column each (N x (nb +
    nf + 1), Fortran order): d yhat/d b_i = q^-(nk+i) u / F, d yhat/d f_i = -q^-i yhat / F (yhat
    without the offset), and `offset` (1, or 0 where the offset is not estimated)."""
    p_core = s.nb + s.nf
    core = np.zeros((len(uf), p_core + 1), order="F")  # filled column by column
    for i in range(s.nb):
        _shift_into(core[:, i], uf, s.nk + i)
    yf = lfilter([1.0], den, yhat)
    for i in range(s.nf):
        _shift_into(core[:, s.nb + i], yf, i + 1, -1.0)
    core[:, p_core] = offset
    return core


def _converged(H: np.ndarray, g: np.ndarray, cost: float) -> bool:
    """Whether the Gauss-Newton step's predicted decrease of the cost, g' H^-1 g, is below the
    tolerance the accepted steps are judged by (1e-12 of the cost): there, a trial step's change
    is the rounding of the cost's sum, and Levenberg-Marquardt would only reject step after step
    (each a pass over the data) before one rounding error passes for an improvement."""
    try:
        predicted = float(g @ np.linalg.solve(H, g))
    except np.linalg.LinAlgError:
        return False
    return 0.0 <= predicted <= 1e-12 * max(cost, 1e-300)


def output_error(segments: list[tuple[np.ndarray, np.ndarray]], s: Structure,
                 start: PolyModel | None = None, max_iterations: int = 100,
                 estimate_offset: bool = True, damping: float = 1e-3) -> PolyModel:
    """Output-error model by Levenberg-Marquardt on the simulation error.

    Parameters: b, f, one output offset, and n_init initial-condition terms per segment. The
    Jacobian comes from filtering: d yhat/d b_i = q^-(nk+i) u / F, d yhat/d f_i = -q^-i (yhat - d)/F,
    d yhat/d c_j = q^-j impulse / F. Steps that would make F unstable are rejected. `damping`: the
    first step's Levenberg-Marquardt damping (small from a start already near the optimum).
    """
    start = start or iv(segments, s)
    f0 = _stabilize(start.den)[1:]
    n_init = s.n_init
    p_core = s.nb + s.nf
    theta = np.concatenate([start.b, f0, [start.offset if estimate_offset else 0.0]])
    # initial conditions from the start model, by linear least squares per segment
    inits = []
    model0 = PolyModel(s, theta[: s.nb], theta[s.nb: p_core], theta[p_core])
    for u, y in segments:
        basis = _init_basis(model0.den, len(u), n_init)
        forced = lfilter(model0.num, model0.den, u) + model0.offset
        inits.append(np.linalg.lstsq(basis, (y - forced)[: len(basis)], rcond=None)[0])
    theta = np.concatenate([theta, np.concatenate(inits)])
    n_total = sum(len(u) for u, _ in segments)
    filtered: dict[bytes, list[np.ndarray]] = {}  # u / F per segment, for the last F evaluated

    def evaluate(th: np.ndarray, with_jacobian: bool):
        """Cost, and the normal equations J'J, J'r accumulated segment by segment (the full
        Jacobian is never held: memory stays at one segment's columns). The forced response is
        B (u / F): u / F, the one recursive filter it needs, serves the Jacobian too, and is
        kept for the evaluation that follows an accepted step (the same F)."""
        b, f, d = th[: s.nb], th[s.nb: p_core], th[p_core]
        den = np.concatenate([[1.0], f])
        num = np.concatenate([np.zeros(s.nk), b])
        key = den.tobytes()
        if key not in filtered:
            filtered.clear()
            filtered[key] = [lfilter([1.0], den, u) for u, _ in segments]
        cost, H, g = 0.0, np.zeros((th.size, th.size)), np.zeros(th.size)
        for idx, (u, y) in enumerate(segments):
            lo = p_core + 1 + idx * n_init
            basis = _init_basis(den, len(u), n_init)
            L = len(basis)
            uf = filtered[key][idx]
            yhat0 = lfilter(num, [1.0], uf)  # yhat - d: forced response ...
            yhat0[:L] += basis @ th[lo: lo + n_init]  # ... plus the start-up transient
            r = y - yhat0 - d
            cost += float(r @ r)
            if with_jacobian:
                core = _sensitivities(uf, yhat0, den, s, 1.0 if estimate_offset else 0.0)
                ic, ii = np.arange(p_core + 1), np.arange(lo, lo + n_init)
                H[np.ix_(ic, ic)] += core.T @ core
                cross = core[:L].T @ basis
                H[np.ix_(ic, ii)] += cross
                H[np.ix_(ii, ic)] += cross.T
                H[np.ix_(ii, ii)] += basis.T @ basis
                g[ic] += core.T @ r
                g[ii] += basis.T @ r[:L]
        return cost, H, g

    cost, H, g = evaluate(theta, True)
    lam, it = damping, 0  # Levenberg-Marquardt's start; a start near the optimum needs little
    for it in range(1, max_iterations + 1):
        diag = np.diag(H).copy()
        diag[diag <= 0] = 1.0
        if _converged(H, g, cost):
            break
        improved = False
        for _ in range(30):
            try:
                step = np.linalg.solve(H + lam * np.diag(diag), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            trial = theta + step
            if not _stable(np.concatenate([[1.0], trial[s.nb: p_core]])):
                lam *= 4
                continue
            cost_new = evaluate(trial, False)[0]
            if np.isfinite(cost_new) and cost_new < cost:
                theta, improved = trial, True
                lam = max(lam / 3, 1e-12)
                break
            lam *= 4
        if not improved:
            break
        converged = (cost - cost_new) <= 1e-12 * max(cost, 1e-300) or np.max(np.abs(step)) < 1e-12
        cost, H, g = evaluate(theta, True)
        if converged:
            break
    dof = max(n_total - theta.size, 1)
    sigma2 = cost / dof
    if not estimate_offset:
        H[p_core, p_core] = 1.0  # the fixed offset's column is zero
    try:
        cov_full = sigma2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov_full = np.full_like(H, np.nan)
    model = PolyModel(s, theta[: s.nb].copy(), theta[s.nb: p_core].copy(),
                      float(theta[p_core]), "oe", cov_full[:p_core, :p_core], sigma2, it)
    if not _stable(model.den):
        raise NumericalError(None, f"output-error estimate is unstable (poles {np.round(model.poles(), 4)})")
    return model


def chunk_steps(model: PolyModel, u: np.ndarray, y: np.ndarray, edges: np.ndarray) -> list[PolyModel | None]:
    """Each chunk [edges[i], edges[i+1]) of one segment refitted by one Gauss-Newton step from
    `model`, on the statistics of a single pass over the whole segment: the simulation error and
    its sensitivities to b, f and the offset at `model` (the segment's start-up transient fitted
    once, as output_error fits it), their normal equations summed chunk by chunk. A chunk's own
    optimum lies a step away from the whole data's when it agrees with them; a chunk that does
    not (a poisoned stretch) steps away. None where the step gives an unstable F.

    Returns
    -------
    list of PolyModel or None
        One per chunk, method "oe-step"."""
    s = model.structure
    p_core = s.nb + s.nf
    den, num = model.den, model.num
    uf = lfilter([1.0], den, u)
    yhat = lfilter(np.concatenate([np.zeros(s.nk), model.b]), [1.0], uf)
    basis = _init_basis(den, len(u), s.n_init)
    L = len(basis)
    forced = lfilter(num, den, u) + model.offset
    yhat[:L] += basis @ np.linalg.lstsq(basis, (y - forced)[:L], rcond=None)[0]
    r = y - yhat - model.offset
    core = _sensitivities(uf, yhat, den, s, 1.0)
    theta = np.concatenate([model.b, model.f, [model.offset]])
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        J = core[lo:hi]
        try:
            step = np.linalg.solve(J.T @ J, J.T @ r[lo:hi])
        except np.linalg.LinAlgError:
            out.append(None)
            continue
        th = theta + step
        f = th[s.nb:p_core]
        out.append(PolyModel(s, th[:s.nb].copy(), f.copy(), float(th[p_core]), "oe-step")
                   if _stable(np.concatenate([[1.0], f])) else None)
    return out
