"""The generated C's arithmetic, one operation at a time, in the C's order: the test oracle.

The same walk runs in float32 (numpy.float32, as C with -ffp-contract=off; bit for bit on the
host and on AVR, whose float is IEEE single) or in the fixed point of --numeric fixed
(Python integers doing what ids_mul and the saturating adds do; see arith.py). Per sample:

1. check the inputs: a non-finite value or one outside its DBC range makes the sample missing
   (every value held from the last valid sample, no measurement update, residual 0); a sensor
   value moving more than its jump limit is judged (residual and alarm) but not learned from
   (no measurement update), so an implausible value never enters a filter's state;
2. the context indicator c (context signal minus its model's open-loop prediction);
3. the sample enters a delay line of `depth` samples: a scheduled detector decides its load
   context at sample k from c up to k + lead, so it judges sample n - lead, and the other loops
   judge the newest sample n; the output is that of step n, its sample k = n - lead (the
   longest of the loops' leads) and its context those of sample k; a
   scheduled loop with confirm_lead also runs a second copy of its filter on sample n -
   confirm_lead, which decides the alarms whose residual points the load's way (the first copy
   decides the others), and both copies drop their alarms near a saturated input under load;
4. per loop: time update, residual, measurement update, power r' Sigma^-1 r (summed over the
   loop's window), threshold;
5. localization: at the first alarm the pattern is collected over `pattern_window` samples
   (residual bits OR-ed, context bit = median c above the nominal band) and looked up. The
   median needs only how many values lie above the band and the two nearest it (the C keeps
   those, not the window).

In fixed point the walk runs on scaling.fixed_config(cfg): the same description in counts.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..detectors.base import CoastStep, FilterSteps, LoopState
from ..detectors.replica import ReplicaStep
from ..detectors.scheduled import ScheduledStep
from ..detectors.steady import SteadyStep
from .arith import F, FixedArith, Float32Arith
from .config import IdsConfig, Loop

__all__ = ["Output", "ReferenceIds"]

ROW_NONE, ROW_UNKNOWN, ROW_PENDING, ROW_NOT_LOCALIZED = -1, -2, -3, -4  # the C's IDS_ROW_*
STATUS_INVALID, STATUS_JUMP, STATUS_WARMUP, STATUS_FILLING = 1, 2, 4, 8


@dataclass
class Output:
    """What ids_step returns for one step: alarm flags, localization row, each loop's residual
    power, the sample judged and its status bits (ids.h's ids_output_t).
    """

    flags: int
    row: int
    power: list
    sample: int
    status: int


class ReferenceIds(FilterSteps, SteadyStep, ScheduledStep, ReplicaStep, CoastStep):
    """The generated C, one operation at a time: the oracle the C is held to, bit for bit. Each
    loop kind's steps are the mixins of its module in toolchain/detectors/, twins of templates/loops/."""

    def __init__(self, cfg: IdsConfig, numeric: str = "float"):
        """`cfg` in the arithmetic asked for: for "fixed", the configuration in counts
        (scaling.fixed_config; scaling.reference_ids makes either from the float one)."""
        if (numeric == "fixed") != (cfg.numeric == "fixed"):
            raise ValueError(f"a {numeric} reference IDS runs on a {numeric} configuration, got a {cfg.numeric} one")
        self.cfg = cfg
        self.a = a = FixedArith(cfg.width) if numeric == "fixed" else Float32Arith()
        z = a.zero
        self.n = 0
        self.last_valid = [z] * len(cfg.signals)
        self.have_valid = False
        self.xc = [z] * (cfg.context.A.shape[0] if cfg.context else 0)
        self.delay: list[tuple] = []
        self.loops = [self._new_state(lp) for lp in cfg.loops]
        self.confirms = [self._new_state(lp) if lp.schedule.confirm_lead else None for lp in cfg.loops]
        self.loc_state, self.acc, self.quiet, self.row = "idle", 0, 0, ROW_NONE
        self.count = self.above = 0
        self.max_below = self.min_above = z
        self.pattern: list[int] | None = None  # the last localized pattern, in the table's signal order
        self._coefs: dict[tuple, object] = {}
        self._terms_cache: dict[bytes, list] = {}
        v = a.value
        self.lo = [v(s.minimum) for s in cfg.signals]
        self.hi = [v(s.maximum) for s in cfg.signals]
        self.jump = [v(s.jump_limit) if np.isfinite(s.jump_limit) else None for s in cfg.signals]
        self.reads = [cfg.signals_read(lp) for lp in cfg.loops]
        self.measured = [cfg.signals_measured(lp) for lp in cfg.loops]

    def c(self, value):
        """A coefficient in this arithmetic (cached)."""
        key = ("c", float(value))
        if key not in self._coefs:
            self._coefs[key] = self.a.coef(value)
        return self._coefs[key]

    def wc(self, value):
        """A coefficient whose products are powers (cached)."""
        key = ("w", float(value))
        if key not in self._coefs:
            self._coefs[key] = self.a.wide_coef(value)
        return self._coefs[key]

    def _terms(self, row, x, sign: int = 1) -> list:
        """The signed terms row[j] x[j] of a sum, the zero ones left out (as in the generated C)."""
        key = row.tobytes()
        terms = self._terms_cache.get(key)
        if terms is None:
            terms = self._terms_cache[key] = [(j, float(v)) for j, v in enumerate(row)
                                              if v != 0 and (abs(v) == 1 or self.c(v) is not None)]
        return [(sign, v, x[j]) for j, v in terms]

    def _row(self, *parts, width: int | None = None) -> object:
        """A sum of signed terms, left to right: one row of the C's (float32: each + rounded;
        fixed point: exact int32 terms, saturated to int16 once; a wide (int32) state's row:
        each term and each + saturated to int32). parts: lists of (sign, coef, operand); coef
        None: the operand itself (a value or a constant)."""
        a, acc, first = self.a, self.a.zero, True
        wide = width is not None and a.name == "fixed"  # a wide state's row: each + saturated (ids_padd)
        for part in parts:
            for sign, coef, x in part:
                if coef == -1:
                    sign, coef = -sign, None
                t = x if coef is None or coef == 1 else a.term(self.c(coef), x)
                if wide:
                    t = a.row_end(t, width)
                acc = (t if sign > 0 else a.neg_term(t)) if first else (a.acc_add(acc, t) if sign > 0 else a.acc_sub(acc, t))
                if wide:
                    acc = a.row_end(acc, width)
                first = False
        return a.row_end(acc, width)

    def _matvec(self, M, x, B=None, u=None, width: int | None = None) -> list:
        """M x (+ B u first, as the C's time update: B's terms, then A's), one row per entry;
        width: the rows' saturation when it is not the values' (a wide state)."""
        return [self._row(self._terms(B[i], u) if B is not None else [], self._terms(M[i], x), width=width)
                for i in range(M.shape[0])]

    # -- 1. inputs -----------------------------------------------------------------------
    def _check(self, values: list) -> tuple[list, int, int]:
        """(values, status, invalid): a value not finite or outside its range is replaced by its
        last valid one and marked in `invalid` (bit i: signal i); a jump is judged only."""
        a, status, invalid = self.a, 0, 0
        s = list(values)
        for i, (v, lo, hi) in enumerate(zip(values, self.lo, self.hi)):
            if not a.valid(v, lo, hi):
                invalid |= 1 << i
                s[i] = self.last_valid[i]
        if invalid:
            status |= STATUS_INVALID
        for i, v in enumerate(s):
            if (self.have_valid and not invalid >> i & 1 and self.jump[i] is not None
                    and a.abs(a.sub(v, self.last_valid[i])) > self.jump[i]):
                status |= STATUS_JUMP
        self.last_valid = s
        self.have_valid = self.have_valid or not invalid
        return s, status, invalid

    def _predict_missing(self, s: list, invalid: int) -> int:
        """A missing command whose controller's inputs are there: the replica's prediction
        stands in for it (bit i of the result: signal i predicted), and is its last valid value."""
        predicted = 0
        for lp, st in zip(self.cfg.loops, self.loops):
            bit = 1 << lp.output
            inputs = sum(1 << j for j in lp.inputs)
            if self.cfg.predicts(lp) and invalid & bit and not invalid & inputs:
                s[lp.output] = self.last_valid[lp.output] = self._replica_prediction(lp, st, s)
                predicted |= bit
        return predicted


    # -- 2. context ----------------------------------------------------------------------
    def _context(self, s: list):
        ctx, a = self.cfg.context, self.a
        if ctx is None:
            return a.zero
        u = s[ctx.input]
        if self.n == 0 and ctx.X0 is not None:  # the first sample: the model at its equilibrium for this input
            self.xc = [self._row(self._terms(ctx.X0[i], [u])) for i in range(ctx.A.shape[0])]
        c = self._row([(1, None, s[ctx.signal])], self._terms(ctx.C[0], self.xc, -1), self._terms(ctx.D[0], [u], -1),
                      [(-1, None, a.value(ctx.offset))])
        self.xc = self._matvec(ctx.A, self.xc, ctx.B, [u])
        return a.abs(c) if ctx.magnitude else c

    def step(self, values) -> Output:
        """One ids_step on the sample's signal values (physical, or counts in fixed point).

        Returns
        -------
        Output
            What the C returns for that step, bit for bit.
        """
        a = self.a
        values = [F(v) for v in values] if a.name == "float" else [int(v) for v in values]
        s, status, invalid = self._check(values)
        predicted = self._predict_missing(s, invalid)
        c = self._context(s)
        raw = tuple(bool(c > a.value(lp.schedule.c0)) for lp in self.cfg.loops)
        self.delay.append((s, status, c, raw, invalid, predicted))
        if len(self.delay) > self.cfg.depth + 1:
            self.delay.pop(0)
        n, lead = self.n, self.cfg.lead
        self.n += 1
        alarms, power = [], []
        for i, (lp, st) in enumerate(zip(self.cfg.loops, self.loops)):
            if n < lp.schedule.lead:  # its first sample is not final yet
                alarms.append(False)
                power.append(a.zero)
                continue
            z, alarm = self._judge(i, lp, st, lp.schedule.lead, n - lp.schedule.lead)
            power.append(z)
            if lp.kind == "scheduled":
                alarm = self._scheduled_alarm(i, lp, st, n, alarm)
            alarms.append(alarm)
        if n < lead:
            return Output(0, ROW_NONE, [a.zero] * len(self.cfg.loops), 0, STATUS_FILLING)
        k = n - lead
        s, status, c = self.delay[-1 - lead][:3]
        flags = sum(1 << i for i, alarm in enumerate(alarms) if alarm)
        if self.cfg.context is not None and c > a.value(self.cfg.context_band):
            flags |= 1 << len(self.cfg.loops)
        if k < self.cfg.warmup:
            status |= STATUS_WARMUP
        row = self._localize(flags & ((1 << len(self.cfg.loops)) - 1), c)
        return Output(flags, row, power, k, status)

    def _judge(self, i: int, lp: Loop, st: LoopState, lead: int, k: int) -> tuple:
        """(power, alarm) of one copy of loop i's filter on sample k, the delay line's entry
        `lead` samples before the newest (its load context decided with c up to k + lead)."""
        a = self.a
        ahead = self.delay[-1 - lead:]
        s, status, c, _, invalid, predicted = ahead[0]
        missing = invalid & self.reads[i]
        learn = not missing and not status & STATUS_JUMP  # a missing or implausible sample updates no state
        if missing & ~predicted or invalid & self.measured[i]:
            z = self._coast(lp, st, s, c)
        elif lp.kind == "saturating":
            z = self._saturating(lp, st, s, learn)
        else:
            z = self._filter(lp, st, s, c, k, [e[3][i] for e in ahead], learn, lead)
        if lp.window > 1 and not lp.window_weights:  # the statistic: the last `window` powers, oldest first
            total = st.window[0]
            for earlier in st.window[1:]:
                total = a.power_add(total, earlier)
            st.window = st.window[1:] + [z]
            z = a.power_add(total, z)
        thr = lp.threshold
        g = a.power_value(thr.g)
        if thr.adaptive:
            cc = c if c > a.value(thr.c0) else a.value(thr.c0)
            g = a.power_add(a.wide_mul(self.wc(thr.a), cc), a.power_value(thr.g))
        if lp.regime is not None:
            g = self._regime(lp, st, s, invalid, g)
        st.power, st.threshold = z, g
        return z, bool(z > g) and not (lp.kind == "scheduled" and self._guarded(lp, st))

    def _regime(self, lp: Loop, st: LoopState, s, invalid: int, g):
        """The threshold of the judged sample under the loop's regime (detectors/regime.py): its
        signal's own value within the bounds (and present) starts hold + 1 samples of it."""
        rg, value = lp.regime, s[lp.regime_signal]
        inside = (not (invalid >> lp.regime_signal) & 1 and (rg.low is None or value >= self.a.value(rg.low))
                  and (rg.high is None or value <= self.a.value(rg.high)))
        st.regime_left = rg.hold + 1 if inside else max(st.regime_left - 1, 0)
        g_regime = self.a.power_value(rg.g)
        return g_regime if st.regime_left and g_regime > g else g

    # -- 4. loops ------------------------------------------------------------------------


    # -- 5. localization -----------------------------------------------------------------
    def _localize(self, alarms: int, c) -> int:
        W = self.cfg.pattern_window
        a = self.a
        if self.loc_state == "idle":
            if not alarms:
                return ROW_NONE
            self.loc_state, self.acc, self.count, self.above = "collect", 0, 0, 0
        if self.loc_state == "collect":
            self.acc |= alarms
            band = a.value(self.cfg.context_band)
            if self.cfg.context is not None:
                if c > band:
                    self.min_above = c if not self.above or c < self.min_above else self.min_above
                    self.above += 1
                else:
                    self.max_below = c if self.count == self.above or c > self.max_below else self.max_below
            self.count += 1
            if self.count < W:
                return ROW_PENDING
            bits = [(self.acc >> i) & 1 for i in range(len(self.cfg.loops))]
            if self.cfg.context is not None:
                first = W - self.above  # the sorted window's first value above the band
                if (W - 1) // 2 >= first:
                    loaded = True  # both middle values above: so is their mean
                elif W // 2 >= first:
                    loaded = bool(a.half_sum(self.max_below, self.min_above) > band)
                else:
                    loaded = False
                bits.append(int(loaded))
            self.pattern = bits
            unmatched = ROW_UNKNOWN if self.cfg.localized else ROW_NOT_LOCALIZED
            self.row = next((j for j, p in enumerate(self.cfg.patterns) if p == bits), unmatched)
            self.loc_state, self.quiet = "report", 0
            return self.row
        self.quiet = 0 if alarms else self.quiet + 1
        if self.quiet >= W:
            self.loc_state = "idle"
            return ROW_NONE
        return self.row
