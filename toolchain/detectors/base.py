"""What every detector kind shares: the threshold a statistic is judged against, and the
per-sample reference's loop state, filter operations and coasting (templates/loops/filter.c.j2
and coast.c.j2). The reference's steps are mixins of codegen.reference.ReferenceIds: they use its
arithmetic (self.a: float32 or fixed point) and row helpers (self._row, self._terms,
self._matvec); `lp` is the ECU's loop configuration, codegen.config.Loop.

A parameter record is a value (frozen): a detector changes one by `dataclasses.replace`, so copies
of a detector never share a change.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np
import scipy.special

__all__ = ["MAX_HOLD", "MAX_LEAD", "MAX_WINDOW", "CoastStep", "FilterSteps", "LoopState", "Threshold", "deferred",
           "gaussian_threshold"]

# what the generated C's types hold: a calibration beyond them is refused, not truncated
MAX_WINDOW = 255  # a statistic's window, a change window, the localization window: uint8_t indices
MAX_HOLD = 65534  # a load context's hold and the saturation guard: uint16_t ages that saturate at 65535
MAX_LEAD = 7  # a scheduled loop's look-ahead (and its confirming copy's): one uint8_t of context bits


@dataclass(frozen=True)
class Threshold:
    """What the statistic is judged against: `g`, or, adaptive, g(c) = a max(c, c0) + g (never
    below the nominal threshold g). calibration.json's `threshold` (the adaptive form names g `b`)."""

    kind: str = "fixed"  # "fixed" | "adaptive"
    g: float = 0.0
    a: float = 0.0
    c0: float = 0.0

    @property
    def adaptive(self) -> bool:
        """Whether the threshold follows the context."""
        return self.kind == "adaptive"

    def values(self, c: np.ndarray | None, n: int) -> np.ndarray:
        """The threshold at each of n samples of context c (the fixed one without a context)."""
        if self.adaptive and c is not None:
            return self.a * np.maximum(c, self.c0) + self.g
        return np.full(n, self.g)

    def to_json(self, context: str | None = None) -> dict[str, Any]:
        """calibration.json's `threshold` (`context`: the signal an adaptive one follows)."""
        if not self.adaptive:
            return {"kind": "fixed", "g": self.g}
        return {"kind": "adaptive", "a": self.a, "b": self.g, "c0": self.c0, "form": "g = a * max(c, c0) + b",
                "context": context}

    @classmethod
    def from_fields(cls, thr: Any, g_max: float = np.inf) -> "Threshold":
        """The threshold of calibration.json's `threshold`, checked (`thr`: a schema.Fields of it):
        positive, at most g_max.

        Raises
        ------
        InputError
            Naming the artifact and the key."""
        if thr.text("kind", ("fixed", "adaptive")) == "fixed":
            return cls("fixed", thr.number("g", lo=0.0, hi=g_max, above=True))
        a, b, c0 = thr.number("a", lo=0.0), thr.number("b", hi=g_max), thr.number("c0")
        if not a * max(c0, 0.0) + b > 0:
            raise thr.fail("b", f"the threshold a max(c, c0) + b is {a * max(c0, 0.0) + b:g} at c0: it must be positive")
        return cls("adaptive", b, a, c0)

    def mapped(self, value: Callable[[float], float]) -> "Threshold":
        """The same threshold with its levels through `value` (float32, or a unit's counts); c0 is a context."""
        return replace(self, g=value(self.g), a=value(self.a), c0=value(self.c0))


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
    coasted: bool = False  # saturating: a coast since the last resynchronization began (the state is unknown)
    r_sign: int = 0  # scheduled: load_sign * the last residual >= 0 (1: it points the load's way)
    since_saturated: int = 0xFFFF  # scheduled with guard: samples since the input was at a limit under load
    window: list = field(default_factory=list)  # the last window - 1 powers, oldest first
    r_hist: list = field(default_factory=list)  # matched window: the last window - 1 residuals, oldest first
    boot: int | None = None  # steady, scheduled: sample j of the time-varying start (None: steady)
    power: object = None  # the last statistic (of this copy: the output has the first copy's)
    threshold: object = None  # ... and the threshold it was judged against
    regime_left: int = 0  # samples the loop's regime still holds (hold + 1 at a sample inside it; 0: outside)


def deferred(st: LoopState) -> bool:
    """An alarm of this copy is the confirming copy's to decide: its residual points the load's
    way and the load episode stands (Detector._judged_batch)."""
    return bool(st.r_sign) and not (st.in_context and st.cancelled)


class FilterSteps:
    """The filter operations every loop kind shares."""

    def _new_state(self, lp) -> LoopState:
        z = self.a.zero
        summed = lp.window - 1 if not lp.window_weights else 0
        st = LoopState([z] * lp.n, [z] * lp.m, window=[self.a.power_value(0.0)] * summed,
                        r_hist=[z] * (len(lp.window_weights) - 1 if lp.window_weights else 0))
        if lp.kind == "scheduled":
            st.x0, st.u0_prev = [z] * lp.n, [z] * (1 if lp.error_input else len(lp.inputs))
        if lp.kind == "saturating":  # the replica starts as after a saturation: its state unknown
            st.saturated = st.coasted = True
        if lp.kind != "saturating" and lp.boot_K is not None and len(lp.boot_K):
            st.boot = 0  # the filter starts from an unknown state (kalman.time_varying_start)
        return st

    def _gain(self, lp, st: LoopState, gain):
        """The gain of this sample's update: the start's while it lasts (its index moves on with
        each update), else `gain`."""
        j = st.boot
        if j is None:
            return gain
        st.boot = j + 1 if j + 1 < len(lp.boot_K) else None
        return lp.boot_K[j]

    def _started(self, lp, j: int | None, r: list) -> list:
        """A residual of the start's sample j on the steady scale (N_j r); r itself once steady."""
        return r if j is None else self._matvec(lp.boot_N[j], r)

    def _u(self, lp, s: list) -> list:
        if lp.error_input:
            return [self.a.sub(s[lp.inputs[0]], s[lp.inputs[1]])]
        return [s[i] for i in lp.inputs]

    def _v(self, lp, u: list, c) -> list:
        a = self.a
        if lp.input_form == "scaled":
            scale = self._row([(1, lp.slope, c)] if lp.slope != 0 and self.c(lp.slope) is not None else [],
                              [(1, None, a.value(lp.intercept))])
            return [a.scale_input(ui, scale, lp.scale_shift) for ui in u]
        if lp.input_form == "additive":
            return u + [c]
        return u

    def _residual(self, lp, x: list, v: list, y: list, D=None) -> list:
        a = self.a
        D = lp.D if D is None else D
        return [self._row([(1, None, yi), (-1, None, a.value(lp.offset[i]))], self._terms(D[i], v, -1),
                          self._terms(lp.C[i], x, -1)) for i, yi in enumerate(y)]

    def _update(self, x: list, gain, r: list, width: int | None = None) -> list:
        """x_j + sum_i gain[j, i] r_i, one row per state (the zero gains left out, as in the C)."""
        return [self._row([(1, None, xj)], self._terms(np.asarray(gain)[j], r), width=width) for j, xj in enumerate(x)]

    def _power(self, lp, r: list, resync: int | None = None):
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

    def _matched(self, lp, st: LoopState, r):
        """The matched window's residual w . [r(k - W + 1) .. r(k)], oldest first; r joins the history."""
        m = self._row(self._terms(np.asarray(lp.window_weights, dtype=np.float32), st.r_hist + [r]))
        st.r_hist = st.r_hist[1:] + [r]
        return m

    def _state_width(self, lp) -> int | None:
        """A fixed-point controller replica keeps its state in int32 (its integrator winds up)."""
        return lp.state_width if self.a.name == "fixed" and lp.state_width != self.cfg.width else None


class CoastStep:
    """The reference's step for a sample a loop cannot use (templates/loops/coast.c.j2)."""
    def _coast(self, lp, st: LoopState, s: list, c):
        """A sample where a signal the loop reads is missing: the time update, nothing learned
        (a matched window's history takes a zero residual). The next time update takes the input
        as known now, the missing values held at their last valid ones: the ECUs that lost the
        frame hold it too, and a stale input at a step would itself raise the next residual. The
        controller replica's state is then unknown (the controller may have seen the sample): it
        resynchronizes as after a saturation, and a command at its limit before that is not judged."""
        a = self.a
        if lp.kind == "saturating":
            st.saturated = st.coasted = True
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


def gaussian_threshold(pfa: float, dof: int) -> float:
    """The chi-square threshold with `dof` degrees of freedom at false-alarm probability `pfa`
    (isf: ppf(1 - pfa) loses the digits that a small pfa needs): the Gaussian floor a calibrated
    threshold starts from and is checked against. scipy.special's chdtri is what
    scipy.stats.chi2.isf computes, without the 0.6 s that importing scipy.stats costs every command."""
    return float(scipy.special.chdtri(dof, pfa))
