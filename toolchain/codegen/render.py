"""Fill templates/ (jinja2, StrictUndefined) with an IdsConfig: ids_config.h, ids.h, ids.c.

Every float is written as the shortest decimal that reads back as the same float32, f-suffixed
(avr-gcc's double is 32-bit; the host's is not: an unsuffixed literal would differ). No
timestamp: the banner names the idtool version and the SHA-256 of each input.
"""

from __future__ import annotations

import jinja2
import numpy as np

from ..resources import templates_dir
from .config import F32, IdsConfig

API_VERSION = 1
TARGETS = ("avr", "host", "cortex-m")
FILES = ("ids_config.h", "ids.h", "ids.c")
FLT_MAX_LITERAL = "3.40282347e+38f"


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


def c_array(a) -> str:
    a = np.asarray(a)
    if a.ndim == 1:
        return "{" + ", ".join(c_float(v) for v in a) + "}"
    return "{" + ", ".join(c_array(row) for row in a) + "}"


def _signal_context(s) -> dict:
    if s.big_endian:
        msb = (s.start // 8) * 8 + (7 - s.start % 8)
        first, last = msb // 8, (msb + s.length - 1) // 8
        shift = (last + 1) * 8 - (msb + s.length)
    else:
        first, last = s.start // 8, (s.start + s.length - 1) // 8
        shift = s.start - first * 8
    if last - first + 1 > 4:
        raise ValueError(f"signal {s.name!r} spans more than 4 bytes; the generated decoder handles up to 32 bits")
    return dict(vars(s), first_byte=first, end_byte=last + 1, n_bytes=last - first + 1, shift=shift,
                mask=f"0x{(1 << s.length) - 1:X}", sign_bit=f"0x{1 << (s.length - 1):X}",
                scale_c=c_float(s.scale), offset_c=c_float(s.offset), minimum_c=c_float(s.minimum),
                maximum_c=c_float(s.maximum), jump_c=c_float(s.jump_limit), check_jump=bool(np.isfinite(s.jump_limit)))


def _loop_context(lp) -> dict:
    d = dict(vars(lp), n=lp.n, m=lp.m, NAME=lp.name.upper(), n_u=1 if lp.error_input else len(lp.inputs))
    d.update(A_t=lp.A, B_t=lp.B, C_t=lp.C[0], D_t=lp.D[0], K_t=lp.K[:, 0],
             offset_c=c_float(lp.offset[0]), sigma_inv_c=c_float(lp.sigma_inv[0, 0]), g_c=c_float(lp.g),
             a_c=c_float(lp.a), g_c0_c=c_float(lp.g_c0), slope_c=c_float(lp.slope), intercept_c=c_float(lp.intercept))
    if lp.kind == "scheduled":
        d.update(K_load_t=lp.K_load[:, 0], to_nominal_c=c_float(lp.to_nominal[0, 0]), c0_c=c_float(lp.c0),
                 level_c=c_float(lp.level), load_sign_c=c_float(lp.load_sign))
    if lp.kind == "saturating":
        d.update(Q_t=lp.Q, lo_c=c_float(lp.lo), hi_c=c_float(lp.hi), R_c=c_float(lp.R),
                 P_reset_c=c_float(lp.P_reset), sigma_resync_c=c_float(lp.sigma_resync))
    return d


def coefficient_macros(prefix: str, values) -> list[str]:
    """#define lines for a matrix's entries that the unrolled code multiplies by: zeros are
    dropped from the sums and ones (and minus ones) are not multiplications, so only the rest
    get a name (PREFIX_i_j, or PREFIX_i for a vector)."""
    a = np.asarray(values, dtype=F32)
    lines = []
    for idx in np.ndindex(a.shape):
        v = a[idx]
        if v != 0 and abs(v) != 1:
            lines.append(f"#define {prefix}_{'_'.join(map(str, idx))} {c_float(v)}")
    return lines


def dot(prefix: str, values, operands: list[str], index: tuple[int, ...] = ()) -> str | None:
    """sum_j values[j] * operands[j] as C, left to right, without the zero terms: the same float32
    result as the reference's sum from 0 (adding +-0 changes nothing but the sign of a zero,
    which no output shows: powers are squares, the rest are comparisons)."""
    terms = []
    for j, (v, op) in enumerate(zip(np.asarray(values, dtype=F32), operands)):
        if v == 0:
            continue
        if v == 1:
            terms.append(op)
        elif v == -1:
            terms.append(f"(-{op})")
        else:
            terms.append(f"{prefix}_{'_'.join(map(str, index + (j,)))} * {op}")
    return " + ".join(terms) if terms else None


def term(prefix: str, values, j: int, operand: str) -> str | None:
    """values[j] * operand as C (None when values[j] is zero)."""
    masked = np.where(np.arange(len(values)) == j, np.asarray(values, dtype=F32), F32(0))
    return dot(prefix, masked, [operand if k == j else "" for k in range(len(values))])


def entry(prefix: str, values, index: tuple[int, ...]) -> str | None:
    """One matrix entry as C: its macro, a literal for +-1, None for zero."""
    v = np.asarray(values, dtype=F32)[index]
    if v == 0:
        return None
    if abs(v) == 1:
        return c_float(v)
    return f"{prefix}_{'_'.join(map(str, index))}"


def add(*parts: str | None) -> str:
    """(a) + (b) of the non-empty parts, in order; 0.0f when all are empty."""
    present = [p for p in parts if p]
    if not present:
        return "0.0f"
    return present[0] if len(present) == 1 else " + ".join(f"({p})" for p in present)


def template_context(cfg: IdsConfig, target: str) -> dict:
    inputs = "; ".join(f"{path} sha256 {sha}" for path, sha in cfg.inputs_sha256.items())
    ctx = None
    if cfg.context is not None:
        c = cfg.context
        ctx = dict(signal=c.signal, input=c.input, n=c.A.shape[0], A=c.A, B=c.B[:, 0],
                   C=c.C[0], D=c.D[0], offset_c=c_float(c.offset))
    n_flags = len(cfg.flag_names)
    return dict(
        banner=f"Generated by idtool {cfg.version} (codegen --target {target}, numeric float) for system "
               f"{cfg.system!r} from: {inputs}. Do not edit.",
        api_version=API_VERSION, signals=[_signal_context(s) for s in cfg.signals],
        loops=[_loop_context(lp) for lp in cfg.loops], context=ctx, flag_names=cfg.flag_names,
        sample_time_us=cfg.sample_time_us, guard_us=int(round(0.2 * cfg.sample_time_us)),
        ids_sample_last=cfg.ids_sample_last, anchor=cfg.anchor, warmup=cfg.warmup, lead=cfg.lead,
        pattern_window=cfg.pattern_window, context_band=c_float(cfg.context_band),
        patterns=[dict(bits=sum(b << i for i, b in enumerate(p)), pattern=p, label=label)
                  for p, label in zip(cfg.patterns, cfg.row_labels)],
        max_n=max(lp.n for lp in cfg.loops), max_m=max(lp.m for lp in cfg.loops),
        max_nc=max(ctx["n"] if ctx else 1, 1), max_w=cfg.max_change_window, n_flags=n_flags, macros=coefficient_macros, dot=dot, add=add, term=term, entry=entry,
        c_array=c_array)


def render(cfg: IdsConfig, target: str = "host") -> dict[str, bytes]:
    """{file name: content} of the generated C."""
    if target not in TARGETS:
        raise ValueError(f"unknown target {target!r}")
    if len(cfg.flag_names) > 8 or len(cfg.signals) > 8:
        raise ValueError("the generated runtime packs flags and signals into 8-bit masks (at most 8 each)")
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates_dir())), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True, autoescape=False)
    context = template_context(cfg, target)
    return {name: env.get_template(name + ".j2").render(**context).encode() for name in FILES}
