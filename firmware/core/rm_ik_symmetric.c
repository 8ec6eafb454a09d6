/* rm_ik_symmetric.c - the symmetric schedule's node steps: every pass solves (mirrors
 * robomat.reference.ik_symmetric.SymmetricNode step for step; formats in rm_ik.h,
 * rm_ik_pass_msg_t). rm_ik.c holds the setup, the goal, the stall rule and the first pass. */
#include "rm_ik_internal.h"

#define HINT_SHIFT 15 /* Q4.28 -> Q3.13 */
#define HINT_MAX 32767

static unsigned min_u(unsigned a, unsigned b)
{
    return a < b ? a : b;
}

/* A bend or twist [rad] Q4.28 as a hint code Q3.13: rounded, saturated at +-4 rad. */
static int16_t hint_code(int32_t rad_q28)
{
    int64_t c = rm_rshift_round64(rad_q28, HINT_SHIFT);
    return (int16_t)rm_ik_clamp32(c, HINT_MAX);
}

/* Values v[0..count-1] as hint codes into msg (the other slot 0). */
static void put_hints(const rm_ik_node_t *node, rm_ik_pass_msg_t *msg, const rm_ik_pair_t *v,
                      unsigned count)
{
    memset(msg->hint_q13, 0, sizeof msg->hint_q13);
    for (unsigned i = 0; i < count; i++) {
        q4_28_t theta = 0;
        (void)rm_kin_theta_q28(v[i].kappa_q16, node->length_m_q30, &theta);
        msg->hint_q13[i][0] = hint_code(theta);
        msg->hint_q13[i][1] = hint_code(rm_sat32((int64_t)v[i].tau_q16 * 4096));
    }
}

/* Hint codes [0..count-1] of msg -> values (kappa = theta / l by the setup reciprocal, as the
 * window solve's result; tau Q3.13 -> Q16.16 exactly). */
static void get_hints(const rm_ik_node_t *node, const rm_ik_pass_msg_t *msg, rm_ik_pair_t *v,
                      unsigned count)
{
    for (unsigned i = 0; i < count; i++) {
        int32_t theta_q28 = (int32_t)msg->hint_q13[i][0] * (1 << HINT_SHIFT);
        v[i].kappa_q16 = rm_ik_mul_sat(theta_q28, node->inv_length.m, node->inv_length.shift - 18);
        v[i].tau_q16 = (int32_t)msg->hint_q13[i][1] * 8;
    }
}

/* x rounded to a multiple of 2^shift (shift 1..30), saturated to the int32 multiples. */
static int32_t to_grid(int32_t x, unsigned shift)
{
    int64_t half = (int64_t)1 << (shift - 1u);
    int64_t r = (((int64_t)x + half) >> shift) * ((int64_t)1 << shift);
    if (r > INT32_MAX) r -= (int64_t)1 << shift;
    return (int32_t)r;
}

/* The pose as the message's wire pose on the pass grid, and the near values v[0..count-1]
 * (the other slot 0). */
static RM_NOINLINE void put_pose(const rm_ik_node_t *node, rm_ik_pass_msg_t *msg,
                                 const rm_pose_t *pose, const rm_ik_pair_t *v, unsigned count)
{
    rm_wire_pose_t wire;
    rm_pose_to_wire(&wire, pose);
    for (unsigned i = 0; i < 4u; i++) msg->quat_q30[i] = to_grid(wire.quat_q30[i], 8u);
    for (unsigned i = 0; i < 3u; i++) {
        msg->position_q16[i] =
            node->pos_shift ? to_grid(wire.position_q16[i], node->pos_shift) : wire.position_q16[i];
    }
    memset(msg->near, 0, sizeof msg->near);
    memcpy(msg->near, v, count * sizeof *v);
}

/* f advanced by the elements v[0..count-1]. */
static void advance_all(const rm_ik_node_t *node, rm_pose_t *f, const rm_ik_pair_t *v,
                        unsigned count)
{
    for (unsigned i = 0; i < count; i++) {
        (void)rm_kin_advance_kappa(f, v[i].kappa_q16, v[i].tau_q16, node->length_m_q30);
    }
}

/*
 * SymmetricNode.on_forward: the forward step of node s. msg is NULL at node 0 (its sweep
 * number counts its forward steps; the mirror flag is its own stall rule's). Returns 1 with
 * `out` written (to node s + 1; out may be msg), or 0 at the tip with the tip's scaled error
 * norm and done flag; negative RM_ERR_* on bad input (nothing changed).
 */
int32_t rm_ik_on_forward(rm_ik_node_t *node, const rm_ik_pass_msg_t *msg, rm_ik_pass_msg_t *out,
                         uint32_t *tip_error_q24, uint8_t *tip_done)
{
    rm_pose_t prefix;
    if (node == 0 || !node->has_goal || (out == 0 && node->index != node->n - 1u)) {
        return RM_ERR_INVAL;
    }
    unsigned m = node->window, s = node->index;
    unsigned behind = msg != 0 ? min_u(s, m - 1u) : 0u;
    unsigned hints = msg != 0 ? min_u(m - 1u, node->n - s) : 0u;
    rm_ik_pair_t *values = node->scratch.io.values; /* read before the solve, written after */
    uint8_t mirror;
    /* everything the message says first: it may live in the scratch the solve uses */
    if (msg != 0) {
        mirror = msg->flags & RM_IK_PASS_MIRROR;
        node->roles = msg->flags & (RM_IK_PASS_CARRY_FORWARD | RM_IK_PASS_CARRY_BACKWARD);
        node->sweep = msg->sweep;
        rm_ik_pose_from_msg(&node->prefix_back, msg);
        memcpy(node->behind, msg->near, behind * sizeof *values);
    } else {
        mirror = node->mirror_pending;
        node->sweep = (uint8_t)++node->passes;
        /* The pass roles (ik_symmetric): the first sweep solves both ways, the later ones
         * backward only, until the tail rule hands the solve to the forward passes. */
        node->roles = node->tail          ? RM_IK_PASS_CARRY_BACKWARD
                      : node->passes > 1u ? RM_IK_PASS_CARRY_FORWARD
                                          : 0u;
        rm_pose_identity(&node->prefix_back);
    }
    if (mirror) rm_ik_mirror(node); /* own value, the ones ahead, the suffix */
    unsigned count = 1u + node->ahead_count;
    memcpy(values, node->q, sizeof node->q);
    /* A carrying pass takes no hints: the values stay as committed, bit for bit (a hint is
     * a 16-bit code, a committed value is not). */
    if (node->roles & RM_IK_PASS_CARRY_FORWARD) hints = 0;
    if (msg != 0) get_hints(node, msg, values, hints);
    if (hints > count) count = hints;
    prefix = node->prefix_back;
    advance_all(node, &prefix, node->behind, behind);
    if (s + m <= node->n && !(node->roles & RM_IK_PASS_CARRY_FORWARD)) {
        solve_window(node, &prefix, &node->suffix, values, count);
        node->local_solves++;
    }
    node->q[0] = values[0];
    if (s == node->n - 1u) {
        (void)rm_kin_advance_kappa(&prefix, values[0].kappa_q16, values[0].tau_q16,
                                   node->length_m_q30);
        rm_ik_report_error(node, &prefix, tip_error_q24, tip_done);
        return 0;
    }
    /* q_{s-m+1} .. q_s: the first leaves the next node's window (its element moves into the
     * pose), the rest are the next node's values behind. The behind list and own value sit
     * next to each other in `full`. */
    rm_ik_pair_t full[RM_IK_WINDOW_MAX];
    memcpy(full, node->behind, behind * sizeof *full);
    full[behind] = values[0];
    unsigned cut = behind + 1u > m - 1u ? behind + 1u - (m - 1u) : 0u;
    prefix = node->prefix_back;
    advance_all(node, &prefix, full, cut);
    uint8_t sweep = node->sweep;
    put_hints(node, out, values + 1, min_u(count, m) - 1u);
    put_pose(node, out, &prefix, full + cut, behind + 1u - cut);
    out->flags = (uint8_t)((mirror ? RM_IK_PASS_MIRROR : 0u) | node->roles);
    out->sweep = sweep;
    return 1;
}

/* Node 0 after its backward step: the tip T_0 (chain after 0) measured, node 0's stall rule
 * noted on it, and the tail rule (ik_symmetric.TAIL_GAIN = 1/2): a sweep that left more
 * than half of the error before it hands the solve to the forward passes. Not inlined:
 * its pose stays out of the window solve's path. */
static RM_NOINLINE void measure_base(rm_ik_node_t *node, const rm_pose_t *beyond,
                                     uint32_t *error_q24_out, uint8_t *done_out)
{
    uint32_t error_q24;
    uint8_t done;
    rm_pose_t tip;
    rm_pose_identity(&tip);
    (void)rm_kin_advance_kappa(&tip, node->q[0].kappa_q16, node->q[0].tau_q16, node->length_m_q30);
    rm_pose_mul(&tip, &tip, beyond);
    rm_ik_report_error(node, &tip, &error_q24, &done);
    rm_ik_note_error(node, error_q24, done, node->passes);
    /* (last_q24 starts unmeasured, 2^32 - 1: half of it is above every error, < 2^31) */
    if (error_q24 > node->last_q24 / 2u) node->tail = 1;
    node->last_q24 = error_q24;
    if (error_q24_out != 0) *error_q24_out = error_q24;
    if (done_out != 0) *done_out = done;
}

/*
 * SymmetricNode.on_backward: the backward step of node j. msg is NULL at the tip (right
 * after its forward step, the tip not done). Returns 1 with `out` written (to node j - 1; out
 * may be msg), or 0 at node 0 with its measurement (scaled error norm, done), which node 0's
 * stall rule has noted; negative RM_ERR_* on bad input.
 */
int32_t rm_ik_on_backward(rm_ik_node_t *node, const rm_ik_pass_msg_t *msg, rm_ik_pass_msg_t *out,
                          uint32_t *base_error_q24, uint8_t *base_done)
{
    rm_pose_t beyond;
    if (node == 0 || !node->has_goal || (out == 0 && node->index != 0u)) return RM_ERR_INVAL;
    unsigned m = node->window, j = node->index;
    unsigned behind = min_u(j, m - 1u);
    unsigned count = behind + 1u;
    rm_ik_pair_t *values = node->scratch.io.values;
    memcpy(values, node->behind, behind * sizeof *values);
    values[behind] = node->q[0];
    if (msg != 0) {
        unsigned ahead = min_u(m - 1u, node->n - 1u - j);
        unsigned hints = min_u(j + 1u, m - 1u);
        node->sweep = msg->sweep;
        rm_ik_pose_from_msg(&node->suffix, msg);
        memcpy(&node->q[1], msg->near, ahead * sizeof *values);
        node->ahead_count = (uint8_t)ahead;
        if (!(node->roles & RM_IK_PASS_CARRY_BACKWARD)) {
            get_hints(node, msg, values + count - hints, hints); /* (as in rm_ik_on_forward) */
        }
    }
    /* the chain after j: the values ahead, then the suffix beyond them */
    rm_pose_identity(&beyond);
    advance_all(node, &beyond, &node->q[1], node->ahead_count);
    rm_pose_mul(&beyond, &beyond, &node->suffix);
    if (count == m && !(node->roles & RM_IK_PASS_CARRY_BACKWARD)) {
        solve_window(node, &node->prefix_back, &beyond, values, m);
        node->local_solves++;
    }
    node->q[0] = values[count - 1u];
    if (j == 0u) {
        measure_base(node, &beyond, base_error_q24, base_done);
        return 0;
    }
    /* Node.make_suffix: the suffix beyond j-1's forward window j-1 .. j+m-2 is T_{j+m-1}
     * this node's suffix, when element j+m-1 exists; the values ahead of j-1 start with q_j. */
    unsigned own = 1u + node->ahead_count;
    const rm_pose_t *suffix = &node->suffix;
    if (own == m) {
        const rm_ik_pair_t *v = &node->q[m - 1u];
        rm_pose_identity(&beyond);
        (void)rm_kin_advance_kappa(&beyond, v->kappa_q16, v->tau_q16, node->length_m_q30);
        rm_pose_mul(&beyond, &beyond, &node->suffix);
        suffix = &beyond;
    }
    uint8_t sweep = node->sweep;
    put_hints(node, out, values, count - 1u);
    put_pose(node, out, suffix, node->q, min_u(own, m - 1u));
    out->flags = 0;
    out->sweep = sweep;
    return 1;
}

uint8_t rm_ik_node_pos_shift(const rm_ik_node_t *node)
{
    return node->pos_shift;
}

/* rm_ik_chain_solve's symmetric schedule (robomat.reference.ik_symmetric.solve_symmetric):
 * per sweep a forward pass, then a backward pass unless the tip met the goal (then the short
 * pass that says so); node 0 decides after each backward pass. history_q24 gets the error
 * after every sweep (the tip's or node 0's, whichever measured last). */
int32_t rm_ik_chain_solve_symmetric(rm_ik_node_t *nodes, uint32_t n, uint32_t max_sweeps,
                                    uint32_t messages, uint32_t *history_q24,
                                    rm_ik_chain_result_t *result)
{
    rm_ik_pass_msg_t msg;
    uint32_t error = 0, sweeps = 0;
    uint8_t converged = 0, stalled = 0, done_pass = 0;
    int32_t rc = rm_ik_chain_error(nodes, n, &error, 0);
    if (rc) return rc;
    if (history_q24 != 0) history_q24[0] = error;
    while (!converged && sweeps < max_sweeps) {
        uint8_t done = 0;
        sweeps++;
        for (uint32_t i = 0; i < n; i++) {
            rc = rm_ik_on_forward(&nodes[i], i == 0 ? 0 : &msg, &msg, &error, &done);
            if (rc < 0) return rc;
        }
        messages += 2u * (n - 1u); /* this pass, and the next (backward or done) */
        done_pass = done;
        if (!done) {
            for (uint32_t j = n; j-- > 0;) {
                rc = rm_ik_on_backward(&nodes[j], j == n - 1u ? 0 : &msg, &msg, &error, &done);
                if (rc < 0) return rc;
            }
        }
        converged = done;
        if (history_q24 != 0) history_q24[sweeps] = error;
        if (!converged && nodes[0].stalled) {
            stalled = 1;
            break;
        }
    }
    rm_ik_chain_outcome_t out = {sweeps, messages, error, converged, stalled, done_pass};
    return rm_ik_chain_report(nodes, n, &out, result);
}
