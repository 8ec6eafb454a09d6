/* rm_ik.c - the distributed IK node step (mirrors robomat.reference.ik.Node; formats in
 * rm_ik.h). */
#include "rm_ik_internal.h"

#define DEFAULT_POS_TOL_Q28 268435 /* 1e-3 of the beam length */

/* The rows of the problem (rm_ik_node_t.flags = RM_IK_FLAG_*, 0..3): all six, or x, z and
 * the rotation about y in planar mode; position-only keeps the position rows. */
const uint8_t rm_ik_rows[2][ROWS_MAX] = {{0, 1, 2, 3, 4, 5}, {0, 2, 4}};
const uint8_t rm_ik_nrows[4] = {6, 3, 3, 2};

/* x saturated to [-limit, limit] (limit > 0). One copy: the 64-bit compares are long. */
RM_NOINLINE int32_t rm_ik_clamp32(int64_t x, int32_t limit)
{
    if (x > limit) return limit;
    if (x < -limit) return -limit;
    return (int32_t)x;
}

/* a + b and a - b saturated to int64. The Cholesky and the substitutions add values that
 * reach the int64 range only when a pivot sits at its floor (damping 0 or a degenerate
 * window: 1 / L_ii saturates), and then a wrap would flip the step's sign; one copy each. */
RM_NOINLINE int64_t rm_ik_add_sat64(int64_t a, int64_t b)
{
    if (b > 0 && a > INT64_MAX - b) return INT64_MAX;
    if (b < 0 && a < INT64_MIN - b) return INT64_MIN;
    return a + b;
}

RM_NOINLINE int64_t rm_ik_sub_sat64(int64_t a, int64_t b)
{
    if (b < 0 && a > INT64_MAX + b) return INT64_MAX;
    if (b > 0 && a < INT64_MIN + b) return INT64_MIN;
    return a - b;
}

/* round(a b 2^-shift) for any formats (rm_mul64x32_shift: shift 0..94), saturated to
 * int32 (+-INT32_MAX): the file's one multiply-round-shift-saturate sequence. With b,
 * shift from an rm_recip_t (b = r.m, shift = r.shift - extra) it is rm_recip_apply. */
RM_NOINLINE int32_t rm_ik_mul_sat(int64_t a, int32_t b, int32_t shift)
{
    return rm_ik_clamp32(rm_mul64x32_shift(a, b, shift), INT32_MAX);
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
RM_NOINLINE int32_t rm_ik_scaled_q28(const rm_ik_node_t *node, int64_t p_q32)
{
    return rm_ik_clamp32(rm_mul64x32_shift(p_q32, node->inv_beam.m, node->inv_beam.shift - 28),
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
    node->l_over_beam_q30 =
        rm_ik_mul_sat(length_m_q30, node->inv_beam.m, node->inv_beam.shift - 32);
    node->limit_slack_q28 = (length_m_q30 >> 19) + 1;
    /* The pass grid: positions within +-n l (any part of the chain) in 24 bits after the
     * shift, with a factor 2 to spare for rounding: (n l in Q16.16) >> shift < 2^22. */
    while ((beam_q32 >> 16 >> node->pos_shift) >= (1u << 22)) node->pos_shift++;
    node->pos_tol_scaled_q28 = DEFAULT_POS_TOL_Q28;
    if (node->opts.position_tolerance_m_q32 > 0) {
        int32_t tol = rm_ik_scaled_q28(node, node->opts.position_tolerance_m_q32);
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
                      && RM_IK_WIRE_FIRST(rm_ik_goal_msg_t) && RM_IK_WIRE_FIRST(rm_ik_pass_msg_t))
                         ? 1
                         : -1];

/* A pose from a message's leading wire pose (msg: any of the three messages), in a frame
 * of its own. */
RM_NOINLINE void rm_ik_pose_from_msg(rm_pose_t *out, const void *msg)
{
    rm_wire_pose_t wire;
    memcpy(&wire, msg, sizeof wire);
    rm_pose_from_wire(out, &wire);
}

/*
 * A beam that starts straight needs no first backward pass: every node already knows what
 * it would deliver. The values ahead are 0, and the suffix beyond the window j .. j+m-1 is
 * the straight chain of the n - j - m elements after it: no rotation, and each element's
 * translation rounded to the wire's Q16.16 (the pass rounds its pose at every hop, and an
 * exact rotation adds whole LSBs to an already rounded position: the k-element suffix is k
 * times one rounded element, the same bits the pass would carry).
 */
static void straight_suffix(rm_ik_node_t *node)
{
    unsigned m = node->window;
    uint32_t behind_tip = node->n - 1u - node->index; /* elements after this one */
    uint32_t beyond = behind_tip >= m - 1u ? behind_tip - (m - 1u) : 0u;
    rm_pose_t element;
    rm_wire_pose_t wire;
    memset(&node->q[1], 0, sizeof node->q - sizeof node->q[0]);
    node->ahead_count = (uint8_t)(behind_tip < m - 1u ? behind_tip : m - 1u);
    rm_pose_identity(&element);
    (void)rm_kin_advance_kappa(&element, 0, 0, node->length_m_q30);
    rm_pose_to_wire(&wire, &element);
    rm_pose_identity(&node->suffix);
    /* |z| <= n l < 2^30 m (rm_ik_node_init): the product fits Q32.32 */
    node->suffix.p_q32[2] = (int64_t)beyond * ((int64_t)wire.position_q16[2] * 65536);
}

int32_t rm_ik_set_goal(rm_ik_node_t *node, const rm_ik_goal_msg_t *goal)
{
    if (node == 0 || goal == 0) return RM_ERR_INVAL;
    if ((goal->flags
         & ~(RM_IK_FLAG_PLANAR | RM_IK_FLAG_POSITION_ONLY | RM_IK_FLAG_STRAIGHT_START
             | RM_IK_FLAG_SYMMETRIC))
        != 0) {
        return RM_ERR_INVAL;
    }
    rm_ik_pose_from_msg(&node->goal, goal);
    node->flags = goal->flags & (RM_IK_FLAG_PLANAR | RM_IK_FLAG_POSITION_ONLY);
    if (goal->flags & RM_IK_FLAG_STRAIGHT_START) straight_suffix(node);
    node->has_goal = 1;
    /* A new goal starts the stall rule afresh: nothing measured, no escape taken. */
    node->best_q24 = RM_IK_ERROR_UNMEASURED;
    node->best_at = 0;
    node->passes = 0;
    node->noted_at = 0;
    node->escapes = 0;
    node->mirror_pending = 0;
    node->stalled = 0;
    node->roles = 0;
    node->tail = 0;
    node->last_q24 = RM_IK_ERROR_UNMEASURED;
    /* |p*|^2 / (n l)^2 <= 1: each scaled coordinate Q4.28 saturates at 4, so the sum of
     * squares (Q56) stays below 3 2^60: no overflow. */
    uint64_t reach_q56 = 0;
    for (unsigned i = 0; i < 3; i++) {
        int64_t c = rm_ik_scaled_q28(node, node->goal.p_q32[i]);
        reach_q56 += (uint64_t)(c * c);
    }
    node->within_reach = reach_q56 <= (1ULL << 56);
    return RM_OK;
}

/* ---------------------------------------------------------------------- the problem */

/* _Problem.scaled_error, cost and done in one pass (and the tip position, for the next
 * Jacobian); rel: scratch for R* R^T. */
RM_NOINLINE void rm_ik_tip_error(const rm_ik_node_t *node, const rm_pose_t *tip, rm_pose_t *rel,
                                 tip_error_t *out)
{
    unsigned flags = node->flags;
    const uint8_t *rows = rm_ik_rows[flags & RM_IK_FLAG_PLANAR];
    for (unsigned i = 0; i < 3u; i++) {
        out->tip_p[i] = tip->p_q32[i];
        out->e[i] = rm_ik_scaled_q28(node, node->goal.p_q32[i] - tip->p_q32[i]);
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
    for (unsigned i = 3u; i < 6u; i++) out->e[i] = rm_ik_mul_sat(out->e[i], TENTH_Q32, 32);
    /* The position rows of the problem (x, z in planar mode) are the ones done judges:
     * they come first in rm_ik_rows, so dp2 is the cost after the last of them. */
    uint64_t dp2 = 0, cost = 0;
    for (unsigned k = 0; k < rm_ik_nrows[flags]; k++) {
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

/* ------------------------------------------------------------------------- messages */

/* The tip's scaled error norm (Q8.24) and done flag, outside the callers' frames. */
RM_NOINLINE void rm_ik_report_error(const rm_ik_node_t *node, const rm_pose_t *tip,
                                    uint32_t *error_q24_out, uint8_t *done)
{
    rm_pose_t rel;
    tip_error_t err;
    rm_ik_tip_error(node, tip, &rel, &err);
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
    rm_ik_pose_from_msg(pose, msg);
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
RM_NOINLINE void rm_ik_note_error(rm_ik_node_t *node, uint32_t error_q24, uint8_t done,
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
RM_NOINLINE void rm_ik_mirror(rm_ik_node_t *node)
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
    rm_ik_note_error(node, msg->error_q24, msg->done, msg->sweep);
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
    if (node->mirror_pending) rm_ik_mirror(node);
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
        solve_window(node, &prefix, &node->suffix, values, count);
        node->local_solves++;
    }
    node->q[0] = values[0];
    (void)rm_kin_advance_kappa(&prefix, values[0].kappa_q16, values[0].tau_q16, node->length_m_q30);
    if (node->index == node->n - 1u) {
        uint32_t error_q24;
        uint8_t done;
        rm_ik_report_error(node, &prefix, &error_q24, &done);
        rm_ik_note_error(node, error_q24, done, sweep);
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
    return &node->scratch.io.msg.prefix;
}

rm_ik_pass_msg_t *rm_ik_pass_scratch(rm_ik_node_t *node)
{
    return &node->scratch.io.msg.pass;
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
    rm_ik_report_error(&nodes[0], &tip, error_q24_out, done);
    return RM_OK;
}

/*
 * ik._solve_distributed over an array of initialised nodes: goal broadcast, a first
 * backward pass that only distributes suffixes (none for a straight start:
 * RM_IK_FLAG_STRAIGHT_START), then forward + backward sweeps until the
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
    if (!(goal->flags & RM_IK_FLAG_STRAIGHT_START)) {
        for (uint32_t j = n - 1u; j > 0; j--) {
            rm_ik_make_suffix(&nodes[j], RM_IK_ERROR_UNMEASURED, 0, 0, &smsg);
            err = rm_ik_on_suffix(&nodes[j - 1u], &smsg);
            if (err) return err;
        }
        messages += n - 1u;
    }
    if (goal->flags & RM_IK_FLAG_SYMMETRIC) {
        return rm_ik_chain_solve_symmetric(nodes, n, max_sweeps, messages, history_q24, result);
    }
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
    rm_ik_chain_outcome_t out = {sweeps, messages, error, converged, stalled, 0};
    return rm_ik_chain_report(nodes, n, &out, result);
}

/* Both chain drivers' result: their loop's outcome, the window solves of all nodes and
 * node 0's escapes. */
int32_t rm_ik_chain_report(const rm_ik_node_t *nodes, uint32_t n, const rm_ik_chain_outcome_t *out,
                           rm_ik_chain_result_t *result)
{
    uint32_t solves = 0;
    for (uint32_t i = 0; i < n; i++) solves += nodes[i].local_solves;
    result->sweeps = out->sweeps;
    result->local_solves = solves;
    result->messages = out->messages;
    result->error_q24 = out->error_q24;
    result->converged = out->converged;
    result->stalled = out->stalled;
    result->escapes = nodes[0].escapes;
    result->done_pass = out->done_pass;
    return RM_OK;
}
