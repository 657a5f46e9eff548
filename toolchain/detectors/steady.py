"""The steady filter (kind "steady", with its input models: fixed B, B(c), c as an input, a
disturbance state): its filter is kalman.SteadyStateFilter in batch; its per-sample step here
(templates/loops/steady.c.j2), which the scheduled filter shares, its options in branches."""

from __future__ import annotations

from .base import LoopState

__all__ = ["FRAGMENT", "SteadyStep"]

FRAGMENT = "steady.c.j2"  # its C in templates/loops/: its step (the scheduled filter's too)


class SteadyStep:
    """The reference's step of a steady or scheduled filter (templates/loops/steady.c.j2)."""
    def _filter(self, lp, st: LoopState, s: list, c, k: int, raw_ahead: list, learn: bool, lead: int):
        a = self.a
        j = st.boot  # sample j of the start, or None: steady
        if lp.on_context:  # d = x - xc: d+ = A d, r = c - C d (config.on_context_model)
            st.x = self._matvec(lp.A, st.x)
            r = [self._row([(1, None, c)], self._terms(lp.C[0], st.x, -1))]
            if learn:
                st.x = self._update(st.x, self._gain(lp, st, lp.K), r)
            return self._power(lp, self._started(lp, j, r))
        u, y = self._u(lp, s), [s[o] for o in lp.outputs]
        loaded = False
        if lp.kind == "scheduled":
            kick = self._kicked(lp, st, u)  # before the load context moves u0_prev on
            loaded = self._load_context(lp, st, u, y, c, k, raw_ahead, learn, lead)
            self._age_guard(lp, st, u, loaded, kick)
        v = self._v(lp, u, c if (lp.kind != "scheduled" or loaded) else a.zero)
        st.x = self._matvec(lp.A, st.x, lp.B, st.v_prev)
        r = self._residual(lp, st.x, v, y)
        if learn:
            st.x = self._update(st.x, self._gain(lp, st, lp.K_load if loaded else lp.K), r)
        st.v_prev = v
        if j is not None:  # the start: on the steady scale, whatever the context
            r = self._started(lp, j, r)
        elif loaded:
            r = self._matvec(lp.to_nominal, r)
        if lp.kind == "scheduled":
            st.r_sign = int((a.neg(r[0]) if lp.schedule.load_sign < 0 else r[0]) >= a.zero)
        if lp.window_weights:
            r = [self._matched(lp, st, r[0])]
        return self._power(lp, r)
