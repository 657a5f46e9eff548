"""A scheduled loop's load context in the reference (templates/loops/scheduled.c.j2): the
causal form of Detector.load_context_parts, decided at sample k with the context up to k + lead."""

from __future__ import annotations

from ..config import Loop
from .filter import LoopState

__all__ = ["ScheduledStep"]


class ScheduledStep:
    """The reference's load context of a scheduled loop (templates/loops/scheduled.c.j2)."""
    def _load_context(self, lp: Loop, st: LoopState, u: list, y, c, k: int, raw_ahead: list, learn: bool,
                      lead: int) -> bool:
        """Detector.load_context, decided causally at sample k with c known up to k + lead."""
        a = self.a
        st.x0 = self._matvec(lp.A, st.x0, lp.nominal_B, st.u0_prev)
        r0 = self._residual(lp, st.x0, u, y, lp.nominal_D)
        if learn:
            st.x0 = self._update(st.x0, lp.K, r0)
        st.u0_prev = u
        if raw_ahead[0]:
            st.last_loaded = k
        context = (st.last_loaded is not None and k - st.last_loaded <= lp.schedule.hold) or any(raw_ahead[: lead + 1])
        rr = a.neg(r0[0]) if lp.schedule.load_sign < 0 else r0[0]  # the direction rules: one output only
        level = a.value(lp.level)
        w = lp.schedule.change_window
        opposing, restoring = bool(rr < a.neg(level)), False
        if w and len(st.rr_hist) >= w:
            change = a.sub(rr, st.rr_hist[-w])
            rising = bool(a.sub(c, st.c_hist[-w]) > a.value(lp.schedule.c0))
            opposing = opposing or (bool(change < a.neg(level)) and rising)
            restoring = bool(change > level)
        st.rr_hist.append(rr)
        st.c_hist.append(c)
        if len(st.rr_hist) > w:
            st.rr_hist.pop(0)
            st.c_hist.pop(0)
        if not lp.schedule.load_sign:
            st.in_context = context
            return context
        if context and not st.in_context:
            st.cancelled = False
        st.in_context = context
        if not context:
            return False
        if opposing:
            st.cancelled, st.since = True, k
        elif st.cancelled and ((restoring and rr >= a.neg(level)) or k - st.since > lp.schedule.hold):
            st.cancelled = False
        return not st.cancelled
