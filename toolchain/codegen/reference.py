"""The generated C's arithmetic, one operation at a time, in the C's order: the test oracle.

The same walk runs in float32 (numpy.float32, as C with -ffp-contract=off; bit for bit on the
host and on AVR, whose float is IEEE single) or in the Q16 fixed point of --numeric fixed
(Python integers doing what ids_mul and the saturating adds do; see arith.py). Per sample:

1. check the inputs: a non-finite value or one outside its DBC range makes the sample missing
   (every value held from the last valid sample, no measurement update, residual 0); a sensor
   value moving more than its jump limit is judged (residual and alarm) but not learned from
   (no measurement update), so an implausible value never enters a filter's state;
2. the context indicator c (context signal minus its model's open-loop prediction);
3. the sample enters a delay line of `lead` samples: a scheduled detector decides its load
   context at sample k from c up to k + lead, so every loop judges sample k = n - lead;
4. per loop: time update, residual, measurement update, power r' Sigma^-1 r, threshold;
5. localization: at the first alarm the pattern is collected over `pattern_window` samples
   (residual bits OR-ed, context bit = median c above the nominal band) and looked up.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .arith import F, Float32Arith, FixedArith
from .config import IdsConfig, Loop

ROW_NONE, ROW_UNKNOWN, ROW_PENDING = -1, -2, -3
STATUS_INVALID, STATUS_JUMP, STATUS_WARMUP, STATUS_FILLING = 1, 2, 4, 8


@dataclass
class Output:
    flags: int
    row: int
    power: list
    sample: int
    status: int


@dataclass
class _LoopState:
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
    P: list | None = None  # saturating: None = steady state
    saturated: bool = False


class ReferenceIds:
    def __init__(self, cfg: IdsConfig, numeric: str = "float"):
        self.cfg = cfg
        self.a = a = FixedArith() if numeric == "fixed" else Float32Arith()
        z = a.zero
        self.n = 0
        self.last_valid = [z] * len(cfg.signals)
        self.have_valid = False
        self.xc = [z] * (cfg.context.A.shape[0] if cfg.context else 0)
        self.delay: list[tuple] = []
        self.loops = []
        for lp in cfg.loops:
            st = _LoopState([z] * lp.n, [z] * lp.m)
            if lp.kind == "scheduled":
                st.x0, st.u0_prev = [z] * lp.n, [z] * (1 if lp.error_input else len(lp.inputs))
            self.loops.append(st)
        self.loc_state, self.acc, self.buf, self.quiet, self.row = "idle", 0, [], 0, ROW_NONE
        self.pattern: list[int] | None = None  # the last localized pattern, in the table's signal order
        self._coefs: dict[float, object] = {}
        self._terms: dict[bytes, list] = {}
        v = a.value
        self.lo = [v(s.minimum) for s in cfg.signals]
        self.hi = [v(s.maximum) for s in cfg.signals]
        self.jump = [v(s.jump_limit) if np.isfinite(s.jump_limit) else None for s in cfg.signals]

    def c(self, value):
        """A coefficient in this arithmetic (cached)."""
        key = float(value)
        if key not in self._coefs:
            self._coefs[key] = self.a.coef(value)
        return self._coefs[key]

    def _dot(self, row, x) -> object:
        """sum_j row[j] x[j], left to right; the zero terms are left out, as in the generated C
        (adding a zero product changes no value an output shows)."""
        key = row.tobytes()
        terms = self._terms.get(key)
        if terms is None:
            terms = self._terms[key] = [(j, self.c(v)) for j, v in enumerate(row)
                                        if v != 0 and self.c(v) is not None]
        a, s = self.a, self.a.zero
        for j, cj in terms:
            s = a.add(s, a.mul(cj, x[j]))
        return s

    def _matvec(self, M, x, acc=None) -> list:
        out = [self._dot(M[i], x) for i in range(M.shape[0])]
        return out if acc is None else [self.a.add(ai, oi) for ai, oi in zip(acc, out)]

    # -- 1. inputs -----------------------------------------------------------------------
    def _check(self, values: list) -> tuple[list, int]:
        a, status = self.a, 0
        for v, lo, hi in zip(values, self.lo, self.hi):
            if not a.valid(v, lo, hi):
                status |= STATUS_INVALID
        if status:
            return list(self.last_valid), status
        for i, v in enumerate(values):
            if self.have_valid and self.jump[i] is not None and a.abs(a.sub(v, self.last_valid[i])) > self.jump[i]:
                status |= STATUS_JUMP
        self.last_valid, self.have_valid = list(values), True
        return list(values), status

    # -- 2. context ----------------------------------------------------------------------
    def _context(self, s: list):
        ctx, a = self.cfg.context, self.a
        if ctx is None:
            return a.zero
        u = s[ctx.input]
        pred = a.add(self._dot(ctx.C[0], self.xc), a.mul(self.c(ctx.D[0, 0]), u))
        c = a.sub(a.sub(s[ctx.signal], pred), a.value(ctx.offset))
        self.xc = self._matvec(ctx.A, self.xc, self._matvec(ctx.B, [u]))
        return a.abs(c) if ctx.magnitude else c

    def step(self, values) -> Output:
        a = self.a
        values = [F(v) for v in values] if a.name == "float" else [int(v) for v in values]
        s, status = self._check(values)
        c = self._context(s)
        raw = tuple(bool(c > a.value(lp.c0)) for lp in self.cfg.loops)
        self.delay.append((s, status, c, raw))
        n, lead = self.n, self.cfg.lead
        self.n += 1
        if len(self.delay) <= lead:
            return Output(0, ROW_NONE, [a.zero] * len(self.cfg.loops), 0, STATUS_FILLING)
        k = n - lead
        s, status, c, _ = self.delay[0]
        ahead = self.delay[: lead + 1]
        self.delay.pop(0)
        learn = not status  # a missing or implausible sample updates no state
        flags, power = 0, []
        for i, (lp, st) in enumerate(zip(self.cfg.loops, self.loops)):
            if status & STATUS_INVALID:
                z = self._coast(lp, st)
            elif lp.kind == "saturating":
                z = self._saturating(lp, st, s, learn)
            else:
                z = self._filter(lp, st, s, c, k, [e[3][i] for e in ahead], learn)
            power.append(z)
            g = a.value(lp.g)
            if lp.threshold_adaptive:
                cc = c if c > a.value(lp.g_c0) else a.value(lp.g_c0)
                g = a.add(a.mul(self.c(lp.a), cc), a.value(lp.g))
            if z > g and k >= self.cfg.warmup:
                flags |= 1 << i
        if self.cfg.context is not None and c > a.value(self.cfg.context_band):
            flags |= 1 << len(self.cfg.loops)
        if k < self.cfg.warmup:
            status |= STATUS_WARMUP
        row = self._localize(flags & ((1 << len(self.cfg.loops)) - 1), c)
        return Output(flags, row, power, k, status)

    # -- 4. loops ------------------------------------------------------------------------
    def _u(self, lp: Loop, s: list) -> list:
        if lp.error_input:
            return [self.a.sub(s[lp.inputs[0]], s[lp.inputs[1]])]
        return [s[i] for i in lp.inputs]

    def _v(self, lp: Loop, u: list, c) -> list:
        a = self.a
        if lp.input_form == "scaled":
            scale = a.add(a.mul(self.c(lp.slope), c), a.value(lp.intercept))
            return [a.scale_input(ui, scale) for ui in u]
        if lp.input_form == "additive":
            return u + [c]
        return u

    def _residual(self, lp: Loop, x: list, v: list, y: list) -> list:
        a = self.a
        out = []
        for i, yi in enumerate(y):
            acc = a.add(self._dot(lp.D[i], v), self._dot(lp.C[i], x))
            out.append(a.sub(a.sub(yi, a.value(lp.offset[i])), acc))
        return out

    def _update(self, x: list, gain, r: list) -> list:
        """x_j + sum_i gain[j, i] r_i, left to right, the zero gains left out (as in the C)."""
        a, out = self.a, []
        for j, xj in enumerate(x):
            for i, ri in enumerate(r):
                if gain[j, i] != 0 and self.c(gain[j, i]) is not None:
                    xj = a.add(xj, a.mul(self.c(gain[j, i]), ri))
            out.append(xj)
        return out

    def _power(self, lp: Loop, r: list):
        """r' Sigma^-1 r: one output as r^2 Sigma^-1; several as |W r|^2 (W' W = Sigma^-1)."""
        a = self.a
        if lp.whiten is None:
            return a.power(r[0], lp.sigma_inv[0, 0])
        t = self._matvec(lp.whiten, r)
        z = a.square(t[0])
        for ti in t[1:]:
            z = a.add(z, a.square(ti))
        return z

    def _coast(self, lp: Loop, st: _LoopState):
        """A missing sample: the time update with the last input, nothing learned."""
        a = self.a
        st.x = self._matvec(lp.A, st.x, self._matvec(lp.B, st.v_prev))
        if lp.kind == "scheduled":
            st.x0 = self._matvec(lp.A, st.x0, self._matvec(lp.B, st.u0_prev))
            st.rr_hist.append(st.rr_hist[-1] if st.rr_hist else a.zero)
            st.c_hist.append(st.c_hist[-1] if st.c_hist else a.zero)
            if len(st.rr_hist) > lp.change_window:
                st.rr_hist.pop(0)
                st.c_hist.pop(0)
        if lp.kind == "saturating" and st.P is not None:
            st.P = self._propagate(lp, st.P)
        return a.zero

    def _filter(self, lp: Loop, st: _LoopState, s: list, c, k: int, raw_ahead: list, learn: bool):
        a = self.a
        u, y = self._u(lp, s), [s[o] for o in lp.outputs]
        loaded = False
        if lp.kind == "scheduled":
            loaded = self._load_context(lp, st, u, y, c, k, raw_ahead, learn)
        v = self._v(lp, u, c if (lp.kind != "scheduled" or loaded) else a.zero)
        st.x = self._matvec(lp.A, st.x, self._matvec(lp.B, st.v_prev))
        r = self._residual(lp, st.x, v, y)
        if learn:
            st.x = self._update(st.x, lp.K_load if loaded else lp.K, r)
        st.v_prev = v
        if loaded:
            r = self._matvec(lp.to_nominal, r)
        return self._power(lp, r)

    def _load_context(self, lp: Loop, st: _LoopState, u: list, y, c, k: int, raw_ahead: list, learn: bool) -> bool:
        """Detector.load_context, decided causally at sample k with c known up to k + lead."""
        a = self.a
        st.x0 = self._matvec(lp.A, st.x0, self._matvec(lp.B, st.u0_prev))
        r0 = self._residual(lp, st.x0, u, y)
        if learn:
            st.x0 = self._update(st.x0, lp.K, r0)
        st.u0_prev = u
        if raw_ahead[0]:
            st.last_loaded = k
        context = (st.last_loaded is not None and k - st.last_loaded <= lp.hold) or any(raw_ahead[: lp.lead + 1])
        rr = a.neg(r0[0]) if lp.load_sign < 0 else r0[0]  # the direction rules: one output only
        level = a.value(lp.level)
        w = lp.change_window
        opposing, restoring = bool(rr < a.neg(level)), False
        if w and len(st.rr_hist) >= w:
            change = a.sub(rr, st.rr_hist[-w])
            rising = bool(a.sub(c, st.c_hist[-w]) > a.value(lp.c0))
            opposing = opposing or (bool(change < a.neg(level)) and rising)
            restoring = bool(change > level)
        st.rr_hist.append(rr)
        st.c_hist.append(c)
        if len(st.rr_hist) > w:
            st.rr_hist.pop(0)
            st.c_hist.pop(0)
        if not lp.load_sign:
            st.in_context = context
            return context
        if context and not st.in_context:
            st.cancelled = False
        st.in_context = context
        if not context:
            return False
        if opposing:
            st.cancelled, st.since = True, k
        elif st.cancelled and ((restoring and rr >= a.neg(level)) or k - st.since > lp.hold):
            st.cancelled = False
        return not st.cancelled

    def _propagate(self, lp: Loop, P: list) -> list:
        """A P A' + Q: first AP = A P, then (AP) A' + Q, each sum from 0 over t."""
        n, a = lp.n, self.a
        AP = [[self._dot(lp.A[i], [P[t][j] for t in range(n)]) for j in range(n)] for i in range(n)]
        return [[a.add(self._dot(lp.A[j], AP[i]), a.value(lp.Q[i, j])) for j in range(n)] for i in range(n)]

    def _saturating(self, lp: Loop, st: _LoopState, s: list, learn: bool):
        a = self.a
        e, y = self._u(lp, s), s[lp.output]
        st.x = self._matvec(lp.A, st.x, self._matvec(lp.B, st.v_prev))
        st.v_prev = e
        if st.P is not None:
            st.P = self._propagate(lp, st.P)
        y = a.sub(y, a.value(lp.offset[0]))
        pred = a.add(self._dot(lp.D[0], e), self._dot(lp.C[0], st.x))
        lo, hi = a.value(lp.lo), a.value(lp.hi)
        if y <= lo or y >= hi:
            r = a.sub(y, lo if pred < lo else hi if pred > hi else pred)
            st.saturated = True
            return a.power(r, lp.sigma_inv[0, 0])
        if st.saturated:
            reset = a.p_reset(lp.P_reset, lp.R)
            st.P = [[reset if i == j else a.zero for j in range(lp.n)] for i in range(lp.n)]
            st.saturated = False
        r = a.sub(y, pred)
        if st.P is None:
            if learn:
                st.x = self._update(st.x, lp.K, [r])
            return a.power(r, lp.sigma_inv[0, 0])
        n = lp.n
        pc = [self._dot(lp.C[0], st.P[i]) for i in range(n)]  # P C' (P symmetric)
        sigma = a.add(self._dot(lp.C[0], pc), a.value(lp.R))
        if learn:
            gain = [a.div(pc[i], sigma) for i in range(n)]
            st.x = [a.add(xi, a.mulv(gain[j], r)) for j, xi in enumerate(st.x)]
            st.P = [[a.downdate(st.P[i][j], pc[i], pc[j], sigma, gain[i]) for j in range(n)] for i in range(n)]
            pc2 = [self._dot(lp.C[0], st.P[i]) for i in range(n)]
            if a.add(self._dot(lp.C[0], pc2), a.value(lp.R)) <= a.value(lp.sigma_resync):
                st.P = None
        return a.power_div(r, sigma, lp.sigma_inv[0, 0])

    # -- 5. localization -----------------------------------------------------------------
    def _localize(self, alarms: int, c) -> int:
        W = self.cfg.pattern_window
        if self.loc_state == "idle":
            if not alarms:
                return ROW_NONE
            self.loc_state, self.acc, self.buf = "collect", 0, []
        if self.loc_state == "collect":
            self.acc |= alarms
            self.buf.append(c)
            if len(self.buf) < W:
                return ROW_PENDING
            b = sorted(self.buf)
            mid = self.a.half_sum(b[(W - 1) // 2], b[W // 2])
            bits = [(self.acc >> i) & 1 for i in range(len(self.cfg.loops))]
            if self.cfg.context is not None:
                bits.append(int(mid > self.a.value(self.cfg.context_band)))
            self.pattern = bits
            self.row = next((j for j, p in enumerate(self.cfg.patterns) if p == bits), ROW_UNKNOWN)
            self.loc_state, self.quiet = "report", 0
            return self.row
        self.quiet = 0 if alarms else self.quiet + 1
        if self.quiet >= W:
            self.loc_state = "idle"
            return ROW_NONE
        return self.row
