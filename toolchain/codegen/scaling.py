"""--numeric fixed: the ECU's configuration in counts, for 8-bit targets.

Every signal and every filter state is an int16 count of its own binary unit 2^e. The exponent
is the smallest whose int16 range holds HEADROOM times the largest magnitude the calibration's
logs show (a state's from a float32 run of the reference detector over those logs). The models
are rescaled to these units (a similarity transform by powers of two: exact in float32), so the
runtime never converts between them:
    A'_ij = A_ij 2^(e_xj - e_xi),  B'_ij = B_ij 2^(e_vj - e_xi),  C'_ij = C_ij 2^(e_xj - e_yi), ...
A residual power is built from the whitened residual in sigma / 256 (W' = 256 W 2^e_y), so
thresholds stay the powers calibrate chose, in Q16.

A value beyond its unit's range (twice the largest logged, HEADROOM = 2) is held at the limit
and judged there; a value outside its DBC range is invalid, as in the float build. A controller
replica's state is an int32 in its command's unit: while the command
saturates, the replica's integrator winds up by the law alone (to 3000 PWM in S5, beside a
residual sigma of 0.23), and whether the law still asks for the limit is what the residual
judges then.

Counts are int16 where that resolves every residual (MIN_SIGMA_COUNTS counts per sigma: the DC
motor), else int32 (lane keeping: its LQG replica's residual is the steering command's rounding,
sigma 0.04 mrad beside commands of 128 mrad, 2.5 int16 counts).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .arith import WHITE_BITS, WIDTHS, count_limit, decode_counts, missing_count, quantize, to_counts
from .config import ContextModel, IdsConfig, Loop, SignalLayout
from .reference import ReferenceIds

__all__ = ["HEADROOM", "MIN_SIGMA_COUNTS", "as_decoded", "encode", "exponent", "fixed_config", "headroom",
           "reference_ids", "valid_limit"]

HEADROOM = 2.0  # an int16 count's range covers this many times the largest magnitude logged
MIN_SIGMA_COUNTS = 12  # a residual's sigma must span this many counts (rounding noise 1/1700 of its variance)


def headroom(width: int) -> float:
    """How many times the largest logged magnitude a count's range covers: int32 has bits to spare."""
    return HEADROOM if width == 16 else 256.0


def valid_limit(width: int) -> int:
    """The largest valid count: count_limit itself marks a held (out-of-range) value."""
    return count_limit(width) - 1


def exponent(magnitude: float, width: int = 16) -> int:
    """The smallest e with valid_limit 2^e >= magnitude."""
    limit = valid_limit(width)
    e = math.ceil(math.log2(magnitude / limit))
    while limit * 2.0 ** (e - 1) >= magnitude:
        e -= 1
    return e


def _rescale(M, e_rows, e_cols) -> np.ndarray:
    """M with row variables in units 2^e_rows and column variables in 2^e_cols."""
    M = np.atleast_2d(np.asarray(M, dtype=np.float64))
    return M * np.exp2(np.asarray(e_cols, float)[None, :] - np.asarray(e_rows, float)[:, None])


def _signal_exponents(cfg: IdsConfig, width: int) -> list[int]:
    """A signal's unit covers twice what the logs show (a value the loops derive from it, a
    controller replica's unclamped command, may exceed the DBC range); int32 covers the DBC
    range too. A bus value beyond the unit's range is judged at the limit (_signal)."""
    exps = []
    for s in cfg.signals:
        seen = cfg.ranges.signals[s.name][0]
        dbc = max(abs(s.minimum), abs(s.maximum), abs(s.offset))
        magnitude = headroom(width) * seen if seen > 0 else dbc
        if width > 16 and np.isfinite(dbc):
            magnitude = max(magnitude, dbc)
        if not np.isfinite(magnitude) or magnitude <= 0:
            raise ValueError(f"--numeric fixed: signal {s.name!r} has no range (no DBC limits, never nonzero in the logs)")
        exps.append(exponent(magnitude, width))
    for lp in cfg.loops:  # a tracking error subtracts two signals: one unit for both
        if lp.error_input:
            a, b = lp.inputs[:2]
            exps[a] = exps[b] = max(exps[a], exps[b])
    return exps


def _state_magnitudes(cfg: IdsConfig) -> tuple[np.ndarray, list[np.ndarray], list[float]]:
    """max |x| of the context model's and each loop's states, and max |v| of each loop's
    (possibly scaled) input, as calibrate measured them (codegen.ranges)."""
    r = cfg.ranges
    return (np.asarray(r.context_states, float), [np.asarray(r.loop_states[lp.name], float) for lp in cfg.loops],
            [r.loop_inputs[lp.name] for lp in cfg.loops])


def _state_exponents(magnitudes: np.ndarray, fallback: int, width: int) -> list[int]:
    """One unit for every state of a model: the largest's. The models are in observable canonical
    form, whose ones then stay ones (no multiply), and each state's rounding is the output's."""
    m = float(np.max(magnitudes)) if len(magnitudes) else 0.0
    return [exponent(headroom(width) * m, width) if m > 0 and np.isfinite(m) else fallback] * len(magnitudes)


def _coarsest_residual(cfg: IdsConfig, exps: list[int]) -> tuple[float, str, str, float]:
    """(counts per sigma, loop, signal, sigma) of the residual the units resolve worst."""
    worst = (math.inf, "", "", 0.0)
    for lp in cfg.loops:
        sigmas = np.sqrt(np.diag(np.linalg.inv(np.asarray(lp.sigma_inv, float))))
        for out, sigma in zip(lp.outputs, sigmas):
            worst = min(worst, (sigma / 2.0 ** exps[out], lp.name, cfg.signals[out].name, float(sigma)))
    return worst


def _signal(s: SignalLayout, e: int, width: int) -> SignalLayout:
    """The layout in counts. A DBC limit beyond the unit's range becomes the held count itself:
    a value the bus can carry is never invalid for want of range, it is judged at the limit
    (an attacker cannot hide a speed of 600 rad/s in a unit that ends at 512). A value outside
    the DBC range is invalid, as in the float build (encode, the decoder)."""
    unit, limit, held = 2.0 ** e, valid_limit(width), count_limit(width)
    lo = math.ceil(s.minimum / unit) if np.isfinite(s.minimum) else -held
    hi = math.floor(s.maximum / unit) if np.isfinite(s.maximum) else held
    lo = lo if lo >= -limit else -held
    hi = hi if hi <= limit else held
    bounds = sorted(((s.minimum - s.offset) / s.scale, (s.maximum - s.offset) / s.scale))
    raw_lo = math.ceil(bounds[0]) if np.isfinite(bounds[0]) else None
    raw_hi = math.floor(bounds[1]) if np.isfinite(bounds[1]) else None
    return dataclasses.replace(s, scale=s.scale / unit, offset=s.offset / unit, minimum=float(lo), maximum=float(hi),
                               jump_limit=s.jump_limit / unit, exp=e, raw_lo=raw_lo, raw_hi=raw_hi)


def _loop(lp: Loop, e_sig: list[int], e_c: int, e_x: list[int], v_mag: float, width: int) -> Loop:
    e_in = [e_sig[i] for i in lp.inputs]
    e_u = e_in[:1] if lp.error_input else e_in
    e_v = e_u + ([e_c] if lp.input_form == "additive" else [])
    if lp.input_form == "scaled":  # u times the adaptive scale: a unit of its own where the scale exceeds 1
        e_v = [max(e, exponent(headroom(width) * v_mag, width)) if v_mag > 0 else e for e in e_u]
    e_y = [e_sig[o] for o in lp.outputs]
    unit_y = np.exp2(np.asarray(e_y, float))
    W = lp.whiten if lp.whiten is not None else np.sqrt(np.asarray(lp.sigma_inv, float))
    out = dataclasses.replace(
        lp, A=_rescale(lp.A, e_x, e_x), B=_rescale(lp.B, e_x, e_v), C=_rescale(lp.C, e_y, e_x), D=_rescale(lp.D, e_y, e_v),
        K=_rescale(lp.K, e_x, e_y), offset=np.asarray(lp.offset, float) / unit_y,
        whiten=np.asarray(W, float) * unit_y[None, :] * 2.0 ** WHITE_BITS,
        slope=lp.slope * 2.0 ** (e_c + 14), intercept=lp.intercept * 2.0 ** 14,
        threshold=dataclasses.replace(lp.threshold, a=lp.threshold.a * 2.0 ** (e_c + 16), c0=lp.threshold.c0 / 2.0 ** e_c),
        state_exp=list(e_x))
    if lp.regime is not None:  # the bounds in the signal's counts, rounded the way that keeps the rule
        unit = 2.0 ** e_sig[lp.regime_signal]
        out.regime = lp.regime.mapped(lambda g: g, lambda b: float(math.ceil(b / unit)),
                                      lambda b: float(math.floor(b / unit)))
    if lp.input_form == "scaled":
        out.scale_shift = 14 + e_v[0] - e_u[0]
        if lp.kind == "scheduled":
            out.B0, out.D0 = _rescale(lp.B, e_x, e_u), _rescale(lp.D, e_y, e_u)
    if lp.kind == "scheduled":
        out.K_load = _rescale(lp.K_load, e_x, e_y)
        out.to_nominal = _rescale(lp.to_nominal, e_y, e_y)
        out.schedule = lp.schedule.mapped(lambda v: v / 2.0 ** e_c, lambda v: v / 2.0 ** e_in[0])
        out.level = lp.level / unit_y[0]
    if lp.boot_K is not None:
        out.boot_K = np.array([_rescale(K, e_x, e_y) for K in lp.boot_K])
        out.boot_N = np.array([_rescale(N, e_y, e_y) for N in lp.boot_N])
    if lp.kind == "saturating":
        out.replica = lp.replica.mapped(lambda v: v / unit_y[0])
        out.sched_K = _rescale(lp.sched_K.T, e_x, e_y[:1]).T
        out.sched_W = np.sqrt(np.asarray(lp.sched_sinv, float)) * unit_y[0] * 2.0 ** WHITE_BITS
    return out


def reference_ids(cfg: IdsConfig, numeric: str = "float") -> ReferenceIds:
    """The reference IDS of a float configuration, in float32 or in counts (on fixed_config).

    Returns
    -------
    ReferenceIds
        What the generated C of `numeric` computes, one sample at a time.
    """
    return ReferenceIds(fixed_config(cfg) if numeric == "fixed" else cfg, numeric)


def fixed_config(cfg: IdsConfig) -> IdsConfig:
    """The configuration in counts (remembered on cfg: codegen and its reference share it)."""
    if cfg.numeric == "fixed":
        return cfg
    cached = cfg.__dict__.get("_fixed")
    if cached is not None:
        return cached
    if cfg.ranges is None or not cfg.ranges.has_states:
        raise ValueError("--numeric fixed sizes its units on the calibration's logs, and none of them holds every "
                         "signal (calibration.json's ids_ranges.states is null)")
    for width in WIDTHS:
        e_sig = _signal_exponents(cfg, width)
        counts, loop, signal, sigma = _coarsest_residual(cfg, e_sig)
        if counts >= MIN_SIGMA_COUNTS:
            break
    else:
        raise ValueError(f"--numeric fixed: loop {loop!r} residual of {signal} has sigma {sigma:.3g}, {counts:.1f} "
                         f"counts of 2^{e_sig[[s.name for s in cfg.signals].index(signal)]} even in int32 "
                         f"(need {MIN_SIGMA_COUNTS}); use --numeric float")
    xc_mag, x_mags, v_mags = _state_magnitudes(cfg)
    context, e_c, e_xc = None, 0, []
    if cfg.context is not None:
        c = cfg.context
        e_c, e_u = e_sig[c.signal], e_sig[c.input]
        e_xc = _state_exponents(xc_mag, e_c, width)
        context = ContextModel(c.signal, c.input, _rescale(c.A, e_xc, e_xc), _rescale(c.B, e_xc, [e_u]),
                               _rescale(c.C, [e_c], e_xc), _rescale(c.D, [e_c], [e_u]), c.offset / 2.0 ** e_c, c.magnitude,
                               None if c.X0 is None else _rescale(c.X0, e_xc, [e_u]))
    loops = []
    for lp, mag, v_mag in zip(cfg.loops, x_mags, v_mags):
        if lp.kind == "saturating":  # int32 state in the command's unit: room for any windup
            loops.append(dataclasses.replace(_loop(lp, e_sig, e_c, [e_sig[lp.output]] * lp.n, v_mag, width), state_width=32))
        else:
            loops.append(dataclasses.replace(_loop(lp, e_sig, e_c, _state_exponents(mag, e_sig[lp.outputs[0]], width), v_mag,
                                                   width), state_width=width))
    fixed = dataclasses.replace(cfg, signals=[_signal(s, e, width) for s, e in zip(cfg.signals, e_sig)], loops=loops,
                                context=context, context_band=cfg.context_band / 2.0 ** e_c, numeric="fixed",
                                context_exp=e_xc, width=width)
    cfg.__dict__["_fixed"] = fixed
    return fixed


def encode(cfg: IdsConfig, values) -> np.ndarray:
    """Physical samples (rows of signal values) as the fixed-point ECU takes them: counts, in an
    array of the build's width (int16 or int32)."""
    fixed = fixed_config(cfg)
    values = np.atleast_2d(np.asarray(values, float))
    missing = missing_count(fixed.width)

    def count(v: float, physical: SignalLayout, layout: SignalLayout) -> int:
        if not physical.minimum <= v <= physical.maximum:  # NaN too: outside the DBC range, invalid
            return missing
        return to_counts(v, layout.exp, fixed.width)

    return np.array([[count(v, p, f) for v, p, f in zip(row, cfg.signals, fixed.signals)] for row in values],
                    dtype=np.int16 if fixed.width == 16 else np.int32)


def as_decoded(cfg: IdsConfig, values, numeric: str = "float") -> list:
    """One sample of physical values (a decoded frame's, NaN where missing) as the generated
    decoder makes them from the same raw field: raw * scale + offset in float32, or in counts,
    floor(raw m / 2^sh) + offset (ids_from_raw), missing outside the DBC's raw range. What the
    frame path of `idtool detect` feeds the reference, so that it is the C bit for bit."""
    fixed = fixed_config(cfg) if numeric == "fixed" else None
    out = []
    for i, (v, s) in enumerate(zip(values, cfg.signals)):
        if not math.isfinite(v):
            out.append(missing_count(fixed.width) if fixed else np.float32(np.nan))
            continue
        raw = round((v - s.offset) / s.scale)
        if fixed is None:
            out.append(np.float32(raw) * np.float32(s.scale) + np.float32(s.offset))
            continue
        layout = fixed.signals[i]
        if (layout.raw_lo is not None and raw < layout.raw_lo) or (layout.raw_hi is not None and raw > layout.raw_hi):
            out.append(missing_count(fixed.width))
        else:
            m, sh = quantize(layout.scale)
            out.append(decode_counts(int(raw), m, sh, round(layout.offset), fixed.width))
    return out
