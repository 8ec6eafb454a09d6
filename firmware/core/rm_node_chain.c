/* rm_node_chain.c - the node's place in the chain: enumeration (ENUM_ASSIGN, ENUM_COUNT,
 * the tip decision), heartbeats and liveness (docs/node.md, "Enumeration", "Liveness"). */
#include "rm_node_internal.h"

/*
 * A neighbour vanished or restarted: the chain is broken there, so this node stops
 * heating, tells the host (toward the base), tells the nodes beyond it to stop heating
 * (the host can no longer reach them), and node 0 abandons a running solve.
 */
RM_NOINLINE void node_neighbour_event(rm_node_t *node, uint8_t port, uint8_t code)
{
    /* the neighbour's index: index - 1 on the base port (0), index + 1 on the tip port (1) */
    uint16_t who = node->index == RM_NODE_INDEX_NONE ? (uint16_t)RM_NODE_INDEX_NONE
                                                     : (uint16_t)(node->index - 1u + 2u * port);
    node->node_faults |= (uint16_t)(1u << code);
    node_heater_off(node);
    node_ik_abort(node);
    node_report_fault(node, code, who);
    if (port == RM_PORT_BASE && node->seen[RM_PORT_TIP] && !is_tip(node)) {
        static const uint8_t hold[RM_MSG_SHAPE_PHASE_SIZE] = {
            RM_MSG_SHAPE_PHASE, RM_DST_BROADCAST & 0xFFu, RM_DST_BROADCAST >> 8, 0,
            RM_SHAPE_PHASE_HOLD};
        node_send_raw(node, RM_PORT_TIP, hold, sizeof(hold));
    }
}

/* ENUM_ASSIGN from the base side: take index `index`, pass index + 1 on. Whether this
 * node is the tip is decided in rm_node_tick (tip_port_down), never by a late answer. */
void node_on_assign(rm_node_t *node, uint16_t index)
{
    node_ik_abort(node); /* re-enumeration ends a solve in progress */
    node->index = index;
    node->n = 0;
    node->state = RM_NODE_ASSIGNING;
    node->node_faults = 0;
    node_send_small(node, RM_PORT_TIP, RM_MSG_ENUM_ASSIGN, (uint16_t)(index + 1u));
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

/* An ASSIGNING node whose tip port is known down is the tip: it answers ENUM_COUNT. */
void node_enumerate(rm_node_t *node)
{
    if (node->state == RM_NODE_ASSIGNING && tip_port_down(node)) {
        node->n = (uint16_t)(node->index + 1u);
        node->state = RM_NODE_READY;
        node_send_small(node, RM_PORT_BASE, RM_MSG_ENUM_COUNT, node->n);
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
void node_liveness(rm_node_t *node, uint32_t now_us)
{
    for (uint8_t port = 0; port < RM_PORT_COUNT; port++) {
        if (!node->seen[port] || node->lost[port]) continue;
        if (port == RM_PORT_BASE && (node->index == 0u || node->index == RM_NODE_INDEX_NONE)) {
            continue;
        }
        if ((int32_t)(now_us - node->last_rx_us[port]) >= (int32_t)RM_NODE_SILENCE_US) {
            node->lost[port] = 1;
            node_neighbour_event(node, port, RM_NODE_FAULT_NEIGHBOUR_LOST);
        }
    }
}

/* A HEARTBEAT on each port with a live neighbour after RM_NODE_HEARTBEAT_US of idle
 * transmit (nothing in flight), so the neighbour's liveness hears from this node. */
void node_heartbeats(rm_node_t *node, uint32_t now_us)
{
    for (uint8_t port = 0; port < RM_PORT_COUNT; port++) {
        if (node->seen[port] && !node->lost[port] && rm_link_in_flight(&node->link[port]) == 0u
            && (int32_t)(now_us - node->last_tx_us[port]) >= (int32_t)RM_NODE_HEARTBEAT_US) {
            node_send_small(node, port, RM_MSG_HEARTBEAT, node->index);
        }
    }
}
