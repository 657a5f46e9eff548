"""The two number systems the generated C computes in, as the reference executes them.

Float32: IEEE single, each operation rounded (numpy.float32), as C with -ffp-contract=off.

Fixed (--numeric fixed, for 8-bit targets): every value is an int16 count of its own binary unit
(value = count 2^e, e chosen per signal and per filter state by scaling.py from the logs' ranges;
int32 counts where 16 bits cannot resolve a residual), saturating; the models are rescaled to those
units, so the runtime never converts. A coefficient
c is an integer part k (int8) and a fraction m 2^-(16+s) (int16; s > 0 only for |c| < 1/2, to
keep 15 significant bits), and c x is sat16(k x + round(x m 2^-(16+s))): one 16x16 -> 32-bit
product and shifts by whole bytes (and s bits), what an AVR does in a few dozen cycles. A residual
power is the sum of squares of the whitened residual
t = W r in units of sigma/256 (int16: +-128 sigma), an int32 in Q16.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["F", "Q", "WHITE_BITS", "WIDTHS", "FixedArith", "Float32Arith", "coefficient", "count_limit",
           "decode_counts", "missing_count", "mul_raw", "quantize", "sat16", "sat32", "to_counts", "wide_coefficient"]

F = np.float32
Q = 16  # fractional bits of a residual power in the fixed-point build
INT32_MAX, INT32_MIN = 2 ** 31 - 1, -(2 ** 31)
INT16_MAX, INT16_MIN = 2 ** 15 - 1, -(2 ** 15)
WIDTHS = (16, 32)  # bits of a fixed-point value: int16 where it resolves every residual, else int32
WHITE_BITS = 8  # a whitened residual t counts sigma / 2^WHITE_BITS


def sat32(v: int) -> int:
    """v held to the int32 range: the C's saturating int32 arithmetic."""
    return INT32_MAX if v > INT32_MAX else INT32_MIN if v < INT32_MIN else v


def sat16(v: int) -> int:
    """v held to the int16 range: the C's saturating int16 arithmetic."""
    return INT16_MAX if v > INT16_MAX else INT16_MIN if v < INT16_MIN else v


def count_limit(width: int = 16) -> int:
    """An input beyond its representable range is held here (and is invalid)."""
    return 2 ** (width - 1) - 1


def missing_count(width: int = 16) -> int:
    """A missing (NaN) fixed-point input."""
    return -(2 ** (width - 1))


def coefficient(value: float, width: int = 16) -> tuple[int, int, int] | None:
    """(k, m, s) with value ~ k + m 2^-(16 + s), as ids_mul takes it: k the nearest integer
    (int8), m the rest (int16) at the finest s that keeps |m| < 2^15, so a small gain keeps 15
    significant bits (int16 values: for a coefficient under 1/2, s up to 15; a larger one's rest
    at 2^-17 moves a product by under half a count. int32 values: every rest, s up to 30).
    None: a coefficient whose product rounds to 0 for every value of the width."""
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"coefficient {v} is not finite")
    k = round(v)
    if not -128 <= k <= 127:
        raise ValueError(f"coefficient {v:g} is too large for the fixed-point units (integer part beyond int8)")
    if abs(v) * 2.0 ** (width - 1) <= 0.5:
        return None  # |c x| <= 1/2 for every x of the width: the product rounds to 0 whatever x is
    rest, sh = v - k, 0
    if k == 0 or width > 16:
        limit = 15 if width == 16 else 30
        while sh < limit and rest != 0 and abs(rest) * 2.0 ** (16 + sh + 1) < INT16_MAX:
            sh += 1
    m = round(rest * 2.0 ** (16 + sh))
    if m > INT16_MAX:
        k, m = k + 1, m - 2 ** (16 + sh)
    elif m < INT16_MIN:
        k, m = k - 1, m + 2 ** (16 + sh)
    if not (INT16_MIN <= m <= INT16_MAX):
        raise ValueError(f"coefficient {v:g} does not fit the fixed-point format")
    return None if k == 0 and m == 0 else (int(k), int(m), int(sh))


def wide_coefficient(value: float) -> tuple[int, int] | None:
    """(m, s) with value ~ m 2^s, |m| < 2^15 as large as possible: a coefficient whose product
    is a power (int32), such as an adaptive threshold's slope."""
    v = float(value)
    if v == 0.0:
        return None
    s = math.floor(math.log2(abs(v))) - 14
    m = round(v / 2.0 ** s)
    if abs(m) > INT16_MAX:
        s += 1
        m = round(v / 2.0 ** s)
    return int(m), int(s)


def quantize(value: float) -> tuple[int, int] | None:
    """(m, f) with value ~ m 2^-f, |m| < 2^15 as large as possible (a DBC scale into counts; f < 0
    for int32 counts finer than the raw value)."""
    v = float(value)
    if v == 0.0:
        return None
    f = 14 - math.floor(math.log2(abs(v)))
    m = round(v * 2.0 ** f)
    while abs(m) >= 2 ** 15:
        f -= 1
        m = round(v * 2.0 ** f)
    return int(m), int(f)


def decode_counts(raw: int, m: int, f: int, offset: int, width: int = 16) -> int:
    """ids_from_raw: a raw DBC value in counts, floor(raw m 2^-f) + offset, held at +-count_limit.
    int16 builds take the product from two 16x16-bit products (mul_raw); int32 builds exactly."""
    if width == 16:
        if f < 0:
            raise ValueError("an int16 build's DBC scale is under 2^15 counts per raw step")
        v = sat32(mul_raw(raw, m, f) + offset)
    else:
        p = raw * m
        v = (p >> f if f >= 0 else p << -f) + offset
    limit = count_limit(width)
    return max(-limit, min(limit, v))


def mul_raw(x: int, m: int, sh: int) -> int:
    """ids_mul_raw: floor(x m / 2^sh), x int32, from hi = (x >> 16) m and lo = (x & 0xFFFF) m
    (16x16-bit products), saturated; the decoder's raw value times a DBC scale."""
    hi, lo = (x >> 16) * m, (x & 0xFFFF) * m
    if sh >= 16:
        return (hi + (lo >> 16)) >> (sh - 16)
    k = 16 - sh
    if hi > (INT32_MAX >> k):
        return INT32_MAX
    if hi < -(1 << (31 - k)):
        return INT32_MIN
    return sat32((hi << k) + (lo >> sh))


def to_counts(value: float, exponent: int, width: int = 16) -> int:
    """A physical value as the fixed-point input carries it: round(value 2^-e), held at
    +-count_limit beyond the representable range, missing_count for NaN."""
    v = float(value)
    limit = count_limit(width)
    if math.isnan(v):
        return missing_count(width)
    if math.isinf(v):
        return limit if v > 0 else -limit
    q = math.floor(v * 2.0 ** -exponent + 0.5)
    return max(-limit, min(limit, q))


class Float32Arith:
    """Float32 arithmetic: a coefficient is its float32 value."""

    name = "float"
    zero = F(0.0)

    def value(self, v):
        """A signal or state value: float32."""
        return F(v)

    def coef(self, v):
        """A model coefficient: float32."""
        return F(v)

    def power_value(self, v):
        """A residual power or threshold: float32."""
        return F(v)

    def wide_coef(self, v):
        """A coefficient of a power (the adaptive threshold's slope): float32."""
        return F(v)

    def wide_mul(self, c, x):
        """c x for a power's coefficient, as IDS_WMULC."""
        return F(c * x)

    def power_add(self, a, b):
        """The sum of two powers."""
        return F(a + b)

    # a row (a sum of products, left to right): each + rounded
    def term(self, c, x):
        """One product of a row, as IDS_TERM."""
        return F(c * x)

    def neg_term(self, t):
        """A row's product with its sign changed."""
        return -t

    def acc_add(self, acc, t):
        """A row's running sum plus a product, left to right as the C adds."""
        return F(acc + t)

    def acc_sub(self, acc, t):
        """A row's running sum less a product."""
        return F(acc - t)

    def row_end(self, acc, width=None):
        """A row's value at its end (float32 needs no saturation)."""
        return acc

    def mul(self, c, x):
        """c x, as IDS_MULC."""
        return F(c * x)

    def sub(self, a, b):
        """a - b, as ids_sub."""
        return F(a - b)

    def shrink(self, r, d):
        """r less d toward 0, 0 within it (a controller's rounding deadband)."""
        return F(r - d) if r > d else F(r + d) if r < -d else self.zero

    def neg(self, a):
        """-a, as ids_neg."""
        return -a

    def abs(self, a):
        """|a|, as ids_abs: the sign bit cleared (-0 gives +0)."""
        return F(abs(F(a)))

    def power(self, r, sigma_inv):
        """r^2 Sigma^-1 of one output, as IDS_POWER."""
        return F(F(r * r) * F(sigma_inv))

    def square(self, t):
        """A whitened residual's share of the power (several outputs)."""
        return F(t * t)

    def scale_input(self, u, scale, shift=14):
        """u times the adaptive scale, as ids_scale (the shift is fixed point's)."""
        return F(u * scale)

    def half_sum(self, a, b):
        """(a + b) / 2, as ids_half_sum."""
        return F(F(a + b) * F(0.5))

    def valid(self, v, lo, hi) -> bool:
        """Whether v is finite and within [lo, hi]: the input check."""
        return bool(np.isfinite(v) and lo <= v <= hi)


class FixedArith:
    """int16 (or int32) counts, saturating, as the fixed-point C does it (the module docstring)."""

    name = "fixed"
    zero = 0

    def __init__(self, width: int = 16):
        self.width = width
        self.hi, self.lo = 2 ** (width - 1) - 1, -(2 ** (width - 1))

    def sat(self, v: int) -> int:
        """v held to the build's count range, as ids_sat."""
        return self.hi if v > self.hi else self.lo if v < self.lo else v

    def value(self, v) -> int:
        """A constant already in counts of its variable (scaling.py)."""
        v = float(v)
        if math.isinf(v):
            return self.hi if v > 0 else self.lo
        return self.sat(math.floor(v + 0.5))

    def power_value(self, v) -> int:
        """A power constant (a threshold) in Q16."""
        v = float(v)
        if math.isinf(v):
            return INT32_MAX if v > 0 else INT32_MIN
        return sat32(math.floor(v * 2.0 ** Q + 0.5))

    def coef(self, v):
        """A coefficient's (k, m, s) of k + m 2^-(16+s), or None where it rounds to 0."""
        return coefficient(v, self.width)

    def wide_coef(self, v):
        """A power's coefficient (m, s) of m 2^s, or None where it rounds to 0."""
        return wide_coefficient(v)

    def mul(self, c, x) -> int:
        """ids_mul: sat(k x + floor((x m + 2^(15 + s)) / 2^(16 + s)))."""
        if c is None:
            return 0
        k, m, sh = c
        return self.sat(k * x + ((x * m + (1 << (15 + sh))) >> (16 + sh)))

    def wide_mul(self, c, x) -> int:
        """ids_wmul: x m 2^s into an int32 power, saturated (floor for s < 0)."""
        if c is None:
            return 0
        m, s = c
        p = x * m
        if s < 0:
            return sat32(p >> -s)
        if p > (INT32_MAX >> s):
            return INT32_MAX
        if p < -(1 << (31 - s)):
            return INT32_MIN
        return p << s

    # a row: exact terms (int32 for int16 values: |term| < 2^23; int64 for int32), saturated once
    def term(self, c, x) -> int:
        """ids_term: k x + floor((floor((x m + 2^(15 + s)) / 2^16)) / 2^s)."""
        if c is None:
            return 0
        k, m, sh = c
        return k * x + (((x * m + (1 << (15 + sh))) >> 16) >> sh)

    def neg_term(self, t) -> int:
        """A row's exact product with its sign changed."""
        return -t

    def acc_add(self, acc, t) -> int:
        """A row's exact running sum plus a product (saturated once, at row_end)."""
        return acc + t

    def acc_sub(self, acc, t) -> int:
        """A row's exact running sum less a product."""
        return acc - t

    def row_end(self, acc, width: int | None = None) -> int:
        """The row saturated to the values' width, or to `width` (a wide state's)."""
        if width is None:
            return self.sat(acc)
        hi = 2 ** (width - 1) - 1
        return hi if acc > hi else -hi - 1 if acc < -hi - 1 else acc

    def sub(self, a, b) -> int:
        """a - b, saturated, as ids_sub."""
        return self.sat(a - b)

    def shrink(self, r: int, d: int) -> int:
        """r less d toward 0, 0 within it (exact: |r| only decreases; r may be a wide residual)."""
        return r - d if r > d else r + d if r < -d else 0

    def neg(self, a) -> int:
        """-a, saturated (INT_MIN gives INT_MAX), as ids_neg."""
        return self.sat(-a)

    def abs(self, a) -> int:
        """|a|, saturated, as ids_abs."""
        return self.sat(-a) if a < 0 else a

    def square(self, t) -> int:
        """A whitened residual (sigma / 256) squared: its share of the power in Q16."""
        return sat32(t * t)

    def power_add(self, a, b) -> int:
        """The sum of two powers, saturated to int32, as ids_padd."""
        return sat32(a + b)

    def scale_input(self, u, scale, shift=14) -> int:
        """u times a Q14 scale, rounded, into v's unit (shift = 14 + e_v - e_u)."""
        return self.sat((u * scale + (1 << (shift - 1))) >> shift)

    def half_sum(self, a, b) -> int:
        """floor((a + b) / 2), as ids_half_sum."""
        return (a + b) >> 1

    def valid(self, v, lo, hi) -> bool:
        """Whether count v is within [lo, hi] (IDS_MISSING lies outside every range)."""
        return lo <= v <= hi
