/* rm_node_heat.c - the node's heater control: SETPOINT, FAULT_CLEAR and the control step
 * (ADC -> safety -> target -> PID -> duty; docs/node.md, "Heater control"). */
#include "rm_node_internal.h"

void node_heater_off(rm_node_t *node)
{
    node->phase = RM_SHAPE_PHASE_HOLD;
}

/* SETPOINT `p` (checked): RM_OK, RM_ERR_INVAL (kind) or RM_ERR_RANGE (temperature). */
int32_t node_set_point(rm_node_t *node, const uint8_t *p)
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

/* FAULT_CLEAR: the heater's latch (RM_ERR_FAULT while its cause persists), then the node's
 * own faults and the PID, so heating starts afresh. */
int32_t node_fault_clear(rm_node_t *node)
{
    int32_t code = rm_heater_clear(&node->heater, now_of(node));
    if (code == RM_OK) {
        rm_pid_reset(&node->pid);
        node->node_faults = 0;
        node->fault_reported = 0;
        node->temp_target_c_q8 = 0;
        node->reached = 0;
    }
    return code;
}

RM_NODE_CHECK(calib_temps,
              RM_CALIB_TEMP_MIN_C >= 0 && RM_CALIB_TEMP_MAX_C <= RM_HEATER_DEFAULT_MAX_TARGET_C);

/* Heater control step: ADC -> safety -> target from the phase -> PID -> duty. */
void node_control(rm_node_t *node, uint32_t now_us)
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
    if (target != node->temp_target_c_q8 && rm_heater_set_target(h, target, now_us) == RM_OK) {
        node->temp_target_c_q8 = target;
        node->reached = 0;
    }
    int16_t temp = rm_heater_temp_c_q8(h); /* this step's sample */
    q1_15_t duty = rm_pid_update(&node->pid, rm_heater_target_c_q8(h), temp);
    (void)rm_heater_update(h, duty, now_us);
    if (node->temp_target_c_q8 > 0 && temp >= node->temp_target_c_q8 - RM_NODE_REACHED_C_Q8) {
        node->reached = 1;
    }
    uint8_t fault = rm_heater_fault(h);
    if (fault && !node->fault_reported) {
        node->fault_reported = 1;
        node_report_fault(
            node, fault,
            (fault == RM_HEATER_FAULT_SENSOR_OPEN || fault == RM_HEATER_FAULT_SENSOR_SHORT)
                ? (int32_t)rm_heater_adc_counts(h)
                : (int32_t)temp * 256);
    }
}
