/* The IDS's arithmetic, hand-written (not generated): the number system a codegen run chose,
   selected by the macros of ids.h. IDS_NUMERIC_FLOAT: float32. IDS_NUMERIC_FIXED with IDS_WIDTH 16:
   saturating int16 counts, coefficients k + m 2^-(16+s) with 16x16-bit products (ids_mul); with
   IDS_WIDTH 32: int32 counts, each product exact in int64. The operations and their rounding are
   those of toolchain/codegen/arith.py, the Python reference the tests hold this file to, bit for bit.
   The generated ids.c is data (the models, gains and thresholds) and the loops over them; this file is
   what every IDS shares. Include it after ids.h, from ids.c only. */
#ifndef IDS_ARITH_H
#define IDS_ARITH_H

#include <stdint.h>
#include "ids.h"

#if defined(__GNUC__)
#define IDS_INLINE __attribute__((always_inline)) inline /* constant coefficients once inlined */
#define IDS_MAYBE_UNUSED __attribute__((unused)) /* an IDS without CAN, sums or wide states does not need it */
#else
#define IDS_INLINE inline
#define IDS_MAYBE_UNUSED
#endif

#if defined(IDS_NUMERIC_FIXED)
#define IDS_ZERO ((ids_value_t)0)
#define IDS_MULC(x, c) ids_mul((x), c##_K, c##_M, c##_S)
#define IDS_WMULC(x, c) ids_wmul((x), c##_WM, c##_WS)
#define IDS_SQUARE(t) ids_square(t)
#define IDS_ABOVE(z, g) ((z) > (g)) /* a statistic above its threshold */

static IDS_MAYBE_UNUSED int ids_finite(ids_value_t v) { (void)v; return 1; } /* IDS_MISSING lies outside every valid range */
#define IDS_MISSING_VALUE IDS_MISSING

#if IDS_WIDTH == 16
typedef int32_t ids_acc_t; /* a sum of two values, exact */
static IDS_MAYBE_UNUSED int16_t ids_sat(int32_t v) { return (int16_t)(v > INT16_MAX ? INT16_MAX : (v < INT16_MIN ? INT16_MIN : v)); }
#if defined(__GNUC__) && __GNUC__ >= 5
/* saturating subtract (the sums are rows: exact int32, saturated once) */
static IDS_INLINE int16_t ids_sub(int16_t a, int16_t b)
{
    int16_t r;
    if (__builtin_sub_overflow(a, b, &r)) return a < 0 ? INT16_MIN : INT16_MAX;
    return r;
}
#else
static int16_t ids_sub(int16_t a, int16_t b) { return ids_sat((int32_t)a - b); }
#endif
static IDS_MAYBE_UNUSED int16_t ids_neg(int16_t a) { return a == INT16_MIN ? INT16_MAX : (int16_t)-a; }
/* The high half of a 16x16-bit product: floor(x m / 2^16), or rounded, floor((x m + 2^15) / 2^16).
   On an AVR with MUL the four 8x8 products of Atmel's AVR201 (muls16x16_32), inline; elsewhere C. */
#if defined(__AVR__) && defined(__AVR_HAVE_MUL__)
#define IDS_MULHI_ASM(rounding)                                                                           \
    __asm__("clr   %[z]\n\t"                                                                            \
            "muls  %B[x], %B[m]\n\t"                                                                    \
            "movw  %A[q], r0\n\t"                                                                       \
            "mul   %A[x], %A[m]\n\t"                                                                    \
            "mov   %[b1], r1\n\t"                                                                       \
            "mulsu %B[x], %A[m]\n\t"                                                                    \
            "sbc   %B[q], %[z]\n\t"                                                                     \
            "add   %[b1], r0\n\t"                                                                       \
            "adc   %A[q], r1\n\t"                                                                       \
            "adc   %B[q], %[z]\n\t"                                                                     \
            "mulsu %B[m], %A[x]\n\t"                                                                    \
            "sbc   %B[q], %[z]\n\t"                                                                     \
            "add   %[b1], r0\n\t"                                                                       \
            "adc   %A[q], r1\n\t"                                                                       \
            "adc   %B[q], %[z]\n\t" rounding "clr   __zero_reg__"                                        \
            : [q] "=&d"(q), [b1] "=&d"(b1), [z] "=&r"(z)                                                 \
            : [x] "a"(x), [m] "a"(m)                                                                     \
            : "r0")
static IDS_INLINE int16_t ids_mulhi_round(int16_t x, int16_t m)
{
    int16_t q;
    uint8_t b1, z;
    IDS_MULHI_ASM("subi  %[b1], 0x80\n\tsbci  %A[q], 0xFF\n\tsbci  %B[q], 0xFF\n\t"); /* + 2^15 */
    return q;
}
static IDS_INLINE int16_t ids_mulhi_floor(int16_t x, int16_t m)
{
    int16_t q;
    uint8_t b1, z;
    IDS_MULHI_ASM("");
    (void)b1;
    return q;
}
#else
static IDS_INLINE int16_t ids_mulhi_round(int16_t x, int16_t m) { return (int16_t)(((int32_t)x * m + 0x8000L) >> 16); }
static IDS_INLINE int16_t ids_mulhi_floor(int16_t x, int16_t m) { return (int16_t)(((int32_t)x * m) >> 16); }
#endif
/* round(x m 2^-(16+s)): for s > 0 the floor of the high half plus 2^(s-1) (|sum| < 2^15), then s bits */
static IDS_INLINE int16_t ids_mulfrac(int16_t x, int16_t m, uint8_t s)
{
    if (s == 0) return ids_mulhi_round(x, m);
    return (int16_t)((int16_t)(ids_mulhi_floor(x, m) + (int16_t)(1 << (s - 1))) >> s);
}
/* c x for c = k + m 2^-(16+s): k x + round(x m 2^-(16+s)) (s > 0 only for a coefficient under 1/2) */
static IDS_INLINE int16_t ids_mul(int16_t x, int8_t k, int16_t m, uint8_t s)
{
    const int16_t q = ids_mulfrac(x, m, s);
    if (k == 0) return q; /* a coefficient under 1/2: no saturation possible */
    return ids_sat((int32_t)x * k + q);
}
/* one term of a row, exact in int32 (|term| < 2^23): the row saturates once, at its end */
static IDS_INLINE int32_t ids_term(int16_t x, int8_t k, int16_t m, uint8_t s)
{
    return (int32_t)x * k + ids_mulfrac(x, m, s);
}
#define IDS_TERM(x, c) ids_term((x), c##_K, c##_M, c##_S)
/* a power's coefficient m 2^s times a count: int32, saturated (floor for s < 0) */
static IDS_INLINE int32_t ids_wmul(int16_t x, int16_t m, int8_t s)
{
    int32_t p = (int32_t)x * m;
    if (s < 0) return p >> -s;
    if (s == 0) return p; /* 16 x 16 bits: no overflow */
    if (p > (INT32_MAX >> s)) return INT32_MAX;
    if (p < -(int32_t)(1UL << (31 - s))) return INT32_MIN;
    return p * ((int32_t)1 << s);
}
static IDS_MAYBE_UNUSED int32_t ids_square(int16_t t) { return (int32_t)t * t; } /* t counts sigma / 256: Q16 */
/* a controller replica's int32 state: its rows are chains of saturating int32 adds */
static IDS_MAYBE_UNUSED int32_t ids_sat32(int64_t v) { return (int32_t)(v > INT32_MAX ? INT32_MAX : (v < INT32_MIN ? INT32_MIN : v)); }
static IDS_INLINE int32_t ids_neg32(int32_t a) { return a == INT32_MIN ? INT32_MAX : -a; }
static IDS_INLINE int32_t ids_psub(int32_t a, int32_t b)
{
    if (b < 0 && a > INT32_MAX + b) return INT32_MAX;
    if (b > 0 && a < INT32_MIN + b) return INT32_MIN;
    return a - b;
}
/* k x + floor((x m + 2^(15+s)) / 2^(16+s)) for an int32 x, from two 16x16-bit products, saturated */
static IDS_INLINE int32_t ids_term32(int32_t x, int8_t k, int16_t m, uint8_t s)
{
    if (x == (int16_t)x) return ids_term((int16_t)x, k, m, s); /* the same value, the fast way */
    {
    const int32_t hi = (int32_t)(int16_t)(x >> 16) * m; /* |hi| <= 2^30 */
    const int32_t lo = (int32_t)(uint16_t)((uint32_t)x & 0xFFFFu) * m;
    const int32_t mid = s ? (lo >> 16) + ((int32_t)1 << (s - 1)) : (lo + 0x8000L) >> 16;
    const int32_t q = (hi + mid) >> s;
    return k ? ids_sat32((int64_t)x * k + q) : q;
    }
}
#define IDS_TERM32(x, c) ids_term32((x), c##_K, c##_M, c##_S)
#elif IDS_WIDTH == 32
typedef int64_t ids_acc_t; /* a sum of two values, exact */
/* int32 counts: each product exact in int64, a row saturated to int32 once */
static IDS_MAYBE_UNUSED int32_t ids_sat(int64_t v) { return (int32_t)(v > INT32_MAX ? INT32_MAX : (v < INT32_MIN ? INT32_MIN : v)); }
static IDS_MAYBE_UNUSED int32_t ids_sub(int32_t a, int32_t b) { return ids_sat((int64_t)a - b); }
static IDS_MAYBE_UNUSED int32_t ids_neg(int32_t a) { return a == INT32_MIN ? INT32_MAX : -a; }
/* one term of a row: k x + floor((x m + 2^(15+s)) / 2^(16+s)), exact */
static IDS_INLINE int64_t ids_term(int32_t x, int8_t k, int16_t m, uint8_t s)
{
    return (int64_t)x * k + (((int64_t)x * m + ((int64_t)1 << (15 + s))) >> (16 + s));
}
#define IDS_TERM(x, c) ids_term((x), c##_K, c##_M, c##_S)
static IDS_INLINE int32_t ids_mul(int32_t x, int8_t k, int16_t m, uint8_t s) { return ids_sat(ids_term(x, k, m, s)); }
static IDS_INLINE int32_t ids_wmul(int32_t x, int16_t m, int8_t s)
{
    int64_t p = (int64_t)x * m;
    if (s < 0) return ids_sat(p >> -s);
    if (p > ((int64_t)INT32_MAX >> s)) return INT32_MAX;
    if (p < ((int64_t)INT32_MIN >> s)) return INT32_MIN;
    return (int32_t)(p * ((int64_t)1 << s));
}
static IDS_MAYBE_UNUSED int32_t ids_square(int32_t t) { return ids_sat((int64_t)t * t); } /* t counts sigma / 256: Q16 */
#else
#error "IDS_WIDTH must be 16 or 32"
#endif

static IDS_MAYBE_UNUSED int32_t ids_padd(int32_t a, int32_t b)
{
    if (b > 0 && a > INT32_MAX - b) return INT32_MAX;
    if (b < 0 && a < INT32_MIN - b) return INT32_MIN;
    return a + b;
}
/* u times a Q14 scale into v's unit: shift = 14 + e_v - e_u (from 16 on, the high half of the product) */
static IDS_INLINE ids_value_t ids_scale(ids_value_t u, ids_value_t scale, uint8_t shift)
{
#if IDS_WIDTH == 16
    if (shift >= 16) return ids_mulfrac(u, scale, (uint8_t)(shift - 16)); /* |u scale| / 2^16 < 2^14: no saturation */
#endif
    return ids_sat((((ids_acc_t)u * scale + ((ids_acc_t)1 << (shift - 1))) >> shift));
}
static inline ids_value_t ids_half_sum(ids_value_t a, ids_value_t b) { return (ids_value_t)(((ids_acc_t)a + b) >> 1); }
#if IDS_WIDTH == 16
/* raw -> counts: floor(raw m / 2^sh) from two 16x16-bit products, plus the offset, held at +-IDS_COUNT_LIMIT */
static IDS_MAYBE_UNUSED ids_value_t ids_from_raw(int32_t raw, int16_t m, int8_t sh, int32_t offset)
{
    int32_t hi = (int32_t)(int16_t)(raw >> 16) * (int32_t)m;
    int32_t lo = (int32_t)(uint16_t)((uint32_t)raw & 0xFFFFu) * (int32_t)m;
    int32_t v;
    if (sh >= 16) {
        v = (hi + (lo >> 16)) >> (sh - 16);
    } else {
        uint8_t k = (uint8_t)(16 - sh);
        if (hi > (INT32_MAX >> k)) v = INT32_MAX;
        else if (hi < -(int32_t)(1UL << (31 - k))) v = INT32_MIN;
        else v = ids_padd(hi * ((int32_t)1 << k), lo >> sh);
    }
    v = ids_padd(v, offset);
    return (ids_value_t)(v > IDS_COUNT_LIMIT ? IDS_COUNT_LIMIT : (v < -IDS_COUNT_LIMIT ? -IDS_COUNT_LIMIT : v));
}
#else
/* raw -> counts: floor(raw m 2^-sh) exactly (sh < 0: finer than the raw value), plus the offset, held at +-IDS_COUNT_LIMIT */
static IDS_MAYBE_UNUSED ids_value_t ids_from_raw(int32_t raw, int16_t m, int8_t sh, int32_t offset)
{
    int64_t v = (int64_t)raw * m;
    v = sh >= 0 ? v >> sh : v * ((int64_t)1 << -sh);
    v += offset;
    return (ids_value_t)(v > IDS_COUNT_LIMIT ? IDS_COUNT_LIMIT : (v < -IDS_COUNT_LIMIT ? -IDS_COUNT_LIMIT : v));
}
#endif

#elif defined(IDS_NUMERIC_FLOAT)
#define IDS_ZERO 0.0f
#define IDS_MULC(x, c) ((c) * (x))
#define IDS_WMULC(x, c) ((c) * (x))
#define IDS_TERM(x, c) ((c) * (x))
#define IDS_POWER(r, loop) (((r) * (r)) * loop##_SIGMA_INV)
#define IDS_SQUARE(t) ((t) * (t))
#define IDS_ABOVE(z, g) ids_above((z), (g))

static IDS_MAYBE_UNUSED uint32_t ids_bits(float v) /* the float's IEEE 754 bits: checks as integer work */
{
    union { float value; uint32_t bits; } u;
    u.value = v;
    return u.bits;
}
/* false for NaN and +-inf (the exponent all ones): a bit test, where v - v == 0 was a soft-float subtract */
static IDS_MAYBE_UNUSED int ids_finite(float v) { return (ids_bits(v) & 0x7F800000UL) != 0x7F800000UL; }
static IDS_MAYBE_UNUSED int32_t ids_key(float v) /* float order as int32 order (not for NaN; -0 and +0 one key) */
{
    const uint32_t b = ids_bits(v);
    return (b & 0x80000000UL) ? -(int32_t)(b & 0x7FFFFFFFUL) : (int32_t)b;
}
/* z > g for a statistic z >= +0 (a power, or NaN) and its threshold g > 0: non-negative floats
   order as their bits do, and a NaN statistic (bits above the infinity's) is not above, as the
   float compare says */
static IDS_MAYBE_UNUSED int ids_above(float z, float g)
{
    const uint32_t bz = ids_bits(z);
    return bz <= 0x7F800000UL && bz > ids_bits(g);
}
static IDS_MAYBE_UNUSED float ids_abs(float v) /* |v| by the sign bit, as fabsf (-0 gives +0) */
{
    union { uint32_t bits; float value; } u;
    u.bits = ids_bits(v) & 0x7FFFFFFFUL;
    return u.value;
}
static IDS_MAYBE_UNUSED const union { uint32_t bits; float value; } ids_nan = {0x7FC00000UL}; /* a quiet NaN: a missing value */
#define IDS_MISSING_VALUE (ids_nan.value)
static IDS_MAYBE_UNUSED float ids_sub(float a, float b) { return a - b; }
static IDS_MAYBE_UNUSED float ids_neg(float a) { return -a; }
static inline float ids_padd(float a, float b) { return a + b; }
static IDS_MAYBE_UNUSED float ids_scale(float u, float scale, int shift) { (void)shift; return u * scale; }
static inline float ids_half_sum(float a, float b) { return (a + b) * 0.5f; }
#else
#error "ids.h defines neither IDS_NUMERIC_FIXED nor IDS_NUMERIC_FLOAT"
#endif

#if defined(IDS_NUMERIC_FIXED)
static IDS_MAYBE_UNUSED ids_value_t ids_abs(ids_value_t v) { return v < IDS_ZERO ? ids_neg(v) : v; }
#endif
static inline ids_value_t ids_max(ids_value_t a, ids_value_t b) { return b > a ? b : a; }

#endif /* IDS_ARITH_H */
