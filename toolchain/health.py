"""A health verdict per detector: how far its evidence is from what the method assumes, each weak
point named with its likely cause and the change to try.

The method assumes a model that explains the plant (fit), white Gaussian innovations of the
covariance the filter expects (whiteness, NIS), so that a threshold near the chi-square value
meets the false-alarm target, and logs long enough to show it. A real system breaks these in
ways that cost detection. A user must learn that from the tool, in plain words, not only from a
threshold printed without comment. The verdict does not change the exit status: a weak IDS is
still an IDS, and the words say where it is weak.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .detectors.base import gaussian_threshold
from .detectors.regime import Regime

__all__ = ["FIT_WEAK", "RATIO_WEAK", "Health", "Weakness", "detector_health", "gaussian_of", "health", "health_lines"]

RATIO_WEAK = 3.0  # a threshold this many times the Gaussian one (a residual sqrt(3) = 1.7 times larger to alarm)
FIT_WEAK = 80.0  # % held-out fit below which the model leaves dynamics unexplained
WHITE_P = 0.01  # Ljung-Box p below which the innovations are not white


@dataclass
class Weakness:
    """One weak point: what the evidence shows, its likely cause, and the change to try;
    `costs_detection`: it makes the IDS less sensitive (else: its false-alarm rate less certain)."""

    what: str
    cause: str
    change: str
    costs_detection: bool = True

    def text(self) -> str:
        """The weak point in one sentence each: what, why, what to try."""
        return f"{self.what}. Likely cause: {self.cause}. Try: {self.change}."


@dataclass
class Health:
    """A detector's verdict, the figures behind it and its weak points: "weak" where one costs
    detection (a threshold far above the Gaussian one, a regime, a poor fit), "caution" where the
    evidence departs from the method's assumptions but the threshold stays near the Gaussian one
    (its false-alarm rate is then less certain), else "sound". An unconfirmed false-alarm rate
    (too few samples to show P) is said apart."""

    loop: str
    verdict: str
    figures: dict
    weaknesses: list[Weakness] = field(default_factory=list)
    unconfirmed: str = ""


def gaussian_of(d: dict, pfa: float) -> float:
    """The Gaussian threshold of calibration.json's detector `d` at `pfa`: the chi-square value
    its statistic (window, matched window) follows, as calibrate recorded it."""
    dof = 1 if d.get("window_weights") else int(d["dof"]) * int(d.get("window", 1))
    return d["report"]["threshold"].get("chi2_isf") or gaussian_threshold(pfa, dof)


def detector_health(loop: str, d: dict, validation: dict, pfa: float, sample_time: float, unit: str = "") -> Health:
    """The verdict of calibration.json's detector `d` (loop `loop`), with model.json's validation
    of its model."""
    rep = d["report"]
    chi2 = gaussian_of(d, pfa)
    thr = d["threshold"]
    g = thr.get("g", thr.get("b"))
    ratio = g / chi2
    consistency = rep.get("consistency", {})
    fit = validation.get("fit_percent")
    white_p = consistency.get("ljung_box_p")
    lag1 = consistency.get("lag1_correlation")
    figures = {"threshold_ratio": ratio, "mean_nis": consistency.get("mean_nis"),
               "nis_interval_99": consistency.get("nis_interval_99"), "ljung_box_p": white_p, "lag1_correlation": lag1,
               "fit_percent": fit, "samples": rep["threshold"].get("samples_used")}
    weak: list[Weakness] = []
    not_white = white_p is not None and white_p < WHITE_P
    grid = "grid" in str(rep.get("noise", {}).get("prior") or "")
    regime = d.get("regime")
    if regime is not None:
        figures["regime_ratio"] = regime["g"] / chi2
        share = (regime.get("evidence") or {}).get("share")
        rule = Regime.from_json(regime).text(unit)
        weak.append(Weakness(
            f"{rule[0].upper()}{rule[1:]} ({'' if share is None else f'{share:.1%} of the nominal samples'}), the "
            f"threshold is {regime['g']:.4g}, {regime['g'] / chi2:.3g} times the Gaussian one",
            "structured error confined there (a dead zone, a start from standstill, an input at its limit): the "
            f"relation does not hold as elsewhere, and an attacker who holds {regime['signal']} there gains that "
            "threshold",
            "model the regime (a loop of its own, or the dead zone in the model), or log more of it so that its "
            "threshold is fitted rather than bounded"))
    if ratio > RATIO_WEAK:
        if not_white:
            cause = (f"unmodelled dynamics or sampling misalignment (the innovations are correlated: Ljung-Box p = "
                     f"{white_p:.2g}, lag-1 correlation {lag1:+.2f})")
        elif grid:
            cause = "the sensor's grid (a counting sensor): its rounding, not Gaussian noise, sets the residual's tail"
        else:
            cause = "a heavy-tailed residual: outliers the model does not explain"
        level = np.sqrt(ratio)
        weak.append(Weakness(
            f"threshold {g:.4g} is {ratio:.3g} times the Gaussian {chi2:.4g} at P = {pfa:g}: an error must be "
            f"{level:.2g} times larger than with Gaussian noise to alarm", cause,
            "a higher model order or the input the relation lacks (identify), a regime for where it fails, "
            "or nominal logs of one operating condition each"))
    if fit is not None and fit < FIT_WEAK:
        weak.append(Weakness(f"the model explains {fit:.1f} % of the output on held-out data",
                             "unmodelled dynamics, or an input the loop lacks",
                             "add the missing input to the loop, a higher order, or identification logs that "
                             "excite the plant over its whole range"))
    if not_white and ratio <= RATIO_WEAK:
        weak.append(Weakness(f"the innovations are not white (Ljung-Box p = {white_p:.2g}, lag-1 correlation {lag1:+.2f})",
                             "unmodelled dynamics, or signals sampled at other instants than the model assumes "
                             "(docs/frames.md)", "a higher model order (identify), or check the signals' sampling",
                             costs_detection=False))
    if consistency and not consistency.get("nis_consistent", True):
        lo, hi = consistency["nis_interval_99"]
        weak.append(Weakness(f"the mean NIS is {consistency['mean_nis']:.3f}, outside its 99 % interval "
                             f"[{lo:.3f}, {hi:.3f}]: the filter expects another noise than the logs show",
                             "non-stationary or non-Gaussian noise, or noise that differs between the logs",
                             "calibrate on logs of one condition, or check the sensor", costs_detection=False))
    unconfirmed = ""
    samples, needed = rep["threshold"].get("samples_used"), rep["threshold"].get("samples_to_confirm_pfa")
    if samples is not None and needed is not None and samples < needed:
        unconfirmed = (f"P = {pfa:g} is extrapolated: {samples} nominal samples bound the rate only to "
                       f"{rep['threshold']['pfa_upper_95']:.2g}; confirming it takes {needed:.3g} samples "
                       f"({needed * sample_time / 3600:.3g} h) without an alarm")
    verdict = "weak" if any(w.costs_detection for w in weak) else "caution" if weak else "sound"
    return Health(loop, verdict, figures, weak, unconfirmed)


def health(system, model_data: dict, cal: dict) -> dict[str, Health]:
    """Every detector's verdict, from calibration.json and model.json (as dicts)."""
    out = {}
    for loop, d in cal["detectors"].items():
        unit = system.signals[d["outputs"][0]].unit if d["outputs"][0] in system.signals else ""
        out[loop] = detector_health(loop, d, model_data["validation"].get(loop, {}), cal["pfa"], system.sample_time,
                                    unit)
    return out


def health_lines(healths: dict[str, Health]) -> list[str]:
    """The verdicts as the pipeline prints them."""
    lines = []
    for h in healths.values():
        lines.append(f"  {h.loop:12s} {h.verdict}" + ("" if h.weaknesses else ": fit, whiteness, NIS and threshold as "
                                                                           "the method assumes"))
        lines += [f"    - {w.text()}" for w in h.weaknesses]
        if h.unconfirmed:
            lines.append(f"    ({h.unconfirmed})")
    return lines
