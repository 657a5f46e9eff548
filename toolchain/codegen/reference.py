"""The generated C's arithmetic in numpy.float32, one operation at a time, in the C's order.

This is the oracle of the C tests (bit for bit on the host with -ffp-contract=off and on AVR,
whose float is IEEE single), and the readable statement of what the ECU does per sample:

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

from .config import IdsConfig, Loop

F = np.float32
ZERO = F(0.0)
ROW_NONE, ROW_UNKNOWN, ROW_PENDING = -1, -2, -3
STATUS_INVALID, STATUS_JUMP, STATUS_WARMUP, STATUS_FILLING = 1, 2, 4, 8


def _matvec(M: np.ndarray, x: list, acc: list | None = None) -> list:
    """out_i = acc_i + sum_j M_ij x_j, accumulated left to right from 0 (as the C loops do)."""
    out = []
    for i in range(M.shape[0]):
        s = ZERO
        for j in range(M.shape[1]):
            s = F(s + F(M[i, j] * x[j]))
        out.append(s if acc is None else F(acc[i] + s))
    return out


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
    def __init__(self, cfg: IdsConfig):
        self.cfg = cfg
        self.n = 0
        self.last_valid = [ZERO] * len(cfg.signals)
        self.have_valid = False
        self.xc = [ZERO] * (cfg.context.A.shape[0] if cfg.context else 0)
        self.delay: list[tuple] = []
        self.loops = []
        for lp in cfg.loops:
            m = lp.m
            st = _LoopState([ZERO] * lp.n, [ZERO] * m)
            if lp.kind == "scheduled":
                st.x0, st.u0_prev = [ZERO] * lp.n, [ZERO] * len(lp.inputs if not lp.error_input else [0])
            self.loops.append(st)
        self.loc_state, self.acc, self.buf, self.quiet, self.row = "idle", 0, [], 0, ROW_NONE

    # -- 1. inputs -----------------------------------------------------------------------
    def _check(self, values: list) -> tuple[list, int]:
        status = 0
        for i, (sig, v) in enumerate(zip(self.cfg.signals, values)):
            if not (np.isfinite(v) and F(sig.minimum) <= v <= F(sig.maximum)):
                status |= STATUS_INVALID
        if status:
            return list(self.last_valid), status
        for i, (sig, v) in enumerate(zip(self.cfg.signals, values)):
            if self.have_valid and np.isfinite(sig.jump_limit) and abs(F(v - self.last_valid[i])) > F(sig.jump_limit):
                status |= STATUS_JUMP
        self.last_valid, self.have_valid = list(values), True
        return list(values), status

    # -- 2. context ----------------------------------------------------------------------
    def _context(self, s: list) -> np.float32:
        ctx = self.cfg.context
        if ctx is None:
            return ZERO
        u = s[ctx.input]
        pred = _matvec(ctx.C, self.xc)[0]
        pred = F(pred + F(ctx.D[0, 0] * u))
        c = F(F(s[ctx.signal] - pred) - F(ctx.offset))
        self.xc = _matvec(ctx.A, self.xc, _matvec(ctx.B, [u]))
        return c

    def step(self, values) -> Output:
        values = [F(v) for v in values]
        s, status = self._check(values)
        c = self._context(s)
        raw = tuple(bool(c > F(lp.c0)) for lp in self.cfg.loops)
        self.delay.append((s, status, c, raw))
        n, lead = self.n, self.cfg.lead
        self.n += 1
        if len(self.delay) <= lead:
            return Output(0, ROW_NONE, [ZERO] * len(self.cfg.loops), 0, STATUS_FILLING)
        k = n - lead
        s, status, c, _ = self.delay[0]
        ahead = self.delay[: lead + 1]
        self.delay.pop(0)
        learn = not status  # a missing or implausible sample updates no state
        flags, power = 0, []
        for i, (lp, st) in enumerate(zip(self.cfg.loops, self.loops)):
            if status & STATUS_INVALID:
                z = self._coast(lp, st, s)
            elif lp.kind == "saturating":
                z = self._saturating(lp, st, s, learn)
            else:
                z = self._filter(lp, st, s, c, k, [e[3][i] for e in ahead], learn)
            power.append(z)
            g = F(lp.g)
            if lp.threshold_adaptive:
                g = F(F(lp.a * max(c, F(lp.g_c0))) + F(lp.g))
            if z > g and k >= self.cfg.warmup:
                flags |= 1 << i
        if self.cfg.context is not None and c > F(self.cfg.context_band):
            flags |= 1 << len(self.cfg.loops)
        if k < self.cfg.warmup:
            status |= STATUS_WARMUP
        row = self._localize(flags & ((1 << len(self.cfg.loops)) - 1), c)
        return Output(flags, row, power, k, status)

    # -- 4. loops ------------------------------------------------------------------------
    def _u(self, lp: Loop, s: list) -> list:
        if lp.error_input:
            return [F(s[lp.inputs[0]] - s[lp.inputs[1]])]
        return [s[i] for i in lp.inputs]

    def _v(self, lp: Loop, u: list, c) -> list:
        if lp.input_form == "scaled":
            scale = F(F(F(lp.slope) * c) + F(lp.intercept))
            return [F(ui * scale) for ui in u]
        if lp.input_form == "additive":
            return u + [c]
        return u

    def _residual(self, lp: Loop, x: list, v: list, y) -> np.float32:
        acc = _matvec(lp.C, x, _matvec(lp.D, v))[0]
        return F(F(y - lp.offset[0]) - acc)

    def _coast(self, lp: Loop, st: _LoopState, s: list) -> np.float32:
        """A missing sample: the time update with the last input, nothing learned."""
        st.x = _matvec(lp.A, st.x, _matvec(lp.B, st.v_prev))
        if lp.kind == "scheduled":
            st.x0 = _matvec(lp.A, st.x0, _matvec(lp.B, st.u0_prev))
            st.rr_hist.append(st.rr_hist[-1] if st.rr_hist else ZERO)
            st.c_hist.append(st.c_hist[-1] if st.c_hist else ZERO)
        if lp.kind == "saturating" and st.P is not None:
            st.P = self._propagate(lp, st.P)
        return ZERO

    def _filter(self, lp: Loop, st: _LoopState, s: list, c, k: int, raw_ahead: list, learn: bool) -> np.float32:
        u, y = self._u(lp, s), s[lp.output]
        loaded = False
        if lp.kind == "scheduled":
            loaded = self._load_context(lp, st, u, y, c, k, raw_ahead, learn)
        v = self._v(lp, u, c if (lp.kind != "scheduled" or loaded) else ZERO)
        st.x = _matvec(lp.A, st.x, _matvec(lp.B, st.v_prev))
        r = self._residual(lp, st.x, v, y)
        gain = lp.K_load if loaded else lp.K
        if learn:
            st.x = [F(xi + F(gain[j, 0] * r)) for j, xi in enumerate(st.x)]
        st.v_prev = v
        if loaded:
            r = F(lp.to_nominal[0, 0] * r)
        return F(F(r * r) * lp.sigma_inv[0, 0])

    def _load_context(self, lp: Loop, st: _LoopState, u: list, y, c, k: int, raw_ahead: list, learn: bool) -> bool:
        """Detector.load_context, decided causally at sample k with c known up to k + lead."""
        st.x0 = _matvec(lp.A, st.x0, _matvec(lp.B, st.u0_prev))
        r0 = self._residual(lp, st.x0, u, y)
        if learn:
            st.x0 = [F(xi + F(lp.K[j, 0] * r0)) for j, xi in enumerate(st.x0)]
        st.u0_prev = u
        if raw_ahead[0]:
            st.last_loaded = k
        context = (st.last_loaded is not None and k - st.last_loaded <= lp.hold) or any(raw_ahead[: lp.lead + 1])
        rr = F(F(lp.load_sign) * r0)
        level = F(lp.level)
        w = lp.change_window
        opposing, restoring = bool(rr < -level), False
        if w and len(st.rr_hist) >= w:
            change = F(rr - st.rr_hist[-w])
            rising = bool(F(c - st.c_hist[-w]) > F(lp.c0))
            opposing = opposing or (bool(change < -level) and rising)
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
        elif st.cancelled and ((restoring and rr >= -level) or k - st.since > lp.hold):
            st.cancelled = False
        return not st.cancelled

    def _propagate(self, lp: Loop, P: list) -> list:
        """A P A' + Q: first AP = A P, then (AP) A' + Q, each sum from 0 over t."""
        n = lp.n
        AP = [[sum_ordered(lp.A[i, t] * P[t][j] for t in range(n)) for j in range(n)] for i in range(n)]
        return [[F(sum_ordered(AP[i][t] * lp.A[j, t] for t in range(n)) + lp.Q[i, j]) for j in range(n)]
                for i in range(n)]

    def _saturating(self, lp: Loop, st: _LoopState, s: list, learn: bool) -> np.float32:
        e, y = self._u(lp, s), s[lp.output]
        st.x = _matvec(lp.A, st.x, _matvec(lp.B, st.v_prev))
        st.v_prev = e
        if st.P is not None:
            st.P = self._propagate(lp, st.P)
        y = F(y - lp.offset[0])
        pred = _matvec(lp.C, st.x, _matvec(lp.D, e))[0]
        lo, hi = F(lp.lo), F(lp.hi)
        if y <= lo or y >= hi:
            r = F(y - min(max(pred, lo), hi))
            st.saturated = True
            return F(F(r * r) * lp.sigma_inv[0, 0])
        if st.saturated:
            st.P = [[F(lp.P_reset) if i == j else ZERO for j in range(lp.n)] for i in range(lp.n)]
            st.saturated = False
        r = F(y - pred)
        if st.P is None:
            if learn:
                st.x = [F(xi + F(lp.K[j, 0] * r)) for j, xi in enumerate(st.x)]
            return F(F(r * r) * lp.sigma_inv[0, 0])
        n = lp.n
        PC = [F(sum_ordered(st.P[i][t] * lp.C[0, t] for t in range(n))) for i in range(n)]  # P C'
        cpc = sum_ordered(lp.C[0, t] * PC[t] for t in range(n))
        sigma = F(cpc + F(lp.R))
        if learn:
            gain = [F(PC[i] / sigma) for i in range(n)]
            st.x = [F(xi + F(gain[j] * r)) for j, xi in enumerate(st.x)]
            st.P = [[F(st.P[i][j] - F(gain[i] * PC[j])) for j in range(n)] for i in range(n)]  # P - K C P (P symmetric)
            PC2 = [F(sum_ordered(st.P[i][t] * lp.C[0, t] for t in range(n))) for i in range(n)]
            if F(sum_ordered(lp.C[0, t] * PC2[t] for t in range(n)) + F(lp.R)) <= F(lp.sigma_resync):
                st.P = None
        return F(F(r * r) / sigma)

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
            mid = F(F(b[(W - 1) // 2] + b[W // 2]) * F(0.5))
            bits = [(self.acc >> i) & 1 for i in range(len(self.cfg.loops))]
            if self.cfg.context is not None:
                bits.append(int(mid > F(self.cfg.context_band)))
            self.row = next((j for j, p in enumerate(self.cfg.patterns) if p == bits), ROW_UNKNOWN)
            self.loc_state, self.quiet = "report", 0
            return self.row
        self.quiet = 0 if alarms else self.quiet + 1
        if self.quiet >= W:
            self.loc_state = "idle"
            return ROW_NONE
        return self.row


def sum_ordered(terms) -> np.float32:
    acc = ZERO
    for t in terms:
        acc = F(acc + F(t))
    return acc
