/* rm_ik.c - the distributed IK node step (mirrors robomat.ik.Node; formats in rm_ik.h). */
#include "rm_ik.h"

#include <stddef.h>
#include <string.h>

#include "rm_err.h"

#define ROWS_MAX 6
#define COLS_MAX (2 * RM_IK_WINDOW_MAX)
#define J_LIMIT_Q28 (1 << 29)         /* |J| <= 2 keeps J J^T (6 terms of 2^58) in int64 */
#define E_LIMIT_Q28 (1 << 30)         /* scaled errors saturate at +-4 */
#define FZ_SERIES_LIMIT_Q28 (1 << 27) /* |theta| <= 0.5 rad: series for sinc'(theta) */
#define DEFAULT_POS_TOL_Q28 268435    /* 1e-3 of the beam length */
#define TENTH_Q32 429496730           /* 1 / RM_IK_POSITION_WEIGHT */
#define HUNDREDTH_Q32 42949673        /* 1 / RM_IK_POSITION_WEIGHT^2 */
/* RM_NOINLINE here keeps a helper's locals out of its caller's frame (the frames would add
 * up), or keeps one copy of a sequence used at many call sites. */

/* d/dt sinc(t) = -t/3 + t^3/30 - t^5/840 + t^7/45360 (omitted term < 5e-10 at 0.5). */
static const int32_t FZ_Q30[4] = {-357913941, 35791394, -1278264, 23672};

/* The rows of the problem (rm_ik_node_t.flags = RM_IK_FLAG_*, 0..3): all six, or x, z and
 * the rotation about y in planar mode; position-only keeps the position rows. */
static const uint8_t ROWS[2][ROWS_MAX] = {{0, 1, 2, 3, 4, 5}, {0, 2, 4}};
static const uint8_t NROWS[4] = {6, 3, 3, 2};

/* x saturated to [-limit, limit] (limit > 0). One copy: the 64-bit compares are long. */
static RM_NOINLINE int32_t clamp32(int64_t x, int32_t limit)
{
    if (x > limit) return limit;
    if (x < -limit) return -limit;
    return (int32_t)x;
}

/* a + b and a - b saturated to int64. The Cholesky and the substitutions add values that
 * reach the int64 range only when a pivot sits at its floor (damping 0 or a degenerate
 * window: 1 / L_ii saturates), and then a wrap would flip the step's sign; one copy each. */
static RM_NOINLINE int64_t add_sat64(int64_t a, int64_t b)
{
    if (b > 0 && a > INT64_MAX - b) return INT64_MAX;
    if (b < 0 && a < INT64_MIN - b) return INT64_MIN;
    return a + b;
}

static RM_NOINLINE int64_t sub_sat64(int64_t a, int64_t b)
{
    if (b < 0 && a > INT64_MAX + b) return INT64_MAX;
    if (b > 0 && a < INT64_MIN + b) return INT64_MIN;
    return a - b;
}

/* round(a b 2^-shift) for any formats (rm_mul64x32_shift: shift 0..94), saturated to
 * int32 (+-INT32_MAX): the file's one multiply-round-shift-saturate sequence. With b,
 * shift from an rm_recip_t (b = r.m, shift = r.shift - extra) it is rm_recip_apply. */
static RM_NOINLINE int32_t mul_sat(int64_t a, int32_t b, int32_t shift)
{
    return clamp32(rm_mul64x32_shift(a, b, shift), INT32_MAX);
}

/* --------------------------------------------------------------------------- setup */

void rm_ik_options_default(rm_ik_options_t *opts)
{
    opts->position_tolerance_m_q32 = 0; /* 0: 1e-3 of the beam length (rm_ik_node_init) */
    opts->orientation_tolerance_rad_q28 = RM_IK_DEFAULT_ORIENTATION_TOLERANCE_RAD_Q28;
    opts->theta_max_rad_q28 = RM_IK_DEFAULT_THETA_MAX_RAD_Q28;
    opts->max_step_rad_q28 = RM_IK_DEFAULT_MAX_STEP_RAD_Q28;
    opts->damping_q24 = RM_IK_DEFAULT_DAMPING_Q24;
    opts->local_iterations = RM_IK_DEFAULT_LOCAL_ITERATIONS;
    opts->stall_sweeps = RM_IK_DEFAULT_STALL_SWEEPS;
}

uint32_t rm_ik_node_size(void)
{
    return (uint32_t)sizeof(rm_ik_node_t);
}

rm_ik_node_t *rm_ik_node_at(rm_ik_node_t *nodes, uint32_t index)
{
    return nodes + index;
}

rm_ik_pair_t rm_ik_node_value(const rm_ik_node_t *node)
{
    return node->q[0];
}

uint32_t rm_ik_node_local_solves(const rm_ik_node_t *node)
{
    return node->local_solves;
}

uint8_t rm_ik_node_stalled(const rm_ik_node_t *node)
{
    return node->stalled;
}

uint8_t rm_ik_node_escapes(const rm_ik_node_t *node)
{
    return node->escapes;
}

/* Position difference [m] Q32.32 over the beam n l, Q4.28, saturated at +-4. */
static RM_NOINLINE int32_t scaled_q28(const rm_ik_node_t *node, int64_t p_q32)
{
    return clamp32(rm_mul64x32_shift(p_q32, node->inv_beam.m, node->inv_beam.shift - 28),
                   E_LIMIT_Q28);
}

/*
 * Node index of n (window m in 1..RM_IK_WINDOW_MAX, m <= n), element length in (0, 2) m,
 * starting value, options (copied; NULL = defaults). RM_ERR_INVAL / RM_ERR_RANGE name
 * the bad argument by code only; the Python binding validates first with clear messages.
 */
int32_t rm_ik_node_init(rm_ik_node_t *node, uint32_t index, uint32_t n, uint8_t window,
                        q2_30_t length_m_q30, rm_ik_pair_t value, const rm_ik_options_t *opts)
{
    /* index < n also rules out n = 0 */
    if (node == 0 || index >= n || window - 1u >= RM_IK_WINDOW_MAX || window > n) {
        return RM_ERR_INVAL;
    }
    /* The beam n l must fit the pose positions (Q32.32, +-2^31 m) with room for a goal
     * beyond the tip: n l < 2^30 m, n l 2^32 < 2^62 (no wrap: l 2^32 < 2^33, n < 2^31). */
    uint64_t beam_q32 = (uint64_t)(uint32_t)length_m_q30 * 4u * n;
    if (length_m_q30 <= 0 || n >= (1u << 31) || beam_q32 >= (1ULL << 62)) return RM_ERR_RANGE;
    /* Everything not set below starts at 0: no values ahead, no goal, no flags, no solves. */
    memset(node, 0, sizeof *node);
    if (opts != 0) {
        node->opts = *opts;
    } else {
        rm_ik_options_default(&node->opts);
    }
    if (node->opts.theta_max_rad_q28 <= 0 || node->opts.theta_max_rad_q28 > Q4_28_PI
        || node->opts.max_step_rad_q28 <= 0 || node->opts.max_step_rad_q28 > (4 << 28)
        || node->opts.local_iterations < 1u || node->opts.stall_sweeps < 1u
        || node->opts.damping_q24 == 0u || node->opts.orientation_tolerance_rad_q28 <= 0) {
        return RM_ERR_RANGE;
    }
    node->index = index;
    node->n = n;
    node->window = window;
    node->length_m_q30 = length_m_q30;
    node->q[0] = value;
    rm_pose_identity(&node->suffix);
    rm_pose_identity(&node->goal);
    /* Setup-time reciprocals (the only "divisions"): once per node, never in the solve. */
    node->inv_beam = rm_recip_u64(beam_q32);
    node->inv_length = rm_recip_u64((uint64_t)length_m_q30);
    /* l / (n l) = 1 / n in Q30: l Q30 2^32 / (n l Q32) */
    node->l_over_beam_q30 = mul_sat(length_m_q30, node->inv_beam.m, node->inv_beam.shift - 32);
    node->limit_slack_q28 = (length_m_q30 >> 19) + 1;
    node->pos_tol_scaled_q28 = DEFAULT_POS_TOL_Q28;
    if (node->opts.position_tolerance_m_q32 > 0) {
        int32_t tol = scaled_q28(node, node->opts.position_tolerance_m_q32);
        node->pos_tol_scaled_q28 = tol < 1 ? 1 : tol;
    }
    return RM_OK;
}

/* Every message (prefix, suffix, goal) starts with the pose in rm_wire_pose_t's layout:
 * quat_q30[4], then position_q16[3]. */
#define RM_IK_WIRE_FIRST(T)                                                                        \
    (offsetof(T, quat_q30) == offsetof(rm_wire_pose_t, quat_q30)                                   \
     && offsetof(T, position_q16) == offsetof(rm_wire_pose_t, position_q16))
typedef char
    rm_ik_check_wire[(RM_IK_WIRE_FIRST(rm_ik_prefix_msg_t) && RM_IK_WIRE_FIRST(rm_ik_suffix_msg_t)
                      && RM_IK_WIRE_FIRST(rm_ik_goal_msg_t))
                         ? 1
                         : -1];

/* A pose from a message's leading wire pose (msg: any of the three messages), in a frame
 * of its own. */
static RM_NOINLINE void pose_from_msg(rm_pose_t *out, const void *msg)
{
    rm_wire_pose_t wire;
    memcpy(&wire, msg, sizeof wire);
    rm_pose_from_wire(out, &wire);
}

int32_t rm_ik_set_goal(rm_ik_node_t *node, const rm_ik_goal_msg_t *goal)
{
    if (node == 0 || goal == 0) return RM_ERR_INVAL;
    if ((goal->flags & ~(RM_IK_FLAG_PLANAR | RM_IK_FLAG_POSITION_ONLY)) != 0) return RM_ERR_INVAL;
    pose_from_msg(&node->goal, goal);
    node->flags = goal->flags;
    node->has_goal = 1;
    /* A new goal starts the stall rule afresh: nothing measured, no escape taken. */
    node->best_q24 = RM_IK_ERROR_UNMEASURED;
    node->best_at = 0;
    node->passes = 0;
    node->noted_at = 0;
    node->escapes = 0;
    node->mirror_pending = 0;
    node->stalled = 0;
    /* |p*|^2 / (n l)^2 <= 1: each scaled coordinate Q4.28 saturates at 4, so the sum of
     * squares (Q56) stays below 3 2^60: no overflow. */
    uint64_t reach_q56 = 0;
    for (unsigned i = 0; i < 3; i++) {
        int64_t c = scaled_q28(node, node->goal.p_q32[i]);
        reach_q56 += (uint64_t)(c * c);
    }
    node->within_reach = reach_q56 <= (1ULL << 56);
    return RM_OK;
}

/* ---------------------------------------------------------------------- the problem */

typedef rm_ik_tip_error_t tip_error_t;

/* _Problem.scaled_error, cost and done in one pass (and the tip position, for the next
 * Jacobian); rel: scratch for R* R^T. */
static RM_NOINLINE void tip_error(const rm_ik_node_t *node, const rm_pose_t *tip, rm_pose_t *rel,
                                  tip_error_t *out)
{
    unsigned flags = node->flags;
    const uint8_t *rows = ROWS[flags & RM_IK_FLAG_PLANAR];
    for (unsigned i = 0; i < 3u; i++) {
        out->tip_p[i] = tip->p_q32[i];
        out->e[i] = scaled_q28(node, node->goal.p_q32[i] - tip->p_q32[i]);
    }
    for (unsigned i = 0; i < 3u; i++) {
        for (unsigned j = 0; j < 3u; j++) {
            rel->r[i][j] = rm_dot3_q30(node->goal.r[i], tip->r[j], 1u);
        }
    }
    /* (rm_rot_log_q28 reads rel's rotation only) */
    q4_28_t dw = rm_rot_log_q28(&out->e[3], rel);
    /* Out-of-plane parts of a planar goal cannot be reached; judge the in-plane ones. */
    if (flags & RM_IK_FLAG_PLANAR) dw = out->e[4] < 0 ? -out->e[4] : out->e[4];
    /* ik.POSITION_WEIGHT: the float divides the position rows by L / 10; dividing the
     * rotation rows by 10 instead (and the damping, see dls_solve) gives the same steps
     * and the same accept decisions with a cost 100 times smaller, and keeps e and J in
     * Q4.28 (10 dp / L would saturate it for far goals). */
    for (unsigned i = 3u; i < 6u; i++) out->e[i] = mul_sat(out->e[i], TENTH_Q32, 32);
    /* The position rows of the problem (x, z in planar mode) are the ones done judges:
     * they come first in ROWS, so dp2 is the cost after the last of them. */
    uint64_t dp2 = 0, cost = 0;
    for (unsigned k = 0; k < NROWS[flags]; k++) {
        int64_t v = out->e[rows[k]];
        cost += (uint64_t)(v * v);
        if (rows[k] < 3u) dp2 = cost;
    }
    out->cost = cost;
    int64_t tol = node->pos_tol_scaled_q28;
    out->done =
        dp2 <= (uint64_t)(tol * tol)
        && ((flags & RM_IK_FLAG_POSITION_ONLY) || dw <= node->opts.orientation_tolerance_rad_q28);
}

/* The wire's Q8.24 error: the float's sqrt(|10 dp / L|^2 + |dw|^2), 10 sqrt(cost) here
 * (RM_IK_ERROR_UNMEASURED is never produced). sqrt(c) = c / sqrt(c) from the reciprocal
 * square root the solve links anyway (31 bits, a few 1e-10 relative; rm_isqrt_u64's
 * exact rounding is not needed for a progress figure, and nothing else on the node uses
 * it). cost <= 6 rows x 4^2 (e saturates at 4), so the norm is < 10 in Q28 and 10 norm
 * / 16 < 2^32 - 1. */
static uint32_t error_q24(uint64_t cost_q56)
{
    rm_recip_t r = rm_rsqrt_u64(cost_q56); /* (0 -> m 2^31 - 1, shift 0: norm 0) */
    uint64_t norm_q28 = (uint64_t)rm_mul64x32_shift((int64_t)cost_q56, r.m, r.shift);
    return (uint32_t)((norm_q28 * RM_IK_POSITION_WEIGHT + 8u) >> 4);
}

/* --------------------------------------------------------------------- window solve */

/* The window's unknowns in the Jacobian's column order: q[2 i] = theta_i (bend), q[2 i + 1]
 * = tau_i (twist), rad Q4.28. */
typedef struct window {
    q4_28_t q[COLS_MAX];
} window_t;

/*
 * One window solve's state, in one struct so that the helpers take a single pointer and
 * the phases of a step share memory (the M0 has a 1 KiB stack): the Jacobian and y live
 * from its pass through the step, the relative rotation and the trial's error only while
 * a trial is measured (those in the node's scratch, rm_ik.h); the running frame lives in
 * the Jacobian pass and the measurement, the Cholesky factor only in dls_solve, the trial
 * values from the end of the step through the measurement (after the factor is spent).
 * No window frames are kept: each pass recomputes them from the prefix (rm_kin_advance,
 * in place).
 */
typedef struct solve {
    /* the pointers and bytes first: Thumb-1 byte loads reach 31 bytes in */
    const rm_ik_node_t *node;
    const rm_pose_t *prefix;
    const uint8_t *rows; /* the problem's rows (ROWS) */
    rm_ik_scratch_t *a;  /* the node's scratch: Jacobian and y, or measurement */
    uint8_t m, nrows, ncols, planar;
    int8_t y_shift;      /* dq = J^T y 2^-y_shift (the normalisation of A) */
    int64_t lambda2_q32; /* (lambda / POSITION_WEIGHT)^2, Q32 */
    window_t w;          /* current values */
    tip_error_t err;     /* of w, with its tip position */
    union {
        struct {
            rm_pose_t frame; /* prefix T_0 ... T_i */
            window_t trial;  /* the step's values, written after dls_solve */
        } run;
        struct {
            int32_t l[ROWS_MAX * (ROWS_MAX + 1) / 2]; /* L(i, j); diagonal: m of 1/L(j, j) */
            int8_t shift[ROWS_MAX];                   /* 1/L(j, j) = (diagonal entry) 2^-shift[j] */
        } chol;
    } b;
} solve_t;

/* round((a b - c d) 2^-30) for |a|, |c| <= 2^30 (exact in int64), saturated to int32. */
static RM_NOINLINE int32_t cross2_q30(int32_t a, int32_t b, int32_t c, int32_t d)
{
    return clamp32(rm_rshift_round64((int64_t)a * b - (int64_t)c * d, 30u), INT32_MAX);
}

/* d/dtheta of sin(theta)/theta (kinematics._arc_velocity_factors' fz), Q2.30. */
static q2_30_t arc_fz_q30(q4_28_t theta, const rm_kin_arc_t *arc)
{
    int32_t at = theta < 0 ? -theta : theta;
    if (at <= FZ_SERIES_LIMIT_Q28) {
        int32_t t30 = theta * 4;
        int32_t u = rm_mul_q30r(t30, t30);
        int32_t p = 0;
        for (unsigned k = 4u; k-- > 0;) p = FZ_Q30[k] + rm_mul_q30r(p, u); /* Horner */
        return rm_mul_q30r(p, t30);
    }
    /* (cos t - sinc t) / t, well conditioned away from 0: one reciprocal. cos t - sinc t =
     * cos^2 h - sin^2 h - sinc h cos h = cos h (cos h - sinc h) - sin^2 h, in [-1.3, 1]
     * (Q60 exact, one rounding to Q30). */
    int32_t num =
        cross2_q30(arc->cos_half, arc->cos_half - arc->sinc_half, arc->sin_half, arc->sin_half);
    if (theta < 0) num = -num;
    rm_recip_t r = rm_recip_u64((uint64_t)at);
    return mul_sat(num, r.m, r.shift - 28);
}

/*
 * Jacobian column `col` into js (selected rows, |J| <= 2): the scaled twist
 * [g x d + extra; g / 4] with d = (tip - p) / (n l), g Q30, extra Q28.
 * Only the problem's rows are formed.
 */
static RM_NOINLINE void put_column(solve_t *s, unsigned col, const q2_30_t g[3],
                                   const int64_t p_q32[3], const int32_t *extra)
{
    int32_t d[3];
    for (unsigned a = 0; a < 3u; a++) d[a] = scaled_q28(s->node, s->err.tip_p[a] - p_q32[a]);
    for (unsigned k = 0; k < s->nrows; k++) {
        unsigned i = s->rows[k];
        int32_t v;
        if (i < 3u) {
            /* (g x d)_i, Q30 x Q28 -> Q28, |.| <= 4 sqrt(2) (|g| <= 1, |d| <= 4), plus
             * |extra| <= sqrt(2): < 8, no int32 overflow. */
            unsigned j = i == 2u ? 0u : i + 1u, h = j == 2u ? 0u : j + 1u;
            v = clamp32(cross2_q30(g[j], d[h], g[h], d[j]) + extra[i], J_LIMIT_Q28);
        } else {
            v = mul_sat(g[i - 3u], TENTH_Q32, 34); /* Q30 -> Q28, / 4 / 10: |v| <= 1/40 */
        }
        s->a->step.js[k][col] = v;
    }
}

/* The bend column's own term (gx fx + gz fz) (l / (n l)), Q28, fx = sinc(h) (cos h -
 * sinc(h) / 2), fz = sinc'(theta): the factors scaled to Q28 first (|f| <= 1 / n, one
 * rounding of 2^-29 each), then one rounded two-term product per row. */
static RM_NOINLINE void bend_term(const solve_t *s, q2_30_t g[3][3], const rm_kin_arc_t *arc,
                                  q4_28_t theta, int32_t out[3])
{
    q2_30_t lob = s->node->l_over_beam_q30;
    int32_t fx = mul_sat(rm_mul_q30r(arc->sinc_half, arc->cos_half - arc->sinc_half / 2), lob, 32);
    int32_t fz = mul_sat(arc_fz_q30(theta, arc), lob, 32);
    for (unsigned a = 0; a < 3u; a++) out[a] = cross2_q30(g[0][a], fx, -g[2][a], fz);
}

/*
 * kinematics.jacobian_from_frames scaled as _Problem.scaled_jacobian (position rows /
 * (n l), kappa columns / l: the unknown is theta; rows selected) at s->w, with the frames
 * recomputed from the prefix on the way. In planar mode the tau columns are zero.
 */
static RM_NOINLINE void window_jacobian(solve_t *s)
{
    rm_pose_t *f = &s->b.run.frame;
    *f = *s->prefix;
    for (unsigned i = 0; i < s->m; i++) {
        q2_30_t g[3][3]; /* columns gx, gy, gz of F_i Rz(tau_i) */
        int32_t extra[3];
        rm_kin_arc_t arc;
        /* The twist turns about F_i's z axis through F_i's origin (gz is that axis: Rz
         * leaves it alone), so its column comes before the frame moves on. In planar
         * mode the column is zero: the twist stays out of the problem (dq = 0 keeps tau). */
        for (unsigned a = 0; a < 3u; a++) {
            g[2][a] = s->planar ? 0 : f->r[a][2];
            extra[a] = 0;
        }
        put_column(s, 2u * i + 1u, g[2], f->p_q32, extra);
        rm_kin_advance(f, s->w.q[2u * i], s->w.q[2u * i + 1u], s->node->length_m_q30, &arc, g);
        bend_term(s, g, &arc, s->w.q[2u * i], extra);
        put_column(s, 2u * i, g[1], f->p_q32, extra);
    }
}

/* Evaluate the current values (trial = 0: s->w, error into s->err) or the step's
 * (s->b.run.trial, error into the scratch): frame = prefix T_0 .. T_{m-1} suffix (the
 * tip), and its error. */
static RM_NOINLINE void window_error(solve_t *s, unsigned trial)
{
    rm_pose_t *f = &s->b.run.frame;
    const window_t *w = trial ? &s->b.run.trial : &s->w;
    tip_error_t *out = trial ? &s->a->eval.err : &s->err;
    *f = *s->prefix;
    for (unsigned i = 0; i < s->m; i++) {
        rm_kin_advance(f, w->q[2u * i], w->q[2u * i + 1u], s->node->length_m_q30, 0, 0);
    }
    rm_pose_mul(f, f, &s->node->suffix);
    tip_error(s->node, f, &s->a->eval.rel, out);
}

/* (J J^T + lambda^2 I)_ij (frozen columns are zero), Q56 -> Q32 (|J| <= 2: no
 * overflow; lambda^2 <= 2^16 / 100 in Q32). */
static RM_NOINLINE int64_t a_entry_q32(const solve_t *s, unsigned i, unsigned j)
{
    int64_t acc = 0;
    const int32_t *ji = s->a->step.js[i], *jj = s->a->step.js[j];
    for (const int32_t *end = ji + s->ncols; ji != end;) acc += (int64_t)*ji++ * *jj++;
    return rm_rshift_round64(acc, 24u) + (i == j ? s->lambda2_q32 : 0);
}

/*
 * ik.dls_step up to J^T: y = (J J^T + lambda^2 I)^-1 e, r x r with r <= 6, by Cholesky
 * into s->a->step.y (Q28 2^(sh-2) in int64, sh from the normalisation). A is formed
 * exactly in int64 (Q56 -> Q32) entry by entry, block-normalised so its largest diagonal
 * entry lies in [0.5, 1) as Q2.30: the factor entries are then bounded by 1, and the
 * smallest pivot (>= lambda^2 / max diag) keeps ~20 significant bits. One reciprocal
 * square root per pivot, kept in the packed factor's diagonal. The factor is packed by
 * rows (row i: L(i, 0..i)) and every loop walks a row, so no index arithmetic.
 * A frozen column is zero in the Jacobian (constrained_step), so it drops out of A and dq.
 */
static void dls_solve(solve_t *s)
{
    int32_t *l = s->b.chol.l, *li;
    int8_t *shift = s->b.chol.shift;
    int64_t *z = s->a->step.y;
    unsigned nrows = s->nrows;
    int64_t maxdiag = 0;
    for (unsigned i = 0; i < nrows; i++) {
        int64_t d = a_entry_q32(s, i, i);
        if (d > maxdiag) maxdiag = d;
        z[i] = s->err.e[s->rows[i]];
    }
    s->y_shift = 28;
    /* A = 0: every column left is zero (or frozen), so dq = J^T y = 0 whatever y is. */
    if (maxdiag == 0) return;
    int32_t sh = -30; /* A' = A 2^-sh in Q30 <=> A 2^(2-sh): sh = bit length - 30 */
    while (maxdiag >> (sh + 30) != 0) sh++;
    /* Row by row (Cholesky-Banachiewicz): L(i, j) = (A'(i, j) - sum_k<j L(i, k) L(j, k))
     * / L(j, j); the pivot L(i, i) = sqrt(...) is only ever divided by, so it is kept as
     * 1/L(i, i) from one reciprocal square root. Row i of L is all that L z = e needs for
     * z(i), so the forward substitution runs as each row is done (z in place; values Q28
     * in int64). */
    li = l;
    for (unsigned i = 0; i < nrows; i++) {
        const int32_t *lj = l;
        for (unsigned j = 0; j <= i; j++) {
            /* A' in Q60, exact: |A| <= maxdiag < 2^(30 + sh), sh <= 10 (J J^T <= 24 and
             * lambda^2 <= 25.6^2, Q32 < 2^40) */
            int64_t acc = a_entry_q32(s, i, j) * ((int64_t)1 << (30 - sh));
            for (const int32_t *a = li, *b = lj; b != lj + j;) {
                acc = sub_sat64(acc, (int64_t)*a++ * *b++);
            }
            if (j < i) {
                li[j] = mul_sat(acc, lj[j], shift[j]);
            } else {
                if (acc < 1) acc = 1;
                rm_recip_t r = rm_rsqrt_u64((uint64_t)acc);
                li[i] = r.m;
                shift[i] = (int8_t)r.shift;
            }
            lj += j + 1u;
        }
        int64_t acc = z[i];
        for (unsigned k = 0; k < i; k++) {
            acc = sub_sat64(acc, rm_mul64x32_shift(z[k], li[k], 30));
        }
        z[i] = rm_mul64x32_shift(acc, li[i], shift[i] - 30);
        li += i + 1u;
    }
    /* L^T y = z backward, by columns of L^T = rows of L: y(i) = z(i) / L(i, i), then
     * z(k) -= L(i, k) y(i). */
    for (unsigned i = nrows; i-- > 0;) {
        li -= i + 1u;
        z[i] = rm_mul64x32_shift(z[i], li[i], shift[i] - 30);
        for (unsigned k = 0; k < i; k++) {
            z[k] = sub_sat64(z[k], rm_mul64x32_shift(z[i], li[k], 30));
        }
    }
    /* y = z 2^(2-sh): the normalisation is undone in dq_of's shift. */
    s->y_shift = (int8_t)(26 + sh);
}

/* Column k of dq = J^T y (Q4.28 in int64, large before the step clamp); 0 if frozen
 * (the column is zero). */
static int64_t dq_of(const solve_t *s, unsigned k)
{
    int64_t acc = 0;
    const int64_t *y = s->a->step.y, *end = y + s->nrows;
    const int32_t *j = &s->a->step.js[0][k]; /* down column k */
    for (; y != end; y++, j += COLS_MAX) {
        acc = add_sat64(acc, rm_mul64x32_shift(*y, *j, s->y_shift));
    }
    return acc;
}

/* ik._constrained_step: one bend-limited DLS step from s->w into s->b.run.trial (dq is
 * formed column by column from y and J, never stored). */
static RM_NOINLINE void constrained_step(solve_t *s)
{
    const rm_ik_options_t *o = &s->node->opts;
    q4_28_t limit = o->theta_max_rad_q28;
    q4_28_t at_limit = limit - s->node->limit_slack_q28;
    uint64_t biggest;
    /* Solve; freeze the elements at the bend limit whose step pushes further out and solve
     * again, until none does: each pass freezes at least one, so at most m more solves.
     * One pass was not enough at the workspace's extremes (every element at the limit),
     * where freezing some makes the next ones push out. The same walk over the columns
     * finds the largest |dq|. Freezing zeroes the column in the Jacobian: it then drops
     * out of A and of dq = J^T y, its dq is exactly 0 and it is never frozen twice, so
     * the m bend columns bound the passes without a count. */
    for (;;) {
        unsigned pushing = 0;
        dls_solve(s);
        biggest = 0;
        for (unsigned k = 0; k < s->ncols; k++) {
            int64_t d = dq_of(s, k);
            q4_28_t th = s->w.q[k];
            if (!(k & 1u) && (th < 0 ? -th : th) >= at_limit
                && ((th > 0 && d > 0) || (th < 0 && d < 0))) {
                int32_t *j = &s->a->step.js[0][k];
                for (unsigned i = 0; i < s->nrows; i++, j += COLS_MAX) *j = 0;
                pushing = 1;
            }
            uint64_t ad = d < 0 ? 0u - (uint64_t)d : (uint64_t)d;
            if (ad > biggest) biggest = ad;
        }
        if (!pushing) break;
    }
    int32_t f = Q2_30_ONE;
    if (biggest > (uint64_t)o->max_step_rad_q28) {
        /* factor = max_step / biggest < 1 (Q30): the one reciprocal of the step. */
        rm_recip_t r = rm_recip_u64(biggest);
        f = mul_sat(o->max_step_rad_q28, r.m, r.shift - 30);
    }
    /* The scaled step is within max_step <= 4 rad (clamped at it against the rounding):
     * int32 Q4.28. tau + dq stays within pi + 4 < 8 (tau is wrapped); theta + dq may reach
     * 4 + 4 (a start beyond the limit), so it is clipped by comparing theta with
     * +-limit - dq (|limit - dq| < 2^31) and summed only inside the limits. */
    for (unsigned k = 0; k < s->ncols; k++) {
        int32_t d = clamp32(rm_mul64x32_shift(dq_of(s, k), f, 30), o->max_step_rad_q28);
        int32_t v = s->w.q[k];
        if (k & 1u) {
            /* Wrapping here instead of at the end (ik wraps after the solve) keeps the
             * twist in Q4.28's range; the transform is periodic, so nothing else changes. */
            v += d;
            if (v >= Q4_28_PI)
                v -= Q4_28_TWO_PI;
            else if (v < -Q4_28_PI)
                v += Q4_28_TWO_PI;
        } else {
            v = v > limit - d ? limit : v < -limit - d ? -limit : v + d;
        }
        s->b.run.trial.q[k] = v;
    }
}

/*
 * Node._solve_window on values[0..m-1] (read and written): at most local_iterations LM
 * steps, prefix and suffix fixed, damping halved on success (not below DAMPING_MIN) and
 * quadrupled on failure up to ik.WINDOW_DAMPING_MAX = 256 (here the largest Q8.24 value,
 * 256 - 2^-24).
 */
static RM_NOINLINE void solve_window(rm_ik_node_t *node, const rm_pose_t *prefix,
                                     rm_ik_pair_t *values, unsigned m)
{
    solve_t s;
    s.node = node;
    s.a = &node->scratch;
    s.prefix = prefix;
    s.m = (uint8_t)m;
    s.ncols = (uint8_t)(2u * m);
    s.planar = node->flags & RM_IK_FLAG_PLANAR;
    s.rows = ROWS[s.planar];
    s.nrows = NROWS[node->flags];
    for (unsigned i = 0; i < m; i++) {
        (void)rm_kin_theta_q28(values[i].kappa_q16, node->length_m_q30, &s.w.q[2u * i]);
        s.w.q[2u * i + 1u] = rm_wrap_pi_q16_to_q28(values[i].tau_q16);
    }
    window_error(&s, 0);
    uint32_t damping = node->opts.damping_q24;
    for (unsigned it = 0; it < node->opts.local_iterations && !s.err.done; it++) {
        /* (lambda / POSITION_WEIGHT)^2 in Q32 (the rotation rows carry the weight) */
        s.lambda2_q32 =
            rm_mul64x32_shift((int64_t)(((uint64_t)damping * damping) >> 16), HUNDREDTH_Q32, 32);
        window_jacobian(&s);
        constrained_step(&s);
        window_error(&s, 1);
        if (s.a->eval.err.cost < s.err.cost) {
            s.w = s.b.run.trial;
            s.err = s.a->eval.err;
            damping /= 2u;
            if (damping < RM_IK_DAMPING_MIN_Q24) damping = RM_IK_DAMPING_MIN_Q24;
        } else {
            damping = damping > RM_IK_DAMPING_MAX_Q24 / 4u ? (uint32_t)RM_IK_DAMPING_MAX_Q24
                                                           : damping * 4u;
        }
    }
    for (unsigned i = 0; i < m; i++) {
        /* kappa = theta / l: Q28 * 2^18 / Q30 -> Q16.16, by the setup reciprocal. */
        values[i].kappa_q16 =
            mul_sat(s.w.q[2u * i], node->inv_length.m, node->inv_length.shift - 18);
        /* [-pi, pi) in Q4.28 rounds into [-pi, pi) in Q16.16 (pi = 205887.4 LSB); no
         * overflow: |tau| + 2^11 < 2^31. */
        values[i].tau_q16 = (s.w.q[2u * i + 1u] + (1 << 11)) >> 12;
    }
}

/* ------------------------------------------------------------------------- messages */

/* The tip's scaled error norm (Q8.24) and done flag, outside the callers' frames. */
static RM_NOINLINE void report_error(const rm_ik_node_t *node, const rm_pose_t *tip,
                                     uint32_t *error_q24_out, uint8_t *done)
{
    rm_pose_t rel;
    tip_error_t err;
    tip_error(node, tip, &rel, &err);
    if (error_q24_out != 0) *error_q24_out = error_q24(err.cost);
    if (done != 0) *done = err.done;
}

/* The prefix and suffix messages also share the value list and its count, at the same
 * offsets (window / ahead, window_count / ahead_count). */
typedef char
    rm_ik_check_list[(offsetof(rm_ik_prefix_msg_t, window) == offsetof(rm_ik_suffix_msg_t, ahead)
                      && offsetof(rm_ik_prefix_msg_t, window_count)
                             == offsetof(rm_ik_suffix_msg_t, ahead_count))
                         ? 1
                         : -1];

/* A prefix or suffix message's leading part (msg: either): the pose, then the value list
 * src[0..count-1] (the rest zero) and its count. */
static RM_NOINLINE void put_msg(void *msg, const rm_pose_t *pose, const rm_ik_pair_t *src,
                                unsigned count)
{
    rm_wire_pose_t wire;
    uint8_t *bytes = msg;
    rm_pose_to_wire(&wire, pose);
    memcpy(msg, &wire, sizeof wire);
    memset(bytes + offsetof(rm_ik_prefix_msg_t, window), 0, 2u * sizeof(rm_ik_pair_t));
    memcpy(bytes + offsetof(rm_ik_prefix_msg_t, window), src, count * sizeof(rm_ik_pair_t));
    bytes[offsetof(rm_ik_prefix_msg_t, window_count)] = (uint8_t)count;
}

/* The inverse of put_msg, after checking the count (at most window - 1 values): the pose
 * into *pose, the list into dst[0..count-1]. Returns the count or RM_ERR_INVAL (nothing
 * written). */
static int32_t get_msg(const rm_ik_node_t *node, const void *msg, rm_pose_t *pose,
                       rm_ik_pair_t *dst)
{
    const uint8_t *bytes = msg;
    unsigned count = bytes[offsetof(rm_ik_prefix_msg_t, window_count)];
    if (count > node->window - 1u) return RM_ERR_INVAL;
    pose_from_msg(pose, msg);
    memcpy(dst, bytes + offsetof(rm_ik_prefix_msg_t, window), count * sizeof(rm_ik_pair_t));
    return (int32_t)count;
}

/* Node.make_suffix: the backward message toward the base (node index - 1). */
void rm_ik_make_suffix(const rm_ik_node_t *node, uint32_t error_q24, uint8_t done, uint16_t sweep,
                       rm_ik_suffix_msg_t *out)
{
    unsigned count = 1u + node->ahead_count, m = node->window;
    const rm_pose_t *suffix = &node->suffix;
    rm_pose_t t;
    /* Suffix for node j-1 = T_{j+m-1} (this node's suffix), when element j+m-1 exists;
     * formed in t itself (rm_pose_mul allows out == a): one pose less on the stack. */
    if (count == m) {
        const rm_ik_pair_t *v = &node->q[m - 1u];
        rm_pose_identity(&t); /* T_{j+m-1} = identity advanced by the element */
        (void)rm_kin_advance_kappa(&t, v->kappa_q16, v->tau_q16, node->length_m_q30);
        rm_pose_mul(&t, &t, &node->suffix);
        suffix = &t;
    }
    put_msg(out, suffix, node->q, count < m - 1u ? count : m - 1u);
    out->error_q24 = error_q24;
    out->done = done ? 1u : 0u;
    out->sweep = sweep;
}

/*
 * ik.Node.note_error: the stall rule on the tip error after sweep `sweep` (later than the
 * last one noted; sweep 0 is the first backward pass, nothing measured). No 1e-4 relative progress on the best
 * error (margin = best RM_IK_PROGRESS_RELATIVE_Q26 2^-26, floored: Q8.24 x Q6.26 -> Q8.24
 * in 64 bits, always < best) for stall_sweeps sweeps, the goal not met, is a stall: it
 * arms an escape while RM_IK_MAX_ESCAPES allow and the goal is within reach (the progress
 * bookkeeping starts afresh), else marks the node stalled. Every node sees the same errors
 * (the tip measures them, the backward pass carries them), so all agree on every stall.
 */
static RM_NOINLINE void note_error(rm_ik_node_t *node, uint32_t error_q24, uint8_t done,
                                   uint16_t sweep)
{
    /* sweep 0 measured nothing; an older sweep's message (late, repeated) says nothing new */
    if (sweep <= node->noted_at) return;
    node->noted_at = sweep;
    uint64_t margin = ((uint64_t)node->best_q24 * RM_IK_PROGRESS_RELATIVE_Q26) >> 26;
    if ((uint64_t)error_q24 < node->best_q24 - margin) {
        node->best_q24 = error_q24;
        node->best_at = sweep;
    }
    if (done || (uint16_t)(sweep - node->best_at) < node->opts.stall_sweeps) return;
    if (node->escapes < RM_IK_MAX_ESCAPES && node->within_reach) {
        node->escapes++;
        node->mirror_pending = 1;
        node->best_q24 = RM_IK_ERROR_UNMEASURED;
        node->best_at = sweep;
    } else {
        node->stalled = 1;
    }
}

/*
 * The escape (ik.Node._mirror): every bend negated, this node's own and the ones ahead,
 * and the suffix turned to match, D S D with D = Rz(pi) = diag(-1, -1, 1), since
 * T(-kappa, tau) = D T(kappa, tau) D: the entries that mix z with x or y and the x, y of
 * the position change sign. Exact (negations); -INT32_MIN saturates (rm_sat32), though a
 * bend is within +-4 rad and a wire quaternion's entries within +-1.
 */
static RM_NOINLINE void mirror(rm_ik_node_t *node)
{
    rm_pose_t *s = &node->suffix;
    for (unsigned i = 0; i <= node->ahead_count; i++) {
        node->q[i].kappa_q16 = rm_sat32(-(int64_t)node->q[i].kappa_q16);
    }
    for (unsigned i = 0; i < 2u; i++) {
        s->r[i][2] = rm_sat32(-(int64_t)s->r[i][2]);
        s->r[2][i] = rm_sat32(-(int64_t)s->r[2][i]);
        s->p_q32[i] = -s->p_q32[i]; /* |p| < 2^62: the beam's bound (rm_ik_node_init) */
    }
    node->mirror_pending = 0;
}

/* Node.on_suffix: keep what the backward message says about the chain ahead, and note
 * the tip error it carries (the stall rule). */
int32_t rm_ik_on_suffix(rm_ik_node_t *node, const rm_ik_suffix_msg_t *msg)
{
    if (node == 0 || msg == 0) return RM_ERR_INVAL;
    /* (the values beyond ahead_count are never read) */
    int32_t count = get_msg(node, msg, &node->suffix, &node->q[1]);
    if (count < 0) return count;
    node->ahead_count = (uint8_t)count;
    note_error(node, msg->error_q24, msg->done, msg->sweep);
    return RM_OK;
}

/*
 * Node.on_prefix: the forward step. msg is NULL at the base (its sweep number is the count
 * of its forward steps for this goal). Returns 1 with `out` written (the message to node
 * index + 1), or 0 at the tip with the tip's scaled error norm and done flag (which the
 * backward pass carries to the base, and which the tip notes for the stall rule); negative
 * RM_ERR_* on bad input. An armed escape mirrors the bends first.
 */
int32_t rm_ik_on_prefix(rm_ik_node_t *node, const rm_ik_prefix_msg_t *msg, rm_ik_prefix_msg_t *out,
                        uint32_t *tip_error_q24, uint8_t *tip_done)
{
    rm_pose_t prefix;
    rm_ik_pair_t *values; /* in the scratch: read before the solve, written after it */
    if (node == 0 || !node->has_goal) return RM_ERR_INVAL;
    unsigned m = node->window;
    values = node->scratch.io.values;
    unsigned count = 1u + node->ahead_count;
    uint16_t sweep = msg != 0 ? msg->sweep : ++node->passes;
    /* (a message rejected below leaves the node mirrored: that is the state it holds in
     * the mirrored chain either way) */
    if (node->mirror_pending) mirror(node);
    /* own value and the ones ahead (the entries beyond count are never read), the window's
     * first values replaced by the prefix's (already mirrored by the node before) */
    memcpy(values, node->q, sizeof node->q);
    rm_pose_identity(&prefix);
    if (msg != 0) {
        int32_t c = get_msg(node, msg, &prefix, values);
        if (c < 0) return c;
        if ((unsigned)c > count) count = (unsigned)c;
    }
    if (node->index + m <= node->n) {
        solve_window(node, &prefix, values, count);
        node->local_solves++;
    }
    node->q[0] = values[0];
    (void)rm_kin_advance_kappa(&prefix, values[0].kappa_q16, values[0].tau_q16, node->length_m_q30);
    if (node->index == node->n - 1u) {
        uint32_t error_q24;
        uint8_t done;
        report_error(node, &prefix, &error_q24, &done);
        note_error(node, error_q24, done, sweep);
        if (tip_error_q24 != 0) *tip_error_q24 = error_q24;
        if (tip_done != 0) *tip_done = done;
        return 0;
    }
    if (out == 0) return RM_ERR_INVAL;
    put_msg(out, &prefix, values + 1, count - 1u < m - 1u ? count - 1u : m - 1u);
    out->sweep = sweep;
    return 1;
}

rm_ik_prefix_msg_t *rm_ik_prefix_scratch(rm_ik_node_t *node)
{
    return &node->scratch.io.msg;
}

/* ----------------------------------------------------- the chain (host-side driver) */

/* Scaled error norm and done flag of the chain the nodes hold (judged by node 0's goal),
 * the FK the base would get by one forward pass without solving. */
int32_t rm_ik_chain_error(const rm_ik_node_t *nodes, uint32_t n, uint32_t *error_q24_out,
                          uint8_t *done)
{
    rm_pose_t tip;
    if (nodes == 0 || n == 0) return RM_ERR_INVAL;
    rm_pose_identity(&tip);
    for (uint32_t i = 0; i < n; i++) {
        (void)rm_kin_advance_kappa(&tip, nodes[i].q[0].kappa_q16, nodes[i].q[0].tau_q16,
                                   nodes[0].length_m_q30);
        if ((i + 1u) % RM_KIN_ORTHO_EVERY == 0u) rm_pose_orthonormalise(&tip);
    }
    report_error(&nodes[0], &tip, error_q24_out, done);
    return RM_OK;
}

/*
 * ik._solve_distributed over an array of initialised nodes: goal broadcast, a first
 * backward pass that only distributes suffixes, then forward + backward sweeps until the
 * tip meets the goal, max_sweeps, or node 0 is stalled (the stall rule of note_error, with
 * its escapes, and the nodes' stall_sweeps option).
 * Only the per-node handlers run on the nodes; this function is the wire between them.
 * history_q24 (NULL or max_sweeps + 1 entries) receives the error after every sweep.
 */
int32_t rm_ik_chain_solve(rm_ik_node_t *nodes, uint32_t n, const rm_ik_goal_msg_t *goal,
                          uint32_t max_sweeps, uint32_t *history_q24, rm_ik_chain_result_t *result)
{
    rm_ik_suffix_msg_t smsg;
    rm_ik_prefix_msg_t pin, pout;
    int32_t err;
    if (nodes == 0 || n == 0 || goal == 0 || result == 0) return RM_ERR_INVAL;
    for (uint32_t i = 0; i < n; i++) {
        err = rm_ik_set_goal(&nodes[i], goal);
        if (err) return err;
    }
    uint32_t messages = n - 1u;
    for (uint32_t j = n - 1u; j > 0; j--) {
        rm_ik_make_suffix(&nodes[j], RM_IK_ERROR_UNMEASURED, 0, 0, &smsg);
        err = rm_ik_on_suffix(&nodes[j - 1u], &smsg);
        if (err) return err;
    }
    messages += n - 1u;
    uint32_t error = 0, sweeps = 0;
    uint8_t converged = 0, stalled = 0;
    err = rm_ik_chain_error(nodes, n, &error, 0);
    if (err) return err;
    if (history_q24 != 0) history_q24[0] = error;
    while (!converged && sweeps < max_sweeps) {
        uint32_t tip_error = 0;
        uint8_t tip_done = 0;
        sweeps++;
        for (uint32_t i = 0; i < n; i++) {
            pin.sweep = (uint16_t)sweeps;
            int32_t rc =
                rm_ik_on_prefix(&nodes[i], i == 0 ? 0 : &pin, &pout, &tip_error, &tip_done);
            if (rc < 0) return rc;
            pin = pout;
        }
        messages += n - 1u;
        for (uint32_t j = n - 1u; j > 0; j--) {
            rm_ik_make_suffix(&nodes[j], tip_error, tip_done, (uint16_t)sweeps, &smsg);
            err = rm_ik_on_suffix(&nodes[j - 1u], &smsg);
            if (err) return err;
        }
        messages += n - 1u;
        error = tip_error;
        converged = tip_done;
        if (history_q24 != 0) history_q24[sweeps] = error;
        if (!converged && nodes[0].stalled) {
            stalled = 1;
            break;
        }
    }
    uint32_t solves = 0;
    for (uint32_t i = 0; i < n; i++) solves += nodes[i].local_solves;
    result->sweeps = sweeps;
    result->local_solves = solves;
    result->messages = messages;
    result->error_q24 = error;
    result->converged = converged;
    result->stalled = stalled;
    result->escapes = nodes[0].escapes;
    return RM_OK;
}
