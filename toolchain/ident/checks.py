"""What makes data usable for identification, and what makes a model trustworthy.

Refusals (`require_*`) raise NumericalError naming the signal and the reason; the statistics
(`fit_percent`, `whiteness`, `independence`) go into the validation report.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import toeplitz

from ..errors import NumericalError

__all__ = ["BAND_Z", "MAX_LAG", "REFERENCE_BAND", "against_reference", "fit_percent", "independence",
           "require_usable", "robust_outliers", "whiteness"]

MAX_LAG = 25
BAND_Z = 2.5758  # 99 % two-sided normal quantile


def require_usable(source: str, name_u: str, u: np.ndarray, name_y: str, y: np.ndarray,
                   n_params: int, order: int) -> None:
    """Refuse data that cannot identify a model of this size: too short, not exciting, saturated."""
    n = len(u)
    need = max(100, 20 * n_params)
    if n < need:
        raise NumericalError(source, f"too short to identify {name_y} from {name_u}: {n} samples, "
                                     f"need at least {need}")
    if np.ptp(u) <= 1e-12 * max(1.0, np.max(np.abs(u))):
        raise NumericalError(source, f"input {name_u!r} is constant ({u[0]:g}): no excitation")
    transitions = int(np.count_nonzero(np.abs(np.diff(u)) > 1e-9 * max(1.0, np.ptp(u))))
    if transitions < 10:
        raise NumericalError(source, f"input {name_u!r} changes only {transitions} times: not persistently "
                                     "exciting (need at least 10 transitions)")
    lags = 2 * order + 1
    centred = u - u.mean()
    acov = np.array([centred[: n - k] @ centred[k:] / (n - k) for k in range(lags)])
    eig = np.linalg.eigvalsh(toeplitz(acov))
    if eig[0] <= 1e-6 * eig[-1]:
        raise NumericalError(source, f"input {name_u!r} is not persistently exciting of order {lags} "
                                     f"(autocovariance matrix condition {eig[-1] / max(eig[0], 1e-300):.3g})")
    lo, hi = np.min(y), np.max(y)
    at_limits = np.mean((y == lo) | (y == hi))
    if at_limits > 0.95:
        raise NumericalError(source, f"output {name_y!r} sits at its extremes ({lo:g} or {hi:g}) in "
                                     f"{at_limits:.0%} of samples: saturated or constant")


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> float:
    """NRMSE fit, 100 (1 - |y - yhat| / |y - mean y|), as MATLAB's compare reports it."""
    denom = np.linalg.norm(y - np.mean(y))
    if denom == 0:
        return float("nan")
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / denom))


def _xcorr(a: np.ndarray, b: np.ndarray, lags: range) -> np.ndarray:
    a, b = a - a.mean(), b - b.mean()
    scale = np.sqrt((a @ a) * (b @ b))
    n = len(a)
    out = []
    for lag in lags:
        if lag >= 0:
            out.append(a[: n - lag] @ b[lag:])
        else:
            out.append(a[-lag:] @ b[: n + lag])
    return np.array(out) / scale if scale > 0 else np.zeros(len(out))


def whiteness(residual: np.ndarray, max_lag: int = MAX_LAG) -> dict:
    """Residual autocorrelation at lags 1..max_lag against the 99 % band of white noise."""
    rho = _xcorr(residual, residual, range(1, max_lag + 1))
    band = BAND_Z / np.sqrt(len(residual))
    outside = int(np.sum(np.abs(rho) > band))
    return {"max_abs": float(np.max(np.abs(rho))), "band": float(band), "lags_outside": outside,
            "lags": max_lag, "passed": outside <= 2}


def independence(u: np.ndarray, residual: np.ndarray, max_lag: int = MAX_LAG) -> dict:
    """Input-residual cross-correlation at lags -max_lag..max_lag (positive: input leads)."""
    rho = _xcorr(residual, u, range(-max_lag, max_lag + 1))
    band = BAND_Z / np.sqrt(len(residual))
    outside = int(np.sum(np.abs(rho) > band))
    return {"max_abs": float(np.max(np.abs(rho))), "band": float(band), "lags_outside": outside,
            "lags": 2 * max_lag + 1, "passed": outside <= 3}


def robust_outliers(residual: np.ndarray, z: float = 6.0) -> np.ndarray:
    """Indices of residuals beyond z robust standard deviations (MAD-based)."""
    med = np.median(residual)
    mad = 1.4826 * np.median(np.abs(residual - med))
    if mad == 0:
        return np.zeros(0, dtype=int)
    return np.flatnonzero(np.abs(residual - med) > z * mad)


REFERENCE_BAND = (0.3, 1.0, 3.0, 10.0)  # rad/s at which a model is compared with a known one


def against_reference(model, reference, Ts: float, band=REFERENCE_BAND) -> dict:
    """An identified model beside a known one (A, B, C, D): poles, and the worst gain and phase
    error of G(e^jwT) over the band (the simulator knows its own models; real plants do not)."""
    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in reference)
    gain, phase = 0.0, 0.0
    for w in band:
        if w * Ts >= np.pi:
            continue
        z = np.exp(1j * w * Ts)
        ours = model.C @ np.linalg.solve(z * np.eye(model.A.shape[0]) - model.A, model.B) + model.D
        true = C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D
        ratio = ours[np.abs(true) > 0] / true[np.abs(true) > 0]
        gain = max(gain, float(np.max(np.abs(np.abs(ratio) - 1.0))))
        phase = max(phase, float(np.max(np.abs(np.angle(ratio, deg=True)))))
    return {"poles_true": np.linalg.eigvals(A).tolist(), "worst_gain_error": gain, "worst_phase_error_deg": phase,
            "band_rad_s": [w for w in band if w * Ts < np.pi]}
