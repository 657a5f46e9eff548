"""Optional stateful detector: two-sided CUSUM on the normalized residual, for small attacks.

A chi-square test looks at one sample; a bias smaller than the noise (an attack below +10 %)
never crosses it alone, but it shifts the mean of the normalized residual s_k = r_k / sqrt(Sigma),
which a CUSUM accumulates: S+_k = max(0, S+_{k-1} + s_k - kappa), S-_k likewise for -s_k, alarm
when either exceeds h. kappa is half the shift to detect. A stateful detector raises alarms in
clusters, so its false-alarm rate is stated as the mean run length (MRL) between false alarms:
h is set so that the MRL under nominal noise is 1 / P samples, by Siegmund's approximation,
and checked by a vectorized Monte Carlo of many parallel chains.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

__all__ = ["CUSUM_SHIFT", "monte_carlo_mrl", "run", "siegmund_mrl", "threshold_for_mrl", "tune"]

CUSUM_SHIFT = 1.0  # the optional CUSUM is tuned for a mean shift of one innovation standard deviation


def siegmund_mrl(h: float, kappa: float) -> float:
    """In-control mean run length of the two-sided CUSUM with N(0, 1) increments: Siegmund's
    (exp(-2 D b) + 2 D b - 1) / (2 D^2) with drift D = -kappa, b = h + 1.166, halved for two sides."""
    b = h + 1.166
    one_sided = (math.exp(2 * kappa * b) - 2 * kappa * b - 1) / (2 * kappa ** 2)
    return one_sided / 2.0


def threshold_for_mrl(mrl: float, kappa: float) -> float:
    """The CUSUM threshold h whose mean run length between false alarms is `mrl` samples for
    reference value kappa (Siegmund's approximation, solved by brentq).

    Returns
    -------
    float
        h, in the units of the normalized innovation.
    """
    return float(brentq(lambda h: np.log(siegmund_mrl(h, kappa)) - np.log(mrl), 1e-6, 50.0 / max(kappa, 1e-3)))


def run(s: np.ndarray, kappa: float, h: float) -> np.ndarray:
    """Alarm flags of the two-sided CUSUM over s (one chain), resetting after each alarm."""
    up = down = 0.0
    out = np.zeros(len(s), dtype=bool)
    for k, v in enumerate(s):
        up = max(0.0, up + v - kappa)
        down = max(0.0, down - v - kappa)
        if up > h or down > h:
            out[k] = True
            up = down = 0.0
    return out


def monte_carlo_mrl(kappa: float, h: float, rng: np.random.Generator, chains: int = 2000,
                    steps: int = 20_000) -> float:
    """Mean run length to the first false alarm, from `chains` parallel chains (vectorized)."""
    up = np.zeros(chains)
    down = np.zeros(chains)
    first = np.full(chains, -1)
    for k in range(steps):
        v = rng.standard_normal(chains)
        up = np.maximum(0.0, up + v - kappa)
        down = np.maximum(0.0, down - v - kappa)
        hit = ((up > h) | (down > h)) & (first < 0)
        first[hit] = k + 1
        if (first >= 0).all():
            break
    done = first[first >= 0]
    censored = chains - done.size
    # censored chains ran `steps` without alarm: a lower bound on the mean
    return float((done.sum() + censored * steps) / chains)


def tune(pfa: float, shift: float, rng: np.random.Generator) -> dict:
    """kappa = shift / 2 for a mean shift of `shift` standard deviations; h for MRL = 1 / pfa."""
    kappa = shift / 2.0
    mrl = 1.0 / pfa
    h = threshold_for_mrl(mrl, kappa)
    check = {}
    if mrl <= 5_000:
        check = {"monte_carlo_mrl": monte_carlo_mrl(kappa, h, rng), "target_mrl": mrl}
    return {"kappa": kappa, "h": h, "shift_sigma": shift, "mrl_between_false_alarms": mrl,
            "form": "S+ = max(0, S+ + s - kappa), S- = max(0, S- - s - kappa), alarm when > h, s = r / sqrt(Sigma)",
            **check}
