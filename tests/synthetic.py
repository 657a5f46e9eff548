"""Synthetic plants for tests that need a system nobody simulates: a first-order lag driven by
a piecewise-constant random input, with measurement noise."""

from __future__ import annotations

import numpy as np


def first_order(n: int, a: float, b: float, levels: tuple[float, float], hold: int, noise: float,
                seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(u, y): u random in `levels`, held `hold` samples; y[k] = a y[k-1] + b u[k-1] + noise."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.uniform(*levels, n // hold + 1), hold)[:n]
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = a * y[k - 1] + b * u[k - 1]
    return u, y + rng.normal(0, noise, n)
