"""Open or closed loop, decided from the data, not from which columns a log has.

A log is closed loop where its command follows a causal law of the tracking error (setpoint
minus measured output): the controller is software, so its increments are explained by the
error's recent values (a PI's du = Kp de + Ki Ts e exactly, up to the command's rounding). On an
open-loop bench log the command is an excitation the error does not explain, even where a
setpoint column sits there (a supervisor idling at 0). The test compares, on the samples where
the command is off its limits, the residual of the increments regressed on e_k, e_{k-1}, e_{k-2}
and du_{k-1} with the increments themselves (holding the last command): closed loop where the
error explains most of them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

__all__ = ["CLOSED_LOOP_RATIO", "MIN_ROWS", "SEGMENT_SAMPLES", "LoopMode", "Segment", "loop_mode", "segments",
           "split_by_mode"]

CLOSED_LOOP_RATIO = 0.5  # residual RMS over the increments' RMS below this: the error explains the command
MIN_ROWS = 50  # fewer unsaturated moving samples than this cannot decide
SEGMENT_SAMPLES = 200  # a log is judged window by window: a bench may switch between excitation and controller


@dataclass(frozen=True)
class LoopMode:
    """Whether a log (or a stretch of it) runs in closed loop, and why the data say so."""

    closed: bool
    why: str


@dataclass(frozen=True)
class Segment:
    """A stretch of a log's sample table [start, stop) in one loop mode."""

    start: int  # row of the log's sample table
    stop: int
    closed: bool
    why: str


def loop_mode(system, log) -> LoopMode:
    """The log's loop mode, if one holds throughout (`log.mode`, when the user gave --open-loop or
    --closed-loop, decides); a log whose segments differ is "mixed" (closed False)."""
    parts = segments(system, log)
    if len(parts) == 1:
        return LoopMode(parts[0].closed, parts[0].why)
    return LoopMode(False, "mixed: " + "; ".join(f"samples {p.start}-{p.stop - 1} {'closed' if p.closed else 'open'}"
                                                  for p in parts))


def segments(system, log) -> list[Segment]:
    """The log's stretches of one loop mode, judged SEGMENT_SAMPLES at a time (a window the data
    cannot decide takes its neighbours' mode)."""
    n = len(log.samples)
    forced = getattr(log, "mode", None)
    if forced is not None:
        why = getattr(log, "mode_why", None) or f"{forced} loop, as given on the command line"
        return [Segment(0, n, forced == "closed", why)]
    setpoint = system.roles.setpoint
    t = log.samples
    if setpoint is None or setpoint not in t.columns:
        return [Segment(0, n, False, "no setpoint column")]
    law = [lp for lp in system.loops.values() if lp.kind == "controller" and lp.tracking_error and len(lp.outputs) == 1]
    if not law or any(c not in t.columns for c in (*law[0].inputs, law[0].outputs[0])):
        return [Segment(0, n, True, "a setpoint column (no controller law to test the command against)")]
    r_name, y_name = law[0].inputs
    e = (t[r_name] - t[y_name]).to_numpy(float)
    u = t[law[0].outputs[0]].to_numpy(float)
    bad = log.lost((r_name, y_name, law[0].outputs[0]))  # a lost frame: the controller may not have run there
    bad = np.zeros(n, bool) if bad is None else bad
    lo, hi = np.nanmin(u), np.nanmax(u)
    bounds = list(range(0, n, SEGMENT_SAMPLES))
    if len(bounds) > 1 and n - bounds[-1] < SEGMENT_SAMPLES // 2:
        bounds.pop()  # a short tail joins the window before
    windows = [(a, b) for a, b in zip(bounds, bounds[1:] + [n])]
    ratios = _unexplained_per_window(e, u, lo, hi, bad, windows)
    if all(r is None for r in ratios):
        return [Segment(0, n, True, "a setpoint column; the command hardly moves off its limits, so the data cannot "
                                    "tell (give --open-loop to say otherwise)")]
    decided = [r for r in ratios if r is not None]
    filled, last = [], decided[0]
    for r in ratios:
        last = r if r is not None else last
        filled.append(last)
    out: list[tuple[int, int, bool, list[float]]] = []
    for (a, b), r in zip(windows, filled):
        closed = r < CLOSED_LOOP_RATIO
        if out and out[-1][2] == closed:
            out[-1] = (out[-1][0], b, closed, out[-1][3] + [r])
        else:
            out.append((a, b, closed, [r]))
    parts = []
    for a, b, closed, rs in out:
        worst = max(rs) if closed else min(rs)
        parts.append(Segment(a, b, closed, (
            f"closed loop: the tracking error explains the command's increments (residual at most {worst:.0%} of "
            f"their RMS, below {CLOSED_LOOP_RATIO:.0%})") if closed else (
            f"open loop despite its setpoint column: the tracking error leaves at least "
            f"{worst:.0%} of the command's increments unexplained (closed loop is below {CLOSED_LOOP_RATIO:.0%})")))
    return parts


def _unexplained_per_window(e: np.ndarray, u: np.ndarray, lo: float, hi: float, bad: np.ndarray,
                            windows: list[tuple[int, int]]) -> list[float | None]:
    """Per [a, b) window: the share of the command's increments (RMS) that e_k, e_{k-1}, e_{k-2}
    and du_{k-1} leave unexplained, on the samples off the command's limits and clear of lost
    frames (`bad`: a signal of the law missing, its value filled); None where too few move.
    Every window's least squares at once: the rows of a window that do not count are zeroed
    (they add nothing to its normal equations), and the normal equations of all the windows are
    one batched matrix product (`_window_grams`)."""
    n = len(u)
    Z = np.zeros((7, n))  # the regressors X, the target du and the rows that count, one array
    X, target = Z[:5], Z[5]  # row k: du[k] = u[k+1] - u[k] against e[k+1], e[k], e[k-1], du[k-1], 1
    free = np.zeros(n, bool)
    if n >= 4:
        du = np.diff(u)
        X[0, 2:n - 1], X[1, 2:n - 1], X[2, 2:n - 1] = e[3:], e[2:n - 1], e[1:n - 2]
        X[3, 2:n - 1], X[4, 2:n - 1] = du[1:n - 2], 1.0
        target[2:n - 1] = du[2:]
        off_limits = (u > lo) & (u < hi)
        free[2:n - 1] = off_limits[3:] & off_limits[2:n - 1] & ~(bad[3:] | bad[2:n - 1] | bad[1:n - 2] | bad[:n - 3])
    first = np.zeros(n, bool)  # a window's own first 3 rows and last one do not count
    for a, b in windows:
        first[a:a + 3] = True
        first[max(b - 1, a):b] = True
    use = free & ~first
    Z[6] = use
    Z[:6] *= use
    products = _window_grams(Z, windows)  # [X; du; use] [X; du; use]' per window
    gram, cross, power, counts = products[:, :5, :5], products[:, :5, 5], products[:, 5, 5], products[:, 6, 6]
    theta = (np.linalg.pinv(gram) @ cross[..., None])[..., 0]
    # the residual's sum of squares from the normal equations: y'y - 2 theta'X'y + theta'G theta
    residual = power - 2 * np.einsum("wi,wi->w", theta, cross) + np.einsum("wi,wij,wj->w", theta, gram, theta)
    out: list[float | None] = []
    for w in range(len(windows)):
        ok = counts[w] >= MIN_ROWS and power[w] > 0
        out.append(float(np.sqrt(max(residual[w], 0.0) / power[w])) if ok else None)
    return out


def _window_grams(Z: np.ndarray, windows: list[tuple[int, int]]) -> np.ndarray:
    """Z[:, a:b] Z[:, a:b]' for every [a, b) window, as one batched product over the windows of
    equal length (all but a longer last one), where summing each product of rows window by
    window was a pass over the log per pair of rows."""
    out = np.empty((len(windows), len(Z), len(Z)))
    if not windows:
        return out
    length = windows[0][1] - windows[0][0]
    equal = next((w for w, (a, b) in enumerate(windows) if b - a != length), len(windows))
    stop = windows[equal - 1][1] if equal else windows[0][0]
    blocks = Z[:, windows[0][0]: stop].reshape(len(Z), equal, length).transpose(1, 0, 2)
    out[:equal] = blocks @ blocks.transpose(0, 2, 1)
    for w in range(equal, len(windows)):
        a, b = windows[w]
        out[w] = Z[:, a:b] @ Z[:, a:b].T
    return out


def split_by_mode(system, log, parts: list[Segment] | None = None) -> list:
    """The log with its loop mode decided once (mode and mode_why set), or, where the mode
    changes within it, its stretches of one mode as logs of their own. `parts`: its segments,
    when already computed."""
    parts = segments(system, log) if parts is None else parts
    if len(parts) == 1:
        return [replace(log, mode="closed" if parts[0].closed else "open", mode_why=parts[0].why)]
    return [replace(log, source=Path(f"{log.source}[samples {p.start}-{p.stop - 1}]"),
                    samples=log.samples.iloc[p.start:p.stop], frames=None,
                    missing=None if log.missing is None else log.missing.iloc[p.start:p.stop],
                    mode="closed" if p.closed else "open", mode_why=p.why)
            for p in parts]
