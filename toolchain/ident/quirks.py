"""What real logs carry besides the plant, found before anything is fitted to them.

A measured log has glitches that no model of the plant explains: values outside what the signal
can physically take (a supply of 12.24 V does not give -17 V), isolated spikes (one sample off
and straight back), sensors stuck at one value while their loop's input moves, and counters that
wrap. The first two are not measurements: those samples are excluded, marked missing and filled
as a lost frame is (`logs.fill_missing`), and the report says which and where. A log where more
than MAX_EXCLUDED_SHARE of a signal's samples are such is refused: that is no longer a few
outliers but a signal that is not what the system description says. Stuck values and wraps are
reported, not changed: they may be real (a motor at rest, a counter the model reads as such).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from ..artifacts import display_path
from ..errors import NumericalError
from ..logs import fill_missing

__all__ = ["MAX_EXCLUDED_SHARE", "SCALE_SAMPLES", "SPIKE_SHARE", "SPIKE_Z", "STUCK_MIN_SAMPLES", "WRAP_SHARE", "Quirk",
           "find_quirks", "screened", "spikes"]

SPIKE_Z = 10.0  # robust sigmas of the departure from the neighbours' mean that make a spike ...
SPIKE_SHARE = 0.25  # ... and at least this share of the signal's spread (smaller ones are dynamics or noise)
MAX_EXCLUDED_SHARE = 0.01  # beyond this share of excluded samples a signal is refused
STUCK_MIN_SAMPLES = 100  # a run of one value at least this long (and 5 % of the log) is reported
WRAP_SHARE = 0.9  # a one-sample jump over this share of the signal's range that stays: a wrap
# the robust scales (median, MAD, the 1 % and 99 % quantiles) of a longer signal come from every
# k-th sample, this many at least: their relative standard error is then about 0.3 %, and a
# threshold at 10 robust sigmas does not move a spike across it
SCALE_SAMPLES = 200_000


@dataclass(frozen=True)
class Quirk:
    """A run of implausible samples of one signal (out of range, spike, stuck, wrap) found in a
    log, and whether the fits excluded them.
    """

    signal: str
    kind: str  # "out of range", "spike", "stuck", "wrap"
    samples: np.ndarray  # rows of the log's sample table
    excluded: bool  # marked missing and filled for the fits

    def line(self, log) -> str:
        """The quirk as identify reports it, with the times of its first samples in `log`."""
        t = log.samples["t"].to_numpy(float)[self.samples]
        shown = ", ".join(f"{x:.3f}" for x in t[:5]) + (", ..." if len(t) > 5 else "")
        what = {"out of range": f"{len(t)} values outside its range",
                "spike": f"{len(t)} isolated spikes", "stuck": f"stuck for {len(t)} samples while its input moved",
                "wrap": f"{len(t)} one-sample jumps across its range (a counter wrap or reset?)"}[self.kind]
        return (f"{display_path(log.source)}: {self.signal}: {what} at t = {shown} s"
                + ("; excluded from the fits (filled as lost frames)" if self.excluded else "; kept"))


def spikes(x: np.ndarray) -> np.ndarray:
    """Rows where the value leaves its neighbours' mean by more than SPIKE_Z robust sigmas of
    that departure and comes straight back (the neighbours closer to each other than to it)."""
    if len(x) < 5:
        return np.zeros(0, int)
    d = x[1:-1] - 0.5 * (x[:-2] + x[2:])
    ds = _strided(d)
    sigma = 1.4826 * float(np.median(np.abs(ds - np.median(ds))))
    if sigma == 0.0:  # a signal that mostly holds: the departures of the samples that move
        moving = ds[ds != 0.0]
        sigma = 1.4826 * float(np.median(np.abs(moving))) if moving.size else 0.0
    if sigma == 0.0:
        return np.zeros(0, int)
    back = np.abs(x[2:] - x[:-2])
    big = (np.abs(d) > SPIKE_Z * sigma) & (np.abs(d) > SPIKE_SHARE * _spread(x))
    return np.flatnonzero(big & (back < 0.5 * np.abs(d))) + 1


def _spread(x: np.ndarray) -> float:
    """The span of the signal's values but its outer 1 % on each side."""
    lo, hi = np.quantile(_strided(x), [0.01, 0.99])
    return float(hi - lo)


def _strided(x: np.ndarray) -> np.ndarray:
    """Every k-th value of x, SCALE_SAMPLES of them at least (all of a shorter x): what its
    robust scales are read from."""
    return x[::max(1, len(x) // SCALE_SAMPLES)]


def _pulses(u: np.ndarray) -> np.ndarray:
    """Rows 1..n-2 where an input leaves and comes back in one sample: what a plant's output may
    answer with a spike of its own."""
    d = u[1:-1] - 0.5 * (u[:-2] + u[2:])
    return (d != 0.0) & (np.abs(u[2:] - u[:-2]) < np.abs(d))


def _runs(x: np.ndarray, at_least: float = 0) -> list[tuple[int, int]]:
    """The [start, stop) rows over which x holds one value, of at least `at_least` rows."""
    edges = np.flatnonzero(np.diff(x) != 0.0) + 1
    bounds = np.concatenate([[0], edges, [len(x)]])
    long = np.flatnonzero(np.diff(bounds) >= at_least)
    return [(int(bounds[i]), int(bounds[i + 1])) for i in long]


def find_quirks(system, log) -> list[Quirk]:
    """Each signal's glitches in one log (see the module's docstring)."""
    out: list[Quirk] = []
    table = log.samples
    n = len(table)
    measured = set(system.roles.plant_outputs) | set(system.roles.context)
    inputs_of = {o: [i for lp in system.loops.values() if o in lp.outputs for i in lp.inputs if i in table]
                 for o in measured}
    answered = {}  # per input, the rows its output may answer: its steps and pulses, computed once
    for name in (n_ for n_ in system.signals if n_ in table):
        x = table[name].to_numpy(float)
        rng = system.signals[name].valid_range
        outside = np.flatnonzero((x < rng[0]) | (x > rng[1])) if rng else np.zeros(0, int)
        if outside.size:
            out.append(Quirk(name, "out of range", outside, True))
        inside = x.copy()
        if outside.size:  # spikes judged among the values the signal can take
            inside[outside] = np.nan
            inside = pd.Series(inside).interpolate(limit_direction="both").to_numpy()
        spiked = np.zeros(0, int)
        if name in measured:  # a command's pulse may be the excitation; a sensor's is not, unless it follows one
            spiked = np.setdiff1d(spikes(inside), outside)
            moved = np.zeros(n, bool)
            for i in inputs_of.get(name, []):
                if i not in answered:
                    u = table[i].to_numpy(float)
                    rows = np.zeros(n, bool)
                    rows[1:] = np.abs(np.diff(u)) > SPIKE_SHARE * _spread(u)  # a step the output may answer fast
                    rows[1:-1] |= _pulses(u)
                    answered[i] = rows
                moved |= answered[i]
            explained = moved | np.roll(moved, 1) | np.roll(moved, -1)
            spiked = spiked[~explained[spiked]]
        if spiked.size:
            out.append(Quirk(name, "spike", spiked, True))
        if rng and name in measured:  # a sensor's counter wraps; a command steps across its range
            step = np.abs(np.diff(inside))
            jumps = np.setdiff1d(np.flatnonzero(step > WRAP_SHARE * (rng[1] - rng[0])) + 1, spiked)
            if jumps.size:
                out.append(Quirk(name, "wrap", jumps, False))
        if name in measured and inputs_of.get(name):
            for a, b in _runs(x, max(STUCK_MIN_SAMPLES, 0.05 * n)):
                moved = any(np.count_nonzero(np.diff(table[i].to_numpy(float)[a:b])) >= 5 for i in inputs_of[name])
                if moved:
                    out.append(Quirk(name, "stuck", np.arange(a, b), False))
    return out


def screened(system, log) -> tuple["object", list[Quirk]]:
    """The log with its excluded samples marked missing and filled, and its quirks; refuses a
    signal with more than MAX_EXCLUDED_SHARE of its samples excluded."""
    quirks = find_quirks(system, log)
    excluded: dict[str, np.ndarray] = {}
    for q in quirks:
        if q.excluded:
            excluded[q.signal] = np.union1d(excluded.get(q.signal, np.zeros(0, int)), q.samples)
    if not excluded:
        return log, quirks
    n = len(log.samples)
    for name, rows in excluded.items():
        if len(rows) > MAX_EXCLUDED_SHARE * n:
            kinds = " and ".join(sorted({q.kind for q in quirks if q.signal == name and q.excluded}))
            first = float(log.samples["t"].iloc[int(rows[0])])
            raise NumericalError(log.source, f"signal {name!r}: {len(rows)} of {n} samples ({len(rows) / n:.1%}) "
                                             f"are {kinds} (first at t = {first:.3f} s), more than the "
                                             f"{MAX_EXCLUDED_SHARE:.0%} a fit can leave out: not the signal the "
                                             "system description says (its range, its column?)")
    samples = log.samples.copy()
    missing = (log.missing.copy() if log.missing is not None
               else pd.DataFrame(False, index=samples.index, columns=[c for c in samples.columns if c in system.signals]))
    for name, rows in excluded.items():
        column = samples[name].to_numpy(float).copy()
        column[rows] = np.nan
        samples[name] = fill_missing(system, name, pd.Series(column, index=samples.index)).bfill()
        missing.iloc[rows, missing.columns.get_loc(name)] = True
    return replace(log, samples=samples, missing=missing), quirks
