"""A loop's sample with a value missing in the reference (templates/loops/coast.c.j2)."""

from __future__ import annotations

from ..config import Loop
from .filter import LoopState

__all__ = ["CoastStep"]


class CoastStep:
    """The reference's step for a sample a loop cannot use (templates/loops/coast.c.j2)."""
    def _coast(self, lp: Loop, st: LoopState, s: list, c):
        """A sample where a signal the loop reads is missing: the time update, nothing learned
        (a matched window's history takes a zero residual). The next time update takes the input
        as known now, the missing values held at their last valid ones: the ECUs that lost the
        frame hold it too, and a stale input at a step would itself raise the next residual. The
        controller replica's state is then unknown (the controller may have seen the sample): it
        resynchronizes as after a saturation."""
        a = self.a
        if lp.kind == "saturating":
            st.saturated = True
        if lp.window_weights:
            st.r_hist = st.r_hist[1:] + [a.zero]
        st.x = self._matvec(lp.A, st.x, None if lp.on_context else lp.B, st.v_prev, self._state_width(lp))
        if lp.on_context:
            return a.zero
        u = self._u(lp, s)
        if lp.kind == "saturating":
            st.v_prev = u
        elif lp.kind == "scheduled":
            st.since_saturated = min(st.since_saturated + 1, 0xFFFF)
            st.x0 = self._matvec(lp.A, st.x0, lp.nominal_B, st.u0_prev)
            st.u0_prev = u
            st.rr_hist.append(st.rr_hist[-1] if st.rr_hist else a.zero)
            st.c_hist.append(st.c_hist[-1] if st.c_hist else a.zero)
            if len(st.rr_hist) > lp.schedule.change_window:
                st.rr_hist.pop(0)
                st.c_hist.pop(0)
            loaded = st.in_context and not (lp.schedule.load_sign and st.cancelled)
            st.v_prev = self._v(lp, u, c if loaded else a.zero)
        else:
            st.v_prev = self._v(lp, u, c)
        return a.zero
