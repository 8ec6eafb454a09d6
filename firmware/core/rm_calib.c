/* rm_calib.c - see rm_calib.h. */
#include "rm_calib.h"

#include <string.h>

#include "rm_err.h"
#include "rm_fix.h"

#define RM_CALIB_TEMP_MIN_C_Q8 ((int32_t)RM_CALIB_TEMP_MIN_C * 256)
#define RM_CALIB_TEMP_MAX_C_Q8 ((int32_t)RM_CALIB_TEMP_MAX_C * 256)
#define RM_CALIB_KAPPA_MAX_Q10 ((int32_t)RM_CALIB_KAPPA_MAX_PER_M * 1024)

/* num / den rounded to nearest, for num < 2^31 and 0 < den < 2^16 (shift-subtract: the
 * M0 has no divide instruction, and this keeps __aeabi_uidiv out of the image). */
static uint32_t rm_calib_div_round(uint32_t num, uint32_t den)
{
    uint32_t q = 0u;
    uint32_t r = 0u;
    int bit;
    num += den >> 1;
    for (bit = 31; bit >= 0; --bit) {
        r = (r << 1) | ((num >> bit) & 1u);
        if (r >= den) {
            r -= den;
            q |= (uint32_t)1 << bit;
        }
    }
    return q;
}

/* y0 + (y1 - y0) * (x - x0) / (x1 - x0) for x0 <= x <= x1, x0 < x1, rounded. The spans
 * are below 2^15 and 2^16 here, so the product stays below 2^31. */
static int32_t rm_calib_lerp(int32_t x0, int32_t x1, int32_t y0, int32_t y1, int32_t x)
{
    uint32_t den = (uint32_t)(x1 - x0);
    uint32_t num = (uint32_t)(x - x0);
    int32_t dy = y1 - y0;
    /* |dy| rounded, the sign put back: the same rounding both ways (symmetric) */
    int32_t q = (int32_t)rm_calib_div_round((uint32_t)(dy < 0 ? -dy : dy) * num, den);
    return y0 + (dy < 0 ? -q : q);
}

/* +1 for RM_CALIB_DIR_POS, -1 for NEG: sign * kappa = |kappa| on a valid curve. */
static int32_t rm_calib_sign(uint8_t dir)
{
    return dir == RM_CALIB_DIR_NEG ? -1 : 1;
}

/*
 * Both lookups: x against the points xs[i] * sign (non-decreasing; strictly for the
 * temperatures), y from ys. At or below the first point: ys[0] (CLAMPED_LOW below it);
 * beyond the last: ys[last] (CLAMPED_HIGH); else the first segment whose end reaches x,
 * interpolated (so a flat stretch of xs resolves to its first point, and x on a point
 * gives exactly its y). count >= 2.
 */
static int32_t rm_calib_lookup(const int16_t *xs, const int16_t *ys, uint8_t count, int32_t sign,
                               int32_t x, int16_t *y)
{
    int32_t x0 = xs[0] * sign;
    unsigned i;
    if (x <= x0) {
        *y = ys[0];
        return x < x0 ? RM_CALIB_CLAMPED_LOW : RM_CALIB_EXACT;
    }
    if (x > xs[count - 1u] * sign) {
        *y = ys[count - 1u];
        return RM_CALIB_CLAMPED_HIGH;
    }
    for (i = 1u; xs[i] * sign < x; ++i) {
    }
    /* xs[i - 1] * sign < x <= xs[i] * sign: the span is > 0 */
    *y = (int16_t)rm_calib_lerp(xs[i - 1u] * sign, xs[i] * sign, ys[i - 1u], ys[i], x);
    return RM_CALIB_EXACT;
}

void rm_calib_init(rm_calib_t *calib)
{
    memset(calib, 0, sizeof(*calib));
}

/* rm_calib_validate's body, inline in rm_calib_load (the node links no other caller) */
static RM_ALWAYS_INLINE int32_t validate(uint8_t dir, const int16_t *temp_c_q8,
                                         const int16_t *kappa_q10, uint8_t count)
{
    int32_t sign = rm_calib_sign(dir);
    unsigned i;
    if (dir >= RM_CALIB_DIR_COUNT || count < 2u || count > RM_CALIB_MAX_POINTS) {
        return RM_ERR_INVAL;
    }
    /* Point by point, in calibration.validate_table's order: the first bad point decides
     * the code. The first point's predecessor is below every allowed value. */
    int32_t prev_t = RM_CALIB_TEMP_MIN_C_Q8 - 1, prev_k = 0;
    for (i = 0u; i < count; ++i) {
        int32_t t = temp_c_q8[i];
        int32_t k = kappa_q10[i] * sign; /* |kappa| if the sign is the direction's */
        if (t < RM_CALIB_TEMP_MIN_C_Q8 || t > RM_CALIB_TEMP_MAX_C_Q8) return RM_ERR_RANGE;
        if (t <= prev_t) return RM_ERR_NOT_MONOTONE;
        if (k < 0 || k > RM_CALIB_KAPPA_MAX_Q10) return RM_ERR_RANGE;
        if (k < prev_k) return RM_ERR_NOT_MONOTONE;
        prev_t = t;
        prev_k = k;
    }
    return RM_OK;
}

int32_t rm_calib_validate(uint8_t dir, const int16_t *temp_c_q8, const int16_t *kappa_q10,
                          uint8_t count)
{
    return validate(dir, temp_c_q8, kappa_q10, count);
}

int32_t rm_calib_load(rm_calib_t *calib, uint8_t dir, const int16_t *temp_c_q8,
                      const int16_t *kappa_q10, uint8_t count)
{
    rm_calib_curve_t *curve;
    int32_t err = validate(dir, temp_c_q8, kappa_q10, count);
    if (err) return err;
    curve = &calib->dir[dir];
    memset(curve, 0, sizeof(*curve)); /* unused points read 0 */
    memcpy(curve->temp_c_q8, temp_c_q8, count * sizeof(int16_t));
    memcpy(curve->kappa_q10, kappa_q10, count * sizeof(int16_t));
    curve->count = count;
    return RM_OK;
}

int32_t rm_calib_kappa_at(const rm_calib_t *calib, uint8_t dir, int16_t temp_c_q8,
                          int16_t *kappa_q10)
{
    const rm_calib_curve_t *c;
    if (dir >= RM_CALIB_DIR_COUNT || calib->dir[dir].count < 2u) return RM_ERR_INVAL;
    c = &calib->dir[dir];
    return rm_calib_lookup(c->temp_c_q8, c->kappa_q10, c->count, 1, temp_c_q8, kappa_q10);
}

int32_t rm_calib_temp_for(const rm_calib_t *calib, int16_t kappa_q10, int16_t *temp_c_q8)
{
    const rm_calib_curve_t *c = &calib->dir[RM_CALIB_DIR_POS];
    int32_t sign = 1;
    /* Straight (0) belongs to both directions: the POS curve if there is one. */
    if (kappa_q10 < 0 || (kappa_q10 == 0 && c->count < 2u)) {
        c = &calib->dir[RM_CALIB_DIR_NEG];
        sign = -1;
    }
    if (c->count < 2u) return RM_ERR_INVAL;
    return rm_calib_lookup(c->kappa_q10, c->temp_c_q8, c->count, sign, kappa_q10 * sign, temp_c_q8);
}
