"""The saturating controller replica in the reference (templates/loops/replica.c.j2): the
per-sample form of detectors.replica.saturating_residuals_batch, and the command it predicts
for a lost command frame."""

from __future__ import annotations

from ..config import Loop
from .filter import LoopState

__all__ = ["ReplicaStep"]


class ReplicaStep:
    """The reference's saturating controller replica (templates/loops/replica.c.j2)."""
    def _replica_prediction(self, lp: Loop, st: LoopState, s: list):
        """The command the controller sends now, as its replica predicts it: the time update and
        the output row of _saturating, limited to the command's range."""
        a = self.a
        _, pred = self._replica_output(lp, st, self._u(lp, s))
        lo, hi = (a.value(v) for v in lp.replica.command_limits)
        pred = lo if pred < lo else hi if pred > hi else pred
        return a.sub(pred, a.neg(a.value(lp.offset[0])))

    def _replica_output(self, lp: Loop, st: LoopState, e: list) -> tuple[list, object]:
        """(the replica's time-updated state, its command less the offset for error e): what its
        step compares with the measured command and what stands in for a lost one."""
        w = self._state_width(lp)
        x = self._matvec(lp.A, st.x, lp.B, st.v_prev, w)
        return x, self._row(self._terms(lp.D[0], e), self._terms(lp.C[0], x), width=w)

    def _saturating(self, lp: Loop, st: LoopState, s: list, learn: bool):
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
            return self._power(lp, [a.shrink(r, a.value(lp.replica.rounding_deadband))])
        if st.saturated:
            st.resync, st.saturated = 0, False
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
