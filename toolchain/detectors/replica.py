"""The saturating controller replica (detector kind "saturating"), defined here whole: its
parameters (Replica), its batch residuals and its per-sample reference (ReplicaStep); its C is
templates/loops/replica.c.j2. The replica is the controller's law run beside it, which knows its
command saturates, resynchronizes after an episode by a fixed table of time-varying gains, and
judges what lies beyond the command's rounding."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .base import LoopState
from .kalman import BOOT_SCALE, MAX_BOOT, SteadyStateFilter, time_varying_start

__all__ = ["FRAGMENT", "MAX_RESYNC", "RESET_SCALE", "RESYNC_TOLERANCE", "Replica", "ReplicaStep", "resync_schedule",
           "rounding_deadbanded", "saturating_residuals", "saturating_residuals_batch"]

FRAGMENT = "replica.c.j2"  # its C in templates/loops/: state fields, constants and functions


@dataclass(frozen=True)
class Replica:
    """A controller replica that knows its command saturates at command_limits. Its judged
    residual is the raw one less rounding_deadband toward 0: what the command's integer rounding
    explains (0: not used)."""

    command_limits: tuple[float, float]
    rounding_deadband: float = 0.0

    @classmethod
    def from_fields(cls, d: Any) -> "Replica | None":
        """A detector's replica from its calibration.json entry (`d`: a schema.Fields of it),
        checked; None for a plant loop (no command_limits).

        Raises
        ------
        InputError
            Naming the artifact and the key."""
        limits = None
        if d.has("command_limits"):
            limits = d.array("command_limits", (2,))
            if not limits[0] < limits[1]:
                raise d.fail("command_limits", f"must be [low, high] with low < high, got {limits.tolist()}")
        deadband = 0.0
        if d.has("rounding_deadband"):
            deadband = d.number("rounding_deadband", lo=0.0)
            if deadband and limits is None:
                raise d.fail("rounding_deadband", "needs command_limits")
        return cls((float(limits[0]), float(limits[1])), float(deadband)) if limits is not None else None

    @staticmethod
    def json_fields(replica: "Replica | None") -> dict[str, Any]:
        """calibration.json's command_limits (None: no replica) and rounding_deadband (where used)."""
        out: dict[str, Any] = {"command_limits": list(replica.command_limits) if replica else None}
        if replica and replica.rounding_deadband:
            out["rounding_deadband"] = replica.rounding_deadband
            out["rounding_deadband_form"] = ("the residual (before the resynchronization's scaling) less this toward "
                                             "0, 0 within it, is what the power judges; the filter learns from the raw one")
        return out

    def mapped(self, value: Callable[[float], float]) -> "Replica":
        """The same replica with its levels through `value` (float32, or the command's counts)."""
        lo, hi = self.command_limits
        return Replica((value(lo), value(hi)), value(self.rounding_deadband))


RESET_SCALE = BOOT_SCALE  # after a saturation the controller state covariance restarts at RESET_SCALE R I
RESYNC_TOLERANCE = 1.01  # ... and the filter is steady again when its next innovation variance is within 1 %
MAX_RESYNC = MAX_BOOT  # samples the time-varying filter may take to get there


def resync_schedule(A, C, Q, R: float, sigma_ss: float, name: str = "controller") -> tuple[np.ndarray, np.ndarray]:
    """The gains and innovation variances Sigma_j of the time-varying filter after a saturation,
    and at the IDS's start: the filter from an unknown state (kalman.time_varying_start, one
    output), sample j's gain P C' / Sigma_j, until the next innovation variance is within
    RESYNC_TOLERANCE of the steady one. P never depends on the data, so the detector and the
    generated ECU (codegen.config) read one table, and the ECU needs no division."""
    gains, sigmas = time_varying_start(A, np.atleast_2d(np.asarray(C, float)), Q, [[R]], [[sigma_ss]], name=name,
                                       tolerance=RESYNC_TOLERANCE)
    return gains[:, :, 0], sigmas[:, 0, 0]


def saturating_residuals(f: SteadyStateFilter, e: np.ndarray, u: np.ndarray, limits: tuple[float, float],
                         lost: np.ndarray | None = None) -> np.ndarray:
    """Controller residuals that know the command saturates.

    While the command sits at a limit, the law's prediction is clamped to it (no residual when
    the law asks for at least that much) and the state runs on by the law alone, as the
    controller's integrator does. The anti-windup moved the real state meanwhile, by an amount
    the linear law does not know: at the first sample after saturation the state covariance is
    reset to "unknown" and the filter runs time-varying (resync_schedule) until it is back at its
    steady state, each residual scaled by sqrt(Sigma_ss / Sigma_j) so that its power stays
    chi-square. (A plain resynchronization to one command would inherit that command's rounding
    error as a lasting offset.) One run: saturating_residuals_batch with a batch of one."""
    e = np.asarray(e, float)
    e = e[:, None] if e.ndim == 1 else e  # (N, m): an LQG controller reads several signals
    return saturating_residuals_batch(f, e[None], np.asarray(u, float).ravel()[None], limits, 0.0,
                                      None if lost is None else np.asarray(lost, bool)[None])[0]


def rounding_deadbanded(r: np.ndarray, deadband: float) -> np.ndarray:
    """r less `deadband` toward 0 (0 within it): what rounding cannot explain."""
    if not deadband:
        return r
    return np.sign(r) * np.maximum(np.abs(r) - deadband, 0.0)


def saturating_residuals_batch(f: SteadyStateFilter, e: np.ndarray, u: np.ndarray,
                               limits: tuple[float, float], deadband: float = 0.0,
                               lost: np.ndarray | None = None) -> np.ndarray:
    """saturating_residuals of B runs of equal length: e (B, N, m), u (B, N) -> (B, N, 1). A
    per-sample recursion (the clamp is nonlinear), vectorized over the runs with masks; stacked
    matmul does each run's products exactly as one run's would. deadband > 0: the residuals
    returned are rounding_deadbanded (before any scaling); the filter learns from the raw ones.
    lost (B, N): where the replica coasts (a signal it reads missing): residual 0, the state runs
    on by the law, and it resynchronizes after, as after a saturation; until then its state is
    unknown, and a command at its limit is not judged (residual 0)."""
    lo, hi = limits
    db = lambda r: rounding_deadbanded(r, deadband)  # noqa: E731
    e, u = np.asarray(e, float), np.asarray(u, float)
    A, B, C, D = f.A, f.B, f.C[0], f.D[0]
    sigma_ss = float(f.Sigma[0, 0])
    runs, n_samples = u.shape
    x = np.zeros((runs, A.shape[0], 1))
    schedule = None
    j = np.full(runs, -1)  # -1: steady state (gain f.K); else sample j of the resynchronization
    # the replica starts as after a saturation: its state unknown until it resynchronized
    saturated = np.ones(runs, bool)
    coasted = np.ones(runs, bool)  # a coast since the last resynchronization began
    out = np.empty((runs, n_samples))
    steady_gain = f.K[:, 0][None, :, None]
    lost = np.zeros(u.shape, bool) if lost is None else np.asarray(lost, bool)
    limited = ((u <= lo) | (u >= hi) | lost).any(axis=0).tolist()
    all_steady = False  # no run saturated or resynchronizing: the common case, without masks
    for k in range(n_samples):
        if k:
            x = np.matmul(A, x) + np.matmul(B, e[:, k - 1, :, None])
        pred = np.matmul(C, x)[:, 0] + np.matmul(D, e[:, k, :, None])[:, 0]
        if all_steady and not limited[k]:
            r = u[:, k] - pred
            out[:, k] = db(r)
            x = x + steady_gain * r[:, None, None]
            continue
        at_limit = (u[:, k] <= lo) | (u[:, k] >= hi)
        held = at_limit | lost[:, k]  # the state runs on by the law alone
        back = ~held & saturated
        if back.any() and schedule is None:
            schedule = resync_schedule(A, C, f.Q, float(f.R[0, 0]), sigma_ss)
        j = np.where(back, 0, j)
        saturated = (saturated | held) & ~back
        r = u[:, k] - pred
        resyncing = ~held & (j >= 0)
        if resyncing.any():
            gains, sigmas = schedule
            jj = np.maximum(j, 0)
            gain = np.where(resyncing[:, None, None], gains[jj][:, :, None], steady_gain)
            scale = np.where(resyncing, np.sqrt(sigma_ss / sigmas[jj]), 1.0)
            out[:, k] = np.where(resyncing, db(r) * scale, db(r))
            j = np.where(resyncing, np.where(j + 1 < len(gains), j + 1, -1), j)
        else:
            gain = steady_gain
            out[:, k] = db(r)
        x = np.where(held[:, None, None], x, x + gain * r[:, None, None])
        out[:, k] = np.where(at_limit, db(u[:, k] - np.minimum(np.maximum(pred, lo), hi)), out[:, k])
        out[:, k] = np.where(lost[:, k] | at_limit & coasted, 0.0, out[:, k])  # coasting, or its state unknown
        coasted = (coasted | lost[:, k]) & ~back
        all_steady = not saturated.any() and bool((j < 0).all())
    return out[:, :, None]


class ReplicaStep:
    """The reference's saturating controller replica (templates/loops/replica.c.j2)."""
    def _replica_prediction(self, lp, st: LoopState, s: list):
        """The command the controller sends now, as its replica predicts it: the time update and
        the output row of _saturating, limited to the command's range."""
        a = self.a
        _, pred = self._replica_output(lp, st, self._u(lp, s))
        lo, hi = (a.value(v) for v in lp.replica.command_limits)
        pred = lo if pred < lo else hi if pred > hi else pred
        return a.sub(pred, a.neg(a.value(lp.offset[0])))

    def _replica_output(self, lp, st: LoopState, e: list) -> tuple[list, object]:
        """(the replica's time-updated state, its command less the offset for error e): what its
        step compares with the measured command and what stands in for a lost one."""
        w = self._state_width(lp)
        x = self._matvec(lp.A, st.x, lp.B, st.v_prev, w)
        return x, self._row(self._terms(lp.D[0], e), self._terms(lp.C[0], x), width=w)

    def _saturating(self, lp, st: LoopState, s: list, learn: bool):
        """The controller replica; after a saturation episode sample j of the resynchronization
        uses the table's gain and power weight (detectors.replica.resync_schedule), then the steady filter."""
        a = self.a
        e, y = self._u(lp, s), s[lp.output]
        w = self._state_width(lp)
        st.x, pred = self._replica_output(lp, st, e)
        st.v_prev = e
        y = a.sub(y, a.value(lp.offset[0]))
        lo, hi = (a.value(v) for v in lp.replica.command_limits)
        if y <= lo or y >= hi:
            r = a.sub(y, lo if pred < lo else hi if pred > hi else pred)
            st.saturated = True
            if st.coasted:  # after a coast the law's state is unknown: a command at its limit is not judged
                return self._power(lp, [a.zero])
            return self._power(lp, [a.shrink(r, a.value(lp.replica.rounding_deadband))])
        if st.saturated:
            st.resync, st.saturated, st.coasted = 0, False, False
        r = a.sub(y, pred)
        if w is not None:  # the update takes the residual unsaturated: after a windup it is thousands of counts
            r_state = a.row_end(y - pred, w)
            r = a.row_end(r_state)
        else:
            r_state = r
        j = st.resync
        if learn:
            st.x = self._update(st.x, lp.K if j is None else lp.sched_K[j][:, None], [r_state], w)
            if j is not None:
                st.resync = j + 1 if j + 1 < len(lp.sched_K) else None
        deadband = lp.replica.rounding_deadband
        return self._power(lp, [a.shrink(r_state, a.value(deadband)) if deadband else r_state], j)
