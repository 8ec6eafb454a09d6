/*
 * rm_math.h - integer-only elementary functions for the kinematics (CMSIS-DSP style).
 *
 * Formats (the name of every function says what it takes and returns):
 *   q4_28_t     int32  [-8, 8)           resolution 3.7e-9   angles [rad], scaled IK errors
 *   rm_turns_t  uint32 one turn = 2^32   resolution 1.5e-9 rad   binary angle: range
 *               reduction is the natural wrap of unsigned arithmetic (exact).
 *   q2_30_t     int32  [-2, 2)           sin, cos, rotation entries, quaternions
 *
 * Nothing here divides: the reciprocal is Newton-Raphson on a normalised mantissa, the
 * square root is the bitwise (restoring) method, atan2 is CORDIC. 64-bit products are
 * used where needed (a libgcc __aeabi_lmul call on the Cortex-M0) and kept few.
 * Measured errors (tests/test_fw_math.py, dense grids against numpy) are in
 * docs/fixed_point.md.
 */
#ifndef RM_MATH_H
#define RM_MATH_H

#include <stdint.h>

#include "rm_fix.h"

/* cffi:begin */
typedef uint32_t rm_turns_t;

/* 1/d as m * 2^-shift with m in [2^30, 2^31): see rm_recip_u64. */
typedef struct rm_recip {
    int32_t m;
    int32_t shift;
} rm_recip_t;

rm_turns_t rm_turns_from_q16(q16_16_t angle_rad_q16);
rm_turns_t rm_turns_from_q28(q4_28_t angle_rad_q28);
void rm_sincos_turns_q30(rm_turns_t angle, q2_30_t *sin_q30, q2_30_t *cos_q30);
void rm_sincos_q28_q30(q4_28_t angle_rad_q28, q2_30_t *sin_q30, q2_30_t *cos_q30);
q4_28_t rm_atan2_q28(int32_t y, int32_t x);
uint32_t rm_isqrt_u64(uint64_t x);
rm_recip_t rm_recip_u64(uint64_t d);
rm_recip_t rm_rsqrt_u64(uint64_t x);
q4_28_t rm_wrap_pi_q16_to_q28(q16_16_t angle_rad_q16);
q4_28_t rm_wrap_pi_q28(q4_28_t angle_rad_q28);
/* cffi:end */

#define Q4_28_ONE ((q4_28_t)0x10000000)
#define Q4_28_PI ((q4_28_t)843314857)      /* round(pi * 2^28) */
#define Q4_28_TWO_PI ((q4_28_t)1686629713) /* round(2 pi * 2^28) */
#define Q4_28_MAX ((q4_28_t)INT32_MAX)
#define Q4_28_MIN ((q4_28_t)INT32_MIN)

/* Round-half-up arithmetic shift right of an int64 by s (1..64) bits, as
 * ((x >> (s-1)) + 1) >> 1 (the same value as (x + 2^(s-1)) >> s, without its overflow). */
static inline int64_t rm_rshift_round64_inline(int64_t x, unsigned s)
{
    return ((x >> (s - 1u)) + 1) >> 1;
}

/* Inlined where speed counts (the host build); one out-of-line copy in rm_math.c when
 * optimising for size (-Os, the MCU image), where GCC would otherwise keep one per file.
 * rm_mul_q30r: rm_mul_q30 (Q2.30 product, rounded, saturated) the same way; so is
 * rm_rshift_round64. */
#if defined(__OPTIMIZE_SIZE__)
int64_t rm_mul64x32_shift(int64_t a, int32_t b, int32_t shift);
int32_t rm_mul_q30r(int32_t a, int32_t b);
int64_t rm_rshift_round64(int64_t x, unsigned s);
#else
#define rm_mul64x32_shift rm_mul64x32_shift_inline
#define rm_mul_q30r rm_mul_q30
#define rm_rshift_round64 rm_rshift_round64_inline
#endif

/*
 * round(a * b / 2^shift) without a 128-bit type, for shift in 0..94 (any formats: the
 * output has frac(a) + frac(b) - shift fractional bits). a = hi * 2^32 + lo splits the
 * product into two 32x32 -> 64 multiplies (both exact in int64). Overflow (result beyond
 * int64): saturates.
 */
static inline int64_t rm_mul64x32_shift_inline(int64_t a, int32_t b, int32_t shift)
{
    int64_t p0 = (int64_t)(uint32_t)((uint64_t)a & 0xFFFFFFFFULL) * b; /* |p0| < 2^63 */
    int64_t top = (a >> 32) * b + (p0 >> 32); /* a*b = top * 2^32 + low, |top| <= 2^62 */
    uint32_t low = (uint32_t)((uint64_t)p0 & 0xFFFFFFFFULL);
    if (shift > 32) {
        /* the low word lies below the rounding bit: round(top / 2^(shift - 32)) (a shift
         * beyond 64 gives the same 0 or -1 >> 1 as 64) */
        return rm_rshift_round64(top, shift - 32 > 64 ? 64u : (unsigned)(shift - 32));
    }
    if (shift < 0) shift = 0;
    int32_t up = 32 - shift;
    /* top * 2^up fits int64 <=> top >> (63 - up) is 0 or -1 */
    int64_t over = top >> (63 - up);
    if (over != 0 && over != -1) return top < 0 ? INT64_MIN : INT64_MAX;
    uint32_t frac = low;
    if (shift > 0) {
        uint32_t h = low >> (shift - 1); /* round half up without a carry out */
        frac = (h >> 1) + (h & 1u);
    }
    return top * ((int64_t)1 << up) + (int64_t)frac;
}

/*
 * round(x / 2^s) saturated to int32, s in 1..63, as ((x >> (s-1)) + 1) >> 1 (round half
 * up; unlike x + 2^(s-1) it cannot overflow). The shared tail of every rounded Q product
 * (one out-of-line copy instead of ~30 B of 64-bit shift and clamp per call site).
 */
int32_t rm_round_sat32(int64_t x, unsigned s);

/*
 * Horner evaluation c[0] + u (c[1] + u (c[2] + ... + u c[n-1])) in Q2.30, n >= 1, every
 * product rounded (rm_mul_q30r). For the short Taylor series of sin, cos and sinc: the
 * coefficients and u keep every partial sum well inside Q2.30; a product beyond saturates.
 */
int32_t rm_horner_q30(const int32_t *c, unsigned n, int32_t u);

/* sin(h) / h = 1 - u/6 + u^2/120 - u^3/5040 + u^4/362880 for u = h^2 in Q2.30 (the series
 * of sin, shared with rm_sincos_turns_q30): the first omitted term h^10/11! is < 3e-11
 * for |h| <= 0.5 and < 2.3e-9 for |h| <= pi/4. Result in (0.9, 1]: no saturation. */
q2_30_t rm_sinc_series_q30(int32_t u_q30);

/*
 * a / d for a divisor prepared once by rm_recip_u64: round(a * 2^extra / d) where the
 * caller picks `extra` to land in its output format (e.g. a and d both Q30 and the result
 * Q30: extra = 30). Range: the quotient must fit int64 after the shift (the caller bounds
 * it); otherwise saturates like rm_mul64x32_shift.
 */
static inline int64_t rm_recip_apply(int64_t a, rm_recip_t r, int32_t extra)
{
    return rm_mul64x32_shift(a, r.m, r.shift - extra);
}

#endif
