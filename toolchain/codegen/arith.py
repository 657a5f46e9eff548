"""The two number systems the generated C computes in, as the reference executes them.

Float32: IEEE single, each operation rounded (numpy.float32), as C with -ffp-contract=off.
Fixed (--numeric fixed): every value is a saturating int32 in Q16 (16 fractional bits: range
+-32768, resolution 1.5e-5); every coefficient c is an int16 mantissa m with a shift f,
c ~ m 2^-f, |m| < 2^15 (15 significant bits), and c x is floor(x m / 2^f) computed from two
16x16 -> 32-bit products (the 8-bit target's cheap multiply) exactly as ids_mul in the C.
Residual powers are formed from the residual shifted to 16 bits (resolution sigma / 256 or
finer, range +-128 sigma, saturating beyond: far above any threshold) squared, times Sigma^-1.
"""

from __future__ import annotations

import functools
import math

import numpy as np

F = np.float32
Q = 16  # fractional bits of every fixed-point value
INT32_MAX, INT32_MIN = 2 ** 31 - 1, -(2 ** 31)
MAX_SHIFT = 46  # coefficients below 2^-32 are zero in Q16 arithmetic
P_RESET_MAX_FIXED = 30000.0  # the controller covariance reset, capped inside the Q16 range (any value >> R resets)


def sat32(v: int) -> int:
    return INT32_MAX if v > INT32_MAX else INT32_MIN if v < INT32_MIN else v


def sat16(v: int) -> int:
    return 32767 if v > 32767 else -32768 if v < -32768 else v


def quantize(value: float, min_shift: int = 0) -> tuple[int, int] | None:
    """(m, f) with value ~ m 2^-f, |m| < 2^15 as large as possible, f >= min_shift; None for 0."""
    v = float(value)
    if v == 0.0 or not math.isfinite(v):
        if v == 0.0:
            return None
        raise ValueError(f"coefficient {v} is not finite")
    f = 14 - math.floor(math.log2(abs(v)))
    f = max(f, min_shift)
    if f > MAX_SHIFT:
        return None
    m = round(v * 2.0 ** f)
    while abs(m) >= 2 ** 15:
        f -= 1
        m = round(v * 2.0 ** f)
    if f < min_shift:
        raise ValueError(f"coefficient {v} does not fit the fixed-point format")
    return int(m), int(f)


def to_q16(value: float) -> int:
    """A value in Q16, rounded to nearest, saturated."""
    v = float(value)
    if math.isnan(v):
        raise ValueError("NaN")
    if math.isinf(v):
        return INT32_MAX if v > 0 else INT32_MIN
    return sat32(math.floor(v * 2.0 ** Q + 0.5))


def residual_shift(sigma_inv: float) -> int:
    """Bits a Q16 residual is shifted right to fit 16 bits with resolution sigma / 256."""
    sigma = 1.0 / math.sqrt(float(sigma_inv))
    q_r = min(max(math.ceil(math.log2(256.0 / sigma)), 0), Q)
    return Q - q_r


@functools.lru_cache(maxsize=None)
def power_format(sigma_inv: float) -> tuple[int, int, int]:
    """(residual shift, Sigma^-1 mantissa, product shift) of a Q16 residual power: r >> shift
    fits 16 bits with resolution sigma / 256, and (r16^2 m) >> product shift is the power in Q16."""
    s_r = residual_shift(sigma_inv)
    m, f = quantize(sigma_inv, min_shift=Q - 2 * (Q - s_r))
    return s_r, m, f + 2 * (Q - s_r) - Q


class Float32Arith:
    """Float32 arithmetic: a coefficient is its float32 value."""

    name = "float"
    zero = F(0.0)

    def value(self, v):
        return F(v)

    def coef(self, v):
        return F(v)

    def mul(self, c, x):
        return F(c * x)

    def add(self, a, b):
        return F(a + b)

    def sub(self, a, b):
        return F(a - b)

    def neg(self, a):
        return -a

    def abs(self, a):
        return -a if a < 0 else a

    def mulv(self, a, b):
        return F(a * b)

    def div(self, a, b):
        return F(a / b)

    def power(self, r, sigma_inv):
        return F(F(r * r) * F(sigma_inv))

    def power_div(self, r, sigma, sigma_inv):
        return F(F(r * r) / sigma)

    def square(self, t):
        """A whitened residual's share of the power (several outputs)."""
        return F(t * t)

    def scale_input(self, u, scale):
        return F(u * scale)

    def half_sum(self, a, b):
        return F(F(a + b) * F(0.5))

    def p_reset(self, v, R):
        return F(v)

    def downdate(self, P_ij, pc_i, pc_j, sigma, gain_i):
        return F(P_ij - F(gain_i * pc_j))

    def valid(self, v, lo, hi) -> bool:
        return bool(np.isfinite(v) and lo <= v <= hi)


class FixedArith:
    """Q16 saturating integer arithmetic, as the fixed-point C does it."""

    name = "fixed"
    zero = 0

    def value(self, v) -> int:
        return to_q16(v)

    def coef(self, v):
        return quantize(v)

    def mul(self, c, x) -> int:
        if c is None:
            return 0
        m, sh = c
        return self.mul_raw(x, m, sh)

    @staticmethod
    def mul_raw(x: int, m: int, sh: int) -> int:
        """ids_mul: floor(x m / 2^sh) from hi = (x >> 16) m and lo = (x & 0xFFFF) m."""
        hi, lo = (x >> 16) * m, (x & 0xFFFF) * m
        if sh >= 16:
            return (hi + (lo >> 16)) >> (sh - 16)
        k = 16 - sh
        if hi > (INT32_MAX >> k):
            return INT32_MAX
        if hi < (INT32_MIN >> k):
            return INT32_MIN
        return sat32((hi << k) + (lo >> sh))

    def add(self, a, b) -> int:
        return sat32(a + b)

    def sub(self, a, b) -> int:
        return sat32(a - b)

    def neg(self, a) -> int:
        return sat32(-a)

    def abs(self, a) -> int:
        return sat32(-a) if a < 0 else a

    def mulv(self, a, b) -> int:
        return sat32((a * b) >> Q)

    def div(self, a, b) -> int:
        n = a << Q
        q = abs(n) // abs(b)
        return sat32(q if (n >= 0) == (b > 0) else -q)

    def power(self, r, sigma_inv) -> int:
        s_r, m, sh = power_format(float(sigma_inv))
        r16 = sat16(r >> s_r)
        return self.mul_raw(r16 * r16, m, sh)

    def power_div(self, r, sigma, sigma_inv) -> int:
        """r^2 / sigma at full precision (64-bit): right after a reset sigma is 30000 and a
        residual of thousands is what makes the power large; the rare path can afford it."""
        return sat32((r * r) // sigma)

    def square(self, t) -> int:
        """A whitened residual (in units of its sigma, Q16) squared into a Q16 power: taken to
        16 bits first (resolution sigma / 256, range +-128 sigma, as `power` does)."""
        t16 = sat16(t >> 8)
        return t16 * t16

    def scale_input(self, u, scale) -> int:
        return self.mul_raw(u, sat16(scale >> 2), 14)

    def half_sum(self, a, b) -> int:
        return sat32(a + b) >> 1

    def p_reset(self, v, R) -> int:
        return to_q16(min(float(v), P_RESET_MAX_FIXED))

    def downdate(self, P_ij, pc_i, pc_j, sigma, gain_i) -> int:
        """P_ij - pc_i pc_j / sigma from the products, not the rounded gain: right after a reset
        P is 30000 and the result about R = 0.05, which P - gain pc would lose in Q16."""
        n = pc_i * pc_j
        q = abs(n) // sigma
        return sat32(P_ij - sat32(q if n >= 0 else -q))

    def valid(self, v, lo, hi) -> bool:
        return lo <= v <= hi
