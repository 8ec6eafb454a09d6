/* rm_node.c - the element's main loop (contract in rm_node.h, message flow in docs/node.md):
 * init, the receive loop and the tick; the node's concerns live in rm_node_*.c. */
#include "rm_node_internal.h"

#include "rm_store.h"

/* The cffi block spells these sizes as numbers. */
RM_NODE_CHECK(ik, sizeof(rm_ik_node_t) <= sizeof(((rm_node_t *)0)->ik_storage));
RM_NODE_CHECK(queue,
              sizeof(((rm_node_t *)0)->queue.item) == RM_NODE_QUEUE * sizeof(rm_node_queued_t)
                  && sizeof(((rm_node_queued_t *)0)->buf) == RM_LINK_PAYLOAD_MAX);
RM_NODE_CHECK(index_none, RM_NODE_INDEX_NONE == 0xFFFF);     /* is_tip */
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
RM_NODE_CHECK(upload,
              sizeof(((rm_node_t *)0)->upload.temp_c_q8) == RM_CALIB_MAX_POINTS * sizeof(int16_t));
RM_NODE_CHECK(routed, RM_MSG_PING_DST_AT == DST_AT && RM_MSG_PING_HOPS_AT == HOPS_AT);
RM_NODE_CHECK(reply_node,
              RM_MSG_PONG_NODE_AT == NODE_AT && RM_MSG_ERROR_NODE_AT == NODE_AT
                  && RM_MSG_VERSION_REPORT_NODE_AT == NODE_AT && RM_MSG_IK_STATUS_NODE_AT == NODE_AT
                  && RM_MSG_TELEMETRY_NODE_AT == NODE_AT && RM_MSG_FAULT_REPORT_NODE_AT == NODE_AT
                  && RM_MSG_CALIB_DATA_NODE_AT == NODE_AT && RM_MSG_CALIB_INFO_NODE_AT == NODE_AT);
/* node_send_small: the neighbour messages of one u16 field at byte 1 */
RM_NODE_CHECK(small, RM_MSG_HEARTBEAT_SIZE == 3 && RM_MSG_ENUM_ASSIGN_SIZE == 3
                         && RM_MSG_ENUM_COUNT_SIZE == 3);

int32_t rm_node_init(rm_node_t *node, const rm_hal_t *hal)
{
    rm_heater_config_t hcfg;
    rm_pid_config_t pcfg;
    uint32_t now_us;
    int32_t err;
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
    for (uint8_t port = 0; port < RM_PORT_COUNT; port++) {
        err = rm_link_init(&node->link[port], hal, port, now_us);
        if (err) return err;
        node->last_rx_us[port] = now_us;
        node->last_tx_us[port] = now_us;
    }
    rm_heater_config_default(&hcfg);
    err = rm_heater_init(&node->heater, &hcfg, now_us);
    if (err) return err;
    rm_pid_config_default(&pcfg);
    err = rm_pid_init(&node->pid, &pcfg);
    if (err) return err;
    rm_calib_init(&node->calib);
    /* The persisted tables, if any (docs/node.md, "Persisted calibration"). Tolerated: no
     * store, no valid record or a record this firmware rejects all leave the node as a
     * fresh one, waiting for an upload; CALIB_INFO tells the host which it is. */
    (void)rm_store_load(hal, &node->calib);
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
            node_on_payload(node, port, p, (uint16_t)plen);
            node_ik_pending(node, p);
        } else if (len == 0u) {
            break;
        }
    }
    if (link->stats.rx_frames != node->rx_frames_mark[port]) {
        /* any valid frame, an ACK included, shows the neighbour alive (liveness) */
        node->rx_frames_mark[port] = link->stats.rx_frames;
        node->last_rx_us[port] = now_us;
    }
    node_flush_queue(node);
}

void rm_node_tick(rm_node_t *node)
{
    uint32_t now_us;
    if (node == 0 || node->hal == 0) return;
    now_us = now_of(node);
    node->ticks++;
    if (!node->booted) {
        node->booted = 1;
        uint8_t boot[RM_MSG_BOOT_SIZE];
        boot[0] = RM_MSG_BOOT;
        boot[RM_MSG_BOOT_PROTOCOL_AT] = RM_PROTOCOL_VERSION;
        node_send_raw(node, RM_PORT_BASE, boot, sizeof(boot));
        node_send_raw(node, RM_PORT_TIP, boot, sizeof(boot));
    }
    for (uint8_t port = 0; port < RM_PORT_COUNT; port++) rm_link_poll(&node->link[port], now_us);
    node_liveness(node, now_us); /* first: a tip neighbour lost now ends enumeration here */
    node_enumerate(node);
    node_heartbeats(node, now_us);
    if (node->state == RM_NODE_IK) node_ik_watchdog(node, now_us);
    if (node->control_phase == 0u) {
        node->control_phase = RM_NODE_CONTROL_TICKS;
        node_control(node, now_us);
    }
    node->control_phase--;
    node_flush_queue(node);
    node->duty_q15 = rm_heater_pwm_tick(&node->heater, now_us);
    node->hal->pwm_set(node->hal->context, node->duty_q15);
}

q1_15_t rm_node_duty_q15(const rm_node_t *node)
{
    return node->duty_q15;
}

int16_t rm_node_temp_c_q8(const rm_node_t *node)
{
    return rm_heater_temp_c_q8(&node->heater);
}
