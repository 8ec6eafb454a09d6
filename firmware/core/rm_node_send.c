/* rm_node_send.c - the node's sending side: the per-port send queue, replies to the host
 * and the payload byte helpers (docs/node.md, "Sending"). */
#include "rm_node_internal.h"

/* Fields are read and written with rm_msgs.h's rm_get_le16/32 and rm_put_le16/32 (inline:
 * with the constant offsets that is smaller here than a call). A signed field is cast back
 * by the caller (two's complement on the wire). */

/*
 * Runs of int32 members of rm_ik's message structs <-> runs of i32 wire fields. A run is
 * int32 members that sit back to back (quat then position, the pair array: RM_NODE_CHECK
 * ik_runs), stepped through by their bytes (`mem`, 4-aligned), so one loop copies each run.
 */
RM_NOINLINE void node_words_in(uint8_t *mem, const uint8_t *wire, unsigned n)
{
    for (; n > 0u; n--, mem += 4, wire += 4) *(int32_t *)(void *)mem = (int32_t)rm_get_le32(wire);
}

RM_NOINLINE void node_words_out(uint8_t *wire, const uint8_t *mem, unsigned n)
{
    for (; n > 0u; n--, mem += 4, wire += 4) {
        rm_put_le32(wire, (uint32_t)*(const int32_t *)(const void *)mem);
    }
}

/* link_send counts the IK traffic: every form of the goal and of both schedules' passes,
 * RM_MSG_IK_BITS (rm_facts.h; neighbour messages, so ids below 64: rm_node_route.c). */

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
    if (payload[0] < 64u && (RM_MSG_IK_BITS >> payload[0] & 1u)) {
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
RM_NOINLINE void node_send_raw(rm_node_t *node, uint8_t port, const uint8_t *payload, uint16_t len)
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
void node_flush_queue(rm_node_t *node)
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

/* The neighbour messages of one u16 field: ENUM_ASSIGN, ENUM_COUNT, HEARTBEAT. */
RM_NOINLINE void node_send_small(rm_node_t *node, uint8_t port, uint8_t id, uint16_t v)
{
    uint8_t buf[3];
    buf[0] = id;
    rm_put_le16(&buf[1], v);
    node_send_raw(node, port, buf, sizeof(buf));
}

/* A routed reply: buf[NODE_AT + 2 .. len) holds the body; the header (id, dst = host,
 * hops 0, this node's index) goes in here. Replies all go out of the base port. */
RM_NOINLINE void node_reply(rm_node_t *node, uint8_t *buf, uint8_t id, uint16_t len)
{
    buf[0] = id;
    rm_put_le16(&buf[DST_AT], RM_DST_HOST);
    buf[HOPS_AT] = 0;
    rm_put_le16(&buf[NODE_AT], node->index);
    node_send_raw(node, RM_PORT_BASE, buf, len);
}

void node_reply_error(rm_node_t *node, uint8_t request, int32_t code)
{
    uint8_t buf[RM_MSG_ERROR_SIZE];
    buf[RM_MSG_ERROR_REQUEST_AT] = request;
    buf[RM_MSG_ERROR_CODE_AT] = (uint8_t)code;
    node_reply(node, buf, RM_MSG_ERROR, sizeof(buf));
}

void node_report_fault(rm_node_t *node, uint8_t code, int32_t value)
{
    uint8_t buf[RM_MSG_FAULT_REPORT_SIZE];
    buf[RM_MSG_FAULT_REPORT_CODE_AT] = code;
    rm_put_le32(&buf[RM_MSG_FAULT_REPORT_VALUE_AT], (uint32_t)value);
    node_reply(node, buf, RM_MSG_FAULT_REPORT, sizeof(buf));
}
