/* rm_node_route.c - what arrives: routed messages (consumed, forwarded or both) and the
 * neighbour messages by kind (docs/node.md, "Routing"). */
#include "rm_node_internal.h"
#include "rm_node_boot.h"

#include "rm_version.h"

RM_NODE_CHECK(calib_reads,
              RM_MSG_CALIB_STORED_READ_SIZE == RM_MSG_CALIB_READ_SIZE
                  && RM_MSG_CALIB_STORED_READ_DIRECTION_AT == RM_MSG_CALIB_READ_DIRECTION_AT
                  && RM_MSG_CALIB_STORED_READ_START_AT == RM_MSG_CALIB_READ_START_AT
                  && RM_MSG_CALIB_STORED_READ_COUNT_AT == RM_MSG_CALIB_READ_COUNT_AT);

/* A routed request `p` (checked) addressed to this node (unicast) or to all. */
static void on_request(rm_node_t *node, const uint8_t *p, int unicast)
{
    uint8_t buf[RM_MSG_VERSION_REPORT_SIZE]; /* the largest of the replies built here */
    int32_t code;
    switch (p[0]) {
    case RM_MSG_PING:
        rm_put_le32(&buf[RM_MSG_PONG_TOKEN_AT], rm_get_le32(&p[RM_MSG_PING_TOKEN_AT]));
        node_reply(node, buf, RM_MSG_PONG, RM_MSG_PONG_SIZE);
        return;
    case RM_MSG_VERSION_REQUEST:
        buf[RM_MSG_VERSION_REPORT_MAJOR_AT] = RM_FW_VERSION_MAJOR;
        buf[RM_MSG_VERSION_REPORT_MINOR_AT] = RM_FW_VERSION_MINOR;
        buf[RM_MSG_VERSION_REPORT_PATCH_AT] = RM_FW_VERSION_PATCH;
        rm_put_le32(&buf[RM_MSG_VERSION_REPORT_BUILD_ID_AT], RM_FW_BUILD_ID);
        buf[RM_MSG_VERSION_REPORT_PROTOCOL_AT] = RM_PROTOCOL_VERSION;
        node_reply(node, buf, RM_MSG_VERSION_REPORT, RM_MSG_VERSION_REPORT_SIZE);
        return;
    case RM_MSG_SETPOINT:
        code = node_set_point(node, p);
        break;
    case RM_MSG_SHAPE_PHASE:
        if (p[RM_MSG_SHAPE_PHASE_PHASE_AT] <= RM_SHAPE_PHASE_DIRECT) {
            node->phase = p[RM_MSG_SHAPE_PHASE_PHASE_AT];
        }
        return;
    case RM_MSG_TELEMETRY_REQUEST:
        node_send_telemetry(node);
        return;
    case RM_MSG_FAULT_CLEAR:
        code = node_fault_clear(node);
        break;
    case RM_MSG_IK_CONFIG:
        node_ik_config(node, p);
        return;
    case RM_MSG_CALIB_BEGIN:
        node_calib_begin(node, p);
        return;
    case RM_MSG_CALIB_POINTS:
        node_calib_points(node, p);
        return;
    case RM_MSG_CALIB_COMMIT:
        code = node_calib_commit(node, p);
        break;
    case RM_MSG_BOOT_ENTER:
        node_on_boot_enter(node);
        return;
    case RM_MSG_CALIB_READ:
    case RM_MSG_CALIB_STORED_READ: /* the same layout (RM_NODE_CHECK calib_reads) */
        if (p[RM_MSG_CALIB_READ_DIRECTION_AT] >= RM_CALIB_DIR_COUNT) {
            code = RM_ERR_INVAL;
            break;
        }
        node_send_calib_data(node, p[RM_MSG_CALIB_READ_DIRECTION_AT], p[RM_MSG_CALIB_READ_START_AT],
                             p[RM_MSG_CALIB_READ_COUNT_AT], p[0] == RM_MSG_CALIB_STORED_READ);
        return;
    case RM_MSG_CALIB_STORE:
        code = node_calib_store(node, p);
        break;
    case RM_MSG_CALIB_INFO_REQUEST:
        node_send_calib_info(node);
        return;
    default:
        return; /* replies addressed to a node, or unknown: nothing to do */
    }
    /* SETPOINT, FAULT_CLEAR, CALIB_COMMIT, CALIB_STORE and a bad CALIB_READ answer a
     * unicast request with ERROR(code) */
    if (unicast) node_reply_error(node, p[0], code);
}

static void forward(rm_node_t *node, uint8_t port, const uint8_t *raw, uint16_t len)
{
    uint8_t buf[RM_LINK_PAYLOAD_MAX];
    memcpy(buf, raw, len);
    if (buf[HOPS_AT] < 0xFFu) buf[HOPS_AT]++;
    node->stats.forwarded++;
    node_send_raw(node, port, buf, len);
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
            node_heater_off(node);
            if (node->index == 0u) node_ik_abort(node);
        }
        forward(node, RM_PORT_BASE, raw, len);
        return;
    }
    if (dst == RM_DST_BROADCAST) {
        on_request(node, raw, 0);
        uint8_t out = other_port(port);
        if (out == RM_PORT_TIP ? !is_tip(node) && node->seen[RM_PORT_TIP] : node->index != 0u) {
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

/* Which way each neighbour message travels: RM_MSG_TOWARD_TIP_BITS / _BASE_BITS (rm_facts.h,
 * from each message's "toward" in shared/protocol.json); one bit per id of a 64-bit mask, so
 * neighbour ids below 64 (tools/shared_facts.py refuses others). */
RM_NODE_CHECK(toward, RM_MSG_IK_GOAL_PLANAR < 64 && RM_MSG_IK_DONE < 64);

/* One payload. Not inlined: the IK steps (ik_pending) run only once this frame is gone. */
RM_NOINLINE void node_on_payload(rm_node_t *node, uint8_t port, const uint8_t *p, uint16_t len)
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
        if (was_seen) node_neighbour_event(node, port, RM_NODE_FAULT_NEIGHBOUR_RESET);
        break;
    case RM_MSG_ENUM_ASSIGN:
        node_on_assign(node, rm_get_le16(&p[RM_MSG_ENUM_ASSIGN_INDEX_AT]));
        break;
    case RM_MSG_ENUM_COUNT:
        node->n = rm_get_le16(&p[RM_MSG_ENUM_COUNT_COUNT_AT]);
        if (node->state == RM_NODE_ASSIGNING) node->state = RM_NODE_READY;
        node_send_raw(node, RM_PORT_BASE, p, len);
        break;
    case RM_MSG_IK_GOAL:
    case RM_MSG_IK_GOAL_PLANAR:
        node_on_goal(node, p, len);
        break;
    case RM_MSG_IK_PREFIX:
    case RM_MSG_IK_SUFFIX:
    case RM_MSG_IK_PREFIX_PLANAR:
    case RM_MSG_IK_SUFFIX_PLANAR:
    case RM_MSG_IK_FORWARD:
    case RM_MSG_IK_BACKWARD:
    case RM_MSG_IK_FORWARD_PLANAR:
    case RM_MSG_IK_BACKWARD_PLANAR:
    case RM_MSG_IK_DONE:
        node->ik_pending = p[0];
        break;
    case RM_MSG_STATUS_REQUEST:
        if (is_tip(node) || !node->seen[RM_PORT_TIP]) {
            node_send_summary(node, 0, rm_get_le16(&p[RM_MSG_STATUS_REQUEST_TOKEN_AT]));
        } else {
            node_send_raw(node, RM_PORT_TIP, p, len);
        }
        break;
    case RM_MSG_STATUS_SUMMARY:
        node_send_summary(node, p, 0);
        break;
    default:
        break; /* HEARTBEAT: its arrival (above) is all it carries */
    }
}
