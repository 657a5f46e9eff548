"""The controller as a model: error -> command, with D != 0, from closed-loop logs.

The controller is software, so its law is exact up to the integer rounding of the command:
least squares on u_k = -a.u_{k-1..} + b.e_{k..} (no delay) is consistent here. Samples where the
command sits at its limits (or did within the regression window) are left out: there the
anti-windup, not the linear law, decides the output; so are those where a frame of the law's
signals was lost (the controller may not have run, and the log's value there is filled).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import NumericalError
from .polynomial import PolyModel, Structure, arx_regressors

__all__ = ["CANDIDATES", "ControllerFit", "identify_controller", "implied_pid"]

# simplest first: the first one whose residual is at the rounding floor is the controller's law
CANDIDATES = sorted((Structure(nb, nf, 0) for nf in (0, 1, 2) for nb in (1, 2, 3)), key=lambda s: (s.nb + s.nf, s.nf))


@dataclass
class ControllerFit:
    """The identified controller law with the evidence for it: rows used and saturated,
    validation RMS against the floor the command's rounding explains, and the candidates tried.
    """

    model: PolyModel
    rows_used: int
    rows_saturated: int
    validation_rms: float
    rounding_floor: float  # the residual RMS that command rounding alone explains
    candidates: list[tuple[str, float]]
    pid: dict | None  # implied parallel PID gains when the model has an integrator


def _rows(segments, s: Structure, limits: tuple[float, float] | None, losts=None):
    phis, targets = [], []
    saturated = 0
    for i, (e, u) in enumerate(segments):
        phi, target = arx_regressors(e, u, s)
        keep = np.ones(len(target), dtype=bool)
        if limits is not None:
            at = (u <= limits[0]) | (u >= limits[1])
            window = at.copy()
            for lag in range(1, max(s.nf, 1) + 1):  # this command and the ones the law remembers
                window[lag:] |= at[:-lag]
            keep &= ~window[len(u) - len(target):]
            saturated += int(np.sum(~keep))
        if losts is not None and np.any(losts[i]):
            lost = np.asarray(losts[i], bool)[:len(u)]
            window = lost.copy()
            for lag in range(1, max(s.nf, s.nb - 1, 1) + 1):  # a filled value anywhere in the row
                window[lag:] |= lost[:-lag]
            keep &= ~window[len(u) - len(target):]
        phis.append(phi[keep])
        targets.append(target[keep])
    return np.vstack(phis), np.concatenate(targets), saturated


def identify_controller(est: list[tuple[np.ndarray, np.ndarray]], val: list[tuple[np.ndarray, np.ndarray]],
                        limits: tuple[float, float] | None, Ts: float, source: str,
                        structure: Structure | None = None, selection_samples: int = 40_000,
                        lost: tuple[list, list] | None = None) -> ControllerFit:
    """Choose the simplest structure whose validation residual is at the floor that rounding the
    command to an integer explains (a richer model can only fit the rounding noise); failing
    that, the best one. `lost`: (estimation, validation) masks of samples with a lost frame."""
    est_lost, val_lost = lost if lost is not None else (None, None)
    results = []
    sel_est = [(e[:selection_samples], u[:selection_samples]) for e, u in est]
    sel_val = [(e[: selection_samples // 2], u[: selection_samples // 2]) for e, u in val]
    for s in ([structure] if structure else CANDIDATES):
        phi, target, _ = _rows(sel_est, s, limits, est_lost)
        if len(target) < 10 * (s.nb + s.nf):
            continue
        theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
        vphi, vtarget, _ = _rows(sel_val, s, limits, val_lost)
        if len(vtarget) == 0:
            continue
        rms = float(np.sqrt(np.mean((vtarget - vphi @ theta) ** 2)))
        results.append((s, theta, rms))
    if not results:
        raise NumericalError(source, "no unsaturated stretch of the command long enough to identify the controller")
    at_floor = [r for r in results if r[2] <= 1.1 * _rounding_floor(r[1][: r[0].nf])]
    s, _, rms = at_floor[0] if at_floor else min(results, key=lambda r: r[2])
    phi, target, saturated = _rows(est, s, limits, est_lost)  # the chosen structure, on all the data
    theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
    residual = target - phi @ theta
    sigma2 = float(residual @ residual / max(len(target) - theta.size, 1))
    cov = sigma2 * np.linalg.inv(phi.T @ phi)
    f, b = theta[: s.nf], theta[s.nf:]
    model = PolyModel(s, b, f, 0.0, "ls-unsaturated", cov[np.ix_(_order(s), _order(s))], sigma2)
    floor = _rounding_floor(f)
    return ControllerFit(model, len(target), saturated, rms, floor,
                         [(r[0].label(), r[2]) for r in results], implied_pid(model, Ts))


def _rounding_floor(f: np.ndarray) -> float:
    """RMS residual that rounding the command alone leaves: uniform +-0.5 through 1 + f(q)."""
    return float(np.sqrt((1.0 + np.sum(np.asarray(f) ** 2)) / 12.0))


def _order(s: Structure) -> list[int]:
    """Covariance in [b, f] order from the [f, b] regression order."""
    return list(range(s.nf, s.nf + s.nb)) + list(range(s.nf))


def implied_pid(model: PolyModel, Ts: float) -> dict | None:
    """Parallel PID gains of (b0 + b1 q^-1 + b2 q^-2) / (1 - q^-1), when there is an integrator."""
    if model.structure.nf != 1 or abs(model.f[0] + 1.0) > 1e-2:
        return None
    b = np.zeros(3)
    b[: min(3, model.structure.nb)] = model.b[:3]
    b0, b1, b2 = b
    return {"Kp": float(-b1 - 2 * b2), "Ki": float((b0 + b1 + b2) / Ts), "Kd": float(b2 * Ts),
            "integrator_pole": float(-model.f[0])}
