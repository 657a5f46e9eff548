"""Every loop's filter in the reference (templates/loops/filter.c.j2): its state, input u and
v, residual, measurement update, matched window and residual power."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import Loop

__all__ = ["FilterSteps", "LoopState", "deferred"]


@dataclass
class LoopState:
    """One copy of a loop's filter state (ids.h's ids_loop_<name>_t)."""

    x: list
    v_prev: list
    x0: list = field(default_factory=list)  # scheduled: the nominal fixed-B filter
    u0_prev: list = field(default_factory=list)
    last_loaded: int | None = None
    in_context: bool = False
    cancelled: bool = False
    since: int = 0
    rr_hist: list = field(default_factory=list)
    c_hist: list = field(default_factory=list)
    resync: int | None = None  # saturating: the sample of the resynchronization table; None = steady
    saturated: bool = False
    r_sign: int = 0  # scheduled: load_sign * the last residual >= 0 (1: it points the load's way)
    since_saturated: int = 0xFFFF  # scheduled with guard: samples since the input was at a limit under load
    window: list = field(default_factory=list)  # the last window - 1 powers, oldest first
    r_hist: list = field(default_factory=list)  # matched window: the last window - 1 residuals, oldest first
    power: object = None  # the last statistic (of this copy: the output has the first copy's)
    threshold: object = None  # ... and the threshold it was judged against


def deferred(st: LoopState) -> bool:
    """An alarm of this copy is the confirming copy's to decide: its residual points the load's
    way and the load episode stands (Detector._judged_batch)."""
    return bool(st.r_sign) and not (st.in_context and st.cancelled)


class FilterSteps:
    """The filter operations every loop kind shares."""

    def _new_state(self, lp: Loop) -> LoopState:
        z = self.a.zero
        summed = lp.window - 1 if not lp.window_weights else 0
        st = LoopState([z] * lp.n, [z] * lp.m, window=[self.a.power_value(0.0)] * summed,
                        r_hist=[z] * (len(lp.window_weights) - 1 if lp.window_weights else 0))
        if lp.kind == "scheduled":
            st.x0, st.u0_prev = [z] * lp.n, [z] * (1 if lp.error_input else len(lp.inputs))
        return st

    def _u(self, lp: Loop, s: list) -> list:
        if lp.error_input:
            return [self.a.sub(s[lp.inputs[0]], s[lp.inputs[1]])]
        return [s[i] for i in lp.inputs]

    def _v(self, lp: Loop, u: list, c) -> list:
        a = self.a
        if lp.input_form == "scaled":
            scale = self._row([(1, lp.slope, c)] if lp.slope != 0 and self.c(lp.slope) is not None else [],
                              [(1, None, a.value(lp.intercept))])
            return [a.scale_input(ui, scale, lp.scale_shift) for ui in u]
        if lp.input_form == "additive":
            return u + [c]
        return u

    def _residual(self, lp: Loop, x: list, v: list, y: list, D=None) -> list:
        a = self.a
        D = lp.D if D is None else D
        return [self._row([(1, None, yi), (-1, None, a.value(lp.offset[i]))], self._terms(D[i], v, -1),
                          self._terms(lp.C[i], x, -1)) for i, yi in enumerate(y)]

    def _update(self, x: list, gain, r: list, width: int | None = None) -> list:
        """x_j + sum_i gain[j, i] r_i, one row per state (the zero gains left out, as in the C)."""
        return [self._row([(1, None, xj)], self._terms(np.asarray(gain)[j], r), width=width) for j, xj in enumerate(x)]

    def _power(self, lp: Loop, r: list, resync: int | None = None):
        """r' Sigma^-1 r: one output in float32 as r^2 Sigma^-1; else |W r|^2 (W' W = Sigma^-1;
        fixed point always: t = W r counts sigma / 256). `resync`: the saturating loop's table."""
        a = self.a
        if lp.whiten is None:
            return a.power(r[0], lp.sigma_inv[0, 0] if resync is None else lp.sched_sinv[resync])
        W = lp.whiten if resync is None else np.array([[lp.sched_W[resync]]])
        t = self._matvec(W, r)
        z = a.square(t[0])
        for ti in t[1:]:
            z = a.power_add(z, a.square(ti))
        return z

    def _matched(self, lp: Loop, st: LoopState, r):
        """The matched window's residual w . [r(k - W + 1) .. r(k)], oldest first; r joins the history."""
        m = self._row(self._terms(np.asarray(lp.window_weights, dtype=np.float32), st.r_hist + [r]))
        st.r_hist = st.r_hist[1:] + [r]
        return m

    def _state_width(self, lp: Loop) -> int | None:
        """A fixed-point controller replica keeps its state in int32 (its integrator winds up)."""
        return lp.state_width if self.a.name == "fixed" and lp.state_width != self.cfg.width else None
