/* rm_node_ik.c - the node's part of the distributed IK: IK_GOAL, the prefix and suffix
 * passes, node 0's verdict, IK_CONFIG and the solve's watchdog (docs/node.md, "IK"). */
#include "rm_node_internal.h"

RM_NODE_CHECK(pose, RM_MSG_IK_GOAL_QUAT_AT == POSE_AT && RM_MSG_IK_FORWARD_QUAT_AT == POSE_AT + 2
                        && RM_MSG_IK_BACKWARD_QUAT_AT == POSE_AT + 1
                        && RM_MSG_IK_PREFIX_QUAT_AT == POSE_AT
                        && RM_MSG_IK_SUFFIX_QUAT_AT == POSE_AT
                        && RM_MSG_IK_GOAL_POS_AT == POSE_AT + 16
                        && RM_MSG_IK_PREFIX_POS_AT == POSE_AT + 16
                        && RM_MSG_IK_SUFFIX_POS_AT == POSE_AT + 16);
/* The IK's structs hold as many pairs as the messages carry at most (rm_msg_check limits
 * the count), so a checked payload always fits. */
RM_NODE_CHECK(pairs, RM_MSG_IK_PREFIX_MAX_ITEMS == 2 && RM_MSG_IK_SUFFIX_MAX_ITEMS == 2
                         && RM_MSG_IK_PREFIX_ITEM_SIZE == 8 && RM_MSG_IK_SUFFIX_ITEM_SIZE == 8
                         && sizeof(((rm_ik_prefix_msg_t *)0)->window) == 2 * sizeof(rm_ik_pair_t)
                         && sizeof(((rm_ik_suffix_msg_t *)0)->ahead) == 2 * sizeof(rm_ik_pair_t));
#define RM_NODE_POSE_RUN(t) (offsetof(t, quat_q30) == 0 && offsetof(t, position_q16) == 16)
RM_NODE_CHECK(ik_runs, RM_NODE_POSE_RUN(rm_ik_prefix_msg_t) && RM_NODE_POSE_RUN(rm_ik_suffix_msg_t)
                           && RM_NODE_POSE_RUN(rm_ik_goal_msg_t) && sizeof(rm_ik_pair_t) == 8
                           && offsetof(rm_ik_pair_t, tau_q16) == 4 && RM_ITEM_IK_PAIR_KAPPA_AT == 0
                           && RM_ITEM_IK_PAIR_TAU_AT == 4);

RM_NOINLINE void node_ik_finish(rm_node_t *node, uint8_t status)
{
    uint8_t buf[RM_MSG_IK_STATUS_SIZE];
    node->ik_status = status;
    node->state = RM_NODE_READY;
    buf[RM_MSG_IK_STATUS_STATUS_AT] = status;
    rm_put_le16(&buf[RM_MSG_IK_STATUS_SWEEPS_AT], node->ik_sweeps);
    rm_put_le32(&buf[RM_MSG_IK_STATUS_ERROR_AT], node->ik_error_q24);
    node_reply(node, buf, RM_MSG_IK_STATUS, sizeof(buf));
}

void node_ik_abort(rm_node_t *node)
{
    if (node->state == RM_NODE_IK) node_ik_finish(node, RM_IK_STATUS_ABORTED);
    node->ik_ready = 0;
}

static void commit_value(rm_node_t *node)
{
    rm_ik_pair_t v = rm_ik_node_value(ik_of(node));
    node->kappa_q16 = v.kappa_q16;
    node->tau_q16 = v.tau_q16;
    node->kappa_target_q16 = v.kappa_q16;
    node->setpoint_kind = RM_SETPOINT_KIND_KAPPA;
    node->setpoint_q16 = v.kappa_q16;
}

/*
 * The pass messages IK_PREFIX and IK_SUFFIX: the pose run, their own fields, then the pair
 * count (u8, at `count_at`) and the pairs right after it. In rm_ik's two structs the pose,
 * the pairs and the count sit at the same offsets (RM_NODE_CHECK pass), so one copy each
 * way serves both; the length is count_at + 1 + 8 per pair for both ids.
 */
#define PASS_PAIRS offsetof(rm_ik_prefix_msg_t, window)
#define PASS_COUNT offsetof(rm_ik_prefix_msg_t, window_count)
RM_NODE_CHECK(pass, PASS_PAIRS == offsetof(rm_ik_suffix_msg_t, ahead)
                        && PASS_COUNT == offsetof(rm_ik_suffix_msg_t, ahead_count)
                        && RM_MSG_IK_PREFIX_PAIRS_AT == RM_MSG_IK_PREFIX_COUNT_AT + 1
                        && RM_MSG_IK_SUFFIX_PAIRS_AT == RM_MSG_IK_SUFFIX_COUNT_AT + 1
                        && RM_MSG_IK_PREFIX_SIZE == RM_MSG_IK_PREFIX_COUNT_AT + 1
                        && RM_MSG_IK_SUFFIX_SIZE == RM_MSG_IK_SUFFIX_COUNT_AT + 1);

/* Wire `p` (checked) -> the struct at `mem`: pose, count and pairs (the caller does the
 * fields in between). */
static RM_NOINLINE void pass_in(uint8_t *mem, const uint8_t *p, uint8_t count_at)
{
    uint8_t count = p[count_at];
    node_words_in(mem, &p[POSE_AT], POSE_WORDS);
    mem[PASS_COUNT] = count;
    node_words_in(mem + PASS_PAIRS, &p[count_at + 1u], 2u * count);
}

#define SUFFIX_MAX (RM_MSG_IK_SUFFIX_SIZE + 2 * RM_MSG_IK_SUFFIX_ITEM_SIZE)

/*
 * The planar forms IK_PREFIX_PLANAR / IK_SUFFIX_PLANAR carry a pass message without its
 * zeros: quaternion w, y (x = z = 0), position x, z (y = 0) and the bends (twists 0). A
 * planar solve's messages are exactly that (its element transforms turn about y only), so
 * a node sends the planar form whenever its message is, whatever the solve's flags, and
 * the full form otherwise: the receiver reads back the same struct, bit for bit, from 33
 * or 38 bytes on the wire instead of 53 or 58. Both forms share the field order, so one
 * copy each way serves both ids again.
 */
RM_NODE_CHECK(planar,
              RM_MSG_IK_PREFIX_PLANAR_POS_AT == RM_MSG_IK_PREFIX_PLANAR_QUAT_AT + 8
                  && RM_MSG_IK_GOAL_PLANAR_POS_AT == RM_MSG_IK_GOAL_PLANAR_QUAT_AT + 8
                  && RM_MSG_IK_SUFFIX_PLANAR_QUAT_AT == RM_MSG_IK_PREFIX_PLANAR_QUAT_AT
                  && RM_MSG_IK_SUFFIX_PLANAR_POS_AT == RM_MSG_IK_PREFIX_PLANAR_POS_AT
                  && RM_MSG_IK_PREFIX_PLANAR_BENDS_AT == RM_MSG_IK_PREFIX_PLANAR_COUNT_AT + 1
                  && RM_MSG_IK_SUFFIX_PLANAR_BENDS_AT == RM_MSG_IK_SUFFIX_PLANAR_COUNT_AT + 1
                  && RM_MSG_IK_PREFIX_PLANAR_ITEM_SIZE == 4
                  && RM_MSG_IK_SUFFIX_PLANAR_ITEM_SIZE == 4
                  && RM_MSG_IK_PREFIX_PLANAR_MAX_ITEMS == 2
                  && RM_MSG_IK_SUFFIX_PLANAR_MAX_ITEMS == 2);

/* The pass message's own fields after the pose and before the count: where they sit in
 * each of the four forms. */
typedef struct pass_form {
    uint8_t sweep_at, count_at, error_at, flags_at; /* error/flags: suffixes only */
} pass_form_t;

static pass_form_t form_of(uint8_t id)
{
    switch (id) {
    case RM_MSG_IK_PREFIX:
        return (pass_form_t){RM_MSG_IK_PREFIX_SWEEP_AT, RM_MSG_IK_PREFIX_COUNT_AT, 0, 0};
    case RM_MSG_IK_PREFIX_PLANAR:
        return (pass_form_t){RM_MSG_IK_PREFIX_PLANAR_SWEEP_AT, RM_MSG_IK_PREFIX_PLANAR_COUNT_AT, 0,
                             0};
    case RM_MSG_IK_SUFFIX:
        return (pass_form_t){RM_MSG_IK_SUFFIX_SWEEP_AT, RM_MSG_IK_SUFFIX_COUNT_AT,
                             RM_MSG_IK_SUFFIX_ERROR_AT, RM_MSG_IK_SUFFIX_FLAGS_AT};
    default:
        return (pass_form_t){RM_MSG_IK_SUFFIX_PLANAR_SWEEP_AT, RM_MSG_IK_SUFFIX_PLANAR_COUNT_AT,
                             RM_MSG_IK_SUFFIX_PLANAR_ERROR_AT, RM_MSG_IK_SUFFIX_PLANAR_FLAGS_AT};
    }
}

static int is_planar_id(uint8_t id)
{
    return id == RM_MSG_IK_PREFIX_PLANAR || id == RM_MSG_IK_SUFFIX_PLANAR;
}

/* The struct at `mem` (prefix or suffix layout: the same pose, pairs and count) holds
 * nothing the planar form leaves out. */
static int planar_exact(const uint8_t *mem)
{
    const rm_ik_prefix_msg_t *m = (const rm_ik_prefix_msg_t *)(const void *)mem;
    if (m->quat_q30[1] != 0 || m->quat_q30[3] != 0 || m->position_q16[1] != 0) return 0;
    for (unsigned i = 0; i < m->window_count; i++) {
        if (m->window[i].tau_q16 != 0) return 0;
    }
    return 1;
}

/* A planar form's pose (quaternion w, y and position x, z as 32-bit words at `q`) -> the
 * wire-pose run at the start of the struct at `mem` (any IK message struct), zeros where
 * the form has none. */
static void planar_pose_in(uint8_t *mem, const uint8_t *q)
{
    rm_wire_pose_t *w = (rm_wire_pose_t *)(void *)mem;
    memset(w, 0, sizeof *w);
    w->quat_q30[0] = (q2_30_t)rm_get_le32(&q[0]);
    w->quat_q30[2] = (q2_30_t)rm_get_le32(&q[4]);
    w->position_q16[0] = (q16_16_t)rm_get_le32(&q[8]);
    w->position_q16[2] = (q16_16_t)rm_get_le32(&q[12]);
}

/* Planar wire `p` (checked) -> the struct at `mem`: pose, count and pairs, zeros where the
 * form has none (the caller does the fields in between). */
static RM_NOINLINE void planar_in(uint8_t *mem, const uint8_t *p, uint8_t count_at)
{
    rm_ik_prefix_msg_t *m = (rm_ik_prefix_msg_t *)(void *)mem;
    uint8_t count = p[count_at];
    planar_pose_in(mem, &p[RM_MSG_IK_PREFIX_PLANAR_QUAT_AT]);
    memset(m->window, 0, sizeof m->window);
    m->window_count = count;
    for (unsigned i = 0; i < count; i++) {
        m->window[i].kappa_q16 = (q16_16_t)rm_get_le32(&p[count_at + 1u + 4u * i]);
    }
}

/* The struct at `mem` as IK_PREFIX (toward the tip) or IK_SUFFIX (toward the base). Not
 * inlined: its buffer would otherwise sit in ik_forward's frame under the IK step. */
static RM_NOINLINE void send_pass(rm_node_t *node, uint8_t id, const uint8_t *mem)
{
    uint8_t buf[SUFFIX_MAX];
    const rm_ik_prefix_msg_t *m = (const rm_ik_prefix_msg_t *)(const void *)mem;
    uint8_t count = mem[PASS_COUNT];
    uint8_t suffix = id == RM_MSG_IK_SUFFIX;
    uint8_t planar = (uint8_t)planar_exact(mem);
    if (planar) id = suffix ? RM_MSG_IK_SUFFIX_PLANAR : RM_MSG_IK_PREFIX_PLANAR;
    pass_form_t f = form_of(id);
    buf[0] = id;
    if (planar) {
        uint8_t *q = &buf[RM_MSG_IK_PREFIX_PLANAR_QUAT_AT];
        rm_put_le32(&q[0], (uint32_t)m->quat_q30[0]);
        rm_put_le32(&q[4], (uint32_t)m->quat_q30[2]);
        rm_put_le32(&q[8], (uint32_t)m->position_q16[0]);
        rm_put_le32(&q[12], (uint32_t)m->position_q16[2]);
    } else {
        node_words_out(&buf[POSE_AT], mem, POSE_WORDS);
    }
    if (suffix) {
        const rm_ik_suffix_msg_t *s = (const rm_ik_suffix_msg_t *)(const void *)mem;
        rm_put_le32(&buf[f.error_at], s->error_q24);
        rm_put_le16(&buf[f.sweep_at], s->sweep);
        buf[f.flags_at] = s->done ? 1u : 0u;
    } else {
        rm_put_le16(&buf[f.sweep_at], m->sweep);
    }
    buf[f.count_at] = count;
    if (planar) {
        for (unsigned i = 0; i < count; i++) {
            rm_put_le32(&buf[f.count_at + 1u + 4u * i], (uint32_t)m->window[i].kappa_q16);
        }
    } else {
        node_words_out(&buf[f.count_at + 1u], mem + PASS_PAIRS, 2u * count);
    }
    node_send_raw(node, suffix ? RM_PORT_BASE : RM_PORT_TIP, buf,
                  (uint16_t)(f.count_at + 1u + (planar ? 4u : 8u) * count));
}

/* A checked pass payload `p` (either form) -> the struct at `mem`; returns its form. */
static pass_form_t read_pass(uint8_t *mem, const uint8_t *p)
{
    pass_form_t f = form_of(p[0]);
    if (is_planar_id(p[0])) {
        planar_in(mem, p, f.count_at);
    } else {
        pass_in(mem, p, f.count_at);
    }
    return f;
}

static RM_NOINLINE void send_suffix(rm_node_t *node, uint32_t error_q24, uint8_t done,
                                    uint16_t sweep)
{
    rm_ik_suffix_msg_t s;
    rm_ik_make_suffix(ik_of(node), error_q24, done, sweep, &s);
    send_pass(node, RM_MSG_IK_SUFFIX, POSE_OUT(&s));
}

/*
 * Node 0's verdict after a backward pass of sweep >= 1 (robomat.reference.ik._solve_distributed):
 * converged when the tip met the goal; else a stall with no escape left (rm_ik's stall
 * rule, which every node keeps from the errors it sees: no 1e-4 relative progress on the
 * best error for stall_sweeps sweeps, escaped by mirroring the bends at most
 * RM_IK_MAX_ESCAPES times) is a local minimum; else stop at max_sweeps. Returns 1 when the
 * solve goes on.
 */
static int base_decide(rm_node_t *node, uint32_t error_q24, uint8_t done)
{
    node->ik_error_q24 = error_q24;
    if (done) {
        node_ik_finish(node, RM_IK_STATUS_CONVERGED);
        return 0;
    }
    if (rm_ik_node_stalled(ik_of(node))) {
        node_ik_finish(node, RM_IK_STATUS_LOCAL_MINIMUM);
        return 0;
    }
    if (node->ik_sweeps >= node->ik_max_sweeps) {
        node_ik_finish(node, RM_IK_STATUS_MAX_ITERATIONS);
        return 0;
    }
    return 1;
}

/* The goal's flags byte, in either form. */
static uint8_t goal_flags(const uint8_t *p)
{
    return p[p[0] == RM_MSG_IK_GOAL ? RM_MSG_IK_GOAL_FLAGS_AT : RM_MSG_IK_GOAL_PLANAR_FLAGS_AT];
}

/* IK_GOAL or IK_GOAL_PLANAR `p` (checked) -> the goal message. */
static void read_goal(rm_ik_goal_msg_t *goal, const uint8_t *p)
{
    if (p[0] == RM_MSG_IK_GOAL) {
        node_words_in(POSE_IN(goal), &p[POSE_AT], POSE_WORDS);
    } else {
        planar_pose_in(POSE_IN(goal), &p[RM_MSG_IK_GOAL_PLANAR_QUAT_AT]);
    }
    goal->flags = goal_flags(p);
}

/* IK_GOAL `p` (checked, either form): set up this node's IK for it. */
static int32_t ik_start(rm_node_t *node, const uint8_t *p)
{
    rm_ik_goal_msg_t goal;
    uint8_t window = node->ik_window;
    int32_t err;
    /* No index or n yet: rm_ik_node_init answers RM_ERR_INVAL (n == 0, index >= n). */
    if (node->length_m_q30 <= 0) return RM_ERR_INVAL;
    if (window > node->n) window = (uint8_t)node->n;
    err = rm_ik_node_init(ik_of(node), node->index, node->n, window, node->length_m_q30,
                          (rm_ik_pair_t){node->kappa_q16, node->tau_q16}, &node->ik_opts);
    if (err) return err;
    read_goal(&goal, p);
    err = rm_ik_set_goal(ik_of(node), &goal);
    if (err) return err;
    node->ik_flags = goal.flags;
    node->ik_ready = 1;
    return RM_OK;
}

void node_on_goal(rm_node_t *node, const uint8_t *raw, uint16_t len)
{
    int32_t err;
    if (node->index == 0u && node->state == RM_NODE_IK) {
        node_reply_error(node, RM_MSG_IK_GOAL, RM_ERR_FULL); /* one solve at a time */
        return;
    }
    err = ik_start(node, raw);
    if (err) {
        node->ik_ready = 0;
        if (node->index == 0u) node_reply_error(node, RM_MSG_IK_GOAL, err);
        return;
    }
    if (node->index == 0u) {
        node->state = RM_NODE_IK;
        node->ik_status = RM_IK_STATUS_RUNNING;
        node->ik_sweeps = 0;
        node->ik_error_q24 = RM_IK_ERROR_UNMEASURED;
        node->ik_started_us = now_of(node);
    }
    /* A straight start (the host says so) needs no first backward pass: rm_ik_set_goal
     * gave every node the suffix it would carry, so node 0 starts the first sweep at once
     * and its IK_PREFIX follows the IK_GOAL it just sent down the same, ordered link. */
    uint8_t straight = goal_flags(raw) & RM_IK_FLAG_STRAIGHT_START;
    if (!is_tip(node)) node_send_raw(node, RM_PORT_TIP, raw, len);
    if (node->index == 0u && (straight || is_tip(node))) {
        node->ik_pending = IK_SWEEP;
    } else if (is_tip(node) && !straight) {
        /* the first backward pass only distributes suffixes: nothing measured yet */
        send_suffix(node, RM_IK_ERROR_UNMEASURED, 0, 0);
    }
}

/*
 * IK_PREFIX / IK_SUFFIX run from rm_node_rx after on_payload returned (node->ik_pending),
 * with the payload still in the link's buffer and already checked by on_payload; they
 * read it into rm_ik's structs here.
 *
 * ik_forward is the forward step: p = an IK_PREFIX payload, or p = 0 for node 0 starting
 * the next sweep from its own prefix (with n = 1 the node is its own tip: every sweep of
 * the solve runs in this loop). The message in and out lives in the IK node's scratch,
 * not in this frame under the window solve (the M0's 1 KiB stack); the solve reuses it,
 * so the tip reads the sweep number from the payload again.
 */
static RM_NOINLINE void ik_forward(rm_node_t *node, const uint8_t *p)
{
    rm_ik_node_t *ik = ik_of(node);
    rm_ik_prefix_msg_t *msg = rm_ik_prefix_scratch(ik);
    uint32_t err_q24 = 0;
    uint8_t done = 0;
    uint8_t sweep_at = 0;
    if (p) {
        if (!node->ik_ready) return;
        sweep_at = read_pass(POSE_IN(msg), p).sweep_at;
        msg->sweep = rm_get_le16(&p[sweep_at]);
    }
    for (;;) {
        if (!p) node->ik_sweeps++;
        int32_t rc = rm_ik_on_prefix(ik, p ? msg : 0, msg, &err_q24, &done);
        if (rc < 0) {
            if (!p) node_ik_finish(node, RM_IK_STATUS_ABORTED);
            return;
        }
        commit_value(node);
        if (rc == 1) { /* pass the prefix on */
            if (!p) msg->sweep = node->ik_sweeps;
            send_pass(node, RM_MSG_IK_PREFIX, POSE_OUT(msg));
            return;
        }
        if (p) { /* the tip: the backward pass starts with the measured error */
            send_suffix(node, err_q24, done, rm_get_le16(&p[sweep_at]));
            return;
        }
        if (!base_decide(node, err_q24, done)) return;
    }
}

static RM_NOINLINE void on_suffix(rm_node_t *node, const uint8_t *p)
{
    rm_ik_suffix_msg_t s;
    if (!node->ik_ready) return;
    pass_form_t f = read_pass(POSE_IN(&s), p);
    s.error_q24 = rm_get_le32(&p[f.error_at]);
    s.sweep = (uint16_t)rm_get_le16(&p[f.sweep_at]);
    s.done = (uint8_t)(p[f.flags_at] & 1u);
    if (rm_ik_on_suffix(ik_of(node), &s) != RM_OK) return;
    if (node->index != 0u) {
        send_suffix(node, s.error_q24, s.done, s.sweep);
        return;
    }
    /* only the answer to the pass node 0 started (not a late one of an older solve) */
    if (node->state != RM_NODE_IK || s.sweep != node->ik_sweeps) return;
    node->ik_started_us = now_of(node);
    if (s.sweep == 0u || base_decide(node, s.error_q24, s.done)) node->ik_pending = IK_SWEEP;
}

/* ------------------------------------------------- the symmetric schedule (goal bit 3) */

/*
 * IK_FORWARD / IK_BACKWARD and their planar forms carry rm_ik_pass_msg_t, which rm_ik keeps
 * on its pass grid, so every form is exact: the full one (32-bit fields; hints as 16-bit
 * codes) always, the planar one (24-bit pose and bends) whenever the message is planar and
 * its values fit. Where the forms' fields sit: the backward ones have no flags byte, so
 * their fields start one byte earlier.
 */
RM_NODE_CHECK(sym_forms,
              RM_MSG_IK_FORWARD_SWEEP_AT == 1 && RM_MSG_IK_BACKWARD_SWEEP_AT == 1
                  && RM_MSG_IK_FORWARD_PLANAR_SWEEP_AT == 1
                  && RM_MSG_IK_BACKWARD_PLANAR_SWEEP_AT == 1 && RM_MSG_IK_FORWARD_FLAGS_AT == 2
                  && RM_MSG_IK_FORWARD_PLANAR_FLAGS_AT == 2
                  && RM_MSG_IK_BACKWARD_QUAT_AT == RM_MSG_IK_FORWARD_QUAT_AT - 1
                  && RM_MSG_IK_BACKWARD_NEAR_AT == RM_MSG_IK_FORWARD_NEAR_AT - 1
                  && RM_MSG_IK_BACKWARD_HINTS_AT == RM_MSG_IK_FORWARD_HINTS_AT - 1
                  && RM_MSG_IK_BACKWARD_SIZE == RM_MSG_IK_FORWARD_SIZE - 1
                  && RM_MSG_IK_FORWARD_POS_AT == RM_MSG_IK_FORWARD_QUAT_AT + 16
                  && RM_MSG_IK_FORWARD_NEAR_AT == RM_MSG_IK_FORWARD_POS_AT + 12
                  && RM_MSG_IK_FORWARD_HINTS_AT == RM_MSG_IK_FORWARD_NEAR_AT + 16
                  && RM_MSG_IK_FORWARD_PLANAR_QUAT_AT == RM_MSG_IK_FORWARD_QUAT_AT
                  && RM_MSG_IK_BACKWARD_PLANAR_QUAT_AT == RM_MSG_IK_FORWARD_PLANAR_QUAT_AT - 1
                  && RM_MSG_IK_BACKWARD_PLANAR_POS_AT == RM_MSG_IK_FORWARD_PLANAR_POS_AT - 1
                  && RM_MSG_IK_BACKWARD_PLANAR_NEAR_AT == RM_MSG_IK_FORWARD_PLANAR_NEAR_AT - 1
                  && RM_MSG_IK_BACKWARD_PLANAR_HINTS_AT == RM_MSG_IK_FORWARD_PLANAR_HINTS_AT - 1
                  && RM_MSG_IK_BACKWARD_PLANAR_SIZE == RM_MSG_IK_FORWARD_PLANAR_SIZE - 1
                  && RM_MSG_IK_FORWARD_PLANAR_POS_AT == RM_MSG_IK_FORWARD_PLANAR_QUAT_AT + 6
                  && RM_MSG_IK_FORWARD_PLANAR_NEAR_AT == RM_MSG_IK_FORWARD_PLANAR_POS_AT + 6
                  && RM_MSG_IK_FORWARD_PLANAR_HINTS_AT == RM_MSG_IK_FORWARD_PLANAR_NEAR_AT + 6
                  && RM_MSG_IK_FORWARD_PLANAR_SIZE == RM_MSG_IK_FORWARD_PLANAR_HINTS_AT + 4);

/* Field offsets from the pose's start, the same in both directions (RM_NODE_CHECK above). */
#define SYM_FULL_NEAR (RM_MSG_IK_FORWARD_NEAR_AT - RM_MSG_IK_FORWARD_QUAT_AT)
#define SYM_FULL_HINTS (RM_MSG_IK_FORWARD_HINTS_AT - RM_MSG_IK_FORWARD_QUAT_AT)
#define SYM_PLANAR_POS (RM_MSG_IK_FORWARD_PLANAR_POS_AT - RM_MSG_IK_FORWARD_PLANAR_QUAT_AT)
#define SYM_PLANAR_NEAR (RM_MSG_IK_FORWARD_PLANAR_NEAR_AT - RM_MSG_IK_FORWARD_PLANAR_QUAT_AT)
#define SYM_PLANAR_HINTS (RM_MSG_IK_FORWARD_PLANAR_HINTS_AT - RM_MSG_IK_FORWARD_PLANAR_QUAT_AT)

static int fits24(int32_t v)
{
    return v >= -0x800000 && v <= 0x7FFFFF;
}

/* The message at `m` has nothing the planar form leaves out, and its values fit. */
static int sym_planar_exact(const rm_ik_node_t *ik, const rm_ik_pass_msg_t *m)
{
    unsigned shift = rm_ik_node_pos_shift(ik);
    if (m->quat_q30[1] != 0 || m->quat_q30[3] != 0 || m->position_q16[1] != 0) return 0;
    if (!fits24(m->position_q16[0] >> shift) || !fits24(m->position_q16[2] >> shift)) return 0;
    for (unsigned i = 0; i < 2u; i++) {
        if (m->near[i].tau_q16 != 0 || !fits24(m->near[i].kappa_q16) || m->hint_q13[i][1] != 0) {
            return 0;
        }
    }
    return 1;
}

/* The message at `m` as IK_FORWARD (toward the tip) or IK_BACKWARD (toward the base), or
 * their planar form. Not inlined: its buffer stays out of the IK step's frame. */
static RM_NOINLINE void sym_send(rm_node_t *node, uint8_t forward, const rm_ik_pass_msg_t *m)
{
    uint8_t buf[RM_MSG_IK_FORWARD_SIZE];
    const rm_ik_node_t *ik = ik_of(node);
    uint8_t planar = (uint8_t)sym_planar_exact(ik, m);
    /* the pose, after the sweep (and the flags) */
    uint8_t *q = &buf[forward ? RM_MSG_IK_FORWARD_QUAT_AT : RM_MSG_IK_BACKWARD_QUAT_AT];
    uint16_t len;
    buf[0] = forward ? (planar ? RM_MSG_IK_FORWARD_PLANAR : RM_MSG_IK_FORWARD)
                     : (planar ? RM_MSG_IK_BACKWARD_PLANAR : RM_MSG_IK_BACKWARD);
    buf[1] = m->sweep;
    buf[2] = m->flags; /* (overwritten by the pose in a backward message) */
    if (planar) {
        unsigned shift = rm_ik_node_pos_shift(ik);
        rm_put_le24(&q[0], m->quat_q30[0] / 256); /* exact: the pass grid */
        rm_put_le24(&q[3], m->quat_q30[2] / 256);
        rm_put_le24(&q[SYM_PLANAR_POS], m->position_q16[0] >> shift);
        rm_put_le24(&q[SYM_PLANAR_POS + 3], m->position_q16[2] >> shift);
        for (unsigned i = 0; i < 2u; i++) {
            rm_put_le24(&q[SYM_PLANAR_NEAR + 3u * i], m->near[i].kappa_q16);
            rm_put_le16(&q[SYM_PLANAR_HINTS + 2u * i], (uint16_t)m->hint_q13[i][0]);
        }
        len = RM_MSG_IK_FORWARD_PLANAR_SIZE;
    } else {
        node_words_out(q, POSE_OUT(m), POSE_WORDS);
        node_words_out(&q[SYM_FULL_NEAR], (const uint8_t *)(const void *)m->near, 4u);
        for (unsigned i = 0; i < 4u; i++) {
            rm_put_le16(&q[SYM_FULL_HINTS + 2u * i], (uint16_t)m->hint_q13[i / 2u][i % 2u]);
        }
        len = RM_MSG_IK_FORWARD_SIZE;
    }
    node_send_raw(node, forward ? RM_PORT_TIP : RM_PORT_BASE, buf, (uint16_t)(len - !forward));
}

/* A checked IK_FORWARD / IK_BACKWARD payload `p` (either form) -> the message at `m`. */
static RM_NOINLINE void sym_read(rm_node_t *node, rm_ik_pass_msg_t *m, const uint8_t *p)
{
    uint8_t forward = p[0] == RM_MSG_IK_FORWARD || p[0] == RM_MSG_IK_FORWARD_PLANAR;
    const uint8_t *q = &p[forward ? RM_MSG_IK_FORWARD_QUAT_AT : RM_MSG_IK_BACKWARD_QUAT_AT];
    memset(m, 0, sizeof *m);
    m->sweep = p[1];
    m->flags = forward ? p[2] : 0u;
    if (p[0] == RM_MSG_IK_FORWARD_PLANAR || p[0] == RM_MSG_IK_BACKWARD_PLANAR) {
        int32_t scale = (int32_t)1 << rm_ik_node_pos_shift(ik_of(node));
        m->quat_q30[0] = rm_get_le24(&q[0]) * 256;
        m->quat_q30[2] = rm_get_le24(&q[3]) * 256;
        m->position_q16[0] = rm_get_le24(&q[SYM_PLANAR_POS]) * scale;
        m->position_q16[2] = rm_get_le24(&q[SYM_PLANAR_POS + 3]) * scale;
        for (unsigned i = 0; i < 2u; i++) {
            m->near[i].kappa_q16 = rm_get_le24(&q[SYM_PLANAR_NEAR + 3u * i]);
            m->hint_q13[i][0] = (int16_t)rm_get_le16(&q[SYM_PLANAR_HINTS + 2u * i]);
        }
    } else {
        node_words_in(POSE_IN(m), q, POSE_WORDS);
        node_words_in((uint8_t *)(void *)m->near, &q[SYM_FULL_NEAR], 4u);
        for (unsigned i = 0; i < 4u; i++) {
            m->hint_q13[i / 2u][i % 2u] = (int16_t)rm_get_le16(&q[SYM_FULL_HINTS + 2u * i]);
        }
    }
}

static void send_done(rm_node_t *node, uint32_t error_q24, uint8_t sweep)
{
    uint8_t buf[RM_MSG_IK_DONE_SIZE];
    buf[0] = RM_MSG_IK_DONE;
    rm_put_le32(&buf[RM_MSG_IK_DONE_ERROR_AT], error_q24);
    buf[RM_MSG_IK_DONE_SWEEP_AT] = sweep;
    node_send_raw(node, RM_PORT_BASE, buf, sizeof buf);
}

/*
 * The symmetric forward step (robomat.reference.ik_symmetric): p = an IK_FORWARD payload,
 * or 0 for node 0 starting the next sweep. The tip goes on with the backward pass at once
 * (or IK_DONE when it met the goal); with n = 1 node 0 is the tip and decides itself.
 * The message lives in the IK node's scratch (the M0's 1 KiB stack), as in ik_forward.
 */
static RM_NOINLINE void sym_forward(rm_node_t *node, const uint8_t *p)
{
    rm_ik_node_t *ik = ik_of(node);
    rm_ik_pass_msg_t *msg = rm_ik_pass_scratch(ik);
    uint32_t err_q24 = 0;
    uint8_t done = 0;
    if (p) {
        if (!node->ik_ready) return;
        sym_read(node, msg, p);
    }
    for (;;) {
        if (!p) node->ik_sweeps++;
        uint8_t sweep = p ? p[1] : (uint8_t)node->ik_sweeps;
        int32_t rc = rm_ik_on_forward(ik, p ? msg : 0, msg, &err_q24, &done);
        if (rc < 0) {
            if (!p) node_ik_finish(node, RM_IK_STATUS_ABORTED);
            return;
        }
        commit_value(node);
        if (rc == 1) {
            sym_send(node, 1, msg);
            return;
        }
        if (done && p) {
            send_done(node, err_q24, sweep);
            return;
        }
        if (!done) {
            rc = rm_ik_on_backward(ik, 0, msg, &err_q24, &done);
            if (rc < 0) return;
            commit_value(node);
            if (rc == 1) {
                sym_send(node, 0, msg);
                return;
            }
        }
        if (!base_decide(node, err_q24, done)) return; /* n = 1 */
    }
}

/* The symmetric backward step: an IK_BACKWARD payload `p` (checked). Node 0 takes only the
 * answer to the pass it started, before its step moves anything, then decides. */
static RM_NOINLINE void sym_backward(rm_node_t *node, const uint8_t *p)
{
    rm_ik_node_t *ik = ik_of(node);
    rm_ik_pass_msg_t *msg = rm_ik_pass_scratch(ik);
    uint32_t err_q24 = 0;
    uint8_t done = 0;
    if (!node->ik_ready) return;
    if (node->index == 0u && (node->state != RM_NODE_IK || p[1] != (uint8_t)node->ik_sweeps))
        return;
    sym_read(node, msg, p);
    int32_t rc = rm_ik_on_backward(ik, msg, msg, &err_q24, &done);
    if (rc < 0) return;
    commit_value(node);
    if (rc == 1) {
        sym_send(node, 0, msg);
        return;
    }
    node->ik_started_us = now_of(node);
    if (base_decide(node, err_q24, done)) node->ik_pending = IK_SWEEP;
}

/* IK_DONE `p` (checked): relayed to node 0, which reports converged. */
static void on_done(rm_node_t *node, const uint8_t *p)
{
    if (!node->ik_ready) return;
    if (node->index != 0u) {
        node_send_raw(node, RM_PORT_BASE, p, RM_MSG_IK_DONE_SIZE);
        return;
    }
    if (node->state != RM_NODE_IK || p[RM_MSG_IK_DONE_SWEEP_AT] != (uint8_t)node->ik_sweeps) return;
    (void)base_decide(node, rm_get_le32(&p[RM_MSG_IK_DONE_ERROR_AT]), 1);
}

/* The IK step on_payload left for after its return: always its handler's last action, so
 * running it here, with the payload still in the link's buffer, keeps the order. */
void node_ik_pending(rm_node_t *node, const uint8_t *p)
{
    uint8_t what = node->ik_pending;
    node->ik_pending = 0;
    if (what == RM_MSG_IK_PREFIX || what == RM_MSG_IK_PREFIX_PLANAR) ik_forward(node, p);
    if (what == RM_MSG_IK_SUFFIX || what == RM_MSG_IK_SUFFIX_PLANAR) on_suffix(node, p);
    if (what == RM_MSG_IK_FORWARD || what == RM_MSG_IK_FORWARD_PLANAR) sym_forward(node, p);
    if (what == RM_MSG_IK_BACKWARD || what == RM_MSG_IK_BACKWARD_PLANAR) sym_backward(node, p);
    if (what == RM_MSG_IK_DONE) on_done(node, p);
    if (what == IK_SWEEP || node->ik_pending == IK_SWEEP) {
        node->ik_pending = 0;
        if (node->ik_flags & RM_IK_FLAG_SYMMETRIC) {
            sym_forward(node, 0);
        } else {
            ik_forward(node, 0);
        }
    }
}

RM_NODE_CHECK(ik_config_run,
              offsetof(rm_ik_options_t, max_step_rad_q28)
                      == offsetof(rm_ik_options_t, theta_max_rad_q28) + 4
                  && offsetof(rm_ik_options_t, damping_q24)
                         == offsetof(rm_ik_options_t, theta_max_rad_q28) + 8
                  && sizeof(((rm_ik_options_t *)0)->damping_q24) == 4
                  && RM_MSG_IK_CONFIG_MAX_STEP_AT == RM_MSG_IK_CONFIG_THETA_MAX_AT + 4
                  && RM_MSG_IK_CONFIG_DAMPING_AT == RM_MSG_IK_CONFIG_THETA_MAX_AT + 8);

/* IK_CONFIG `p` (checked). */
void node_ik_config(rm_node_t *node, const uint8_t *p)
{
    rm_ik_options_t *o = &node->ik_opts;
    node->length_m_q30 = (q2_30_t)rm_get_le32(&p[RM_MSG_IK_CONFIG_LENGTH_AT]);
    node->ik_window = p[RM_MSG_IK_CONFIG_WINDOW_AT];
    node->ik_max_sweeps = (uint16_t)rm_get_le16(&p[RM_MSG_IK_CONFIG_MAX_SWEEPS_AT]);
    o->stall_sweeps = (uint16_t)rm_get_le16(&p[RM_MSG_IK_CONFIG_STALL_SWEEPS_AT]);
    o->local_iterations = p[RM_MSG_IK_CONFIG_LOCAL_ITERATIONS_AT];
    /* theta_max, max_step, damping: a run of 32-bit words both here and on the wire */
    node_words_in((uint8_t *)(void *)&o->theta_max_rad_q28, &p[RM_MSG_IK_CONFIG_THETA_MAX_AT], 3);
    o->orientation_tolerance_rad_q28 =
        (q4_28_t)rm_get_le32(&p[RM_MSG_IK_CONFIG_ORIENTATION_TOLERANCE_AT]);
    o->position_tolerance_m_q32 = (int64_t)rm_get_le32(&p[RM_MSG_IK_CONFIG_POSITION_TOLERANCE_AT]);
}

/* The solve's backstop, called each tick while node 0 runs a solve (RM_NODE_IK). */
void node_ik_watchdog(rm_node_t *node, uint32_t now_us)
{
    /* A pass pair that never comes back: the link retransmits every frame until it
     * is acked, so only a dead or restarted node keeps it away, and liveness reports
     * that within RM_NODE_SILENCE_US (which aborts the solve at once). This backstop
     * waits that long on top of the pass's own time and of RM_NODE_IK_HOP_RTOS
     * longest retransmission timeouts per node, so a slow lossy link is never the
     * reason to give up. Unsigned: the start is never in the future; the hop count
     * saturates at RM_NODE_IK_HOPS_MAX so the limit fits 32 bits
     * (1e7 + 2e6 + 1000 * 4 * 1e6 us < 2^32). */
    uint32_t hops = node->n < RM_NODE_IK_HOPS_MAX ? node->n : RM_NODE_IK_HOPS_MAX;
    uint32_t limit =
        RM_NODE_SILENCE_US + RM_NODE_IK_PASS_US + hops * (RM_NODE_IK_HOP_RTOS * RM_LINK_RTO_MAX_US);
    if (now_us - node->ik_started_us >= limit) {
        node_ik_finish(node, RM_IK_STATUS_ABORTED);
    }
}
