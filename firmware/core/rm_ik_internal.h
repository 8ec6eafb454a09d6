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
/* A pose from a message's leading wire pose (any of rm_ik.h's messages). */
void rm_ik_pose_from_msg(rm_pose_t *out, const void *msg);
/* The tip's scaled error norm (Q8.24) and done flag; either pointer may be NULL. */
void rm_ik_report_error(const rm_ik_node_t *node, const rm_pose_t *tip, uint32_t *error_q24_out,
                        uint8_t *done);
/* The stall rule (ik.Node.note_error) and its escape (ik.Node._mirror). */
void rm_ik_note_error(rm_ik_node_t *node, uint32_t error_q24, uint8_t done, uint16_t sweep);
void rm_ik_mirror(rm_ik_node_t *node);

/* What a chain driver's loop ends with; rm_ik_chain_report adds the nodes' counts. */
typedef struct rm_ik_chain_outcome {
    uint32_t sweeps, messages, error_q24;
    uint8_t converged, stalled, done_pass;
} rm_ik_chain_outcome_t;
int32_t rm_ik_chain_report(const rm_ik_node_t *nodes, uint32_t n, const rm_ik_chain_outcome_t *out,
                           rm_ik_chain_result_t *result);

/* rm_ik_symmetric.c: rm_ik_chain_solve for a goal with RM_IK_FLAG_SYMMETRIC (its arguments
 * checked, the goals set and the first pass done). */
int32_t rm_ik_chain_solve_symmetric(rm_ik_node_t *nodes, uint32_t n, uint32_t max_sweeps,
                                    uint32_t messages, uint32_t *history_q24,
                                    rm_ik_chain_result_t *result);

/* rm_ik_window.c. Not rm_ik_-prefixed: tests/test_image_engine.py finds the window solve in
 * the image by this name. */
void solve_window(rm_ik_node_t *node, const rm_pose_t *prefix, const rm_pose_t *suffix,
                  rm_ik_pair_t *values, unsigned m);

#endif
