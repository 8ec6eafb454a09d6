/*
 * rm_calib.h - per-element calibration: curvature vs temperature under constant load, one
 * curve per bending direction (one tendon each; paper Figure 11 and shared/DESIGN.md).
 *
 * A curve is up to RM_CALIB_MAX_POINTS points (temperature, curvature), piecewise linear
 * between them. RAM: 4 bytes a point, 98 bytes for both directions of a node.
 *
 * Formats:
 *   temp_c_q8   int16 Q8 C (rm_ntc.h), allowed 20..65 C (RM_CALIB_TEMP_{MIN,MAX}_C)
 *   kappa_q10   int16 Q5.10 curvature in 1/m (value = round(kappa * 1024)): range
 *               [-32, 32) 1/m, resolution 0.001 1/m; allowed |kappa| <= 20 1/m. Shift left
 *               by 6 for the q16_16_t curvature of the kinematics.
 * Direction RM_CALIB_DIR_POS holds curvatures >= 0, RM_CALIB_DIR_NEG curvatures <= 0.
 *
 * Validation on upload (rm_calib_load): 2..RM_CALIB_MAX_POINTS points, temperatures
 * strictly increasing and inside 20..65 C, curvatures of the direction's sign, inside
 * +-20 1/m, and |kappa| non-decreasing with temperature (a hotter, softer element under the
 * same load bends at least as much). A rejected table leaves the previous one in use.
 *
 * Interpolation is monotone both ways and saturates at the table's ends, reporting it:
 * the lookups return RM_CALIB_EXACT, RM_CALIB_CLAMPED_LOW or RM_CALIB_CLAMPED_HIGH
 * (non-negative) or a negative RM_ERR_*. Each lookup does one 32-bit division by a local
 * shift-subtract loop (32 iterations, no libgcc helper, constant time); lookups run once
 * per setpoint, not in an inner loop. Products are below 2^28: no overflow anywhere.
 */
#ifndef RM_CALIB_H
#define RM_CALIB_H

#include <stdint.h>

/* cffi:begin */
#define RM_CALIB_MAX_POINTS 12
#define RM_CALIB_TEMP_MIN_C 20
#define RM_CALIB_TEMP_MAX_C 65
#define RM_CALIB_KAPPA_MAX_PER_M 20

enum rm_calib_dir { RM_CALIB_DIR_POS = 0, RM_CALIB_DIR_NEG = 1, RM_CALIB_DIR_COUNT = 2 };

enum rm_calib_status {
    RM_CALIB_EXACT = 0,       /* inside the table */
    RM_CALIB_CLAMPED_LOW = 1, /* below the table: its coldest point */
    RM_CALIB_CLAMPED_HIGH = 2 /* beyond the table: its hottest point */
};

typedef struct rm_calib_curve {
    uint8_t count; /* 0: no table yet (first: Thumb-1 reaches bytes within 31 bytes only) */
    int16_t temp_c_q8[RM_CALIB_MAX_POINTS];
    int16_t kappa_q10[RM_CALIB_MAX_POINTS];
} rm_calib_curve_t;

typedef struct rm_calib {
    rm_calib_curve_t dir[RM_CALIB_DIR_COUNT];
} rm_calib_t;

/* Both directions empty (lookups fail with RM_ERR_INVAL until a table is loaded). */
void rm_calib_init(rm_calib_t *calib);

/* Check a table for direction `dir` without loading it: RM_OK, RM_ERR_INVAL (dir, count),
 * RM_ERR_RANGE (a temperature or curvature outside its allowed range, or the wrong sign)
 * or RM_ERR_NOT_MONOTONE. */
int32_t rm_calib_validate(uint8_t dir, const int16_t *temp_c_q8, const int16_t *kappa_q10,
                          uint8_t count);

/* Validate, then copy into `calib`; on error the previous table stays untouched. */
int32_t rm_calib_load(rm_calib_t *calib, uint8_t dir, const int16_t *temp_c_q8,
                      const int16_t *kappa_q10, uint8_t count);

/* Curvature of direction `dir` at `temp_c_q8` (interpolated, rounded to nearest). */
int32_t rm_calib_kappa_at(const rm_calib_t *calib, uint8_t dir, int16_t temp_c_q8,
                          int16_t *kappa_q10);

/*
 * The temperature setpoint for a target curvature (the sign picks the direction; 0 uses
 * POS, or NEG when only NEG is loaded):
 * the coldest temperature at which the curve reaches |kappa| (flat stretches resolve to
 * their cold end). Beyond the table's largest |kappa| it saturates to the hottest point
 * and returns RM_CALIB_CLAMPED_HIGH; below the smallest, the coldest (CLAMPED_LOW).
 */
int32_t rm_calib_temp_for(const rm_calib_t *calib, int16_t kappa_q10, int16_t *temp_c_q8);
/* cffi:end */

#endif
