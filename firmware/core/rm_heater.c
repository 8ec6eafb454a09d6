/* rm_heater.c - see rm_heater.h and docs/heater.md. */
#include "rm_heater.h"

#include "rm_err.h"
#include "rm_ntc.h"
#include "rm_pid.h"

#define RM_HEATER_C_Q8(c) ((int16_t)((c) * 256))

/* Wrap-safe "a is at or after b" for uint32 microsecond stamps less than 2^31 apart. */
static int rm_heater_reached(uint32_t now_us, uint32_t deadline_us)
{
    return (int32_t)(now_us - deadline_us) >= 0;
}

static int32_t rm_heater_elapsed_us(uint32_t now_us, uint32_t then_us)
{
    return (int32_t)(now_us - then_us);
}

void rm_heater_config_default(rm_heater_config_t *cfg)
{
    /* One struct copy from flash: smaller than sixteen stores of constants. */
    static const rm_heater_config_t defaults = {
        RM_HEATER_C_Q8(RM_HEATER_DEFAULT_MAXTEMP_C),
        RM_HEATER_C_Q8(RM_HEATER_DEFAULT_MAX_TARGET_C),
        RM_HEATER_C_Q8(RM_HEATER_DEFAULT_WATCH_INCREASE_C),
        RM_HEATER_C_Q8(RM_HEATER_DEFAULT_HYSTERESIS_C),
        RM_PID_DUTY_MAX_1W_Q15,
        RM_HEATER_DEFAULT_WATCH_PERIOD_US,
        RM_HEATER_DEFAULT_RUNAWAY_PERIOD_US,
        RM_HEATER_DEFAULT_STALE_US,
        RM_HEATER_DEFAULT_MAX_DURATION_US,
        RM_HEATER_DEFAULT_AMBIENT_C_Q8,
        RM_HEATER_DEFAULT_R_TH_C_PER_W_Q8,
        RM_HEATER_DEFAULT_FULL_POWER_W_Q8,
        RM_HEATER_DEFAULT_POWER_MARGIN_Q8,
        RM_HEATER_DEFAULT_STUCK_DUTY_Q15,
        RM_HEATER_DEFAULT_HEAT_TAU_S,
        RM_HEATER_DEFAULT_POWER_US,
        RM_HEATER_DEFAULT_STUCK_US,
    };
    *cfg = defaults;
}

static int rm_heater_period_ok(uint32_t period_us)
{
    return period_us >= 1u && period_us <= (uint32_t)RM_HEATER_PERIOD_MAX_US;
}

int32_t rm_heater_init(rm_heater_t *h, const rm_heater_config_t *cfg, uint32_t now_us)
{
    if (!rm_heater_period_ok(cfg->watch_period_us) || !rm_heater_period_ok(cfg->runaway_period_us)
        || !rm_heater_period_ok(cfg->stale_us) || !rm_heater_period_ok(cfg->max_duration_us)
        || !rm_heater_period_ok(cfg->power_us) || !rm_heater_period_ok(cfg->stuck_us)) {
        return RM_ERR_INVAL;
    }
    if (cfg->max_target_c_q8 <= 0 || cfg->maxtemp_c_q8 <= cfg->max_target_c_q8
        || cfg->watch_increase_c_q8 <= 0 || cfg->hysteresis_c_q8 <= 0 || cfg->duty_max_q15 < 0) {
        return RM_ERR_INVAL;
    }
    if (cfg->r_th_c_per_w_q8 <= 0 || cfg->full_power_w_q8 <= 0 || cfg->power_margin_q8 < 256
        || cfg->power_margin_q8 > 1024 || cfg->stuck_duty_q15 <= 0 || cfg->heat_tau_s > 4096) {
        return RM_ERR_INVAL;
    }
    h->cfg = *cfg;
    h->last_sample_us = now_us;
    h->last_update_us = now_us;
    h->watch_deadline_us = now_us;
    h->runaway_deadline_us = now_us;
    h->power_since_us = now_us;
    h->stuck_since_us = now_us;
    h->duty_avg_q23 = 0;
    h->temp_avg_c_q16 = 0;
    h->temp_c_q8 = 0;
    h->target_c_q8 = 0;
    h->watch_temp_c_q8 = 0;
    h->adc_counts = 0;
    h->duty_q15 = 0;
    h->fault = RM_HEATER_FAULT_NONE;
    h->tr_state = RM_HEATER_TR_INACTIVE;
    h->watch_armed = 0;
    h->watch_pending = 0;
    h->has_sample = 0;
    h->deadline_tripped = 0;
    return RM_OK;
}

static void rm_heater_trip(rm_heater_t *h, uint8_t fault)
{
    if (h->fault == RM_HEATER_FAULT_NONE) h->fault = fault; /* the first cause is reported */
    h->duty_q15 = 0;
    h->watch_armed = 0;
    h->watch_pending = 0;
}

/* Marlin's start_watching_heater: arm only when far enough below the target that a full
 * watch_increase is possible without reaching the runaway band. */
static void rm_heater_start_watch(rm_heater_t *h, uint32_t now_us)
{
    int32_t margin = (int32_t)h->cfg.watch_increase_c_q8 + h->cfg.hysteresis_c_q8;
    h->watch_armed = 0;
    if (!h->has_sample) return; /* (a target is set: check_target runs only then) */
    if ((int32_t)h->temp_c_q8 < (int32_t)h->target_c_q8 - margin) {
        h->watch_temp_c_q8 = (int16_t)((int32_t)h->temp_c_q8 + h->cfg.watch_increase_c_q8);
        h->watch_deadline_us = now_us + h->cfg.watch_period_us;
        h->watch_armed = 1;
    }
}

int32_t rm_heater_set_target(rm_heater_t *h, int16_t target_c_q8, uint32_t now_us)
{
    if (target_c_q8 < 0 || target_c_q8 > h->cfg.max_target_c_q8) return RM_ERR_RANGE;
    if (h->fault != RM_HEATER_FAULT_NONE) return RM_ERR_FAULT;
    if (target_c_q8 == h->target_c_q8) return RM_OK;
    h->target_c_q8 = target_c_q8;
    h->tr_state = target_c_q8 > 0 ? RM_HEATER_TR_FIRST_HEATING : RM_HEATER_TR_INACTIVE;
    h->watch_armed = 0;
    h->watch_pending = 1;
    (void)now_us; /* the watch's clock starts at the next update, with its sample */
    return RM_OK;
}

/* The fault the last sample shows by itself: the raw limits first, then MAXTEMP. */
static uint8_t rm_heater_sample_fault(const rm_heater_t *h)
{
    int32_t status = rm_ntc_check(h->adc_counts);
    if (status == RM_NTC_OPEN) return RM_HEATER_FAULT_SENSOR_OPEN;
    if (status == RM_NTC_SHORTED) return RM_HEATER_FAULT_SENSOR_SHORT;
    if (h->temp_c_q8 >= h->cfg.maxtemp_c_q8) return RM_HEATER_FAULT_MAXTEMP;
    return RM_HEATER_FAULT_NONE;
}

int32_t rm_heater_sample(rm_heater_t *h, uint16_t adc_counts, uint32_t now_us)
{
    uint8_t fault;
    /* A sensor in contact with a heated element moves by a count within seconds (the ADC's
     * own noise is a count or more): the stuck timer runs from the last change. */
    if (!h->has_sample || adc_counts != h->adc_counts) h->stuck_since_us = now_us;
    h->adc_counts = adc_counts;
    h->temp_c_q8 = rm_ntc_temp_c_q8(adc_counts);
    /* the reading's average starts at the first reading (* 256: no << of a negative) */
    if (!h->has_sample) h->temp_avg_c_q16 = (int32_t)h->temp_c_q8 * 256;
    h->last_sample_us = now_us;
    h->has_sample = 1;
    fault = rm_heater_sample_fault(h);
    if (fault != RM_HEATER_FAULT_NONE) rm_heater_trip(h, fault);
    return h->fault;
}

static int rm_heater_sample_fresh(const rm_heater_t *h, uint32_t now_us)
{
    return h->has_sample
           && rm_heater_elapsed_us(now_us, h->last_sample_us) <= (int32_t)h->cfg.stale_us;
}

static void rm_heater_check_target(rm_heater_t *h, uint32_t now_us)
{
    int32_t temp = h->temp_c_q8;
    int32_t target = h->target_c_q8;

    if (h->watch_pending && h->has_sample) { /* a setpoint before the first sample waits */
        h->watch_pending = 0;
        rm_heater_start_watch(h, now_us);
    }
    if (h->watch_armed && rm_heater_reached(now_us, h->watch_deadline_us)) {
        if (temp < h->watch_temp_c_q8) {
            rm_heater_trip(h, RM_HEATER_FAULT_WATCH);
            return;
        }
        rm_heater_start_watch(h, now_us); /* rose enough: demand the next increase */
    }
    if (h->tr_state == RM_HEATER_TR_FIRST_HEATING) {
        /* Marlin leaves first heating unguarded once the watch has stopped re-arming (within
         * 5 C of the target); re-arming whenever the reading is far below again closes
         * that gap (e.g. the sensor falls off just short of a barely reachable target). */
        if (!h->watch_armed && !h->watch_pending) rm_heater_start_watch(h, now_us);
        if (temp < target) return;
        h->tr_state = RM_HEATER_TR_STABLE;
    }
    /* STABLE here: with a target set the state is FIRST_HEATING (returned above until the
     * target is reached) or STABLE; only set_target and clear change either. */
    if (temp >= target - h->cfg.hysteresis_c_q8) {
        h->runaway_deadline_us = now_us + h->cfg.runaway_period_us;
    } else if (rm_heater_reached(now_us, h->runaway_deadline_us)) {
        rm_heater_trip(h, RM_HEATER_FAULT_RUNAWAY);
    }
}

/*
 * The power model: is the averaged applied power implausibly high for the reading? For a
 * first-order element, C dT/dt = P - (T - ambient) / r_th, and the same 32 s average of
 * both sides gives r_th Pavg = (Tavg - ambient) + r_th C (T - Tavg) / 32 s exactly (the
 * derivative of an average is (T - Tavg) / its time constant). So the power P (W Q8) =
 * avg duty (Q1.15) * full_power (W Q8) >> 15 would account for P r_th (K Q8, >> 8 of the
 * Q16 product); implausible when that exceeds margin (Q8) times the steady rise
 * (Tavg - ambient) plus the credit of a rising reading, heat_tau (s) * (T - Tavg) >> 5
 * (the 32 s = 2^5 s average), K Q8. Only a rising reading earns credit: while it falls the
 * steady term alone is the larger bound. Ranges: rm_heater.h (int32, the credit saturated
 * at 128 K); a reading below the ambient estimate makes any positive power implausible.
 */
static int rm_heater_power_implausible(const rm_heater_t *h)
{
    int32_t power_w_q8 = ((h->duty_avg_q23 >> 8) * (int32_t)h->cfg.full_power_w_q8) >> 15;
    int32_t rise_c_q8 = (power_w_q8 * (int32_t)h->cfg.r_th_c_per_w_q8) >> 8;
    int32_t avg_c_q8 = h->temp_avg_c_q16 >> 8;
    int32_t rising_c_q8 = (int32_t)h->temp_c_q8 - avg_c_q8;
    int32_t credit_c_q8 = rising_c_q8 > 0 ? (rising_c_q8 * (int32_t)h->cfg.heat_tau_s) >> 5 : 0;
    int32_t over_c_q8;
    if (credit_c_q8 > 32767) credit_c_q8 = 32767;
    over_c_q8 = avg_c_q8 - (int32_t)h->cfg.ambient_c_q8 + credit_c_q8;
    return rise_c_q8 > ((over_c_q8 * (int32_t)h->cfg.power_margin_q8) >> 8);
}

/* HEATER_POWER: only with the reading near the target (at or above target - hysteresis,
 * the runaway check's band), where the PID holds it and the power is the steady state's;
 * further below, the heat capacity takes most of the power, and the watch guards that.
 * Not only in the stable state: a PID may approach the target from below for minutes. */
static void rm_heater_check_power(rm_heater_t *h, uint32_t now_us)
{
    int32_t band_c_q8 = (int32_t)h->target_c_q8 - h->cfg.hysteresis_c_q8;
    if (h->target_c_q8 <= 0 || (int32_t)h->temp_c_q8 < band_c_q8
        || !rm_heater_power_implausible(h)) {
        h->power_since_us = now_us;
    } else if (rm_heater_elapsed_us(now_us, h->power_since_us) >= (int32_t)h->cfg.power_us) {
        rm_heater_trip(h, RM_HEATER_FAULT_HEATER_POWER);
    }
}

q1_15_t rm_heater_update(rm_heater_t *h, q1_15_t duty_request_q15, uint32_t now_us)
{
    q1_15_t duty = duty_request_q15;

    /* The average of the duty applied since the last update (0..32767 << 8: the step
     * (x - avg) >> 6 keeps it in range, no overflow). */
    h->duty_avg_q23 += (((int32_t)h->duty_q15 << 8) - h->duty_avg_q23) >> RM_HEATER_POWER_AVG_SHIFT;
    h->temp_avg_c_q16 +=
        ((int32_t)h->temp_c_q8 * 256 - h->temp_avg_c_q16) >> RM_HEATER_POWER_AVG_SHIFT;

    if (h->deadline_tripped) rm_heater_trip(h, RM_HEATER_FAULT_DEADLINE);
    /* Before the first sample last_sample_us is the init time: a grace of stale_us. */
    if (h->fault == RM_HEATER_FAULT_NONE
        && rm_heater_elapsed_us(now_us, h->last_sample_us) > (int32_t)h->cfg.stale_us) {
        rm_heater_trip(h, RM_HEATER_FAULT_SENSOR_STALE);
    }
    if (h->fault == RM_HEATER_FAULT_NONE && h->target_c_q8 > 0) rm_heater_check_target(h, now_us);
    if (h->fault == RM_HEATER_FAULT_NONE) rm_heater_check_power(h, now_us);

    if (duty < 0) duty = 0;
    if (duty > h->cfg.duty_max_q15) duty = h->cfg.duty_max_q15;
    if (h->fault != RM_HEATER_FAULT_NONE || h->target_c_q8 <= 0 || !h->has_sample) duty = 0;
    /* SENSOR_STUCK: driving hard, the element's temperature (and the ADC's noise) must move
     * the code; a light duty (or none) re-arms the timer. */
    if (duty < h->cfg.stuck_duty_q15) {
        h->stuck_since_us = now_us;
    } else if (rm_heater_elapsed_us(now_us, h->stuck_since_us) >= (int32_t)h->cfg.stuck_us) {
        rm_heater_trip(h, RM_HEATER_FAULT_SENSOR_STUCK);
        duty = 0;
    }
    /* The duty first, then the stamp: an ISR in between applies the new duty with the old
     * stamp, which is at worst one update early for the deadline, never late. */
    h->duty_q15 = duty;
    h->last_update_us = now_us;
    return duty;
}

q1_15_t rm_heater_pwm_tick(rm_heater_t *h, uint32_t now_us)
{
    if (h->fault != RM_HEATER_FAULT_NONE || h->deadline_tripped) return 0;
    if (rm_heater_elapsed_us(now_us, h->last_update_us) > (int32_t)h->cfg.max_duration_us) {
        h->deadline_tripped = 1;
        return 0;
    }
    return h->duty_q15;
}

int32_t rm_heater_clear(rm_heater_t *h, uint32_t now_us)
{
    if (h->fault == RM_HEATER_FAULT_NONE && !h->deadline_tripped) return RM_OK;
    if (!rm_heater_sample_fresh(h, now_us) || rm_heater_sample_fault(h) != RM_HEATER_FAULT_NONE) {
        return RM_ERR_FAULT;
    }
    h->fault = RM_HEATER_FAULT_NONE;
    h->deadline_tripped = 0;
    h->target_c_q8 = 0;
    h->tr_state = RM_HEATER_TR_INACTIVE;
    h->watch_armed = 0;
    h->watch_pending = 0;
    h->duty_q15 = 0;
    h->last_update_us = now_us;
    h->power_since_us = now_us;
    h->stuck_since_us = now_us;
    return RM_OK;
}

uint8_t rm_heater_fault(const rm_heater_t *h)
{
    return h->fault;
}

int16_t rm_heater_temp_c_q8(const rm_heater_t *h)
{
    return h->temp_c_q8;
}

int16_t rm_heater_target_c_q8(const rm_heater_t *h)
{
    return h->target_c_q8;
}

uint16_t rm_heater_adc_counts(const rm_heater_t *h)
{
    return h->adc_counts;
}
