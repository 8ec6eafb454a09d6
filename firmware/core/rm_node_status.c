/* rm_node_status.c - what the node reports of itself: TELEMETRY and its share of
 * STATUS_SUMMARY (docs/node.md, "Telemetry and status"). */
#include "rm_node_internal.h"

/* send_summary: STATUS_SUMMARY is seven u16/i16 after the id, in enum summary's order. */
RM_NODE_CHECK(summary,
              RM_MSG_STATUS_SUMMARY_SIZE == 15 && RM_MSG_STATUS_SUMMARY_TOKEN_AT == 1
                  && RM_MSG_STATUS_SUMMARY_NODES_AT == 3 && RM_MSG_STATUS_SUMMARY_HEATING_AT == 5
                  && RM_MSG_STATUS_SUMMARY_REACHED_AT == 7 && RM_MSG_STATUS_SUMMARY_FAULTED_AT == 9
                  && RM_MSG_STATUS_SUMMARY_TEMP_MIN_AT == 11
                  && RM_MSG_STATUS_SUMMARY_TEMP_MAX_AT == 13);

static RM_NOINLINE uint16_t fault_bits(const rm_node_t *node)
{
    uint8_t f = rm_heater_fault(&node->heater);
    return (uint16_t)(node->node_faults | (f ? (1u << f) : 0u));
}

void node_send_telemetry(rm_node_t *node)
{
    uint8_t buf[RM_MSG_TELEMETRY_SIZE];
    rm_put_le16(&buf[RM_MSG_TELEMETRY_TEMP_C_AT], (uint16_t)rm_heater_temp_c_q8(&node->heater));
    buf[RM_MSG_TELEMETRY_KIND_AT] = node->setpoint_kind;
    rm_put_le32(&buf[RM_MSG_TELEMETRY_SETPOINT_AT], (uint32_t)node->setpoint_q16);
    rm_put_le16(&buf[RM_MSG_TELEMETRY_TEMP_TARGET_C_AT], (uint16_t)node->temp_target_c_q8);
    rm_put_le16(&buf[RM_MSG_TELEMETRY_DUTY_AT], (uint16_t)node->duty_q15);
    rm_put_le32(&buf[RM_MSG_TELEMETRY_KAPPA_TARGET_AT], (uint32_t)node->kappa_target_q16);
    rm_put_le16(&buf[RM_MSG_TELEMETRY_FAULTS_AT], fault_bits(node));
    buf[RM_MSG_TELEMETRY_STATE_AT] = (uint8_t)(node->state << RM_TELEMETRY_STATE_STATE_SHIFT
                                               | node->phase << RM_TELEMETRY_STATE_PHASE_SHIFT
                                               | node->reached << RM_TELEMETRY_STATE_REACHED_SHIFT);
    node_reply(node, buf, RM_MSG_TELEMETRY, sizeof(buf));
}

/* STATUS_SUMMARY's fields, in wire order (RM_NODE_CHECK summary). */
enum summary {
    SUM_TOKEN,
    SUM_NODES,
    SUM_HEATING,
    SUM_REACHED,
    SUM_FAULTED,
    SUM_TEMP_MIN,
    SUM_TEMP_MAX,
    SUM_FIELDS
};

/* The summary from the tip side (`in`, checked) or a new one (in = 0, for `token`), with
 * this node added, toward the base. */
RM_NOINLINE void node_send_summary(rm_node_t *node, const uint8_t *in, uint16_t token)
{
    uint16_t s[SUM_FIELDS];
    uint8_t buf[RM_MSG_STATUS_SUMMARY_SIZE];
    int16_t t = rm_heater_temp_c_q8(&node->heater);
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
    node_send_raw(node, RM_PORT_BASE, buf, sizeof(buf));
}
