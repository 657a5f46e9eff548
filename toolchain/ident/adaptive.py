"""Adaptive estimation map: the plant's input gain as a function of the context signal.

The paper makes the speed model's B depend on the DC current, B = d * I_DC + e, so that a load
(more current, less speed per PWM count) is absorbed by the model instead of raising the
residual. Here: with the plant's F(q) and B(q) fixed, each window of W samples gets its own gain
kappa_w from F(q) y = kappa_w B(q) u (least squares; the noise is only in the left side), and
kappa_w is regressed on the window's mean context value. B(I) = B0 * (d' I + e'); for a
first-order model this is the paper's B = d I + e with d = d' b, e = e' b.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from .polynomial import PolyModel

__all__ = ["SETTLE", "WINDOW", "AdaptiveMap", "fit_adaptive_map"]

WINDOW = 20  # samples: 1 s at 50 ms
SETTLE = 40  # samples the driving signal must have been constant before a window counts


@dataclass
class AdaptiveMap:
    """The identified map from the context to the plant's input gain, B(c) = B0 (slope c +
    intercept): the paper's adaptive estimation, with the context range it was fitted on.
    """

    d: float  # B = d * context + e, in the units of the model's B (first entry)
    e: float
    slope: float  # d' of the relative gain kappa = d' * context + e'
    intercept: float
    context: str
    context_range: tuple[float, float]
    windows: int
    r_squared: float
    additive: float = 0.0  # alternative form: F(q) y = B(q) u + additive * c (a load entering as an input)
    additive_r_squared: float = float("nan")

    def to_json(self) -> dict:
        """model.json's adaptive map of the loop."""
        return {"form": "B(c) = B0 * (slope * c + intercept); first-order: B = d * c + e; c is the context "
                        "indicator (context minus what the context model predicts from the input)",
                "context": self.context, "d": self.d, "e": self.e, "slope": self.slope,
                "intercept": self.intercept, "context_range": list(self.context_range),
                "windows": self.windows, "r_squared": self.r_squared,
                "additive": self.additive, "additive_r_squared": self.additive_r_squared,
                "additive_form": "F(q) y = B(q) u + additive * c: the load as an extra input"}


def fit_adaptive_map(plant: PolyModel, segments: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
                     context: str, window: int = WINDOW) -> AdaptiveMap | None:
    """segments: (u, y, context, driver) arrays; `driver` is what moves the loop (the setpoint in
    closed loop, the input in open loop). Only windows where the driver has been constant for
    SETTLE samples count: there the context reflects the load, not acceleration transients.
    None when the context does not vary enough to fit a map."""
    gains, levels, lefts, rights, cs = [], [], [], [], []
    for u, y, c, driver in segments:
        left = lfilter(plant.den, [1.0], y - plant.offset)
        right = lfilter(plant.num, [1.0], u)
        skip = len(plant.den) + len(plant.num)
        n_windows = (len(u) - skip) // window
        if n_windows < 1:
            continue
        span = slice(skip, skip + n_windows * window)
        def per_window(x):
            return x[span].reshape(n_windows, window).sum(axis=1)
        energy = per_window(right * right)
        cross = per_window(left * right)
        level = per_window(c) / window
        # steady: the driver has not changed during the window nor in the SETTLE samples before it
        changes = np.concatenate([[0], np.cumsum(np.diff(driver) != 0)])
        starts = skip + np.arange(n_windows) * window
        ends = starts + window - 1
        steady = changes[ends] == changes[np.maximum(starts - SETTLE, 0)]
        steady &= starts >= SETTLE
        keep = steady & (energy > 1e-9 * window)
        gains.extend((cross[keep] / energy[keep]).tolist())
        levels.extend(level[keep].tolist())
        lefts.append(per_window(left)[keep] / window)
        rights.append(per_window(right)[keep] / window)
        cs.append(level[keep])
    if len(gains) < 10:
        return None
    gains, levels = np.array(gains), np.array(levels)
    lo, hi = np.percentile(levels, [2, 98])
    spread = hi - lo
    noise = 1.4826 * np.median(np.abs(np.diff(levels))) / np.sqrt(2)
    if spread <= 6 * max(noise, 1e-12):
        return None  # no load episodes: the context hardly moves
    X = np.column_stack([levels, np.ones_like(levels)])
    (slope, intercept), *_ = np.linalg.lstsq(X, gains, rcond=None)
    predicted = X @ np.array([slope, intercept])
    ss_tot = float(np.sum((gains - gains.mean()) ** 2))
    r2 = 1.0 - float(np.sum((gains - predicted) ** 2)) / ss_tot if ss_tot > 0 else float("nan")
    b0 = float(plant.b[0])
    # the additive alternative: what B(q) u leaves unexplained, proportional to the context
    unexplained = np.concatenate(lefts) - np.concatenate(rights)
    level_all = np.concatenate(cs)
    additive = float(level_all @ unexplained / (level_all @ level_all))
    resid = unexplained - additive * level_all
    ss_u = float(np.sum((unexplained - unexplained.mean()) ** 2))
    add_r2 = 1.0 - float(resid @ resid) / ss_u if ss_u > 0 else float("nan")
    return AdaptiveMap(float(slope * b0), float(intercept * b0), float(slope), float(intercept), context,
                       (float(np.min(levels)), float(np.max(levels))), len(gains), r2, additive, add_r2)
