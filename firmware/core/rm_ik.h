/*
 * rm_ik.h - one element's share of the distributed inverse kinematics (fixed point).
 *
 * The same algorithm as robomat.reference.ik (class Node, _solve_window, _constrained_step),
 * step for step: a window of m <= 3 elements solves the 2m-DOF damped least-squares problem
 * for the tip with the prefix (pose before the window, from the base side) and the suffix (pose
 * after it, from the tip side) fixed: at most local_iterations Levenberg-Marquardt steps,
 * damping halved on success (not below DAMPING_MIN) and quadrupled on failure (up to
 * WINDOW_DAMPING_MAX), one active-set pass for elements at the bend limit, the step
 * scaled to max_step, bends clipped, twists wrapped. Two schedules call it: the forward-only
 * one (rm_ik_on_prefix / rm_ik_make_suffix / rm_ik_on_suffix; messages carry exactly
 * ik.PrefixMsg / ik.SuffixMsg's fields) and the symmetric one (rm_ik_on_forward /
 * rm_ik_on_backward in rm_ik_symmetric.c: ik_symmetric.ForwardMsg / BackwardMsg on the
 * pass grid, rm_ik_pass_msg_t).
 *
 * Formats: kappa [1/m] and tau [rad] Q16.16 (the wire), internal theta/tau rad Q4.28,
 * scaled errors and Jacobian Q4.28 (position rows divided by the beam length n*l, rotation
 * rows by ik.POSITION_WEIGHT: the float weighting with a common factor taken out),
 * cost Q8.56 (uint64), error norm uint32 Q8.24 (RM_IK_ERROR_UNMEASURED = not measured),
 * damping Q8.24 (uint32; saturates at 256), element length [m] Q2.30.
 *
 * Division: none. The setup (rm_ik_node_init) takes three Newton reciprocals (beam
 * length, element length, n); the window solve takes one reciprocal square root per
 * Cholesky pivot (r <= 6), one reciprocal for the step clamp and, for bends beyond
 * 0.5 rad only, one per sinc: a dozen multiplies each, against ~2,000 for the Jacobian.
 */
#ifndef RM_IK_H
#define RM_IK_H

#include <stdint.h>

#include "rm_facts.h"
#include "rm_fix.h"
#include "rm_kin.h"
#include "rm_math.h"

/* cffi:begin */
/* RM_IK_WINDOW_MAX and the RM_IK_DEFAULT_* options are shared facts (rm_facts.h). */
#define RM_IK_ERROR_UNMEASURED 4294967295
#define RM_IK_FLAG_PLANAR 1
#define RM_IK_FLAG_POSITION_ONLY 2
#define RM_IK_FLAG_STRAIGHT_START 4      /* every node starts at kappa = tau = 0 (the host knows) */
#define RM_IK_FLAG_SYMMETRIC 8           /* every pass solves (rm_ik_on_forward / _on_backward) */
#define RM_IK_PASS_MIRROR 1              /* rm_ik_pass_msg_t.flags: mirror before the step */
#define RM_IK_PASS_CARRY_BACKWARD 2      /* ... the backward pass after it only carries */
#define RM_IK_PASS_CARRY_FORWARD 4       /* ... this forward pass only carries */
#define RM_IK_POSITION_WEIGHT 10         /* ik.POSITION_WEIGHT */
#define RM_IK_DAMPING_MIN_Q24 1678       /* ik.DAMPING_MIN = 1e-4 */
#define RM_IK_PROGRESS_RELATIVE_Q26 6711 /* ik.PROGRESS_RELATIVE = 1e-4 */
#define RM_IK_DAMPING_MAX_Q24 4294967295 /* ik.WINDOW_DAMPING_MAX = 256, less 2^-24 */
#define RM_IK_MAX_ESCAPES 2              /* ik.MAX_ESCAPES: stall escapes per solve */

typedef struct rm_ik_pair {
    q16_16_t kappa_q16; /* [1/m] */
    q16_16_t tau_q16;   /* [rad] */
} rm_ik_pair_t;

/* ik.PrefixMsg: forward pass, node s-1 -> s. */
typedef struct rm_ik_prefix_msg {
    q2_30_t quat_q30[4];      /* pose of the chain before s: w, x, y, z (w >= 0) */
    q16_16_t position_q16[3]; /* [m] */
    rm_ik_pair_t window[2];   /* q_s .. q_{s+m-2} */
    uint8_t window_count;
    uint16_t sweep;
} rm_ik_prefix_msg_t;

/* ik.SuffixMsg: backward pass, node j -> j-1. */
typedef struct rm_ik_suffix_msg {
    q2_30_t quat_q30[4];      /* pose of the chain beyond j-1's window */
    q16_16_t position_q16[3]; /* [m] */
    rm_ik_pair_t ahead[2];    /* q_j .. q_{j+m-2} */
    uint8_t ahead_count;
    uint32_t error_q24; /* scaled tip error norm; RM_IK_ERROR_UNMEASURED */
    uint8_t done;       /* the tip met the goal */
    uint16_t sweep;
} rm_ik_suffix_msg_t;

/*
 * The symmetric schedule's pass message (robomat.reference.ik_symmetric.ForwardMsg and
 * BackwardMsg, one struct for both ways): the pose on the pass grid (every quaternion entry a
 * multiple of 256, Q2.22 in Q2.30; every position a multiple of 2^pos_shift in Q16.16, the
 * beam's shift: n l < 2^(6 + shift) m, so x >> shift fits 24 bits), the near values
 * (forward: q_{s-m+1} .. q_{s-1} behind, backward: q_{j+1} .. q_{j+m-1} ahead) exactly, and
 * the hints (warm starts) as their 16-bit wire codes: theta = kappa l and tau [rad] Q3.13.
 * The lists' counts follow from the receiver's index (rm_ik.c); unused slots are 0, so the
 * struct is its wire form, both ways, bit for bit.
 */
typedef struct rm_ik_pass_msg {
    q2_30_t quat_q30[4];      /* w, x, y, z (w >= 0) */
    q16_16_t position_q16[3]; /* [m] */
    rm_ik_pair_t near[2];
    int16_t hint_q13[2][2]; /* [i][0] theta, [i][1] tau, rad Q3.13 */
    uint8_t flags;          /* RM_IK_PASS_* (forward only): mirror, the pass roles */
    uint8_t sweep;          /* mod 256 */
} rm_ik_pass_msg_t;

/* The goal broadcast (base -> tip). */
typedef struct rm_ik_goal_msg {
    q2_30_t quat_q30[4];
    q16_16_t position_q16[3];
    uint8_t flags; /* RM_IK_FLAG_* */
} rm_ik_goal_msg_t;

/* ik.IKOptions in fixed point (planar / position-only travel with the goal). */
typedef struct rm_ik_options {
    int64_t position_tolerance_m_q32;      /* <= 0: 1e-3 of the beam length n*l */
    q4_28_t orientation_tolerance_rad_q28; /* 1e-3 */
    q4_28_t theta_max_rad_q28;             /* 0.5, in (0, pi] */
    q4_28_t max_step_rad_q28;              /* 0.25, in (0, 4] */
    uint32_t damping_q24;                  /* 0.05 */
    uint8_t local_iterations;              /* 4, >= 1 */
    uint16_t stall_sweeps;                 /* 8, >= 1: sweeps without progress = a stall */
} rm_ik_options_t;

/* Opaque to Python: allocate rm_ik_node_size() bytes per node, index with rm_ik_node_at. */
typedef struct rm_ik_node rm_ik_node_t;

typedef struct rm_ik_chain_result {
    uint32_t sweeps;
    uint32_t local_solves;
    uint32_t messages;
    uint32_t error_q24;
    uint8_t converged;
    uint8_t stalled;
    uint8_t escapes;   /* stall escapes taken (RM_IK_MAX_ESCAPES at most) */
    uint8_t done_pass; /* symmetric: the last pass was the short one that says done */
} rm_ik_chain_result_t;

void rm_ik_options_default(rm_ik_options_t *opts);
int32_t rm_ik_node_init(rm_ik_node_t *node, uint32_t index, uint32_t n, uint8_t window,
                        q2_30_t length_m_q30, rm_ik_pair_t value, const rm_ik_options_t *opts);
int32_t rm_ik_set_goal(rm_ik_node_t *node, const rm_ik_goal_msg_t *goal);
void rm_ik_make_suffix(const rm_ik_node_t *node, uint32_t error_q24, uint8_t done, uint16_t sweep,
                       rm_ik_suffix_msg_t *out);
int32_t rm_ik_on_suffix(rm_ik_node_t *node, const rm_ik_suffix_msg_t *msg);
int32_t rm_ik_on_prefix(rm_ik_node_t *node, const rm_ik_prefix_msg_t *msg, rm_ik_prefix_msg_t *out,
                        uint32_t *tip_error_q24, uint8_t *tip_done);
uint32_t rm_ik_node_size(void);
rm_ik_node_t *rm_ik_node_at(rm_ik_node_t *nodes, uint32_t index);
rm_ik_pair_t rm_ik_node_value(const rm_ik_node_t *node);
uint32_t rm_ik_node_local_solves(const rm_ik_node_t *node);
uint8_t rm_ik_node_stalled(const rm_ik_node_t *node);
uint8_t rm_ik_node_escapes(const rm_ik_node_t *node);
int32_t rm_ik_chain_error(const rm_ik_node_t *nodes, uint32_t n, uint32_t *error_q24,
                          uint8_t *done);
int32_t rm_ik_on_forward(rm_ik_node_t *node, const rm_ik_pass_msg_t *msg, rm_ik_pass_msg_t *out,
                         uint32_t *tip_error_q24, uint8_t *tip_done);
int32_t rm_ik_on_backward(rm_ik_node_t *node, const rm_ik_pass_msg_t *msg, rm_ik_pass_msg_t *out,
                          uint32_t *base_error_q24, uint8_t *base_done);
uint8_t rm_ik_node_pos_shift(const rm_ik_node_t *node);
int32_t rm_ik_chain_solve(rm_ik_node_t *nodes, uint32_t n, const rm_ik_goal_msg_t *goal,
                          uint32_t max_sweeps, uint32_t *history_q24, rm_ik_chain_result_t *result);
/* cffi:end */

/* A tip error as the window solve measures it (rm_ik.c). */
typedef struct rm_ik_tip_error {
    q4_28_t e[6];     /* scaled twist error [dp / L; log(R* R^T)] */
    uint64_t cost;    /* sum of e^2 over the problem's rows, Q56 */
    int64_t tip_p[3]; /* the tip position measured [m] Q32.32 (the Jacobian's reference) */
    uint8_t done;
} rm_ik_tip_error_t;

/*
 * The window solve's largest scratch (rm_ik.c's solve_t has the rest), by phase: the
 * scaled Jacobian and the Cholesky solution y from the Jacobian pass through the step;
 * the relative rotation and the trial's error while a trial is measured; the window's
 * values and a prefix message before and after the solve (rm_ik_prefix_scratch). It lives
 * in the node, not on the solve's stack: the M0 has a 1 KiB stack and 2 KiB of static
 * RAM, and RAM had the room. Nothing in it outlives one rm_ik_on_prefix call.
 */
typedef union rm_ik_scratch {
    struct {
        int32_t js[6][2 * RM_IK_WINDOW_MAX]; /* scaled Jacobian, Q4.28, rows x columns */
        int64_t y[6];                        /* (J J^T + lambda^2 I)^-1 e, Q28 */
    } step;
    struct {
        rm_pose_t rel;         /* R* R^T */
        rm_ik_tip_error_t err; /* of the trial */
    } eval;
    struct {
        union {
            rm_ik_prefix_msg_t prefix; /* rm_ik_prefix_scratch */
            rm_ik_pass_msg_t pass;     /* rm_ik_pass_scratch */
        } msg;
        rm_ik_pair_t values[RM_IK_WINDOW_MAX];
    } io;
} rm_ik_scratch_t;

/* Constant-size node state: own value, m-1 values ahead, one suffix pose, the goal. */
struct rm_ik_node {
    uint32_t index;
    uint32_t n;
    uint8_t window;
    uint8_t ahead_count;
    uint8_t flags;
    uint8_t has_goal;
    q2_30_t length_m_q30;
    rm_ik_options_t opts;
    rm_ik_pair_t q[RM_IK_WINDOW_MAX]; /* own value q[0], then the ahead_count values ahead */
    /* Derived at init / set_goal (the only divisions, as reciprocals). Before the poses:
     * Thumb-1 loads reach 124 bytes into a struct without an extra add. */
    rm_recip_t inv_beam;        /* 1 / (n l), l and n l in Q32 */
    rm_recip_t inv_length;      /* 1 / l, l in Q30 */
    q2_30_t l_over_beam_q30;    /* 1 / n */
    q4_28_t pos_tol_scaled_q28; /* position tolerance / (n l) */
    q4_28_t limit_slack_q28;    /* one kappa LSB in theta: "at the limit" slack */
    uint32_t local_solves;
    rm_pose_t suffix;
    rm_pose_t goal;
    rm_ik_scratch_t scratch; /* rm_ik_on_prefix's window solve only */
    /* The stall rule (ik.Node.note_error), from the tip errors this node sees: */
    uint32_t best_q24;      /* best error since the start or the last escape */
    uint16_t best_at;       /* its sweep */
    uint16_t passes;        /* forward steps of this goal: node 0's sweep number */
    uint16_t noted_at;      /* the last sweep noted (later ones only: a stale or
                                   * repeated suffix is not progress information) */
    uint8_t escapes;        /* escapes taken */
    uint8_t mirror_pending; /* mirror the bends at the next forward step */
    uint8_t stalled;        /* a stall with no escape left */
    uint8_t within_reach;   /* |p*| <= n l: escapes are worth trying */
    /* The symmetric schedule's backward window j-m+1 .. j (from the last forward pass): */
    uint8_t pos_shift; /* the pass grid's position shift (rm_ik_pass_msg_t) */
    uint8_t sweep;     /* the last forward pass's sweep, mod 256 */
    uint8_t roles;     /* this sweep's RM_IK_PASS_CARRY_* (node 0 sets them) */
    uint8_t tail;      /* node 0: the tail rule fired: forward passes solve from now on */
    uint32_t last_q24; /* node 0: its error after the sweep before (RM_IK_ERROR_UNMEASURED) */
    rm_ik_pair_t behind[RM_IK_WINDOW_MAX - 1]; /* q_{j-m+1} .. q_{j-1}, min(j, m-1) of them */
    rm_pose_t prefix_back;                     /* the chain before j-m+1 (before 0 at the base) */
};

/*
 * A prefix message buffer inside the node (no stack): rm_ik_on_prefix(node, buf, buf, ...)
 * may take it as msg, out or both, and writes all of `out` when it returns 1; at the tip
 * (0) it leaves it alone. Overwritten by the next rm_ik_on_prefix's window solve.
 */
rm_ik_prefix_msg_t *rm_ik_prefix_scratch(rm_ik_node_t *node);
/* The same for rm_ik_on_forward / rm_ik_on_backward's message (the same memory). */
rm_ik_pass_msg_t *rm_ik_pass_scratch(rm_ik_node_t *node);

/* The window damping (Q8.24) is capped like ik.WINDOW_DAMPING_MAX = 256, at the format's
 * largest value 256 - 2^-24 (RM_IK_DAMPING_MAX_Q24); ik.DAMPING_MAX = 1e4 belongs to the
 * centralized solver. */

#endif
