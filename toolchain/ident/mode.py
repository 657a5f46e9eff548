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

from dataclasses import dataclass

import numpy as np

CLOSED_LOOP_RATIO = 0.5  # residual RMS over the increments' RMS below this: the error explains the command
MIN_ROWS = 50  # fewer unsaturated moving samples than this cannot decide


@dataclass(frozen=True)
class LoopMode:
    closed: bool
    why: str


def loop_mode(system, log) -> LoopMode:
    """The log's loop mode (`log.mode`, when the user gave --open-loop / --closed-loop, decides)."""
    forced = getattr(log, "mode", None)
    if forced is not None:
        return LoopMode(forced == "closed", f"{forced} loop, as given on the command line")
    setpoint = system.roles.setpoint
    t = log.samples
    if setpoint is None or setpoint not in t.columns:
        return LoopMode(False, "no setpoint column")
    law = [lp for lp in system.loops.values() if lp.kind == "controller" and lp.tracking_error and len(lp.outputs) == 1]
    if not law or any(n not in t.columns for n in (*law[0].inputs, law[0].outputs[0])):
        return LoopMode(True, "a setpoint column (no controller law to test the command against)")
    r_name, y_name = law[0].inputs
    e = (t[r_name] - t[y_name]).to_numpy(float)
    u = t[law[0].outputs[0]].to_numpy(float)
    du = np.diff(u)
    rows = np.arange(3, len(u) - 1)  # du[k] = u[k+1] - u[k] against e[k+1], e[k], e[k-1], du[k-1]
    lo, hi = np.nanmin(u), np.nanmax(u)
    free = (u[rows + 1] > lo) & (u[rows + 1] < hi) & (u[rows] > lo) & (u[rows] < hi)
    rows = rows[free]
    target = du[rows]
    if len(rows) < MIN_ROWS or not np.any(target):
        return LoopMode(True, "a setpoint column; the command hardly moves off its limits, so the data cannot "
                              "tell (give --open-loop to say otherwise)")
    X = np.column_stack([e[rows + 1], e[rows], e[rows - 1], du[rows - 1], np.ones(len(rows))])
    theta, *_ = np.linalg.lstsq(X, target, rcond=None)
    ratio = float(np.sqrt(np.mean((target - X @ theta) ** 2)) / np.sqrt(np.mean(target ** 2)))
    if ratio < CLOSED_LOOP_RATIO:
        return LoopMode(True, f"closed loop: the tracking error explains the command's increments (residual "
                              f"{ratio:.0%} of their RMS, below {CLOSED_LOOP_RATIO:.0%})")
    return LoopMode(False, f"open loop despite its setpoint column: the tracking error leaves {ratio:.0%} of the "
                           f"command's increments unexplained (closed loop is below {CLOSED_LOOP_RATIO:.0%})")
