"""Thresholds on the residual power for a target per-sample false-alarm probability P.

Start from the chi-square tail, g0 = chi2.isf(P, dof) (isf: ppf(1 - P) loses the digits that
matter at 1e-6), then calibrate on nominal data, because real residuals are not exactly Gaussian (an encoder's
quantization noise is bounded; a t-like noise is heavier): where the data resolve P (N P >= 10)
their quantile, within a decade beyond them a generalized-Pareto fit of the tail, and farther
out the larger of g0 and the tail fit. Monte Carlo from the Gaussian noise model (vectorized)
is reported beside. The report gives the achieved rate on the
calibration data with its Clopper-Pearson 95 % upper bound, and how many samples it would take
to confirm P, so that no more is claimed than the data support.

Adaptive thresholding, g(c) = a c + b: the smallest line (on average over the data) that stays
above the threshold each bin of the context signal needs, a linear program in cvxpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from ..detectors.base import gaussian_threshold
from ..errors import NumericalError

__all__ = ["MC_SAMPLES", "MIN_EXCEEDANCES", "TAIL_FRACTION", "ThresholdFit", "adaptive_threshold",
           "clopper_pearson_upper", "fixed_threshold", "gpd_threshold", "monte_carlo_rate", "samples_to_confirm"]

TAIL_FRACTION = 0.02  # peaks over the 98th percentile feed the generalized-Pareto fit
MIN_EXCEEDANCES = 30
MC_SAMPLES = 10_000_000


def samples_to_confirm(pfa: float, alarms: int = 0, confidence: float = 0.95) -> int:
    """Independent samples with `alarms` exceedances for the Clopper-Pearson bound to reach pfa."""
    lo, hi = 1, 10
    while stats.beta.ppf(confidence, alarms + 1, hi - alarms) > pfa:
        hi *= 2
    while hi - lo > max(1, hi // 1000):
        mid = (lo + hi) // 2
        if stats.beta.ppf(confidence, alarms + 1, mid - alarms) > pfa:
            lo = mid
        else:
            hi = mid
    return hi


def clopper_pearson_upper(alarms: int, n: int, confidence: float = 0.95) -> float:
    """The one-sided Clopper-Pearson upper bound on a false-alarm rate from `alarms` in `n`
    samples: what the calibration data can claim, not the point estimate.

    Returns
    -------
    float
        The rate bound at `confidence` (1.0 when every sample alarmed).
    """
    return 1.0 if n == alarms else float(stats.beta.ppf(confidence, alarms + 1, n - alarms))


def gpd_threshold(z: np.ndarray, pfa: float) -> tuple[float | None, dict]:
    """Threshold with tail probability pfa from a generalized-Pareto fit of the exceedances."""
    u = float(np.quantile(z, 1.0 - TAIL_FRACTION))
    excess = z[z > u] - u
    info = {"tail_start": u, "exceedances": int(excess.size)}
    if excess.size < MIN_EXCEEDANCES:
        info["note"] = f"only {excess.size} exceedances: no tail fit"
        return None, info
    shape, _, scale = stats.genpareto.fit(excess, floc=0.0)
    zeta = excess.size / z.size
    info.update({"shape": float(shape), "scale": float(scale)})
    if pfa >= zeta:
        return float(np.quantile(z, 1.0 - pfa)), info
    return u + float(stats.genpareto.isf(pfa / zeta, shape, loc=0.0, scale=scale)), info


def monte_carlo_rate(dof: int, threshold: float, rng: np.random.Generator, n: int = MC_SAMPLES) -> dict:
    """Exceedance rate of the residual power under the Gaussian noise model, vectorized."""
    z = np.zeros(n)
    for _ in range(dof):
        z += rng.standard_normal(n) ** 2
    k = int(np.count_nonzero(z > threshold))
    return {"samples": n, "exceedances": k, "rate": k / n, "upper_95": clopper_pearson_upper(k, n)}


@dataclass
class ThresholdFit:
    """A fitted threshold and the evidence behind it (rate on the calibration data, its bound, the
    tail fit used below 1/N).
    """

    threshold: float
    report: dict


def fixed_threshold(z: np.ndarray, dof: int, pfa: float, rng: np.random.Generator) -> ThresholdFit:
    """The threshold on the statistic z (chi-square with `dof` degrees of freedom under nominal
    operation) for the per-sample false-alarm probability `pfa`, from the calibration samples
    themselves: their empirical quantile where they resolve `pfa`, else a tail fit extrapolated
    at most three decades below 1/N, never below the chi-square value.

    Returns
    -------
    ThresholdFit
        The threshold and its report.

    Raises
    ------
    NumericalError
        When `pfa` is outside (0, 1) or the samples cannot support it.
    """
    if not 0.0 < pfa < 1.0:
        raise NumericalError("--pfa", f"must lie strictly between 0 and 1, got {pfa}")
    n = z.size
    if n < 200 or pfa < 1e-3 / n:
        raise NumericalError(None, f"{n} calibration samples cannot support P = {pfa:g}: the tail fit may "
                                   f"extrapolate at most 3 decades below 1/N (P >= {1e-3 / max(n, 1):.2g}); "
                                   f"give more nominal data")
    g0 = gaussian_threshold(pfa, dof)
    g_tail, tail = gpd_threshold(z, pfa)
    empirical_rate_g0 = float(np.mean(z > g0))
    if pfa * n >= 10:  # the data resolve P: their quantile, Gaussian or not
        threshold, basis = float(np.quantile(z, 1.0 - pfa)), "empirical quantile of the nominal residual power"
    elif g_tail is not None and pfa * n >= 0.1:  # at most a decade beyond the data: the tail fit
        threshold, basis = g_tail, "generalized-Pareto tail of the nominal residual power"
    else:  # far beyond the data: never below the chi-square value
        threshold = max(g0, g_tail) if g_tail is not None else g0
        basis = "chi-square tail" if threshold == g0 else "generalized-Pareto tail (above the chi-square value)"
        if g_tail is None and np.any(z > threshold):  # the data exceed it, and are too few for a tail fit
            threshold = float(z.max())
            basis = ("the largest nominal power: more nominal samples exceed the chi-square value than P allows, "
                     "too few for a tail fit (its rate below 1/N is not confirmed)")
    k = int(np.count_nonzero(z > threshold))
    report = {
        "chi2_isf": g0, "empirical_rate_at_chi2": empirical_rate_g0, "tail": tail, "tail_threshold": g_tail,
        "threshold": threshold, "samples_used": n, "alarms_on_calibration_data": k,
        "achieved_pfa": k / n, "pfa_upper_95": clopper_pearson_upper(k, n),
        "samples_to_confirm_pfa": samples_to_confirm(pfa),
        "monte_carlo": monte_carlo_rate(dof, threshold, rng),
        "basis": basis,
    }
    if report["pfa_upper_95"] > pfa:
        report["claim"] = (f"the data bound the rate only to <= {report['pfa_upper_95']:.2g} (95 %); confirming "
                           f"{pfa:g} takes about {report['samples_to_confirm_pfa']:.3g} samples without alarm")
    return ThresholdFit(threshold, report)


def adaptive_threshold(z_load: np.ndarray, c_load: np.ndarray, c_nominal: np.ndarray, pfa: float, base: float,
                       bins: int = 6, z_nominal: np.ndarray | None = None) -> tuple[float, float, dict]:
    """g(c) = a max(c, c0) + b with a >= 0, c0 the nominal context's upper edge and g(c0) = base,
    so P still holds in nominal operation; beyond c0 at least the threshold each context bin
    needs at its middle (its own tail fit on the load logs): the smallest such line on average
    over the load samples beyond c0, a linear program in cvxpy."""
    import cvxpy as cp  # on use: 0.5 s that the commands without a convex program do not need

    c_edge = float(np.quantile(c_nominal, 0.99))
    beyond = c_load > c_edge
    needs = []
    if beyond.sum() >= 50:
        edges = np.quantile(c_load[beyond], np.linspace(0.0, 1.0, bins + 1))
        for lo, hi in zip(edges[:-1], edges[1:]):
            inside = beyond & (c_load >= lo) & (c_load <= hi)
            zb = z_load[inside]
            if zb.size < 50:
                continue
            g_tail, _ = gpd_threshold(zb, pfa)
            needs.append((float(lo), float(hi), max(base, g_tail if g_tail is not None else float(np.max(zb)))))
    a, b = cp.Variable(), cp.Variable()
    constraints = [a >= 0, a * c_edge + b == base]
    for lo, hi, need in needs:  # at the bin's middle: a line cannot follow a step at c0
        constraints.append(a * 0.5 * (lo + hi) + b >= need)
    mean_beyond = float(np.mean(c_load[beyond])) if beyond.any() else c_edge
    problem = cp.Problem(cp.Minimize(a * mean_beyond + b), constraints)
    problem.solve(solver=cp.CLARABEL)
    if problem.status not in ("optimal", "optimal_inaccurate"):
        raise NumericalError(None, f"adaptive threshold LP: {problem.status}")
    a_val, b_val = float(a.value), float(b.value)
    if z_nominal is not None and pfa * z_nominal.size >= 10:
        # where the data resolve P, set b so that the adaptive threshold itself has rate P on the
        # nominal data (nominal samples beyond c0 get a higher threshold too), then restore the
        # bins' needs with the slope
        mids = [(0.5 * (lo + hi), need) for lo, hi, need in needs]
        for _ in range(3):
            b_val = float(np.quantile(z_nominal - a_val * np.maximum(c_nominal, c_edge), 1.0 - pfa))
            a_val = max([a_val] + [(need - b_val) / mid for mid, need in mids if mid > 0])
    return a_val, b_val, {"nominal_context_edge": c_edge,
                                             "bins": [{"context": [lo, hi], "needed": need} for lo, hi, need in needs]}
