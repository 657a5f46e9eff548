"""Fill templates/ (jinja2, StrictUndefined) with an IdsConfig: ids_config.h, ids.h, ids.c.

The templates are written once for both number systems: values are `ids_value_t` (float, or an
int16 count of its own unit: scaling.py) and powers `ids_power_t` (float, or int32 Q16), sums
are ids_add chains, a coefficient product is IDS_MULC(x, NAME) (NAME * x in float;
ids_mul(x, NAME_K, NAME_M, NAME_S) in fixed point), and this module writes the constants. A
float is written as the shortest decimal that reads back as the same float32, f-suffixed
(avr-gcc's double is 32-bit; the host's is not: an unsuffixed literal would differ). Sums are
unrolled without their zero terms and multiplies by +-1 (the reference's results exactly). No
timestamp: the banner names the idtool version and the SHA-256 of each input.
"""

from __future__ import annotations

import numpy as np

from ..detectors import replica, scheduled, steady
from ..frameclock import GAP_SAMPLES, PLL_SHIFT, fraction_bits, guard_us, max_span_us
from ..resources import templates_dir
from ..timing import BUS_ERRORS_BIT, KINDS, PHASE_SHIFT, RATE_BITS, RATE_LAGS, RATE_MAX_DEV_US, RATE_PERIODS
from .arith import FixedArith, quantize, wide_coefficient
from .config import F32, IdsConfig
from .scaling import fixed_config

__all__ = ["API_VERSION", "COMMENT_SAFE", "FILES", "FLT_MAX_LITERAL", "KIND_FRAGMENTS", "NUMERICS", "RUNTIME_FILES",
           "STATE_MEMBERS", "TARGETS", "Emitter", "c_array", "c_comment", "c_float", "float_key", "c_int16", "c_int32", "render",
           "template_context"]

API_VERSION = 3
TARGETS = ("avr", "host", "cortex-m")
NUMERICS = ("float", "fixed")
KIND_FRAGMENTS = {"steady": steady.FRAGMENT, "scheduled": scheduled.FRAGMENT, "saturating": replica.FRAGMENT}
FILES = ("ids_config.h", "ids.h", "ids.c")  # rendered from templates/<name>.j2
# hand-written C every IDS shares (templates/runtime/), written beside the rendered files as it is:
# the generated files are data and the loops over it, these the arithmetic (as nanopb's pb.h)
RUNTIME_FILES = ("ids_arith.h",)
FLT_MAX_LITERAL = "3.40282347e+38f"
# ids_state_t's own members (templates/ids.h.j2): a loop's filter state is a member named after
# the loop, so no loop may be named as one of these (a test checks the list against the header)
STATE_MEMBERS = frozenset(("n", "have_valid", "xc", "delay", "delay_pos", "loc_state", "loc_count", "loc_quiet",
                           "loc_acc", "loc_row", "loc_above", "loc_max_below", "loc_min_above", "started",
                           "period_start_us", "period_len_us", "best_dev", "pending", "pending_frames", "last_raw",
                           "raw_at_anchor", "raw_known", "raw_known_at_anchor", "unsure", "anchor_first_us",
                           "anchor_seen", "held", "seen",
                           "frames", "prev_t", "prev_raw", "has_prev", "open_instant", "open_around", "staged",
                           "staged_instant", "staged_around", "staged_in", "staged_status", "missing_run",
                           "frames_ignored", "restarts", "steps", "out", "timing", "timing_pending",
                           "timing_out", "bus_errors", "timing_last", "timing_seen", "alarm_at", "loc_pair"))
COMMENT_SAFE = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789 _-+.,:;=()[]{}<>'\"#@!%&|^~$/*")


def c_comment(text: str) -> str:
    """Free text (a system's name, a path, a row's label) made safe inside a C block comment:
    printable ASCII but the backslash and '?' (a line splice, a trigraph), every other character
    '_', and no comment opener or closer."""
    out = "".join(ch if ch in COMMENT_SAFE else "_" for ch in str(text))
    while "*/" in out or "/*" in out:
        out = out.replace("*/", "* /").replace("/*", "/ *")
    return out


def float_key(x) -> int:
    """The int32 whose order among keys is float32(x)'s among floats (templates/runtime/ids_arith.h's
    ids_key: the bits for a positive value, minus its magnitude's bits for a negative one, so -0
    and +0 are one key); an infinite x as the largest finite float, as c_float writes it."""
    v = np.clip(np.float32(F32(x)), -np.finfo(np.float32).max, np.finfo(np.float32).max)
    if np.isnan(v):
        raise ValueError("NaN in the IDS configuration")
    bits = int(v.view(np.uint32))
    return -(bits & 0x7FFFFFFF) if bits & 0x80000000 else bits


def c_float(x) -> str:
    """A float32 as a C literal that reads back bit for bit."""
    v = F32(x)
    if not np.isfinite(v):
        if np.isnan(v):
            raise ValueError("NaN in the IDS configuration")
        return FLT_MAX_LITERAL if v > 0 else "-" + FLT_MAX_LITERAL
    text = np.format_float_positional(v, unique=True, trim="0") if 1e-4 <= abs(v) < 1e7 or v == 0 else \
        np.format_float_scientific(v, unique=True, trim="0")
    if "e" not in text and "." not in text:
        text += ".0"
    if text.endswith("."):
        text += "0"
    text = text.replace(".e", ".0e")
    assert F32(float(text)) == v, (x, text)
    return text + "f"


def c_int32(v: int) -> str:
    """An int32 C literal that compiles warning-free on 16-bit int targets (INT32_MIN spelled out)."""
    return "INT32_MIN" if v == -(2 ** 31) else f"((int32_t){v}L)"


def c_int16(v: int) -> str:
    """An int16 C literal."""
    return f"((int16_t){v})"


def c_array(a) -> str:
    """A C initializer of float32 literals for a vector or a matrix."""
    a = np.asarray(a)
    if a.ndim == 1:
        return "{" + ", ".join(c_float(v) for v in a) + "}"
    return "{" + ", ".join(c_array(row) for row in a) + "}"


class Emitter:
    """C text for one number system."""

    def __init__(self, numeric: str, width: int = 16):
        if numeric not in NUMERICS:
            raise ValueError(f"unknown numeric {numeric!r}")
        self.numeric = numeric
        self.fixed = numeric == "fixed"
        self.width = width
        self.arith = FixedArith(width) if self.fixed else None

    def val(self, x) -> str:
        """A value constant (fixed point: already in counts of its variable)."""
        if not self.fixed:
            return c_float(x)
        return c_int16(self.arith.value(x)) if self.width == 16 else c_int32(self.arith.value(x))

    def pval(self, x) -> str:
        """A power constant (fixed point: Q16)."""
        return c_int32(self.arith.power_value(x)) if self.fixed else c_float(x)

    def coef_defines(self, name: str, v) -> list[str]:
        """The #defines of one coefficient: a float32 literal, or its K, M and S in fixed point."""
        if not self.fixed:
            return [f"#define {name} {c_float(v)}"]
        k, m, sh = self.arith.coef(v) or (0, 0, 0)
        return [f"#define {name}_K {k}", f"#define {name}_M {m}", f"#define {name}_S {sh}"]

    def wide_defines(self, name: str, v) -> list[str]:
        """A coefficient whose product is a power: m 2^s in fixed point."""
        if not self.fixed:
            return [f"#define {name} {c_float(v)}"]
        m, sh = wide_coefficient(v) or (0, 0)
        return [f"#define {name}_WM {m}", f"#define {name}_WS {sh}"]

    def coef_entry(self, v) -> str:
        """A table entry: {k, m} in fixed point, a float literal otherwise."""
        if not self.fixed:
            return c_float(v)
        k, m, sh = self.arith.coef(v) or (0, 0, 0)
        return f"{{{k}, {m}, {sh}}}"

    def macros(self, prefix: str, values) -> list[str]:
        """#defines for the entries the unrolled code multiplies by (not 0, not +-1)."""
        a = np.asarray(values, dtype=F32)
        lines = []
        for idx in np.ndindex(a.shape):
            v = a[idx]
            if v != 0 and abs(v) != 1:
                lines += self.coef_defines(f"{prefix}_{'_'.join(map(str, idx))}", v)
        return lines

    def gain_update(self, prefix: str, gain, j: int, target: str, r: str, p: int, wide: bool = False,
                    macro: str = "IDS_TERM") -> str | None:
        """target + sum_i gain[j, i] r_i as one row, without the zero gains (the reference's
        _update); None when every gain of row j is zero. One output: gain is the column K[:, 0]."""
        if p == 1:
            t = self.one(prefix, gain, j, r, macro=macro)
        else:
            t = self.terms(prefix, gain[j], [f"{r}[{i}]" for i in range(p)], (j,))
        return self.row(self.lit(target), t, wide=wide) if t else None

    # rows: a sum of signed terms, left to right; in fixed point exact int32 terms (IDS_TERM) and
    # one saturation at the end, as the reference's _row
    def _skip(self, v) -> bool:
        return v == 0 or (self.fixed and abs(v) != 1 and self.arith.coef(v) is None)

    def _term(self, v, op: str, name: str, sign: int, macro: str = "IDS_TERM") -> tuple[int, str, bool]:
        if v == 1:
            return (sign, op, True)
        if v == -1:
            return (-sign, op, True)
        return (sign, f"{macro}({op}, {name})", False)

    def terms(self, prefix: str, values, operands: list[str], index: tuple[int, ...] = (), sign: int = 1,
              macro: str = "IDS_TERM") -> list:
        """The nonzero terms values[j] operands[j]; macro IDS_TERM32 for a wide (int32) operand."""
        return [self._term(v, op, f"{prefix}_{'_'.join(map(str, index + (j,)))}", sign, macro)
                for j, (v, op) in enumerate(zip(np.asarray(values, dtype=F32), operands)) if not self._skip(v)]

    def one(self, prefix: str, values, j: int, operand: str, index: tuple[int, ...] = (), sign: int = 1,
            macro: str = "IDS_TERM") -> list:
        """The term of entry j alone (a vector's entry named prefix_j)."""
        v = np.asarray(values, dtype=F32)[j]
        return [] if self._skip(v) else [self._term(v, operand, f"{prefix}_{'_'.join(map(str, index + (j,)))}", sign, macro)]

    def scalar(self, name: str, v, operand: str, sign: int = 1) -> list:
        """The row term of coefficient macro `name` (value v) times `operand`; none where v rounds to 0."""
        v = F32(v)
        return [] if self._skip(v) else [self._term(v, operand, name, sign)]

    def lit(self, expr: str, sign: int = 1) -> list:
        """A row term that is a C expression added as it is (a value, not a product)."""
        return [(sign, expr, True)]

    def row(self, *parts: list, wide: bool = False) -> str:
        """The C of a row. wide: a wide (int32) state's row in an int16 build, a chain of
        saturating int32 adds (ids_padd / ids_psub) as the reference's _row with a width."""
        items = [t for part in parts for t in part]
        if not items:
            return "IDS_ZERO"
        if self.fixed and wide:
            sign, expr, _ = items[0]
            out = expr if sign > 0 else f"ids_neg32({expr})"
            for sign, expr, _ in items[1:]:
                out = f"{'ids_padd' if sign > 0 else 'ids_psub'}({out}, {expr})"
            return out

        def text(plain: bool, expr: str) -> str:
            return f"(ids_acc_t){expr}" if self.fixed and plain else expr  # ids_arith.h: exact sums

        sign, expr, plain = items[0]
        out = ("-" if sign < 0 else "") + text(plain, expr)
        for sign, expr, plain in items[1:]:
            out += (" + " if sign > 0 else " - ") + text(plain, expr)
        return f"ids_sat({out})" if self.fixed else out

    def padd(self, *parts: str | None) -> str:
        """A sum of powers (int32 in fixed point): an ids_padd chain."""
        present = [p for p in parts if p]
        if not present:
            return "0"
        out = present[0]
        for p in present[1:]:
            out = f"ids_padd({out}, {p})"
        return out


def _signal_context(s, e: Emitter) -> dict:
    if s.length == 0:  # no CAN layout: only the range and jump checks
        first = last = shift = 0
    elif s.big_endian:
        msb = (s.start // 8) * 8 + (7 - s.start % 8)
        first, last = msb // 8, (msb + s.length - 1) // 8
        shift = (last + 1) * 8 - (msb + s.length)
    else:
        first, last = s.start // 8, (s.start + s.length - 1) // 8
        shift = s.start - first * 8
    if last - first + 1 > 4 or s.length > 31:
        raise ValueError(f"signal {s.name!r} spans more than 4 bytes or 31 bits; the generated decoder handles less")
    d = dict(vars(s), key=s.key, first_byte=first, end_byte=last + 1, n_bytes=last - first + 1, shift=shift,
             mask=f"0x{(1 << s.length) - 1:X}", sign_bit=f"0x{1 << max(s.length - 1, 0):X}",
             scale_c=c_float(s.scale), offset_c=e.val(s.offset), minimum_c=e.val(s.minimum),
             maximum_c=e.val(s.maximum), jump_c=e.val(s.jump_limit), check_jump=bool(np.isfinite(s.jump_limit)))
    # the range check's comparisons, those a count's type does not make vacuous
    if e.fixed:
        lo, hi = e.arith.value(s.minimum), e.arith.value(s.maximum)
        d["range_checks"] = ([f"{d['minimum_c']} <= v[{{i}}]"] if lo > e.arith.lo else []) + \
                            ([f"v[{{i}}] <= {d['maximum_c']}"] if hi < e.arith.hi else [])
    else:  # as int32 compares of the values' order keys (ids_key): no soft-float compare per limit
        d["range_checks"] = [f"ids_key(v[{{i}}]) >= {float_key(s.minimum)}L /* {d['minimum_c']} */",
                             f"ids_key(v[{{i}}]) <= {float_key(s.maximum)}L /* {d['maximum_c']} */"]
    # a valid value: finite and within its limits. In float32 the two finite limits' keys reject
    # NaN and +-inf too (their keys lie beyond every finite float's), so no test of its own
    d["valid_checks"] = (["ids_finite(v[{i}])"] if e.fixed else []) + d["range_checks"]
    # a jump of a valid value from the last valid one (both finite: their distance is no NaN, and
    # its key compares as the float would)
    jump = "ids_abs(ids_sub(v[{i}], last_valid[{i}]))"
    d["jump_check"] = (f"{jump} > {d['jump_c']}" if e.fixed or not d["check_jump"] else
                       f"ids_key({jump}) > {float_key(s.jump_limit)}L /* {d['jump_c']} */")
    if e.fixed:  # raw -> counts: floor(raw m / 2^sh) + offset (ids_mul_raw)
        m, sh = quantize(s.scale) or (0, 0)
        d.update(scale_m=m, scale_sh=sh, offset_raw=c_int32(round(s.offset)))
    return d


def _loop_context(lp, e: Emitter, reads: int, measured: int, predicts: bool) -> dict:
    d = dict(vars(lp), reads=reads, measured=measured, predicts=predicts, input_mask=sum(1 << i for i in set(lp.inputs)),
             n=lp.n, m=lp.m, p=lp.p, output=lp.output, NAME=lp.name.upper(), n_u=1 if lp.error_input else len(lp.inputs))
    wide = e.fixed and lp.state_width != e.width  # an int32 state in an int16 build (a controller replica)
    d["boot_len"] = 0 if lp.boot_K is None else len(lp.boot_K)  # the start's table (a replica's: its resynchronization)
    if d["boot_len"]:
        d["boot_k"] = ["{" + ", ".join(e.coef_entry(v) for v in K.ravel()) + "}" for K in lp.boot_K]
        d["boot_n"] = ["{" + ", ".join(e.coef_entry(v) for v in N.ravel()) + "}" for N in lp.boot_N]
    d["fragment"] = KIND_FRAGMENTS[lp.kind]  # templates/loops/: the kind's state, constants and functions
    d.update(wide=wide, x_type="int32_t" if wide else "ids_value_t", x_term="IDS_TERM32" if wide else "IDS_TERM")
    N = f"IDS_{lp.name.upper()}"
    single = lp.p == 1  # one output: vectors named by one index, as ever; several: matrices
    d.update(A_t=lp.A, B_t=lp.B, C_t=lp.C[0] if single else lp.C, D_t=lp.D[0] if single else lp.D,
             K_t=lp.K[:, 0] if single else lp.K, offset_c=e.val(lp.offset[0]),
             offsets_c=[e.val(v) for v in lp.offset], g_c=e.pval(lp.threshold.g), threshold_c0_c=e.val(lp.threshold.c0),
             intercept_c=e.val(lp.intercept))
    if lp.regime is not None:  # the signal's own value against the bounds: counts, or float32 order keys
        value = f"el->values[{lp.regime_signal}]"
        tests = []
        for bound, op, macro in ((lp.regime.low, ">=", "LOW"), (lp.regime.high, "<=", "HIGH")):
            if bound is not None:
                tests.append(f"{value} {op} {N}_REGIME_{macro}" if e.fixed else
                             f"ids_key({value}) {op} {float_key(bound)}L /* {N}_REGIME_{macro} */")
        d["regime_test"] = " && ".join(tests)
        d["regime_bounds"] = [(macro, e.val(bound)) for bound, macro in ((lp.regime.low, "LOW"), (lp.regime.high, "HIGH"))
                              if bound is not None]
        d.update(regime_g_c=e.pval(lp.regime.g), regime_rule=c_comment(lp.regime.text()))
    # a loop on the context model (config.on_context_model) filters the correction d: no B
    d["variants"] = [dict(suffix="", B="_B", B_t=np.zeros_like(lp.B) if lp.on_context else lp.B, D="_D", D_t=d["D_t"])]
    if lp.B0 is not None:
        d["variants"].append(dict(suffix="_nominal", B="_B0", B_t=lp.B0, D="_D0", D_t=lp.D0[0] if single else lp.D0))
    defines = e.wide_defines(f"{N}_A_THR", lp.threshold.a) + e.coef_defines(f"{N}_SLOPE", lp.slope)
    if lp.input_form == "scaled":
        defines.append(f"#define {N}_SCALE_SHIFT {lp.scale_shift}")
    if lp.B0 is not None:
        defines += e.macros(f"{N}_B0", lp.B0) + e.macros(f"{N}_D0", lp.D0[0] if single else lp.D0)
    d["whiten_power"] = lp.whiten is not None  # |W r|^2; float32 with one output: r^2 Sigma^-1
    if lp.window_weights:
        defines += e.macros(f"{N}_MW", lp.window_weights)
    if lp.whiten is not None:
        defines += e.macros(f"{N}_W", lp.whiten)
    else:
        defines += [f"#define {N}_SIGMA_INV {c_float(lp.sigma_inv[0, 0])}"]
    if lp.kind == "scheduled":
        d.update(K_load_t=lp.K_load[:, 0] if single else lp.K_load)
        defines += e.coef_defines(f"{N}_TO_NOMINAL", lp.to_nominal[0, 0]) if single else \
            e.macros(f"{N}_TO_NOMINAL", lp.to_nominal)
    if lp.kind == "saturating":
        weights = lp.sched_W if e.fixed else lp.sched_sinv
        d.update(sched_len=len(lp.sched_K),
                 sched_k=["{" + ", ".join(e.coef_entry(v) for v in row) + "}" for row in lp.sched_K],
                 sched_w=[e.coef_entry(v) for v in weights])
    d["defines"] = [x for x in defines if not x.startswith(f"#define {N}_A_THR") or lp.threshold.adaptive]
    return d


def _unsigned_for_bits(bits: int, what: str) -> str:
    """The smallest C unsigned type with `bits` bits: a mask with one bit per signal or loop."""
    for width in (8, 16, 32):
        if bits <= width:
            return f"uint{width}_t"
    raise ValueError(f"{bits} {what}: the generated C holds at most 32")


def template_context(cfg: IdsConfig, target: str, numeric: str = "float") -> dict:
    """The jinja2 context the templates render `cfg` with, for `target` and `numeric` (fixed
    point: the configuration in counts, scaling.fixed_config).

    Returns
    -------
    dict
        The templates' variables; StrictUndefined makes a missing one an error.
    """
    if numeric == "fixed":
        cfg = fixed_config(cfg)
    e = Emitter(numeric, cfg.width)
    inputs = "; ".join(f"{path} sha256 {sha}" for path, sha in cfg.inputs_sha256.items())
    ctx = None
    if cfg.context is not None:
        c = cfg.context
        ctx = dict(signal=c.signal, input=c.input, n=c.A.shape[0], A=c.A, B=c.B[:, 0],
                   C=c.C[0], D=c.D[0], offset_c=e.val(c.offset), magnitude=c.magnitude,
                   X0=None if c.X0 is None else c.X0[:, 0])
    # per row, per pair: the timing messages that narrow the row to it (IdsConfig.pair_messages),
    # each row padded to the widest with 0 (no pair there)
    pair_messages = cfg.pair_messages() if cfg.can and cfg.timing else []
    max_pairs = max((len(row) for row in pair_messages), default=0)
    pair_messages = [row + [0] * (max_pairs - len(row)) for row in pair_messages]
    return dict(
        banner=c_comment(f"Generated by idtool {cfg.version} (codegen --target {target}, numeric {numeric}) for "
                         f"system {cfg.system!r} from: {inputs}. Do not edit."),
        api_version=API_VERSION, numeric=numeric, fixed=e.fixed, width=cfg.width,
        signals=[_signal_context(s, e) for s in cfg.signals],
        loops=[_loop_context(lp, e, cfg.signals_read(lp), cfg.signals_measured(lp), cfg.predicts(lp))
               for lp in cfg.loops], context=ctx,
        signal_mask_type=_unsigned_for_bits(len(cfg.signals), "signals"),
        row_type="int8_t" if len(cfg.rows) <= 127 else "int16_t",  # schema.MAX_ROWS bounds it
        sampled_before=[dict(signal=i, reference=r) for i, r in cfg.sampled_before],
        unsure_signals=cfg.unsure_after_anchor,
        resampled=[dict(signal=i, name=cfg.signals[i].name, mask='0x%XUL' % 2 ** i) for i in cfg.resampled],
        resampled_mask='0x%XUL' % sum(1 << i for i in cfg.resampled),
        max_span_us=max_span_us(cfg.sample_time_us), fraction_bits=fraction_bits(cfg.sample_time_us),
        flag_names=cfg.flag_names,
        sample_time_us=cfg.sample_time_us, guard_us=guard_us(cfg.sample_time_us), gap_samples=GAP_SAMPLES,
        pll_div=1 << PLL_SHIFT, timing=cfg.timing if cfg.can else [], timing_div=1 << PHASE_SHIFT,
        kinds=len(KINDS), kind_mask=(1 << len(KINDS)) - 1, rate_periods=RATE_PERIODS, rate_bits=RATE_BITS,
        rate_lags=RATE_LAGS, rate_max_dev=RATE_MAX_DEV_US,
        bus_errors=cfg.max_bus_errors if cfg.can and cfg.timing else None, bus_errors_bit=BUS_ERRORS_BIT,
        ids_sample_last=cfg.ids_sample_last, anchor=cfg.anchor, warmup=cfg.warmup, lead=cfg.lead, depth=cfg.depth,
        pattern_window=cfg.pattern_window, context_band=e.val(cfg.context_band),
        patterns=[dict(bits=sum(b << i for i, b in enumerate(r["pattern"])), pattern=list(r["pattern"]),
                       label=c_comment(r["attack"]))
                  for r in cfg.rows],
        localized=cfg.localized, can=cfg.can,
        # per row, per pair: the timing messages that narrow the row to it (IdsConfig.pair_messages)
        pair_messages=pair_messages, narrowing=any(any(row) for row in pair_messages), max_pairs=max_pairs,
        banded=cfg.context is not None and bool(np.isfinite(cfg.context_band)),  # a load band to judge the context by
        has_saturating=any(lp.kind == "saturating" for lp in cfg.loops),
        has_wide=e.fixed and any(lp.state_width != cfg.width for lp in cfg.loops),
        has_scaled=any(lp.input_form == "scaled" for lp in cfg.loops),
        max_n=max(lp.n for lp in cfg.loops), max_m=max(lp.m for lp in cfg.loops), max_p=max(lp.p for lp in cfg.loops),
        max_nc=max(ctx["n"] if ctx else 1, 1), max_w=cfg.max_change_window,
        signal_exp=[s.exp for s in cfg.signals], context_exp=cfg.context_exp,
        macros=e.macros, padd=e.padd, c_array=c_array, val=e.val, pval=e.pval,
        row=e.row, terms=e.terms, one=e.one, scalar=e.scalar, lit=e.lit,
        gain_update=e.gain_update, squares=lambda p: [f"IDS_SQUARE(t{i})" for i in range(p)])


def render(cfg: IdsConfig, target: str = "host", numeric: str = "float") -> dict[str, bytes]:
    """{file name: content} of the generated C: the rendered files and the hand-written runtime."""
    if target not in TARGETS:
        raise ValueError(f"unknown target {target!r}")
    if len(cfg.flag_names) > 8:
        raise ValueError(f"{len(cfg.flag_names)} alarm flags ({', '.join(cfg.flag_names)}): the generated C's "
                         "ids_output_t.flags holds 8")
    members = {lp.name for lp in cfg.loops} | {f"{lp.name}_confirm" for lp in cfg.loops if lp.schedule.confirm_lead}
    for lp in cfg.loops:
        clash = {lp.name, f"{lp.name}_confirm"} & (STATE_MEMBERS | (members - {lp.name, f"{lp.name}_confirm"}))
        if clash:
            raise ValueError(f"loop {lp.name!r}: its filter state would be ids_state_t's member {sorted(clash)[0]!r}, "
                             "which the runtime uses; rename the loop")
    import jinja2  # on use: the IDS runtime imports this package for its configuration, not to render

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates_dir())), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True, autoescape=False)
    context = template_context(cfg, target, numeric)
    files = {name: env.get_template(name + ".j2").render(**context).encode() for name in FILES}
    files.update({name: (templates_dir() / "runtime" / name).read_bytes() for name in RUNTIME_FILES})
    return files
