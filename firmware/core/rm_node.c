/* rm_node.c - the element's main loop (contract in rm_node.h, message flow in docs/node.md). */
#include "rm_node.h"

#include <stddef.h>
#include <string.h>

#include "rm_err.h"
#include "rm_msgs.h"
#include "rm_version.h"

/* Compile-time checks (a negative array size fails the build). */
#define RM_NODE_CHECK(name, cond) typedef char rm_node_check_##name[(cond) ? 1 : -1]

/* The cffi block spells these sizes as numbers. */
RM_NODE_CHECK(ik, sizeof(rm_ik_node_t) <= sizeof(((rm_node_t *)0)->ik_storage));
RM_NODE_CHECK(queue, sizeof(((rm_node_t *)0)->queue.item)
                             == RM_NODE_QUEUE * sizeof(rm_node_queued_t)
                         && sizeof(((rm_node_queued_t *)0)->buf) == RM_LINK_PAYLOAD_MAX);
RM_NODE_CHECK(index_none, RM_NODE_INDEX_NONE == 0xFFFF); /* is_tip */
RM_NODE_CHECK(ports, RM_PORT_BASE == 0 && RM_PORT_TIP == 1); /* neighbour_event */
/* FAULT_REPORT codes and TELEMETRY.faults bits: the heater's codes and the node's share
 * one space of 16 (fault_bits); the heater skips the node's 8 and 9. */
RM_NODE_CHECK(fault_codes, RM_HEATER_FAULT_SENSOR_STUCK < 16
                               && RM_HEATER_FAULT_DEADLINE < RM_NODE_FAULT_NEIGHBOUR_LOST
                               && RM_HEATER_FAULT_HEATER_POWER > RM_NODE_FAULT_NEIGHBOUR_RESET);
/* send_telemetry: each value fits its field of TELEMETRY.state */
RM_NODE_CHECK(telemetry_state, RM_NODE_IK <= RM_TELEMETRY_STATE_STATE_MASK
                                   && RM_SHAPE_PHASE_DIRECT <= RM_TELEMETRY_STATE_PHASE_MASK);
RM_NODE_CHECK(zero_init, RM_NODE_UNASSIGNED == 0 && RM_SHAPE_PHASE_HOLD == 0);
RM_NODE_CHECK(upload, sizeof(((rm_node_t *)0)->upload.temp_c_q8)
                          == RM_CALIB_MAX_POINTS * sizeof(int16_t));

/*
 * Payloads are read and written in place at the generated wire offsets (rm_msgs.h), not
 * decoded into an rm_msg_t and encoded back: no message struct on the receive path's
 * stack, and the image links only rm_msg_check (the length check), not the generic codec.
 * The layouts the code below relies on beyond the offsets it names:
 */
#define DST_AT 1  /* routed messages: dst u16, */
#define HOPS_AT 3 /* hops u8, */
#define NODE_AT 4 /* and in every reply the replying node's index u16 */
#define POSE_AT 1 /* the IK messages: quat i32[4] then pos i32[3] right after the id */
RM_NODE_CHECK(routed, RM_MSG_PING_DST_AT == DST_AT && RM_MSG_PING_HOPS_AT == HOPS_AT);
RM_NODE_CHECK(reply_node, RM_MSG_PONG_NODE_AT == NODE_AT && RM_MSG_ERROR_NODE_AT == NODE_AT
                              && RM_MSG_VERSION_REPORT_NODE_AT == NODE_AT
                              && RM_MSG_IK_STATUS_NODE_AT == NODE_AT
                              && RM_MSG_TELEMETRY_NODE_AT == NODE_AT
                              && RM_MSG_FAULT_REPORT_NODE_AT == NODE_AT
                              && RM_MSG_CALIB_DATA_NODE_AT == NODE_AT);
RM_NODE_CHECK(pose, RM_MSG_IK_GOAL_QUAT_AT == POSE_AT && RM_MSG_IK_PREFIX_QUAT_AT == POSE_AT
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
/* count_sent: the IK messages are the ids IK_GOAL .. IK_SUFFIX */
RM_NODE_CHECK(ik_ids, RM_MSG_IK_PREFIX == RM_MSG_IK_GOAL + 1
                          && RM_MSG_IK_SUFFIX == RM_MSG_IK_GOAL + 2);
#define RM_NODE_POSE_RUN(t) (offsetof(t, quat_q30) == 0 && offsetof(t, position_q16) == 16)
RM_NODE_CHECK(ik_runs, RM_NODE_POSE_RUN(rm_ik_prefix_msg_t) && RM_NODE_POSE_RUN(rm_ik_suffix_msg_t)
                           && RM_NODE_POSE_RUN(rm_ik_goal_msg_t)
                           && sizeof(rm_ik_pair_t) == 8 && offsetof(rm_ik_pair_t, tau_q16) == 4
                           && RM_ITEM_IK_PAIR_KAPPA_AT == 0 && RM_ITEM_IK_PAIR_TAU_AT == 4);
/* send_small: the one-field neighbour messages (field at byte 1, BOOT's is a u8). */
RM_NODE_CHECK(small, RM_MSG_BOOT_SIZE == 2 && RM_MSG_HEARTBEAT_SIZE == 3
                         && RM_MSG_ENUM_ASSIGN_SIZE == 3 && RM_MSG_ENUM_COUNT_SIZE == 3);
/* send_summary: STATUS_SUMMARY is seven u16/i16 after the id, in enum summary's order. */
RM_NODE_CHECK(summary, RM_MSG_STATUS_SUMMARY_SIZE == 15 && RM_MSG_STATUS_SUMMARY_TOKEN_AT == 1
                           && RM_MSG_STATUS_SUMMARY_NODES_AT == 3
                           && RM_MSG_STATUS_SUMMARY_HEATING_AT == 5
                           && RM_MSG_STATUS_SUMMARY_REACHED_AT == 7
                           && RM_MSG_STATUS_SUMMARY_FAULTED_AT == 9
                           && RM_MSG_STATUS_SUMMARY_TEMP_MIN_AT == 11
                           && RM_MSG_STATUS_SUMMARY_TEMP_MAX_AT == 13);

/* RM_NOINLINE here keeps a handler's frame off the deeper call paths (GCC would merge the
 * frames of the functions it inlines into their caller's) and keeps one copy of code used
 * twice. */

#define IK_SWEEP 0xFFu /* ik_pending: node 0 starts its next forward pass */

static rm_ik_node_t *ik_of(rm_node_t *node)
{
    return (rm_ik_node_t *)(void *)node->ik_storage;
}

static uint32_t now_of(const rm_node_t *node)
{
    return node->hal->now_us(node->hal->context);
}

static uint8_t other_port(uint8_t port)
{
    return port == RM_PORT_BASE ? (uint8_t)RM_PORT_TIP : (uint8_t)RM_PORT_BASE;
}

/* index + 1 == n, in unsigned int: never true while n is unknown (0) or the index is
 * (RM_NODE_INDEX_NONE + 1 is 65536, beyond any n). */
static int is_tip(const rm_node_t *node)
{
    return node->index + 1u == node->n;
}

/* -------------------------------------------------------------------- payload bytes */

/* The heater's state is read from its fields (rm_heater.h documents them): a load each
 * instead of a call to its one-line accessors. */

/* Fields are read and written with rm_msgs.h's rm_get_le16/32 and rm_put_le16/32 (inline:
 * with the constant offsets that is smaller here than a call). A signed field is cast back
 * by the caller (two's complement on the wire). */

/*
 * Runs of int32 members of rm_ik's message structs <-> runs of i32 wire fields. A run is
 * int32 members that sit back to back (quat then position, the pair array: RM_NODE_CHECK
 * ik_runs), stepped through by their bytes (`mem`, 4-aligned), so one loop copies each run.
 */
static RM_NOINLINE void words_in(uint8_t *mem, const uint8_t *wire, unsigned n)
{
    for (; n > 0u; n--, mem += 4, wire += 4) *(int32_t *)(void *)mem = (int32_t)rm_get_le32(wire);
}

static RM_NOINLINE void words_out(uint8_t *wire, const uint8_t *mem, unsigned n)
{
    for (; n > 0u; n--, mem += 4, wire += 4) {
        rm_put_le32(wire, (uint32_t)*(const int32_t *)(const void *)mem);
    }
}

/* The pose run (quat_q30 is each struct's first member) and the pair runs. */
#define POSE_WORDS 7u
#define POSE_IN(s) ((uint8_t *)(void *)(s))
#define POSE_OUT(s) ((const uint8_t *)(const void *)(s))

/* ------------------------------------------------------------------------ sending */

static RM_NOINLINE int queued_for(const rm_node_t *node, uint8_t port)
{
    const rm_node_queued_t *e = node->queue.item;
    for (unsigned n = node->queue.count; n > 0u; n--, e++) {
        if (e->port == port) return 1;
    }
    return 0;
}

/* Offer a payload to the port's link; 1 and counted if it took it, else 0. */
static RM_NOINLINE int link_send(rm_node_t *node, uint8_t port, const uint8_t *payload,
                                      uint16_t len)
{
    uint32_t now_us = now_of(node);
    if (rm_link_send(&node->link[port], payload, len, now_us) != RM_OK) return 0;
    node->stats.tx_messages++;
    node->stats.tx_bytes += len;
    node->last_tx_us[port] = now_us;
    if (payload[0] >= RM_MSG_IK_GOAL && payload[0] <= RM_MSG_IK_SUFFIX) { /* RM_NODE_CHECK ik_ids */
        node->stats.ik_messages++;
        node->stats.ik_bytes += len;
    }
    return 1;
}

/*
 * Hand a payload to the port's link, or queue it behind what the link could not take yet
 * (order per port is kept). A port that never heard from a neighbour gets nothing queued:
 * its window is full of frames nobody will ever ack (the tip's tip port).
 */
static RM_NOINLINE void send_raw(rm_node_t *node, uint8_t port, const uint8_t *payload,
                                      uint16_t len)
{
    rm_node_queue_t *q = &node->queue;
    if (!queued_for(node, port) && link_send(node, port, payload, len)) return;
    if (q->count >= RM_NODE_QUEUE || !node->seen[port] || len > RM_LINK_PAYLOAD_MAX) {
        node->stats.dropped++;
        return;
    }
    rm_node_queued_t *e = &q->item[q->count++];
    memcpy(e->buf, payload, len);
    e->len = (uint8_t)len;
    e->port = port;
}

/* Offer the queued payloads again, oldest first; one the link refuses blocks the later
 * ones of its port (their order), not those of the other port. */
static void flush_queue(rm_node_t *node)
{
    rm_node_queue_t *q = &node->queue;
    rm_node_queued_t *e = q->item;
    unsigned blocked = 0; /* bit per port */
    while (e < q->item + q->count) {
        if (!(blocked & (1u << e->port)) && link_send(node, e->port, e->buf, e->len)) {
            q->count--;
            /* the rest move up */
            memmove(e, e + 1, (size_t)(q->item + q->count - e) * sizeof(*e));
            continue;
        }
        blocked |= 1u << e->port;
        e++;
    }
}

/* The one-field neighbour messages (BOOT's u8 travels as a u16 here: one byte shorter). */
static RM_NOINLINE void send_small(rm_node_t *node, uint8_t port, uint8_t id, uint16_t v)
{
    uint8_t buf[3];
    buf[0] = id;
    rm_put_le16(&buf[1], v);
    send_raw(node, port, buf, id == RM_MSG_BOOT ? RM_MSG_BOOT_SIZE : 3u);
}

/* A routed reply: buf[NODE_AT + 2 .. len) holds the body; the header (id, dst = host,
 * hops 0, this node's index) goes in here. Replies all go out of the base port. */
static RM_NOINLINE void reply(rm_node_t *node, uint8_t *buf, uint8_t id, uint16_t len)
{
    buf[0] = id;
    rm_put_le16(&buf[DST_AT], RM_DST_HOST);
    buf[HOPS_AT] = 0;
    rm_put_le16(&buf[NODE_AT], node->index);
    send_raw(node, RM_PORT_BASE, buf, len);
}

static void reply_error(rm_node_t *node, uint8_t request, int32_t code)
{
    uint8_t buf[RM_MSG_ERROR_SIZE];
    buf[RM_MSG_ERROR_REQUEST_AT] = request;
    buf[RM_MSG_ERROR_CODE_AT] = (uint8_t)code;
    reply(node, buf, RM_MSG_ERROR, sizeof(buf));
}

static void report_fault(rm_node_t *node, uint8_t code, int32_t value)
{
    uint8_t buf[RM_MSG_FAULT_REPORT_SIZE];
    buf[RM_MSG_FAULT_REPORT_CODE_AT] = code;
    rm_put_le32(&buf[RM_MSG_FAULT_REPORT_VALUE_AT], (uint32_t)value);
    reply(node, buf, RM_MSG_FAULT_REPORT, sizeof(buf));
}

/* ------------------------------------------------------------------------- faults */

static void heater_off(rm_node_t *node)
{
    node->phase = RM_SHAPE_PHASE_HOLD;
}

static RM_NOINLINE void ik_finish(rm_node_t *node, uint8_t status)
{
    uint8_t buf[RM_MSG_IK_STATUS_SIZE];
    node->ik_status = status;
    node->state = RM_NODE_READY;
    buf[RM_MSG_IK_STATUS_STATUS_AT] = status;
    rm_put_le16(&buf[RM_MSG_IK_STATUS_SWEEPS_AT], node->ik_sweeps);
    rm_put_le32(&buf[RM_MSG_IK_STATUS_ERROR_AT], node->ik_error_q24);
    reply(node, buf, RM_MSG_IK_STATUS, sizeof(buf));
}

static void ik_abort(rm_node_t *node)
{
    if (node->state == RM_NODE_IK) ik_finish(node, RM_IK_STATUS_ABORTED);
    node->ik_ready = 0;
}

/*
 * A neighbour vanished or restarted: the chain is broken there, so this node stops
 * heating, tells the host (toward the base), tells the nodes beyond it to stop heating
 * (the host can no longer reach them), and node 0 abandons a running solve.
 */
static RM_NOINLINE void neighbour_event(rm_node_t *node, uint8_t port, uint8_t code)
{
    /* the neighbour's index: index - 1 on the base port (0), index + 1 on the tip port (1) */
    uint16_t who = node->index == RM_NODE_INDEX_NONE
                       ? (uint16_t)RM_NODE_INDEX_NONE
                       : (uint16_t)(node->index - 1u + 2u * port);
    node->node_faults |= (uint16_t)(1u << code);
    heater_off(node);
    ik_abort(node);
    report_fault(node, code, who);
    if (port == RM_PORT_BASE && node->seen[RM_PORT_TIP] && !is_tip(node)) {
        static const uint8_t hold[RM_MSG_SHAPE_PHASE_SIZE] = {
            RM_MSG_SHAPE_PHASE, RM_DST_BROADCAST & 0xFFu, RM_DST_BROADCAST >> 8, 0,
            RM_SHAPE_PHASE_HOLD};
        send_raw(node, RM_PORT_TIP, hold, sizeof(hold));
    }
}

/* ---------------------------------------------------------------------- IK passes */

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
    words_in(mem, &p[POSE_AT], POSE_WORDS);
    mem[PASS_COUNT] = count;
    words_in(mem + PASS_PAIRS, &p[count_at + 1u], 2u * count);
}

#define SUFFIX_MAX (RM_MSG_IK_SUFFIX_SIZE + 2 * RM_MSG_IK_SUFFIX_ITEM_SIZE)

/* The struct at `mem` as IK_PREFIX (toward the tip) or IK_SUFFIX (toward the base). Not
 * inlined: its buffer would otherwise sit in ik_forward's frame under the IK step. */
static RM_NOINLINE void send_pass(rm_node_t *node, uint8_t id, const uint8_t *mem)
{
    uint8_t buf[SUFFIX_MAX];
    uint8_t count = mem[PASS_COUNT];
    uint8_t count_at = RM_MSG_IK_PREFIX_COUNT_AT;
    buf[0] = id;
    words_out(&buf[POSE_AT], mem, POSE_WORDS);
    if (id == RM_MSG_IK_SUFFIX) {
        const rm_ik_suffix_msg_t *s = (const rm_ik_suffix_msg_t *)(const void *)mem;
        rm_put_le32(&buf[RM_MSG_IK_SUFFIX_ERROR_AT], s->error_q24);
        rm_put_le16(&buf[RM_MSG_IK_SUFFIX_SWEEP_AT], s->sweep);
        buf[RM_MSG_IK_SUFFIX_FLAGS_AT] = s->done ? 1u : 0u;
        count_at = RM_MSG_IK_SUFFIX_COUNT_AT;
    } else {
        rm_put_le16(&buf[RM_MSG_IK_PREFIX_SWEEP_AT],
                    ((const rm_ik_prefix_msg_t *)(const void *)mem)->sweep);
    }
    buf[count_at] = count;
    words_out(&buf[count_at + 1u], mem + PASS_PAIRS, 2u * count);
    send_raw(node, id == RM_MSG_IK_SUFFIX ? RM_PORT_BASE : RM_PORT_TIP, buf,
             (uint16_t)(count_at + 1u + RM_MSG_IK_SUFFIX_ITEM_SIZE * count));
}

static RM_NOINLINE void send_suffix(rm_node_t *node, uint32_t error_q24, uint8_t done,
                                          uint16_t sweep)
{
    rm_ik_suffix_msg_t s;
    rm_ik_make_suffix(ik_of(node), error_q24, done, sweep, &s);
    send_pass(node, RM_MSG_IK_SUFFIX, POSE_OUT(&s));
}

/*
 * Node 0's verdict after a backward pass of sweep >= 1 (robomat.ik._solve_distributed):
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
        ik_finish(node, RM_IK_STATUS_CONVERGED);
        return 0;
    }
    if (rm_ik_node_stalled(ik_of(node))) {
        ik_finish(node, RM_IK_STATUS_LOCAL_MINIMUM);
        return 0;
    }
    if (node->ik_sweeps >= node->ik_max_sweeps) {
        ik_finish(node, RM_IK_STATUS_MAX_ITERATIONS);
        return 0;
    }
    return 1;
}

/* IK_GOAL `p` (checked): set up this node's IK for it. */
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
    words_in(POSE_IN(&goal), &p[POSE_AT], POSE_WORDS);
    goal.flags = p[RM_MSG_IK_GOAL_FLAGS_AT];
    err = rm_ik_set_goal(ik_of(node), &goal);
    if (err) return err;
    node->ik_ready = 1;
    return RM_OK;
}

static void on_goal(rm_node_t *node, const uint8_t *raw, uint16_t len)
{
    int32_t err;
    if (node->index == 0u && node->state == RM_NODE_IK) {
        reply_error(node, RM_MSG_IK_GOAL, RM_ERR_FULL); /* one solve at a time */
        return;
    }
    err = ik_start(node, raw);
    if (err) {
        node->ik_ready = 0;
        if (node->index == 0u) reply_error(node, RM_MSG_IK_GOAL, err);
        return;
    }
    if (node->index == 0u) {
        node->state = RM_NODE_IK;
        node->ik_status = RM_IK_STATUS_RUNNING;
        node->ik_sweeps = 0;
        node->ik_error_q24 = RM_IK_ERROR_UNMEASURED;
        node->ik_started_us = now_of(node);
    }
    if (!is_tip(node)) {
        send_raw(node, RM_PORT_TIP, raw, len);
    } else if (node->index == 0u) {
        node->ik_pending = IK_SWEEP;
    } else {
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
    if (p) {
        if (!node->ik_ready) return;
        pass_in(POSE_IN(msg), p, RM_MSG_IK_PREFIX_COUNT_AT);
        msg->sweep = rm_get_le16(&p[RM_MSG_IK_PREFIX_SWEEP_AT]);
    }
    for (;;) {
        if (!p) node->ik_sweeps++;
        int32_t rc = rm_ik_on_prefix(ik, p ? msg : 0, msg, &err_q24, &done);
        if (rc < 0) {
            if (!p) ik_finish(node, RM_IK_STATUS_ABORTED);
            return;
        }
        commit_value(node);
        if (rc == 1) { /* pass the prefix on */
            if (!p) msg->sweep = node->ik_sweeps;
            send_pass(node, RM_MSG_IK_PREFIX, POSE_OUT(msg));
            return;
        }
        if (p) { /* the tip: the backward pass starts with the measured error */
            send_suffix(node, err_q24, done, rm_get_le16(&p[RM_MSG_IK_PREFIX_SWEEP_AT]));
            return;
        }
        if (!base_decide(node, err_q24, done)) return;
    }
}

static RM_NOINLINE void on_suffix(rm_node_t *node, const uint8_t *p)
{
    rm_ik_suffix_msg_t s;
    if (!node->ik_ready) return;
    pass_in(POSE_IN(&s), p, RM_MSG_IK_SUFFIX_COUNT_AT);
    s.error_q24 = rm_get_le32(&p[RM_MSG_IK_SUFFIX_ERROR_AT]);
    s.sweep = (uint16_t)rm_get_le16(&p[RM_MSG_IK_SUFFIX_SWEEP_AT]);
    s.done = (uint8_t)(p[RM_MSG_IK_SUFFIX_FLAGS_AT] & 1u);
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

/* ------------------------------------------------------------------ routed requests */

#define CALIB_DATA_MAX (RM_MSG_CALIB_DATA_SIZE \
                        + RM_MSG_CALIB_DATA_MAX_ITEMS * RM_MSG_CALIB_DATA_ITEM_SIZE)

/* CALIB_READ: a chunk of the active table of direction `dir` (checked) as CALIB_DATA. */
static void send_calib_data(rm_node_t *node, uint8_t dir, uint8_t start, uint8_t count)
{
    uint8_t buf[CALIB_DATA_MAX];
    const rm_calib_curve_t *curve = &node->calib.dir[dir];
    uint8_t *item = &buf[RM_MSG_CALIB_DATA_POINTS_AT];
    if (count > RM_MSG_CALIB_DATA_MAX_ITEMS) count = RM_MSG_CALIB_DATA_MAX_ITEMS;
    if (start >= curve->count) count = 0;
    else if (count > curve->count - start) count = (uint8_t)(curve->count - start);
    buf[RM_MSG_CALIB_DATA_DIRECTION_AT] = dir;
    buf[RM_MSG_CALIB_DATA_TOTAL_AT] = curve->count;
    buf[RM_MSG_CALIB_DATA_START_AT] = start;
    buf[RM_MSG_CALIB_DATA_COUNT_AT] = count;
    for (unsigned i = 0; i < count; i++, item += RM_MSG_CALIB_DATA_ITEM_SIZE) {
        rm_put_le16(&item[RM_ITEM_CALIB_POINT_TEMP_C_AT], (uint16_t)curve->temp_c_q8[start + i]);
        rm_put_le32(&item[RM_ITEM_CALIB_POINT_KAPPA_AT],
              (uint32_t)((q16_16_t)curve->kappa_q10[start + i] * 64));
    }
    reply(node, buf, RM_MSG_CALIB_DATA,
          (uint16_t)(RM_MSG_CALIB_DATA_SIZE + RM_MSG_CALIB_DATA_ITEM_SIZE * count));
}

/* The CALIB_* requests (checked). */
static void calib_begin(rm_node_t *node, const uint8_t *p)
{
    rm_node_upload_t *up = &node->upload;
    memset(up, 0, sizeof(*up));
    up->direction = p[RM_MSG_CALIB_BEGIN_DIRECTION_AT];
    up->points = p[RM_MSG_CALIB_BEGIN_POINTS_AT];
    if (up->direction >= RM_CALIB_DIR_COUNT || up->points < 2u
        || up->points > RM_CALIB_MAX_POINTS) {
        up->points = 0; /* nothing open: the commit answers RM_ERR_INVAL */
    }
}

static void calib_points(rm_node_t *node, const uint8_t *p)
{
    rm_node_upload_t *up = &node->upload;
    unsigned at = p[RM_MSG_CALIB_POINTS_START_AT];
    unsigned end = at + p[RM_MSG_CALIB_POINTS_COUNT_AT];
    const uint8_t *item = &p[RM_MSG_CALIB_POINTS_POINTS_AT];
    if (p[RM_MSG_CALIB_POINTS_DIRECTION_AT] != up->direction || end > up->points) {
        up->bad = 1;
        return;
    }
    for (; at < end; at++, item += RM_MSG_CALIB_POINTS_ITEM_SIZE) {
        q16_16_t k = (q16_16_t)rm_get_le32(&item[RM_ITEM_CALIB_POINT_KAPPA_AT]);
        /* Q16.16 -> Q5.10 rounded; beyond +-32 1/m it cannot be valid anyway */
        if (k > (32 << 16) - 64 || k < -(32 << 16)) {
            up->bad = 1;
            continue;
        }
        up->temp_c_q8[at] = (int16_t)rm_get_le16(&item[RM_ITEM_CALIB_POINT_TEMP_C_AT]);
        up->kappa_q10[at] = (int16_t)((k + 32) >> 6);
        up->received |= (uint16_t)(1u << at);
    }
}

/* CALIB_COMMIT: the code its ERROR answers (the upload is closed either way). */
static int32_t calib_commit(rm_node_t *node, const uint8_t *p)
{
    rm_node_upload_t *up = &node->upload;
    int32_t code;
    if (up->points == 0u || p[RM_MSG_CALIB_COMMIT_POINTS_AT] != up->points
        || p[RM_MSG_CALIB_COMMIT_DIRECTION_AT] != up->direction
        || up->received != (uint16_t)((1u << up->points) - 1u)) {
        code = RM_ERR_INVAL;
    } else if (up->bad) {
        code = RM_ERR_RANGE;
    } else {
        code = rm_calib_load(&node->calib, up->direction, up->temp_c_q8, up->kappa_q10,
                             up->points);
    }
    up->points = 0;
    return code;
}

static RM_NOINLINE uint16_t fault_bits(const rm_node_t *node)
{
    uint8_t f = node->heater.fault;
    return (uint16_t)(node->node_faults | (f ? (1u << f) : 0u));
}

static void send_telemetry(rm_node_t *node)
{
    uint8_t buf[RM_MSG_TELEMETRY_SIZE];
    rm_put_le16(&buf[RM_MSG_TELEMETRY_TEMP_C_AT], (uint16_t)node->heater.temp_c_q8);
    buf[RM_MSG_TELEMETRY_KIND_AT] = node->setpoint_kind;
    rm_put_le32(&buf[RM_MSG_TELEMETRY_SETPOINT_AT], (uint32_t)node->setpoint_q16);
    rm_put_le16(&buf[RM_MSG_TELEMETRY_TEMP_TARGET_C_AT], (uint16_t)node->temp_target_c_q8);
    rm_put_le16(&buf[RM_MSG_TELEMETRY_DUTY_AT], (uint16_t)node->duty_q15);
    rm_put_le32(&buf[RM_MSG_TELEMETRY_KAPPA_TARGET_AT], (uint32_t)node->kappa_target_q16);
    rm_put_le16(&buf[RM_MSG_TELEMETRY_FAULTS_AT], fault_bits(node));
    buf[RM_MSG_TELEMETRY_STATE_AT] =
        (uint8_t)(node->state << RM_TELEMETRY_STATE_STATE_SHIFT
                  | node->phase << RM_TELEMETRY_STATE_PHASE_SHIFT
                  | node->reached << RM_TELEMETRY_STATE_REACHED_SHIFT);
    reply(node, buf, RM_MSG_TELEMETRY, sizeof(buf));
}

/* SETPOINT `p` (checked): RM_OK, RM_ERR_INVAL (kind) or RM_ERR_RANGE (temperature). */
static int32_t set_point(rm_node_t *node, const uint8_t *p)
{
    uint8_t kind = p[RM_MSG_SETPOINT_KIND_AT];
    q16_16_t v = (q16_16_t)rm_get_le32(&p[RM_MSG_SETPOINT_VALUE_AT]);
    if (kind > RM_SETPOINT_KIND_TEMP) return RM_ERR_INVAL;
    if (kind == RM_SETPOINT_KIND_TEMP && (v < 0 || (v >> 8) > node->heater.cfg.max_target_c_q8)) {
        return RM_ERR_RANGE;
    }
    node->setpoint_kind = kind;
    node->setpoint_q16 = kind == RM_SETPOINT_KIND_OFF ? 0 : v;
    if (kind == RM_SETPOINT_KIND_KAPPA) node->kappa_target_q16 = v;
    return RM_OK;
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
static void ik_config(rm_node_t *node, const uint8_t *p)
{
    rm_ik_options_t *o = &node->ik_opts;
    node->length_m_q30 = (q2_30_t)rm_get_le32(&p[RM_MSG_IK_CONFIG_LENGTH_AT]);
    node->ik_window = p[RM_MSG_IK_CONFIG_WINDOW_AT];
    node->ik_max_sweeps = (uint16_t)rm_get_le16(&p[RM_MSG_IK_CONFIG_MAX_SWEEPS_AT]);
    o->stall_sweeps = (uint16_t)rm_get_le16(&p[RM_MSG_IK_CONFIG_STALL_SWEEPS_AT]);
    o->local_iterations = p[RM_MSG_IK_CONFIG_LOCAL_ITERATIONS_AT];
    /* theta_max, max_step, damping: a run of 32-bit words both here and on the wire */
    words_in((uint8_t *)(void *)&o->theta_max_rad_q28, &p[RM_MSG_IK_CONFIG_THETA_MAX_AT], 3);
    o->orientation_tolerance_rad_q28 =
        (q4_28_t)rm_get_le32(&p[RM_MSG_IK_CONFIG_ORIENTATION_TOLERANCE_AT]);
    o->position_tolerance_m_q32 = (int64_t)rm_get_le32(&p[RM_MSG_IK_CONFIG_POSITION_TOLERANCE_AT]);
}

/* A routed request `p` (checked) addressed to this node (unicast) or to all. */
static void on_request(rm_node_t *node, const uint8_t *p, int unicast)
{
    uint8_t buf[RM_MSG_VERSION_REPORT_SIZE]; /* the largest of the replies built here */
    int32_t code;
    /* PING and VERSION_REQUEST (ids 1 and 6) ahead of the switch: its jump table then
     * starts at SETPOINT (12), 22 B shorter. */
    if (p[0] == RM_MSG_PING) {
        rm_put_le32(&buf[RM_MSG_PONG_TOKEN_AT], rm_get_le32(&p[RM_MSG_PING_TOKEN_AT]));
        reply(node, buf, RM_MSG_PONG, RM_MSG_PONG_SIZE);
        return;
    }
    if (p[0] == RM_MSG_VERSION_REQUEST) {
        buf[RM_MSG_VERSION_REPORT_MAJOR_AT] = RM_FW_VERSION_MAJOR;
        buf[RM_MSG_VERSION_REPORT_MINOR_AT] = RM_FW_VERSION_MINOR;
        buf[RM_MSG_VERSION_REPORT_PATCH_AT] = RM_FW_VERSION_PATCH;
        rm_put_le32(&buf[RM_MSG_VERSION_REPORT_BUILD_ID_AT], RM_FW_BUILD_ID);
        buf[RM_MSG_VERSION_REPORT_PROTOCOL_AT] = RM_PROTOCOL_VERSION;
        reply(node, buf, RM_MSG_VERSION_REPORT, RM_MSG_VERSION_REPORT_SIZE);
        return;
    }
    switch (p[0]) {
    case RM_MSG_SETPOINT:
        code = set_point(node, p);
        break;
    case RM_MSG_SHAPE_PHASE:
        if (p[RM_MSG_SHAPE_PHASE_PHASE_AT] <= RM_SHAPE_PHASE_DIRECT) {
            node->phase = p[RM_MSG_SHAPE_PHASE_PHASE_AT];
        }
        return;
    case RM_MSG_TELEMETRY_REQUEST:
        send_telemetry(node);
        return;
    case RM_MSG_FAULT_CLEAR:
        code = rm_heater_clear(&node->heater, now_of(node));
        if (code == RM_OK) {
            rm_pid_reset(&node->pid);
            node->node_faults = 0;
            node->fault_reported = 0;
            node->temp_target_c_q8 = 0;
            node->reached = 0;
        }
        break;
    case RM_MSG_IK_CONFIG:
        ik_config(node, p);
        return;
    case RM_MSG_CALIB_BEGIN:
        calib_begin(node, p);
        return;
    case RM_MSG_CALIB_POINTS:
        calib_points(node, p);
        return;
    case RM_MSG_CALIB_COMMIT:
        code = calib_commit(node, p);
        break;
    case RM_MSG_CALIB_READ:
        if (p[RM_MSG_CALIB_READ_DIRECTION_AT] >= RM_CALIB_DIR_COUNT) {
            code = RM_ERR_INVAL;
            break;
        }
        send_calib_data(node, p[RM_MSG_CALIB_READ_DIRECTION_AT], p[RM_MSG_CALIB_READ_START_AT],
                        p[RM_MSG_CALIB_READ_COUNT_AT]);
        return;
    default:
        return; /* replies addressed to a node, or unknown: nothing to do */
    }
    /* SETPOINT, FAULT_CLEAR, CALIB_COMMIT and a bad CALIB_READ answer a unicast request
     * with ERROR(code) */
    if (unicast) reply_error(node, p[0], code);
}

static void forward(rm_node_t *node, uint8_t port, const uint8_t *raw, uint16_t len)
{
    uint8_t buf[RM_LINK_PAYLOAD_MAX];
    memcpy(buf, raw, len);
    if (buf[HOPS_AT] < 0xFFu) buf[HOPS_AT]++;
    node->stats.forwarded++;
    send_raw(node, port, buf, len);
}

/* A routed payload (checked, so len >= 4). */
static void on_routed(rm_node_t *node, uint8_t port, const uint8_t *raw, uint16_t len)
{
    uint16_t dst = (uint16_t)rm_get_le16(&raw[DST_AT]);
    if (dst == RM_DST_HOST) {
        if (port != RM_PORT_TIP) return;
        if (raw[0] == RM_MSG_FAULT_REPORT
            && (raw[RM_MSG_FAULT_REPORT_CODE_AT] == RM_NODE_FAULT_NEIGHBOUR_LOST
                || raw[RM_MSG_FAULT_REPORT_CODE_AT] == RM_NODE_FAULT_NEIGHBOUR_RESET)) {
            /* the chain broke beyond this node: stop heating, node 0 abandons the solve */
            heater_off(node);
            if (node->index == 0u) ik_abort(node);
        }
        forward(node, RM_PORT_BASE, raw, len);
        return;
    }
    if (dst == RM_DST_BROADCAST) {
        on_request(node, raw, 0);
        uint8_t out = other_port(port);
        if (out == RM_PORT_TIP ? !is_tip(node) && node->seen[RM_PORT_TIP]
                               : node->index != 0u) {
            forward(node, out, raw, len);
        }
        return;
    }
    if (node->index == RM_NODE_INDEX_NONE) {
        node->stats.dropped++;
        return;
    }
    if (dst == node->index) {
        on_request(node, raw, 1);
    } else if (dst > node->index) {
        if (!is_tip(node)) forward(node, RM_PORT_TIP, raw, len);
    } else if (node->index != 0u) {
        forward(node, RM_PORT_BASE, raw, len);
    }
}

/* ---------------------------------------------------------------- neighbour messages */

/* STATUS_SUMMARY's fields, in wire order (RM_NODE_CHECK summary). */
enum summary { SUM_TOKEN, SUM_NODES, SUM_HEATING, SUM_REACHED, SUM_FAULTED, SUM_TEMP_MIN,
               SUM_TEMP_MAX, SUM_FIELDS };

/* The summary from the tip side (`in`, checked) or a new one (in = 0, for `token`), with
 * this node added, toward the base. */
static RM_NOINLINE void send_summary(rm_node_t *node, const uint8_t *in, uint16_t token)
{
    uint16_t s[SUM_FIELDS];
    uint8_t buf[RM_MSG_STATUS_SUMMARY_SIZE];
    int16_t t = node->heater.temp_c_q8;
    unsigned heating = node->temp_target_c_q8 > 0;
    uint8_t i;
    if (in) {
        for (i = 0; i < SUM_FIELDS; i++) s[i] = (uint16_t)rm_get_le16(&in[1u + 2u * i]);
    } else {
        for (i = 0; i < SUM_FIELDS; i++) s[i] = 0;
        s[SUM_TOKEN] = token;
        s[SUM_TEMP_MIN] = (uint16_t)t;
        s[SUM_TEMP_MAX] = (uint16_t)t;
    }
    if (t < (int16_t)s[SUM_TEMP_MIN]) s[SUM_TEMP_MIN] = (uint16_t)t;
    if (t > (int16_t)s[SUM_TEMP_MAX]) s[SUM_TEMP_MAX] = (uint16_t)t;
    s[SUM_NODES]++;
    s[SUM_HEATING] = (uint16_t)(s[SUM_HEATING] + heating);
    s[SUM_REACHED] = (uint16_t)(s[SUM_REACHED] + (heating & node->reached));
    s[SUM_FAULTED] = (uint16_t)(s[SUM_FAULTED] + (fault_bits(node) != 0u));
    buf[0] = RM_MSG_STATUS_SUMMARY;
    for (i = 0; i < SUM_FIELDS; i++) rm_put_le16(&buf[1u + 2u * i], s[i]);
    send_raw(node, RM_PORT_BASE, buf, sizeof(buf));
}

/* ENUM_ASSIGN from the base side: take index `index`, pass index + 1 on. Whether this
 * node is the tip is decided in rm_node_tick (tip_port_down), never by a late answer. */
static void on_assign(rm_node_t *node, uint16_t index)
{
    ik_abort(node); /* re-enumeration ends a solve in progress */
    node->index = index;
    node->n = 0;
    node->state = RM_NODE_ASSIGNING;
    node->node_faults = 0;
    send_small(node, RM_PORT_TIP, RM_MSG_ENUM_ASSIGN, (uint16_t)(index + 1u));
}

/*
 * The tip port is known down: nothing valid ever arrived on it and the link's handshake
 * went unanswered RM_NODE_TIP_TRIES times (docs/node.md derives the time), or the
 * neighbour that was there is lost (liveness). A late or lost ENUM_ASSIGN alone never
 * makes a tip: the link retransmits it until it is acked or the neighbour is lost. (The
 * u16 timeout counter wraps after 65536 expiries, 91 h at the 5 s RTO cap; an assignment
 * in the 20 s after a wrap waits for the count to pass RM_NODE_TIP_TRIES again.)
 */
static int tip_port_down(const rm_node_t *node)
{
    const rm_link_t *tip = &node->link[RM_PORT_TIP];
    return node->lost[RM_PORT_TIP]
           || (tip->stats.rx_frames == 0u && tip->stats.timeouts >= RM_NODE_TIP_TRIES);
}

/* Which way each neighbour message travels: RM_MSG_TOWARD_TIP_BITS / _BASE_BITS (rm_facts.h,
 * from each message's "toward" in shared/protocol.json); one bit per id, so ids below 32. */
RM_NODE_CHECK(toward, RM_MSG_STATUS_REQUEST < 32 && RM_MSG_STATUS_SUMMARY < 32);

/* One payload. Not inlined: the IK steps (ik_pending) run only once this frame is gone. */
static RM_NOINLINE void on_payload(rm_node_t *node, uint8_t port,
                                                               const uint8_t *p, uint16_t len)
{
    uint32_t now_us = now_of(node);
    uint8_t was_seen = node->seen[port];
    uint8_t from_base = port == RM_PORT_BASE;
    int32_t routed;
    node->stats.rx_messages++;
    node->stats.rx_bytes += len;
    node->seen[port] = 1;
    node->last_rx_us[port] = now_us;
    node->lost[port] = 0;
    routed = rm_msg_check(p, len); /* 1 routed, 0 neighbour, < 0 not a valid payload */
    if (routed < 0) {
        node->stats.dropped++;
        return;
    }
    if (routed) {
        on_routed(node, port, p, len);
        return;
    }
    /* a neighbour message travelling the other way than its kind does is ignored */
    if ((from_base ? RM_MSG_TOWARD_BASE_BITS : RM_MSG_TOWARD_TIP_BITS) >> p[0] & 1u) return;
    switch (p[0]) {
    case RM_MSG_BOOT:
        if (was_seen) neighbour_event(node, port, RM_NODE_FAULT_NEIGHBOUR_RESET);
        break;
    case RM_MSG_ENUM_ASSIGN:
        on_assign(node, rm_get_le16(&p[RM_MSG_ENUM_ASSIGN_INDEX_AT]));
        break;
    case RM_MSG_ENUM_COUNT:
        node->n = rm_get_le16(&p[RM_MSG_ENUM_COUNT_COUNT_AT]);
        if (node->state == RM_NODE_ASSIGNING) node->state = RM_NODE_READY;
        send_raw(node, RM_PORT_BASE, p, len);
        break;
    case RM_MSG_IK_GOAL:
        on_goal(node, p, len);
        break;
    case RM_MSG_IK_PREFIX:
    case RM_MSG_IK_SUFFIX:
        node->ik_pending = p[0];
        break;
    case RM_MSG_STATUS_REQUEST:
        if (is_tip(node) || !node->seen[RM_PORT_TIP]) {
            send_summary(node, 0, rm_get_le16(&p[RM_MSG_STATUS_REQUEST_TOKEN_AT]));
        } else {
            send_raw(node, RM_PORT_TIP, p, len);
        }
        break;
    case RM_MSG_STATUS_SUMMARY:
        send_summary(node, p, 0);
        break;
    default:
        break; /* HEARTBEAT: its arrival (above) is all it carries */
    }
}

/* The IK step on_payload left for after its return: always its handler's last action, so
 * running it here, with the payload still in the link's buffer, keeps the order. */
static void ik_pending(rm_node_t *node, const uint8_t *p)
{
    uint8_t what = node->ik_pending;
    node->ik_pending = 0;
    if (what == RM_MSG_IK_PREFIX) ik_forward(node, p);
    if (what == RM_MSG_IK_SUFFIX) on_suffix(node, p);
    if (what == IK_SWEEP || node->ik_pending == IK_SWEEP) {
        node->ik_pending = 0;
        ik_forward(node, 0);
    }
}

/* ------------------------------------------------------------------------- public */

int32_t rm_node_init(rm_node_t *node, const rm_hal_t *hal)
{
    rm_heater_config_t hcfg;
    rm_pid_config_t pcfg;
    uint32_t now_us;
    if (node == 0 || hal == 0 || hal->uart_write == 0 || hal->now_us == 0 || hal->adc_read == 0
        || hal->pwm_set == 0) {
        return RM_ERR_INVAL;
    }
    /* A node starts with its heater off, whatever the PWM peripheral held before. */
    hal->pwm_set(hal->context, 0);
    memset(node, 0, sizeof(*node));
    node->hal = hal;
    now_us = hal->now_us(hal->context);
    /* the memset left state UNASSIGNED, phase HOLD, heater target off, BOOT not sent */
    node->index = RM_NODE_INDEX_NONE;
    node->ik_status = RM_IK_STATUS_RUNNING;
    node->ik_window = RM_IK_WINDOW_MAX;
    node->ik_max_sweeps = RM_IK_DEFAULT_MAX_SWEEPS;
    node->ik_error_q24 = RM_IK_ERROR_UNMEASURED;
    rm_ik_options_default(&node->ik_opts);
    /* None of the inits below can fail: the links need only the uart_write checked above,
     * and the heater's and PID's defaults pass their own validation (the property tests in
     * tests/test_heater_safety.py assert it). Were one to fail, the memset's zeros hold:
     * a zero heater config allows no duty and trips STALE at its first update. */
    for (uint8_t port = 0; port < RM_PORT_COUNT; port++) {
        (void)rm_link_init(&node->link[port], hal, port, now_us);
        node->last_rx_us[port] = now_us;
        node->last_tx_us[port] = now_us;
    }
    rm_heater_config_default(&hcfg);
    (void)rm_heater_init(&node->heater, &hcfg, now_us);
    rm_pid_config_default(&pcfg);
    (void)rm_pid_init(&node->pid, &pcfg);
    rm_calib_init(&node->calib);
    return RM_OK;
}

void rm_node_rx(rm_node_t *node, uint8_t port, const uint8_t *data, uint16_t len)
{
    rm_link_t *link;
    uint32_t now_us;
    if (node == 0 || node->hal == 0 || port >= RM_PORT_COUNT || (data == 0 && len != 0u)) return;
    link = &node->link[port];
    now_us = now_of(node);
    for (;;) {
        const uint8_t *p;
        uint16_t used = rm_link_rx(link, data, len, now_us);
        int32_t plen;
        data += used;
        len = (uint16_t)(len - used);
        plen = rm_link_recv(link, &p);
        if (plen > 0) {
            /* Handled in place: the payload stays valid until the next rm_link_rx on this
             * link, and handling only sends (the HAL's uart_write never calls back). */
            on_payload(node, port, p, (uint16_t)plen);
            ik_pending(node, p);
        } else if (len == 0u) {
            break;
        }
    }
    if (link->stats.rx_frames != node->rx_frames_mark[port]) {
        /* any valid frame, an ACK included, shows the neighbour alive (liveness) */
        node->rx_frames_mark[port] = link->stats.rx_frames;
        node->last_rx_us[port] = now_us;
    }
    flush_queue(node);
}

RM_NODE_CHECK(calib_temps, RM_CALIB_TEMP_MIN_C >= 0
                               && RM_CALIB_TEMP_MAX_C <= RM_HEATER_DEFAULT_MAX_TARGET_C);

/* Heater control step: ADC -> safety -> target from the phase -> PID -> duty. */
static void control(rm_node_t *node, uint32_t now_us)
{
    int16_t target = 0;
    const rm_hal_t *hal = node->hal;
    rm_heater_t *h = &node->heater;
    (void)rm_heater_sample(h, hal->adc_read(hal->context), now_us);
    if (node->node_faults == 0u) {
        q16_16_t k = node->kappa_target_q16;
        int positive = node->phase == RM_SHAPE_PHASE_POSITIVE && k > 0;
        int negative = node->phase == RM_SHAPE_PHASE_NEGATIVE && k < 0;
        if (node->setpoint_kind == RM_SETPOINT_KIND_KAPPA && (positive || negative)) {
            int32_t kq10 = (k + 32) >> 6;
            int16_t t = 0;
            if (kq10 > 32767) kq10 = 32767;
            if (kq10 < -32768) kq10 = -32768;
            if (rm_calib_temp_for(&node->calib, (int16_t)kq10, &t) >= 0) target = t;
        } else if (node->phase == RM_SHAPE_PHASE_DIRECT
                   && node->setpoint_kind == RM_SETPOINT_KIND_TEMP) {
            target = (int16_t)(node->setpoint_q16 >> 8);
        }
    }
    /* No clamp to [0, max_target] needed: set_point admits only temperatures in it, and
     * every calibration temperature is (RM_NODE_CHECK calib_temps; the node's heater runs
     * the default config). */
    if (target != node->temp_target_c_q8
        && rm_heater_set_target(h, target, now_us) == RM_OK) {
        node->temp_target_c_q8 = target;
        node->reached = 0;
    }
    int16_t temp = h->temp_c_q8; /* this step's sample */
    q1_15_t duty = rm_pid_update(&node->pid, h->target_c_q8, temp);
    (void)rm_heater_update(h, duty, now_us);
    if (node->temp_target_c_q8 > 0 && temp >= node->temp_target_c_q8 - RM_NODE_REACHED_C_Q8) {
        node->reached = 1;
    }
    uint8_t fault = h->fault;
    if (fault && !node->fault_reported) {
        node->fault_reported = 1;
        report_fault(node, fault,
                     (fault == RM_HEATER_FAULT_SENSOR_OPEN || fault == RM_HEATER_FAULT_SENSOR_SHORT)
                         ? (int32_t)h->adc_counts
                         : (int32_t)temp * 256);
    }
}

/*
 * Lost neighbours: a port that had a neighbour and heard no valid frame (DATA, ACK, NAK,
 * SYN) for RM_NODE_SILENCE_US. Both neighbours send a HEARTBEAT every RM_NODE_HEARTBEAT_US
 * of idle transmit, so a live one is heard from about twenty times per silence (its
 * heartbeats, plus the ACKs of ours): a lossy link has to lose all of them in a row, while
 * a late answer or a few lost frames never count (docs/node.md gives the odds). The base
 * port of an unnumbered node or of node 0 may be the host, which sends no heartbeats.
 */
static void liveness(rm_node_t *node, uint32_t now_us)
{
    for (uint8_t port = 0; port < RM_PORT_COUNT; port++) {
        if (!node->seen[port] || node->lost[port]) continue;
        if (port == RM_PORT_BASE && (node->index == 0u || node->index == RM_NODE_INDEX_NONE)) {
            continue;
        }
        if ((int32_t)(now_us - node->last_rx_us[port]) >= (int32_t)RM_NODE_SILENCE_US) {
            node->lost[port] = 1;
            neighbour_event(node, port, RM_NODE_FAULT_NEIGHBOUR_LOST);
        }
    }
}

void rm_node_tick(rm_node_t *node)
{
    uint32_t now_us;
    if (node == 0 || node->hal == 0) return;
    now_us = now_of(node);
    node->ticks++;
    if (!node->booted) {
        node->booted = 1;
        send_small(node, RM_PORT_BASE, RM_MSG_BOOT, RM_PROTOCOL_VERSION);
        send_small(node, RM_PORT_TIP, RM_MSG_BOOT, RM_PROTOCOL_VERSION);
    }
    for (uint8_t port = 0; port < RM_PORT_COUNT; port++) rm_link_poll(&node->link[port], now_us);
    liveness(node, now_us); /* first: a tip neighbour lost now ends enumeration here */
    if (node->state == RM_NODE_ASSIGNING && tip_port_down(node)) {
        node->n = (uint16_t)(node->index + 1u);
        node->state = RM_NODE_READY;
        send_small(node, RM_PORT_BASE, RM_MSG_ENUM_COUNT, node->n);
    }
    for (uint8_t port = 0; port < RM_PORT_COUNT; port++) {
        if (node->seen[port] && !node->lost[port] && rm_link_in_flight(&node->link[port]) == 0u
            && (int32_t)(now_us - node->last_tx_us[port]) >= (int32_t)RM_NODE_HEARTBEAT_US) {
            send_small(node, port, RM_MSG_HEARTBEAT, node->index);
        }
    }
    if (node->state == RM_NODE_IK) {
        /* A pass pair that never comes back: the link retransmits every frame until it
         * is acked, so only a dead or restarted node keeps it away, and liveness reports
         * that within RM_NODE_SILENCE_US (which aborts the solve at once). This backstop
         * waits that long on top of the pass's own time and of RM_NODE_IK_HOP_RTOS
         * longest retransmission timeouts per node, so a slow lossy link is never the
         * reason to give up. Unsigned: the start is never in the future; the hop count
         * saturates at RM_NODE_IK_HOPS_MAX so the limit fits 32 bits
         * (1e7 + 2e6 + 1000 * 4 * 1e6 us < 2^32). */
        uint32_t hops = node->n < RM_NODE_IK_HOPS_MAX ? node->n : RM_NODE_IK_HOPS_MAX;
        uint32_t limit = RM_NODE_SILENCE_US + RM_NODE_IK_PASS_US
                         + hops * (RM_NODE_IK_HOP_RTOS * RM_LINK_RTO_MAX_US);
        if (now_us - node->ik_started_us >= limit) {
            ik_finish(node, RM_IK_STATUS_ABORTED);
        }
    }
    if (node->control_phase == 0u) {
        node->control_phase = RM_NODE_CONTROL_TICKS;
        control(node, now_us);
    }
    node->control_phase--;
    flush_queue(node);
    node->duty_q15 = rm_heater_pwm_tick(&node->heater, now_us);
    node->hal->pwm_set(node->hal->context, node->duty_q15);
}

q1_15_t rm_node_duty_q15(const rm_node_t *node)
{
    return node->duty_q15;
}

int16_t rm_node_temp_c_q8(const rm_node_t *node)
{
    return node->heater.temp_c_q8;
}
