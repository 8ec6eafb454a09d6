/* rm_ik_internal.h - what rm_ik.c (setup, messages, stall rule) and rm_ik_window.c (the
 * window solve) share. Not a contract: rm_ik.h is. */
#ifndef RM_IK_INTERNAL_H
#define RM_IK_INTERNAL_H

#include <stddef.h>
#include <string.h>

#include "rm_err.h"
#include "rm_ik.h"

#define ROWS_MAX 6
#define COLS_MAX (2 * RM_IK_WINDOW_MAX)
#define J_LIMIT_Q28 (1 << 29)  /* |J| <= 2 keeps J J^T (6 terms of 2^58) in int64 */
#define E_LIMIT_Q28 (1 << 30)  /* scaled errors saturate at +-4 */
#define TENTH_Q32 429496730    /* 1 / RM_IK_POSITION_WEIGHT */
#define HUNDREDTH_Q32 42949673 /* 1 / RM_IK_POSITION_WEIGHT^2 */
/* RM_NOINLINE in rm_ik*.c keeps a helper's locals out of its caller's frame (the frames would
 * add up), or keeps one copy of a sequence used at many call sites. */

/* The rows of the problem by flags (rm_ik.c). */
extern const uint8_t rm_ik_rows[2][ROWS_MAX];
extern const uint8_t rm_ik_nrows[4];

typedef rm_ik_tip_error_t tip_error_t;

/* rm_ik.c */
int32_t rm_ik_clamp32(int64_t x, int32_t limit);
int64_t rm_ik_add_sat64(int64_t a, int64_t b);
int64_t rm_ik_sub_sat64(int64_t a, int64_t b);
int32_t rm_ik_mul_sat(int64_t a, int32_t b, int32_t shift);
int32_t rm_ik_scaled_q28(const rm_ik_node_t *node, int64_t p_q32);
void rm_ik_tip_error(const rm_ik_node_t *node, const rm_pose_t *tip, rm_pose_t *rel,
                     tip_error_t *out);

/* rm_ik_window.c. Not rm_ik_-prefixed: tests/test_image_engine.py finds the window solve in
 * the image by this name. */
void solve_window(rm_ik_node_t *node, const rm_pose_t *prefix, rm_ik_pair_t *values, unsigned m);

#endif
