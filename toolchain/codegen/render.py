"""Fill templates/ (jinja2, StrictUndefined) with an IdsConfig: ids_config.h, ids.h, ids.c.

The templates are written once for both number systems: values are `ids_value_t` (float or
int32 Q16), sums are ids_add chains, a coefficient product is IDS_MULC(x, NAME) (NAME * x in
float; ids_mul(x, NAME_M, NAME_SH) in fixed point), and this module writes the constants. A
float is written as the shortest decimal that reads back as the same float32, f-suffixed
(avr-gcc's double is 32-bit; the host's is not: an unsuffixed literal would differ). Sums are
unrolled without their zero terms and multiplies by +-1 (the reference's results exactly). No
timestamp: the banner names the idtool version and the SHA-256 of each input.
"""

from __future__ import annotations

import jinja2
import numpy as np

from ..resources import templates_dir
from .arith import P_RESET_MAX_FIXED, power_format, quantize, to_q16
from .config import F32, IdsConfig

API_VERSION = 2
TARGETS = ("avr", "host", "cortex-m")
NUMERICS = ("float", "fixed")
FILES = ("ids_config.h", "ids.h", "ids.c")
FLT_MAX_LITERAL = "3.40282347e+38f"
RAW_SCALE_BITS = 24  # fixed point: a DBC scale as an int32 with 24 fractional bits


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
    return "INT32_MIN" if v == -(2 ** 31) else f"((int32_t){v}L)"


def c_array(a) -> str:
    a = np.asarray(a)
    if a.ndim == 1:
        return "{" + ", ".join(c_float(v) for v in a) + "}"
    return "{" + ", ".join(c_array(row) for row in a) + "}"


class Emitter:
    """C text for one number system."""

    def __init__(self, numeric: str):
        if numeric not in NUMERICS:
            raise ValueError(f"unknown numeric {numeric!r}")
        self.numeric = numeric
        self.fixed = numeric == "fixed"

    def val(self, x) -> str:
        """A value constant."""
        return c_int32(to_q16(x)) if self.fixed else c_float(x)

    def coef_defines(self, name: str, v) -> list[str]:
        if not self.fixed:
            return [f"#define {name} {c_float(v)}"]
        q = quantize(v)
        if q is None:
            return [f"#define {name}_M 0", f"#define {name}_SH 0"]
        return [f"#define {name}_M {q[0]}", f"#define {name}_SH {q[1]}"]

    def macros(self, prefix: str, values) -> list[str]:
        """#defines for the entries the unrolled code multiplies by (not 0, not +-1)."""
        a = np.asarray(values, dtype=F32)
        lines = []
        for idx in np.ndindex(a.shape):
            v = a[idx]
            if v != 0 and abs(v) != 1:
                lines += self.coef_defines(f"{prefix}_{'_'.join(map(str, idx))}", v)
        return lines

    def value_macros(self, prefix: str, values) -> list[str]:
        a = np.asarray(values, dtype=F32)
        return [f"#define {prefix}_{'_'.join(map(str, idx))} {self.val(a[idx])}" for idx in np.ndindex(a.shape)
                if a[idx] != 0]

    def dot(self, prefix: str, values, operands: list[str], index: tuple[int, ...] = ()) -> str | None:
        """sum_j values[j] * operands[j], left to right, without the zero terms: the reference's
        sum from 0 exactly (adding +-0, or 0 in fixed point, changes no value a test can see)."""
        terms = []
        for j, (v, op) in enumerate(zip(np.asarray(values, dtype=F32), operands)):
            if v == 0 or (self.fixed and quantize(v) is None):
                continue
            if v == 1:
                terms.append(op)
            elif v == -1:
                terms.append(f"ids_neg({op})")
            else:
                terms.append(f"IDS_MULC({op}, {prefix}_{'_'.join(map(str, index + (j,)))})")
        if not terms:
            return None
        out = terms[0]
        for t in terms[1:]:
            out = f"ids_add({out}, {t})"
        return out

    def term(self, prefix: str, values, j: int, operand: str, index: tuple[int, ...] = ()) -> str | None:
        masked = np.where(np.arange(len(values)) == j, np.asarray(values, dtype=F32), F32(0))
        return self.dot(prefix, masked, [operand if k == j else "" for k in range(len(values))], index)

    def gain_update(self, prefix: str, gain, j: int, target: str, r: str, p: int) -> str | None:
        """target + sum_i gain[j, i] r_i, left to right without the zero gains (the reference's
        _update); None when every gain of row j is zero. One output: gain is the column K[:, 0]."""
        if p == 1:
            t = self.term(prefix, gain, j, r)
            return None if t is None else f"ids_add({target}, {t})"
        terms = [self.term(prefix, gain[j], i, f"{r}[{i}]", (j,)) for i in range(p)]
        terms = [t for t in terms if t]
        return self.add(target, *terms) if terms else None

    def add(self, *parts: str | None) -> str:
        present = [p for p in parts if p]
        if not present:
            return "IDS_ZERO"
        out = present[0]
        for p in present[1:]:
            out = f"ids_add({out}, {p})"
        return out


def _signal_context(s, e: Emitter) -> dict:
    if s.big_endian:
        msb = (s.start // 8) * 8 + (7 - s.start % 8)
        first, last = msb // 8, (msb + s.length - 1) // 8
        shift = (last + 1) * 8 - (msb + s.length)
    else:
        first, last = s.start // 8, (s.start + s.length - 1) // 8
        shift = s.start - first * 8
    if last - first + 1 > 4 or s.length > 31:
        raise ValueError(f"signal {s.name!r} spans more than 4 bytes or 31 bits; the generated decoder handles less")
    return dict(vars(s), first_byte=first, end_byte=last + 1, n_bytes=last - first + 1, shift=shift,
                mask=f"0x{(1 << s.length) - 1:X}", sign_bit=f"0x{1 << (s.length - 1):X}",
                scale_c=c_float(s.scale), offset_c=e.val(s.offset), minimum_c=e.val(s.minimum),
                maximum_c=e.val(s.maximum), jump_c=e.val(s.jump_limit), check_jump=bool(np.isfinite(s.jump_limit)),
                scale_raw=round(s.scale * 2 ** RAW_SCALE_BITS))


def _loop_context(lp, e: Emitter) -> dict:
    d = dict(vars(lp), n=lp.n, m=lp.m, p=lp.p, output=lp.output, NAME=lp.name.upper(), n_u=1 if lp.error_input else len(lp.inputs))
    N = f"IDS_{lp.name.upper()}"
    single = lp.p == 1  # one output: vectors named by one index, as ever; several: matrices
    d.update(A_t=lp.A, B_t=lp.B, C_t=lp.C[0] if single else lp.C, D_t=lp.D[0] if single else lp.D,
             K_t=lp.K[:, 0] if single else lp.K, offset_c=e.val(lp.offset[0]),
             offsets_c=[e.val(v) for v in lp.offset], g_c=e.val(lp.g), g_c0_c=e.val(lp.g_c0),
             intercept_c=e.val(lp.intercept))
    defines = e.coef_defines(f"{N}_A_THR", lp.a) + e.coef_defines(f"{N}_SLOPE", lp.slope)
    if not single:
        defines += e.macros(f"{N}_W", lp.whiten)
    elif e.fixed:
        s_r, m, sh = power_format(float(lp.sigma_inv[0, 0]))
        defines += [f"#define {N}_RSHIFT {s_r}", f"#define {N}_SINV_M {m}", f"#define {N}_SINV_SH {sh}"]
    else:
        defines += [f"#define {N}_SIGMA_INV {c_float(lp.sigma_inv[0, 0])}"]
    if lp.kind == "scheduled":
        d.update(K_load_t=lp.K_load[:, 0] if single else lp.K_load, c0_c=e.val(lp.c0), level_c=e.val(lp.level))
        defines += e.coef_defines(f"{N}_TO_NOMINAL", lp.to_nominal[0, 0]) if single else \
            e.macros(f"{N}_TO_NOMINAL", lp.to_nominal)
    if lp.kind == "saturating":
        P_reset = min(float(lp.P_reset), P_RESET_MAX_FIXED) if e.fixed else lp.P_reset
        d.update(Q_t=lp.Q, lo_c=e.val(lp.lo), hi_c=e.val(lp.hi), R_c=e.val(lp.R),
                 P_reset_c=e.val(P_reset), sigma_resync_c=e.val(lp.sigma_resync))
    d["defines"] = [x for x in defines if not x.startswith(f"#define {N}_A_THR") or lp.threshold_adaptive]
    return d


def template_context(cfg: IdsConfig, target: str, numeric: str = "float") -> dict:
    e = Emitter(numeric)
    inputs = "; ".join(f"{path} sha256 {sha}" for path, sha in cfg.inputs_sha256.items())
    ctx = None
    if cfg.context is not None:
        c = cfg.context
        ctx = dict(signal=c.signal, input=c.input, n=c.A.shape[0], A=c.A, B=c.B[:, 0],
                   C=c.C[0], D=c.D[0], offset_c=e.val(c.offset), magnitude=c.magnitude)
    return dict(
        banner=f"Generated by idtool {cfg.version} (codegen --target {target}, numeric {numeric}) for system "
               f"{cfg.system!r} from: {inputs}. Do not edit.",
        api_version=API_VERSION, numeric=numeric, fixed=e.fixed,
        signals=[_signal_context(s, e) for s in cfg.signals],
        loops=[_loop_context(lp, e) for lp in cfg.loops], context=ctx, flag_names=cfg.flag_names,
        sample_time_us=cfg.sample_time_us, guard_us=int(round(0.2 * cfg.sample_time_us)),
        ids_sample_last=cfg.ids_sample_last, anchor=cfg.anchor, warmup=cfg.warmup, lead=cfg.lead,
        pattern_window=cfg.pattern_window, context_band=e.val(cfg.context_band),
        patterns=[dict(bits=sum(b << i for i, b in enumerate(r["pattern"])), pattern=list(r["pattern"]), label=r["attack"])
                  for r in cfg.rows],
        has_saturating=any(lp.kind == "saturating" for lp in cfg.loops),
        has_scaled=any(lp.input_form == "scaled" for lp in cfg.loops),
        max_n=max(lp.n for lp in cfg.loops), max_m=max(lp.m for lp in cfg.loops), max_p=max(lp.p for lp in cfg.loops),
        max_nc=max(ctx["n"] if ctx else 1, 1), max_w=cfg.max_change_window, raw_scale_bits=RAW_SCALE_BITS,
        macros=e.macros, value_macros=e.value_macros, dot=e.dot, add=e.add, term=e.term, c_array=c_array,
        gain_update=e.gain_update, squares=lambda p: [f"IDS_SQUARE(t{i})" for i in range(p)])


MIN_SIGMA_COUNTS = 64  # Q16: a residual's sigma must span this many counts (resolution sigma / 64)


def check_fixed_resolution(cfg: IdsConfig) -> None:
    """Refuse Q16 where it cannot resolve a residual: a sigma of a few counts (an angle in radians
    beside a 1.5e-5 resolution) makes the fixed-point powers noise. The fix is the signal's unit."""
    for lp in cfg.loops:
        sigmas = np.sqrt(np.diag(np.linalg.inv(np.asarray(lp.sigma_inv, float))))
        for out, sigma in zip(lp.outputs, sigmas):
            counts = sigma * 2.0 ** 16
            if counts < MIN_SIGMA_COUNTS:
                name = cfg.signals[out].name
                raise ValueError(f"--numeric fixed: loop {lp.name!r} residual of {name} has sigma {sigma:.3g}, "
                                 f"{counts:.1f} Q16 counts (need {MIN_SIGMA_COUNTS}): carry {name} in a smaller unit "
                                 "(e.g. mrad for rad) or use --numeric float")


def render(cfg: IdsConfig, target: str = "host", numeric: str = "float") -> dict[str, bytes]:
    """{file name: content} of the generated C."""
    if target not in TARGETS:
        raise ValueError(f"unknown target {target!r}")
    if numeric == "fixed":
        check_fixed_resolution(cfg)
    if len(cfg.flag_names) > 8 or len(cfg.signals) > 8:
        raise ValueError("the generated runtime packs flags and signals into 8-bit masks (at most 8 each)")
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates_dir())), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True, autoescape=False)
    context = template_context(cfg, target, numeric)
    return {name: env.get_template(name + ".j2").render(**context).encode() for name in FILES}
