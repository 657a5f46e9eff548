"""A regime: where a loop's relation does not hold as it does elsewhere, and its own threshold.

Real systems have such places: a wheel-speed sensor that reads 0 below a crawl while the
vehicle's speed does not, a motor that does not turn below its static friction, an input held at
its limit, a sensor stuck at a bound. Their residuals are structured, not noise, and a threshold
fitted over all samples follows them: one standstill set a real car's threshold 90 times the
Gaussian one, and the IDS was blind at every speed. A regime confines them: while `signal`
reads within [`low`, `high`] (either may be open: a floor, a ceiling, or a band around a value
it sits at), and `hold` samples after (the filter's transient on leaving it), the loop's
threshold is at least `g`; elsewhere it is the threshold the other samples ask for.

The regime is read from a signal the IDS has (its own sample's value, in the IDS's units), the
same way in the batch detector, the reference and the C. It is a rule the user can read
(`text`), and a place an attacker who can force the signal there gains the regime's threshold:
calibrate and the report say so.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable

import numpy as np

__all__ = ["MAX_HOLD", "REGIME_ATOM", "REGIME_MAX_ATOMS", "REGIME_MAX_SHARE", "REGIME_MIN_SHARE", "Regime",
           "inside_band", "regime_places"]

MAX_HOLD = 254  # the ECU counts the samples left in a uint8 (hold + 1)
REGIME_MIN_SHARE = 0.002  # a place holds at least this share of the samples ...
REGIME_MAX_SHARE = 0.5  # ... and at most this (more is the loop's normal, not a regime)
REGIME_ATOM = 10.0  # a value read this many times more often than the median value's count is a place of its own
REGIME_MAX_ATOMS = 3


def inside_band(v: np.ndarray, low: float | None, high: float | None) -> np.ndarray:
    """Where v lies within [low, high] (None: open on that side)."""
    inside = np.ones(np.shape(v), bool)
    if low is not None:
        inside &= v >= low
    if high is not None:
        inside &= v <= high
    return inside


def regime_places(v: np.ndarray, quantum: float | None = None) -> list[tuple[float | None, float | None]]:
    """(low, high) of each place a signal's values `v` sit at in a share of the samples
    (REGIME_MIN_SHARE to REGIME_MAX_SHARE): its floor, its ceiling, and up to REGIME_MAX_ATOMS
    values it reads REGIME_ATOM times more often than its median value (a dead zone's 0, a
    sensor stuck), each half a quantum wide (`quantum`: the grid its values lie on; default the
    smallest step between them). What calibrate and identify search for a regime."""
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return []
    levels, counts = np.unique(v, return_counts=True)
    if quantum is None:
        quantum = float(np.min(np.diff(levels))) if levels.size > 1 else 0.0
    half = quantum / 2
    places = [(None, float(levels[0]) + half), (float(levels[-1]) - half, None)]
    atoms = np.flatnonzero(counts >= max(REGIME_MIN_SHARE * v.size, REGIME_ATOM * np.median(counts)))
    for i in atoms[np.argsort(-counts[atoms])][:REGIME_MAX_ATOMS]:
        if 0 < i < levels.size - 1:  # the extremes are the floor and the ceiling above
            places.append((float(levels[i]) - half, float(levels[i]) + half))
    return [(low, high) for low, high in places if REGIME_MIN_SHARE <= inside_band(v, low, high).mean() <= REGIME_MAX_SHARE]


@dataclass(frozen=True)
class Regime:
    """While `signal` reads within [`low`, `high`] (None: open that side), and `hold` samples
    after, the loop's threshold is at least `g`; `evidence` is how calibrate found it (not read
    by the IDS)."""

    signal: str
    low: float | None
    high: float | None
    hold: int
    g: float
    evidence: dict | None = None

    def condition(self, values: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        """Where the signal's own value is in the regime (a missing value is not)."""
        inside = inside_band(np.asarray(values, float), self.low, self.high)
        if missing is not None:
            inside &= ~np.asarray(missing, bool)
        return inside

    def mask(self, values: np.ndarray, missing: np.ndarray | None = None) -> np.ndarray:
        """Where the threshold is the regime's: the condition and the `hold` samples after it."""
        inside = self.condition(values, missing)
        out = inside.copy()
        for lag in range(1, self.hold + 1):
            out[lag:] |= inside[:-lag]
        return out

    def text(self, unit: str = "") -> str:
        """The rule, as calibrate and the report print it."""
        unit = f" {unit}" if unit else ""
        if self.low is None:
            where = f"at most {self.high:.6g}{unit}"
        elif self.high is None:
            where = f"at least {self.low:.6g}{unit}"
        else:
            where = f"between {self.low:.6g} and {self.high:.6g}{unit}"
        return f"while {self.signal} reads {where} and {self.hold} sample{'s' if self.hold != 1 else ''} after"

    def to_json(self) -> dict[str, Any]:
        """calibration.json's detectors.<loop>.regime."""
        out = {"signal": self.signal, "low": self.low, "high": self.high, "hold": self.hold, "g": self.g}
        if self.evidence is not None:
            out["evidence"] = self.evidence
        return out

    @classmethod
    def from_json(cls, data: dict) -> "Regime":
        """The regime of a calibration.json entry already checked (from_fields checks one)."""
        return cls(data["signal"], data["low"], data["high"], int(data["hold"]), float(data["g"]), data.get("evidence"))

    @classmethod
    def from_fields(cls, f: Any, signals: tuple[str, ...], g_max: float = np.inf) -> "Regime":
        """The regime of a calibration.json entry (schema.Fields); `signals` are those the loop reads.

        Raises
        ------
        InputError
            Naming the artifact and the key."""
        signal = f.text("signal")
        if signal not in signals:
            raise f.fail("signal", f"{signal!r} is not a signal the loop reads ({', '.join(signals)})")
        bounds = []
        for key in ("low", "high"):
            f.raw(key)  # null (open) must still be written
            bounds.append(f.number(key) if f.has(key) else None)
        low, high = bounds
        if low is None and high is None:
            raise f.fail("low", "a regime needs a low or a high bound (both null: every sample)")
        if low is not None and high is not None and low > high:
            raise f.fail("high", f"must be >= low ({low:g}), got {high:g}")
        return cls(signal, low, high, f.integer("hold", 0, MAX_HOLD), f.number("g", lo=0.0, hi=g_max, above=True),
                   f.raw("evidence", None))

    def mapped(self, g: Callable[[float], float], low: Callable[[float], float],
               high: Callable[[float], float]) -> "Regime":
        """The same regime with its threshold through `g` and its bounds through `low` and
        `high` (float32, or a unit's counts, each rounded the way that keeps the rule)."""
        return replace(self, g=g(self.g), low=None if self.low is None else low(self.low),
                       high=None if self.high is None else high(self.high))
