/*
 * rm_fix.h - fixed-point vocabulary of the firmware core (CMSIS-DSP / libfixmath style).
 *
 * The Q format is in every type name: qM_N_t holds a real value x as round(x * 2^N) in a
 * signed integer with M integer bits (sign included). All arithmetic here saturates on
 * overflow to the type's extreme value; nothing wraps. No float, no division.
 *
 *   q16_16_t  int32  range [-32768, 32768)   resolution 1.5e-5   lengths [m], curvature [1/m]
 *   q2_30_t   int32  range [-2, 2)           resolution 9.3e-10  rotation-matrix entries
 *   q1_15_t   int16  range [-1, 1)           resolution 3.1e-5   PWM duty
 *   q4_28_t   int32  range [-8, 8)           resolution 3.7e-9   angles [rad], IK errors
 */
#ifndef RM_FIX_H
#define RM_FIX_H

#include <stdint.h>

/* cffi:begin */
typedef int32_t q16_16_t;
typedef int32_t q2_30_t;
typedef int16_t q1_15_t;
typedef int32_t q4_28_t; /* angles [rad] and scaled IK errors (rm_math.h) */
/* cffi:end */

/* Inlining control for the M0's flash and stack budgets (each use says why): GCC and
 * Clang; any other compiler gets plain functions. */
#if defined(__GNUC__)
#define RM_NOINLINE __attribute__((noinline))
#define RM_ALWAYS_INLINE inline __attribute__((always_inline))
#else
#define RM_NOINLINE
#define RM_ALWAYS_INLINE inline
#endif

#define Q16_16_ONE ((q16_16_t)0x00010000)
#define Q16_16_MAX ((q16_16_t)INT32_MAX)
#define Q16_16_MIN ((q16_16_t)INT32_MIN)
#define Q2_30_ONE ((q2_30_t)0x40000000)
#define Q1_15_MAX ((q1_15_t)INT16_MAX)

/* Saturate a 64-bit intermediate to int32. Range: any int64. Overflow: clamps. */
static inline int32_t rm_sat32_inline(int64_t x)
{
    /* in range <=> the high word is the sign extension of the low one: one word compare
     * instead of two 64-bit ones (Thumb-1) */
    int32_t hi = (int32_t)(x >> 32);
    uint32_t lo = (uint32_t)((uint64_t)x & 0xFFFFFFFFULL);
    if (hi == (lo >= 0x80000000u ? -1 : 0)) return (int32_t)x;
    return hi < 0 ? INT32_MIN : INT32_MAX;
}

/*
 * Multiply two 32-bit fixed-point values and shift right by `shift` bits with
 * round-half-up: (a * b + 2^(shift-1)) >> shift. For a in Qa.fa and b in Qb.fb the
 * result has fa + fb - shift fractional bits. shift in 1..62. Overflow: clamps to int32.
 */
static inline int32_t rm_mul_shift_inline(int32_t a, int32_t b, unsigned shift)
{
    /* (p + 2^(s-1)) >> s == ((p >> (s-1)) + 1) >> 1: the bits dropped by the first shift
     * lie below the half-way bit. One variable 64-bit shift (a libgcc call on Thumb-1). */
    int64_t t = ((int64_t)a * (int64_t)b) >> (shift - 1u);
    return rm_sat32_inline((t + 1) >> 1);
}

/* Inlined where speed counts (the host build); when optimising for size (-Os, the MCU
 * image) one shared out-of-line copy of each lives in rm_math.c: inlined, every call site
 * costs 30-40 B of Thumb-1 code for the 64-bit compare, add and shift. */
#if defined(__OPTIMIZE_SIZE__)
int32_t rm_sat32(int64_t x);
int32_t rm_mul_shift(int32_t a, int32_t b, unsigned shift);
#else
#define rm_sat32 rm_sat32_inline
#define rm_mul_shift rm_mul_shift_inline
#endif

/* Saturating add of two int32 values (any Q format, both the same). Overflow: clamps. */
static inline int32_t rm_add_sat32(int32_t a, int32_t b)
{
    return rm_sat32((int64_t)a + (int64_t)b);
}

/* Saturating subtract a - b (any Q format, both the same). Overflow: clamps. */
static inline int32_t rm_sub_sat32(int32_t a, int32_t b)
{
    return rm_sat32((int64_t)a - (int64_t)b);
}

/* Q16.16 * Q16.16 -> Q16.16, rounded; overflow clamps. */
static inline q16_16_t rm_mul_q16(q16_16_t a, q16_16_t b)
{
    return rm_mul_shift(a, b, 16u);
}

/* Q2.30 * Q2.30 -> Q2.30, rounded; overflow (only |result| >= 2) clamps. */
static inline q2_30_t rm_mul_q30(q2_30_t a, q2_30_t b)
{
    return rm_mul_shift(a, b, 30u);
}

#endif
