/*
 * fixedpoint.h - integer primitives of the board firmware (C99, freestanding).
 *
 * The C twin of firmware_model/fixedpoint.py: same names, same contracts, same
 * rounding and saturation.  Every helper is `static inline`; multiple results
 * go out through pointers (CMSIS-DSP style), saturation flags as 0/1 uint32_t
 * so the caller adds them to its counters without a branch.
 *
 * Conventions: q15 = int16_t, q31 = int32_t, q63 = int64_t.  A product of two
 * q31 is formed exactly in q63 ((int64_t)a * b); nothing is wider.  The one
 * rounding rule is ROUND HALF UP of a right shift, (x >> n) + ((x >> (n-1)) & 1),
 * which cannot overflow.  There is no division anywhere.
 *
 * Operand ranges: the Python helpers raise OverflowError for an operand wider
 * than its C type; here the C type itself is the range.  Where a helper has a
 * further precondition (a shift count, a limit) it is stated in its contract;
 * outside it the result is unspecified (but no helper has undefined behaviour
 * for any shift count inside its contract).
 *
 * Implementation-defined behaviour this file relies on (C99 6.5.7p5, 6.3.1.3p3),
 * each checked at compile time below:
 *   (1) `>>` of a negative signed value is an ARITHMETIC shift (floor(x / 2^n)),
 *       for int32_t and int64_t.  GCC, Clang, armcc, IAR all do this.
 *   (2) nothing else: every conversion to a narrower signed type converts a value
 *       that is already in range (it was saturated or clipped first), so the
 *       implementation-defined conversion of an out-of-range value never happens;
 *       left shifts of negative values (undefined in C99) are written as
 *       multiplications by a power of two.  int16_t / int32_t / int64_t are
 *       two's complement by definition (C99 7.18.1.1).
 * Signed overflow (undefined) never happens: sums that could leave int64_t use
 * a checked add (GCC/Clang __builtin_add_overflow, or the portable comparison
 * form when FIXEDPOINT_PORTABLE is defined or the compiler is not GCC-like).
 */
#ifndef BACKLASH_FIXEDPOINT_H
#define BACKLASH_FIXEDPOINT_H

#include <stdint.h>
#include <stdbool.h>
#include <stddef.h>

/* ------------------------------------------------------------ compile-time checks */
/* C99 has no _Static_assert: a negative array size is a compile error. */
#define FP_STATIC_ASSERT(cond, name) typedef char fp_static_assert_##name[(cond) ? 1 : -1]

FP_STATIC_ASSERT((((int32_t)-1) >> 1) == -1, asr_int32_minus_one);
FP_STATIC_ASSERT((((int32_t)-5) >> 1) == -3, asr_int32_floors);
FP_STATIC_ASSERT((((int64_t)-1) >> 1) == -1, asr_int64_minus_one);
FP_STATIC_ASSERT((((int64_t)-5) >> 1) == -3, asr_int64_floors);
FP_STATIC_ASSERT(((INT64_MIN) >> 62) == -2, asr_int64_min);
FP_STATIC_ASSERT(sizeof(int64_t) == 8 && sizeof(int32_t) == 4 && sizeof(int16_t) == 2, exact_widths);

#if !defined(FIXEDPOINT_PORTABLE) && defined(__GNUC__) && (__GNUC__ >= 5 || defined(__clang__))
#define FP_HAVE_ADD_OVERFLOW 1
#else
#define FP_HAVE_ADD_OVERFLOW 0
#endif

/* ------------------------------------------------------------ saturation */
/** CMSIS __SSAT(x, bits): saturate to signed `bits` width [-2^(bits-1), 2^(bits-1)-1]; 1 <= bits <= 63. */
static inline int64_t ssat(int64_t x, int bits)
{
    const int64_t hi = (int64_t)((((uint64_t)1) << (bits - 1)) - 1u);
    const int64_t lo = -hi - 1;
    return x > hi ? hi : (x < lo ? lo : x);
}

/** Saturate an int64 to q31 [-2^31, 2^31-1]. */
static inline int32_t ssat32(int64_t x)
{
    return x > INT32_MAX ? INT32_MAX : (x < INT32_MIN ? INT32_MIN : (int32_t)x);
}

/** ssat32 that also reports whether it saturated (*sat = 0/1). */
static inline int32_t ssat32_flag(int64_t x, uint32_t *sat)
{
    if (x > INT32_MAX) { *sat = 1u; return INT32_MAX; }
    if (x < INT32_MIN) { *sat = 1u; return INT32_MIN; }
    *sat = 0u;
    return (int32_t)x;
}

/** a + b saturated to q31 (__QADD); *sat = 1 if it saturated, else 0. */
static inline int32_t add_q31_flag(int32_t a, int32_t b, uint32_t *sat)
{
#if FP_HAVE_ADD_OVERFLOW
    int32_t r;
    if (__builtin_add_overflow(a, b, &r)) {
        *sat = 1u;
        return a < 0 ? INT32_MIN : INT32_MAX;
    }
    *sat = 0u;
    return r;
#else
    return ssat32_flag((int64_t)a + b, sat);
#endif
}

/** a - b saturated to q31 (__QSUB); *sat = 1 if it saturated, else 0. */
static inline int32_t sub_q31_flag(int32_t a, int32_t b, uint32_t *sat)
{
#if FP_HAVE_ADD_OVERFLOW
    int32_t r;
    if (__builtin_sub_overflow(a, b, &r)) {
        *sat = 1u;
        return a < 0 ? INT32_MIN : INT32_MAX;
    }
    *sat = 0u;
    return r;
#else
    return ssat32_flag((int64_t)a - b, sat);
#endif
}

/** Symmetric clip to [-m, m], m >= 0 (speed words to +-32767). */
static inline int64_t clip_sym(int64_t x, int64_t m)
{
    return x > m ? m : (x < -m ? -m : x);
}

/** Clip to [lo, hi] (the scalar of arm_clip_q31 without a width); lo <= hi. */
static inline int64_t clip_int(int64_t x, int64_t lo, int64_t hi)
{
    return x > hi ? hi : (x < lo ? lo : x);
}

/* ------------------------------------------------------------ CMSIS-DSP q31 (bit-exact) */
/** arm_add_q31: saturating add (__QADD). */
static inline int32_t add_q31(int32_t a, int32_t b) { return ssat32((int64_t)a + b); }

/** arm_sub_q31: saturating subtract (__QSUB). */
static inline int32_t sub_q31(int32_t a, int32_t b) { return ssat32((int64_t)a - b); }

/** arm_mult_q31: __SSAT((q63)a*b >> 32, 31) << 1: truncating (floor), saturated; (-1)*(-1) = 0x7FFFFFFE. */
static inline int32_t mult_q31(int32_t a, int32_t b)
{
    return (int32_t)(ssat(((int64_t)a * b) >> 32, 31) * 2);     /* << 1 of a 31-bit value, as a multiply */
}

/** NOT CMSIS: Q31 product rounded half up, ssat32(rnd((q63)a*b >> 31)); (-1)*(-1) -> 2^31-1. */
static inline int32_t mult_rnd_q31(int32_t a, int32_t b)
{
    const int64_t p = (int64_t)a * b;
    return ssat32((p >> 31) + ((p >> 30) & 1));
}

/** arm_shift_q31: 0 <= n <= 31 saturating shift left; -31 <= n < 0 arithmetic shift right (floor). */
static inline int32_t shift_q31(int32_t a, int n)
{
    if (n >= 0)
        return ssat32((int64_t)a * (int64_t)(((uint64_t)1) << n));
    return (int32_t)(a >> (-n));
}

/** arm_clip_q31: clip a q31 to [lo, hi]. */
static inline int32_t clip_q31(int32_t a, int32_t lo, int32_t hi) { return (int32_t)clip_int(a, lo, hi); }

/** arm_negate_q31: -a saturated; -(-2^31) = 2^31-1. */
static inline int32_t negate_q31(int32_t a) { return ssat32(-(int64_t)a); }

/** arm_abs_q31: |a| saturated; |-2^31| = 2^31-1. */
static inline int32_t abs_q31(int32_t a) { return ssat32(a < 0 ? -(int64_t)a : (int64_t)a); }

/** arm_offset_q31: a + off saturated to q31. */
static inline int32_t offset_q31(int32_t a, int32_t off) { return add_q31(a, off); }

/** arm_scale_q31: ((q63)a*scale_fract >> 32), then saturating shift by k = shift + 1; -32 <= k <= 31. */
static inline int32_t scale_q31(int32_t a, int32_t scale_fract, int shift)
{
    const int k = shift + 1;
    const int64_t p = ((int64_t)a * scale_fract) >> 32;          /* |p| <= 2^30 */
    if (k >= 0)
        return ssat32(p * (int64_t)(((uint64_t)1) << k));
    return (int32_t)(p >> (-k));
}

/* ------------------------------------------------------------ CMSIS-DSP q15 (bit-exact) */
/** arm_add_q15: saturating add (__QADD16). */
static inline int16_t add_q15(int16_t a, int16_t b) { return (int16_t)ssat((int32_t)a + b, 16); }

/** arm_sub_q15: saturating subtract (__QSUB16). */
static inline int16_t sub_q15(int16_t a, int16_t b) { return (int16_t)ssat((int32_t)a - b, 16); }

/** arm_mult_q15: __SSAT((q31)a*b >> 15, 16): truncating (floor), saturated. */
static inline int16_t mult_q15(int16_t a, int16_t b) { return (int16_t)ssat(((int32_t)a * b) >> 15, 16); }

/** arm_shift_q15: 0 <= n <= 15 saturating shift left; -15 <= n < 0 arithmetic shift right (floor). */
static inline int16_t shift_q15(int16_t a, int n)
{
    if (n >= 0)
        return (int16_t)ssat((int32_t)a * (int32_t)(1u << n), 16);
    return (int16_t)(a >> (-n));
}

/** arm_clip_q15: clip a q15 to [lo, hi]. */
static inline int16_t clip_q15(int16_t a, int16_t lo, int16_t hi) { return (int16_t)clip_int(a, lo, hi); }

/** arm_negate_q15: -a saturated; -(-2^15) = 2^15-1. */
static inline int16_t negate_q15(int16_t a) { return (int16_t)ssat(-(int32_t)a, 16); }

/* ------------------------------------------------------------ q63 (products, accumulators) */
/** (int64_t)a * b: exact product of two q31 in q63, |result| <= 2^62. */
static inline int64_t mul_q31_q63(int32_t a, int32_t b) { return (int64_t)a * b; }

/** q63 + q63 saturated to q63; *sat = 1 if it saturated, else 0. */
static inline int64_t add_sat_q63_flag(int64_t a, int64_t b, uint32_t *sat)
{
#if FP_HAVE_ADD_OVERFLOW
    int64_t s;
    if (__builtin_add_overflow(a, b, &s)) {
        *sat = 1u;
        return a < 0 ? INT64_MIN : INT64_MAX;
    }
    *sat = 0u;
    return s;
#else
    if (b > 0 && a > INT64_MAX - b) { *sat = 1u; return INT64_MAX; }
    if (b < 0 && a < INT64_MIN - b) { *sat = 1u; return INT64_MIN; }
    *sat = 0u;
    return a + b;
#endif
}

/** q63 + q63 saturated to q63 (C of a checked int64 add, then clamp). */
static inline int64_t add_sat_q63(int64_t a, int64_t b)
{
    uint32_t sat;
    return add_sat_q63_flag(a, b, &sat);
}

/** Multiply-accumulate acc + (q63)a*b saturated to q63 (SMLAL itself would wrap). */
static inline int64_t mac_q63(int64_t acc, int32_t a, int32_t b) { return add_sat_q63(acc, (int64_t)a * b); }

/** Arithmetic shift right of a q63 by 0 <= n <= 63: floor(x / 2^n) (relies on (1) above). */
static inline int64_t asr_q63(int64_t x, int n) { return x >> n; }

/** Right shift by 1 <= n <= 62 with ROUND HALF UP: floor(x / 2^n + 1/2), (x >> n) + ((x >> (n-1)) & 1).
 *  Written with one variable 64-bit shift, t = x >> (n-1), then (t >> 1) + (t & 1): the same value
 *  (x >> n == t >> 1 for an arithmetic shift), no overflow, and half the cost on a 32-bit core. */
static inline int64_t rshift_rnd_q63(int64_t x, int n)
{
    const int64_t t = x >> (n - 1);
    return (t >> 1) + (t & 1);
}

/** rnd((q63)a*b >> n) for 1 <= n <= 62, round half up; exact in q63 (|a*b| <= 2^62). */
static inline int64_t mul_shift_rnd_q63(int32_t a, int32_t b, int n) { return rshift_rnd_q63((int64_t)a * b, n); }

/* ------------------------------------------------------------ modular angles */
/** (a - b) modulo 2^bits as a signed value in [-2^(bits-1), 2^(bits-1)); 1 <= bits <= 31.
 *  Unsigned wrap-around is defined; the masked value is < 2^31, so both conversions are in range. */
static inline int32_t wrap_diff_counts(int32_t a, int32_t b, int bits)
{
    const uint32_t m = (1u << bits) - 1u;
    const uint32_t h = 1u << (bits - 1);
    return (int32_t)(((uint32_t)a - (uint32_t)b + h) & m) - (int32_t)h;
}

/* ------------------------------------------------------------ fused helpers (the step path) */
/** Lag update: e = __QSUB(x, y); *acc = mac_q63(*acc, a, e); returns y' = ssat32(rnd(*acc >> n)).
 *  *sat_e = 1 if e saturated, *sat_acc = 1 if the accumulator saturated (else 0); 1 <= n <= 62. */
static inline int32_t lag_q63(int64_t *acc, int32_t y, int32_t a, int32_t x, int n,
                              uint32_t *sat_e, uint32_t *sat_acc)
{
    const int32_t e = sub_q31_flag(x, y, sat_e);
    const int64_t s = add_sat_q63_flag(*acc, (int64_t)a * e, sat_acc);
    *acc = s;
    return ssat32(rshift_rnd_q63(s, n));
}

/** Output scaling: returns clip_sym(mul_shift_rnd_q63(a, b, n), m); *sat = 1 if it clipped.
 *  1 <= n <= 62, 0 <= m <= INT16_MAX (the result then fits q15). */
static inline int32_t mul_shift_rnd_clip(int32_t a, int32_t b, int n, int32_t m, uint32_t *sat)
{
    const int64_t u = mul_shift_rnd_q63(a, b, n);
    if (u > m) { *sat = 1u; return m; }
    if (u < -(int64_t)m) { *sat = 1u; return -m; }
    *sat = 0u;
    return (int32_t)u;
}

/** PI step: *v = add_q31(shift_q31(theta, f), rshift_rnd_q63(acc, n));
 *  *acc_out = clip_int(mac_q63(acc, ki, theta), -lim, lim); *v uses acc BEFORE its update.
 *  *sat_v = 1 if v saturated, *sat_x = 1 if the accumulator clipped.
 *  0 <= f <= 30, 1 <= n <= 62, 0 <= lim < INT64_MAX.  Python raises when rnd(acc >> n) is not q31;
 *  here that sum is formed in int64 and saturated (board_init refuses coefficients that allow it). */
static inline void pi_q63(int32_t theta, int f, int64_t acc, int n, int32_t ki, int64_t lim,
                          int32_t *v, int64_t *acc_out, uint32_t *sat_v, uint32_t *sat_x)
{
    uint32_t ignore;
    const int32_t t = ssat32((int64_t)theta * (int32_t)(1u << f));   /* theta << f, one 32x32 multiply */
    const int64_t x = rshift_rnd_q63(acc, n);
    *v = ssat32_flag((int64_t)t + x, sat_v);
    /* the q63 saturation of mac_q63 cannot change the result: the clip below is tighter (lim < INT64_MAX) */
    const int64_t s = add_sat_q63_flag(acc, (int64_t)ki * theta, &ignore);
    if (s > lim) { *acc_out = lim; *sat_x = 1u; }
    else if (s < -lim) { *acc_out = -lim; *sat_x = 1u; }
    else { *acc_out = s; *sat_x = 0u; }
}

/** Output channel: *th = add_q31(a, b); returns mul_shift_rnd_clip(g, *th, n, m).
 *  *sat_th = 1 if th saturated, *sat_w = 1 if the word clipped; 1 <= n <= 62, 0 <= m <= INT16_MAX. */
static inline int32_t add_mul_shift_rnd_clip(int32_t a, int32_t b, int32_t g, int n, int32_t m,
                                             int32_t *th, uint32_t *sat_th, uint32_t *sat_w)
{
    *th = add_q31_flag(a, b, sat_th);
    return mul_shift_rnd_clip(g, *th, n, m, sat_w);
}

#endif /* BACKLASH_FIXEDPOINT_H */
