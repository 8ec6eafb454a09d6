/*
 * rm_node_internal.h - what the node's files (rm_node*.c) share. Not a contract: rm_node.h is
 * the node's public interface; everything here may change with the files that use it.
 *
 *   rm_node.c         init, the receive loop, the tick
 *   rm_node_send.c    send queue, replies, payload byte helpers
 *   rm_node_route.c   routed messages and neighbour messages by kind
 *   rm_node_chain.c   enumeration, heartbeats, liveness, neighbour events
 *   rm_node_ik.c      the IK passes, IK_CONFIG, the solve's watchdog
 *   rm_node_calib.c   calibration upload and read-back, the persisted record
 *   rm_node_status.c  TELEMETRY and STATUS_SUMMARY
 *   rm_node_heat.c    heater control, SETPOINT, FAULT_CLEAR
 */
#ifndef RM_NODE_INTERNAL_H
#define RM_NODE_INTERNAL_H

#include <stddef.h>
#include <string.h>

#include "rm_err.h"
#include "rm_msgs.h"
#include "rm_node.h"

/* Compile-time checks (a negative array size fails the build). */
#define RM_NODE_CHECK(name, cond) typedef char rm_node_check_##name[(cond) ? 1 : -1]

/*
 * Payloads are read and written in place at the generated wire offsets (rm_msgs.h), not
 * decoded into an rm_msg_t and encoded back: no message struct on the receive path's
 * stack, and the image links only rm_msg_check (the length check), not the generic codec.
 * The layouts the node relies on beyond the offsets it names (checked in rm_node.c):
 */
#define DST_AT 1  /* routed messages: dst u16, */
#define HOPS_AT 3 /* hops u8, */
#define NODE_AT 4 /* and in every reply the replying node's index u16 */
#define POSE_AT 1 /* the IK messages: quat i32[4] then pos i32[3] right after the id */

/* The pose run (quat_q30 is each IK message struct's first member, RM_NODE_CHECK ik_runs). */
#define POSE_WORDS 7u
#define POSE_IN(s) ((uint8_t *)(void *)(s))
#define POSE_OUT(s) ((const uint8_t *)(const void *)(s))

/* RM_NOINLINE on a node function keeps a handler's frame off the deeper call paths (GCC
 * would merge the frames of the functions it inlines into their caller's) and keeps one
 * copy of code used twice. */

#define IK_SWEEP 0xFFu /* node->ik_pending: node 0 starts its next forward pass */

static inline rm_ik_node_t *ik_of(rm_node_t *node)
{
    return (rm_ik_node_t *)(void *)node->ik_storage;
}

static inline uint32_t now_of(const rm_node_t *node)
{
    return node->hal->now_us(node->hal->context);
}

static inline uint8_t other_port(uint8_t port)
{
    return port == RM_PORT_BASE ? (uint8_t)RM_PORT_TIP : (uint8_t)RM_PORT_BASE;
}

/* index + 1 == n, in unsigned int: never true while n is unknown (0) or the index is
 * (RM_NODE_INDEX_NONE + 1 is 65536, beyond any n). */
static inline int is_tip(const rm_node_t *node)
{
    return node->index + 1u == node->n;
}

/* rm_node_send.c */
void node_words_in(uint8_t *mem, const uint8_t *wire, unsigned n);
void node_words_out(uint8_t *wire, const uint8_t *mem, unsigned n);
void node_send_raw(rm_node_t *node, uint8_t port, const uint8_t *payload, uint16_t len);
void node_flush_queue(rm_node_t *node);
void node_send_small(rm_node_t *node, uint8_t port, uint8_t id, uint16_t v);
void node_reply(rm_node_t *node, uint8_t *buf, uint8_t id, uint16_t len);
void node_reply_error(rm_node_t *node, uint8_t request, int32_t code);
void node_report_fault(rm_node_t *node, uint8_t code, int32_t value);

/* rm_node_route.c */
void node_on_payload(rm_node_t *node, uint8_t port, const uint8_t *p, uint16_t len);

/* rm_node_chain.c */
void node_neighbour_event(rm_node_t *node, uint8_t port, uint8_t code);
void node_on_assign(rm_node_t *node, uint16_t index);
void node_enumerate(rm_node_t *node);
void node_liveness(rm_node_t *node, uint32_t now_us);
void node_heartbeats(rm_node_t *node, uint32_t now_us);

/* rm_node_ik.c */
void node_ik_finish(rm_node_t *node, uint8_t status);
void node_ik_abort(rm_node_t *node);
void node_on_goal(rm_node_t *node, const uint8_t *raw, uint16_t len);
void node_ik_pending(rm_node_t *node, const uint8_t *p);
void node_ik_config(rm_node_t *node, const uint8_t *p);
void node_ik_watchdog(rm_node_t *node, uint32_t now_us);

/* rm_node_calib.c */
void node_send_calib_data(rm_node_t *node, uint8_t dir, uint8_t start, uint8_t count, int stored);
void node_calib_begin(rm_node_t *node, const uint8_t *p);
void node_calib_points(rm_node_t *node, const uint8_t *p);
int32_t node_calib_commit(rm_node_t *node, const uint8_t *p);
int32_t node_calib_store(rm_node_t *node, const uint8_t *p);
void node_send_calib_info(rm_node_t *node);

/* rm_node_status.c */
void node_send_telemetry(rm_node_t *node);
void node_send_summary(rm_node_t *node, const uint8_t *in, uint16_t token);

/* rm_node_heat.c */
void node_heater_off(rm_node_t *node);
int32_t node_set_point(rm_node_t *node, const uint8_t *p);
int32_t node_fault_clear(rm_node_t *node);
void node_control(rm_node_t *node, uint32_t now_us);

#endif
