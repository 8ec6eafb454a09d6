/* rm_math.c - integer-only sin/cos, atan2, sqrt and reciprocal (formats in rm_math.h). */
#include "rm_math.h"

/*
 * Right shifts of negative int64 values are arithmetic on every compiler we build with
 * (GCC and Clang define it so); C99 leaves it implementation-defined. Left shifts of
 * negative values are undefined, so they are written as multiplications.
 */

#define TURNS_PER_RAD_Q16 683565276LL /* round(2^32 / (2 pi)): rad Q16.16 -> turns << 16 */
#define TURNS_PER_RAD_Q29 1367130551  /* round(8 / pi * 2^29): rad Q4.28 -> turns */
#define PI_HALF_Q30 1686629713        /* round(pi / 2 * 2^30) */

/* Taylor coefficients in Q2.30 (Horner order, rm_horner_q30): |x| <= pi/4 after range
 * reduction, so the first omitted terms are x^11/11! < 1.8e-9 (sin) and x^12/12! < 1.2e-10
 * (cos). SINC_Q30 is sin(x) / x = 1 - x^2/6 + ... as a series in x^2; sin(x) =
 * x SINC_Q30(x^2) (max error measured 3.3e-9, the same as with x + x x^2 P(x^2));
 * cos(x) = COS_Q30(x^2), the leading 1 included. */
static const int32_t SINC_Q30[5] = {Q2_30_ONE, -178956971, 8947849, -213044, 2959};
static const int32_t COS_Q30[6] = {Q2_30_ONE, -536870912, 44739243, -1491308, 26631, -296};

/* atan(2^-i) in Q4.28 for i = 0..9 (CORDIC vectoring table); from i = 10 on the rounded
 * atan(2^-i) is exactly 2^(28-i) (atan(t) = t - t^3/3: the cubic is < 2^-2 LSB there). */
#define ATAN_TABLE_N 10u
static const int32_t ATAN_Q28[ATAN_TABLE_N] = {210828714, 124459457, 65760959, 33381290, 16755422,
                                               8385879,   4193963,   2097109,  1048571,  524287};

/*
 * rad Q16.16 (any value) -> binary angle. The product is < 2^61, so no overflow; the
 * result wraps modulo one turn exactly (unsigned conversion). Error: the constant's
 * rounding, 6e-10 relative to |angle| (2e-5 rad at the extreme |angle| = 32768 rad).
 */
rm_turns_t rm_turns_from_q16(q16_16_t angle_rad_q16)
{
    int64_t t = ((int64_t)angle_rad_q16 * TURNS_PER_RAD_Q16 + (1LL << 15)) >> 16;
    return (rm_turns_t)(uint64_t)t;
}

/* rad Q4.28 (any value, |x| < 8) -> binary angle; product < 2^62. */
rm_turns_t rm_turns_from_q28(q4_28_t angle_rad_q28)
{
    return (rm_turns_t)(uint64_t)rm_mul64x32_shift(angle_rad_q28, TURNS_PER_RAD_Q29, 29);
}

/*
 * sin and cos of a binary angle, both Q2.30 in [-1, 1] (exactly representable, so no
 * saturation). Range reduction to the nearest quarter turn is exact; the remainder
 * (|x| <= pi/4) goes through odd/even Taylor polynomials in Horner form.
 * Max error (measured): see docs/fixed_point.md (about 3e-9).
 */
void rm_sincos_turns_q30(rm_turns_t angle, q2_30_t *sin_q30, q2_30_t *cos_q30)
{
    uint32_t quadrant = (angle + 0x20000000u) >> 30;
    uint32_t rest = angle - (quadrant << 30);
    /* rest is in [-2^29, 2^29) read as two's complement; convert without relying on the
     * implementation-defined unsigned -> signed conversion. */
    int32_t r = rest >= 0x80000000u ? -(int32_t)(~rest) - 1 : (int32_t)rest;
    int32_t x = rm_mul_q30r(r, PI_HALF_Q30); /* |x| <= pi/4 in Q2.30 */
    int32_t x2 = rm_mul_q30r(x, x);
    /* written through the outputs: fewer values live across the calls, a smaller frame */
    *sin_q30 = rm_mul_q30r(x, rm_sinc_series_q30(x2));
    *cos_q30 = rm_horner_q30(COS_Q30, 6u, x2);
    /* rotate (sin, cos) by the quadrant: +1/4 turn maps (s, c) to (c, -s), +1/2 negates */
    int32_t sn = *sin_q30, cs = *cos_q30;
    if (quadrant & 1u) {
        int32_t t = sn;
        sn = cs;
        cs = -t;
    }
    if (quadrant & 2u) {
        sn = -sn;
        cs = -cs;
    }
    *sin_q30 = sn;
    *cos_q30 = cs;
}

q2_30_t rm_sinc_series_q30(int32_t u_q30)
{
    return rm_horner_q30(SINC_Q30, 5u, u_q30);
}

int32_t rm_horner_q30(const int32_t *c, unsigned n, int32_t u)
{
    const int32_t *e = c + n - 1u;
    int32_t p = *e;
    while (e != c) p = rm_mul_q30r(p, u) + *--e;
    return p;
}

int32_t rm_round_sat32(int64_t x, unsigned s)
{
    return rm_sat32(rm_rshift_round64(x, s));
}

/* sin and cos of an angle in rad Q4.28 (any representable value), Q2.30 out. */
void rm_sincos_q28_q30(q4_28_t angle_rad_q28, q2_30_t *sin_q30, q2_30_t *cos_q30)
{
    rm_sincos_turns_q30(rm_turns_from_q28(angle_rad_q28), sin_q30, cos_q30);
}

/*
 * atan2(y, x) in rad Q4.28, in (-pi, pi]; y and x in any common format (only their ratio
 * matters); atan2(0, 0) = 0. CORDIC in vectoring mode on the magnitudes (|INT32_MIN| = 2^31
 * is exact in uint32) after normalising the larger one to [2^29, 2^30), then the quadrant
 * from the signs: z = atan(|y| / |x|), pi - z for x < 0, negated for y < 0. The state
 * stays in 32 bits: x grows by the CORDIC gain to at most 1.65 sqrt(2) 2^30 < 2^32
 * (unsigned), |y| never exceeds sqrt(2) 2^30 < 2^31. 30 iterations. Max error (measured):
 * docs/fixed_point.md (about 2e-8 rad).
 */
q4_28_t rm_atan2_q28(int32_t y, int32_t x)
{
    uint32_t ax = x < 0 ? 0u - (uint32_t)x : (uint32_t)x;
    uint32_t ay = y < 0 ? 0u - (uint32_t)y : (uint32_t)y;
    uint32_t mag = ax > ay ? ax : ay; /* <= 2^31 */
    if (mag == 0) return 0;
    unsigned down = 0, up = 0;
    while ((mag >> down) >= (1u << 30)) down++;
    while ((mag << up) < (1u << 29)) up++;
    uint32_t vx = (ax >> down) << up;
    int32_t vy = (int32_t)((ay >> down) << up);
    int32_t z = 0;
    for (unsigned i = 0; i < 30u; i++) {
        int32_t xs = (int32_t)(vx >> i), ys = vy >> i; /* vx >> i < 2^31 once i >= 1 */
        int32_t step = i < ATAN_TABLE_N ? ATAN_Q28[i] : (1 << 28) >> i;
        if (vy == 0) break; /* on the axis: done (atan2(0, x) is exact) */
        if (vy < 0) {       /* turn the other way: vx grows either way */
            ys = -ys;
            xs = -xs;
            step = -step;
        }
        vx += (uint32_t)ys;
        vy -= xs;
        z += step;
    }
    /* z = atan(|y| / |x|) in about [0, pi/2]; pi stays +pi for y < 0 (range (-pi, pi]) */
    if (x < 0) z = Q4_28_PI - z;
    if (y < 0 && z < Q4_28_PI) z = -z;
    return z;
}

/* Leading zeros of x (64 for 0): the high word, else the low one, bit by bit (at most 31
 * steps; smaller than a binary search in Thumb-1 and fast enough here). */
static unsigned clz64(uint64_t x)
{
    uint32_t w = (uint32_t)(x >> 32);
    unsigned n = 0;
    if (w == 0) {
        w = (uint32_t)x;
        n = 32u;
        if (w == 0) return 64u;
    }
    while ((w & 0x80000000u) == 0) {
        w <<= 1;
        n++;
    }
    return n;
}

/* Linear start values a - b v (Q30, v / 2^32 as below) of newton(): [0] 1/v on [0.5, 1),
 * 48/17 - 32/17 v (relative error 1/17); [1] 1/sqrt(v) on [0.25, 1), 2.13275 - 1.2187 v
 * (minimax, relative error 8.6e-2). */
static const uint32_t NEWTON_START[2][2] = {{3031741059u, 2021160706u}, {2290022875u, 1308569161u}};

/* The top 32 bits of x << k (x normalised by its leading zeros). */
static uint32_t top32(uint64_t x, unsigned k)
{
    return (uint32_t)((x << k) >> 32);
}

/* m * 2^-shift with m = y clamped to INT32_MAX (the saturated form of 1/0 is m = INT32_MAX,
 * shift 0). */
static rm_recip_t recip_of(uint32_t y, int32_t shift)
{
    rm_recip_t out;
    out.m = y > (uint32_t)INT32_MAX ? INT32_MAX : (int32_t)y;
    out.shift = shift;
    return out;
}

/*
 * Square root of an unsigned 64-bit integer, rounded to nearest: for x in format Q2k the
 * result is in Qk (e.g. Q60 -> Q30). Bit by bit from the top: keep each bit of the root
 * whose square stays <= x (exact floor), then x - s^2 > s (<=> x > s^2 + s) rounds up.
 * Range: any x; saturates at UINT32_MAX. 33 32x32 -> 64 products (small, not fast; the
 * node image no longer links it: its square roots come from rm_rsqrt_u64).
 */
uint32_t rm_isqrt_u64(uint64_t x)
{
    uint32_t root = 0;
    for (uint32_t bit = 0x80000000u; bit != 0; bit >>= 1) {
        uint32_t t = root | bit;
        if ((uint64_t)t * t <= x) root = t;
    }
    if (x - (uint64_t)root * root > root && root != 0xFFFFFFFFu) root++;
    return root;
}

/*
 * The shared Newton-Raphson core of rm_rsqrt_u64 (root = 1) and rm_recip_u64 (root = 0).
 * x > 0 is normalised by its leading zeros k (even for the square root, so that halving
 * the exponent is exact) to v = the top 32 bits of x << k, v / 2^32 in [0.25, 1) or
 * [0.5, 1) (32 significant bits: truncation error < 2^-30 relative); then y ~ 1/sqrt(v)
 * or 1/v in Q30 from the linear start NEWTON_START and four steps of
 *   e = 1 - v y^(1 + root),   y <- y + y e / 2^root
 * (y (3 - v y^2) / 2 and y (2 - v y); the relative error goes 8.6e-2 -> 1.6e-2 ->
 * 3.8e-4 -> 2.2e-7 -> 1e-13 for the square root, faster for the reciprocal), multiplies
 * only, 32-bit state: y <= 2^31 (the square root's steps undershoot, so y^2 >> 30 < 2^32
 * where it is formed), the error term e (Q30) is signed and small, y e rounded.
 * noinline, root first: one copy (x stays in r2:r3).
 */
static RM_NOINLINE rm_recip_t newton(unsigned root, uint64_t x)
{
    if (x == 0) return recip_of(0xFFFFFFFFu, 0); /* the saturated 1/0 */
    unsigned k = clz64(x) & ~root;
    uint32_t v = top32(x, k);
    const uint32_t *start = NEWTON_START[root];
    uint32_t y = start[0] - (uint32_t)(((uint64_t)start[1] * v) >> 32);
    for (unsigned i = 0; i < 4u; i++) {
        uint32_t w = root != 0u ? (uint32_t)(((uint64_t)y * y) >> 30) : y; /* Q30 */
        int32_t e = (int32_t)(1u << 30) - (int32_t)(uint32_t)(((uint64_t)v * w) >> 32);
        e *= 2 - (int32_t)root; /* y e / 2^root in one rounded shift by 31 */
        y += (uint32_t)(int32_t)(((int64_t)y * e + (1LL << 30)) >> 31);
    }
    /* 1/x = y 2^-(94 - k), 1/sqrt(x) = y 2^-(62 - k / 2) = y 2^-((124 - k) / 2) */
    return recip_of(y, (int32_t)(((root != 0u ? 124u : 94u) - k) >> root));
}

/*
 * 1/sqrt(x) for x > 0 as m * 2^-shift (rm_recip_t, m in about [2^30, 2^31]): newton()
 * with v in [2^30, 2^32) (v / 2^32 in [0.25, 1)), relative error < 3e-9 (measured
 * 1.4e-9, the truncations of v and y).
 * For x in Q2k, applying it to a value in Qk gives a ratio (e.g. a / sqrt(x)). One call
 * replaces a square root followed by a reciprocal. x = 0 saturates like rm_recip_u64(0).
 */
rm_recip_t rm_rsqrt_u64(uint64_t x)
{
    return newton(1u, x);
}

/*
 * Reciprocal of d > 0 as 1/d = m * 2^-shift, m in [2^30, 2^31) (Q30 mantissa in (1, 2]),
 * shift in 31..94: newton() with the divisor normalised to v in [0.5, 1) (32 significant
 * bits, truncation error < 2^-31 relative): relative error < 2e-9 (measured 1.6e-9, the
 * truncations of v and y). d = 0 saturates: m = INT32_MAX, shift = 0. Apply it with
 * rm_recip_apply.
 */
rm_recip_t rm_recip_u64(uint64_t d)
{
    return newton(0u, d);
}

#if defined(__OPTIMIZE_SIZE__)
/* noinline (as rm_sat32 below): one copy, also for the callers in this file */
RM_NOINLINE int64_t rm_mul64x32_shift(int64_t a, int32_t b, int32_t shift)
{
    return rm_mul64x32_shift_inline(a, b, shift);
}

/* Its own entry (not via rm_mul_shift): an 8 B frame on the deepest stack paths. */
int32_t rm_mul_q30r(int32_t a, int32_t b)
{
    return rm_round_sat32((int64_t)a * b, 30u); /* rm_mul_shift_inline's rounding */
}

/* noinline, as rm_mul64x32_shift: rm_round_sat32 above shares it */
RM_NOINLINE int64_t rm_rshift_round64(int64_t x, unsigned s)
{
    return rm_rshift_round64_inline(x, s);
}

RM_NOINLINE int32_t rm_sat32(int64_t x)
{
    return rm_sat32_inline(x);
}

int32_t rm_mul_shift(int32_t a, int32_t b, unsigned shift)
{
    return rm_round_sat32((int64_t)a * b, shift); /* as rm_mul_shift_inline */
}
#endif

/* Wrap rad Q4.28 to [-pi, pi). Any representable input (|x| < 8 < 3 pi). */
q4_28_t rm_wrap_pi_q28(q4_28_t angle_rad_q28)
{
    int64_t x = angle_rad_q28;
    if (x >= Q4_28_PI)
        x -= Q4_28_TWO_PI;
    else if (x < -(int64_t)Q4_28_PI)
        x += Q4_28_TWO_PI;
    return (q4_28_t)x;
}

/*
 * Wrap rad Q16.16 (any value) to [-pi, pi) in rad Q4.28 (exact shift; the subtracted
 * multiple of 2 pi carries the constant's rounding, < 2e-5 rad at |x| = 32768 rad).
 */
q4_28_t rm_wrap_pi_q16_to_q28(q16_16_t angle_rad_q16)
{
    /* whole turns k = round(angle / 2 pi), |k| < 5216 (no saturation) */
    int32_t k = rm_mul_shift(angle_rad_q16, (int32_t)TURNS_PER_RAD_Q16, 48u);
    /* angle * 2^12 - k 2 pi is within 1e-5 rad of [-pi, pi]: computed modulo 2^32 (exact,
     * the true value fits int32) and read back as two's complement without the
     * implementation-defined unsigned -> signed conversion. */
    uint32_t u = (uint32_t)angle_rad_q16 * 4096u - (uint32_t)k * (uint32_t)Q4_28_TWO_PI;
    int32_t x = u >= 0x80000000u ? -(int32_t)(~u) - 1 : (int32_t)u;
    if (x >= Q4_28_PI)
        x -= Q4_28_TWO_PI;
    else if (x < -Q4_28_PI)
        x += Q4_28_TWO_PI;
    return x;
}
