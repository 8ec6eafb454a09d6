/*
 * rm_heater.h - heater safety of one element (Marlin's thermal protection, Klipper's
 * raw ADC limits and max_duration, and two plausibility checks beyond them: the power the
 * reading can account for, and a reading that never moves). The reasoning behind every
 * default is in docs/heater.md; the 1 W cap is what makes minute-scale timeouts acceptable
 * here (the element cannot get more than ~50 K above ambient even with the sensor off it).
 *
 * Flow (main loop, once per control period, RM_PID_DEFAULT_PERIOD_US = 0.5 s):
 *
 *     rm_heater_sample(&h, hal->adc_read(ctx), now_us);           // raw limits, MAXTEMP
 *     duty = rm_pid_update(&pid, rm_heater_target_c_q8(&h), rm_heater_temp_c_q8(&h));
 *     duty = rm_heater_update(&h, duty, now_us);   // stale, watch, runaway, power, stuck
 *
 * and from the PWM timer's interrupt (or the node tick), every period of the PWM:
 *
 *     hal->pwm_set(ctx, rm_heater_pwm_tick(&h, now_us));          // refresh deadline
 *
 * Faults: any fault forces the duty to 0 at once (the tick returns 0 from the moment the
 * fault is latched) and LATCHES: rm_heater_clear() is the only way out, and it succeeds
 * only when the cause is gone (a fresh sample, in the raw limits, below MAXTEMP). A clear
 * also sets the target to 0 (off): heating resumes only on a new setpoint, and the caller
 * should rm_pid_reset() its controller.
 *
 * Time: microseconds from a free-running uint32 counter (rm_hal_t.now_us), wrapping every
 * 71.6 min; all comparisons use the signed difference (int32_t)(a - b), valid for
 * intervals below 2^31 us (35.8 min): every period in the config must be below that
 * (rm_heater_init rejects larger ones), and rm_heater_update must run at least once per
 * 35 minutes (the stale check and the refresh deadline fire long before).
 *
 * Temperatures are int16 Q8 C (rm_ntc.h); duties Q1.15. Overflow: temperature arithmetic
 * is done in int32 from int16 values and cannot overflow; the watch's demanded temperature
 * (reading + increase) is only formed below target - increase, so it fits int16; requested
 * duties outside [0, duty_max] are clamped. The power check (rm_heater.c,
 * rm_heater_power_implausible) stays in int32 without saturating, because every operand
 * is bounded by the config's validated fields: the averaged duty (<= 32767) times
 * full_power (<= 32767) is below 2^30, the power (< 2^15 W Q8) times r_th (< 2^15) below
 * 2^30, the rise credit (T - Tavg <= 65535, times heat_tau <= 4096) below 2^28 and
 * saturated at 128 K, and (Tavg - ambient + credit) (|.| < 2^17) times the margin (<= 1024)
 * below 2^27.
 *
 * Concurrency: rm_heater_pwm_tick (timer ISR) only reads the struct and writes the one
 * byte `deadline_tripped`; every other function runs in the main loop. Reads of aligned
 * 16/32-bit fields are atomic on the Cortex-M0, so the ISR never sees a torn value.
 */
#ifndef RM_HEATER_H
#define RM_HEATER_H

#include <stdint.h>

#include "rm_facts.h"
#include "rm_fix.h"

/* cffi:begin */

/* Thermal-runaway state machine (Marlin's TRState). */
enum rm_heater_tr_state {
    RM_HEATER_TR_INACTIVE = 0,      /* target off */
    RM_HEATER_TR_FIRST_HEATING = 1, /* new target, not yet reached: the watch guards it */
    RM_HEATER_TR_STABLE = 2         /* reached once: the runaway timer guards it */
};

/* The fault codes (enum rm_heater_fault) and the defaults (RM_HEATER_DEFAULT_*) are shared
 * facts: rm_facts.h, generated from shared/facts.json. */

/* The longest period a config may set (the timers compare signed 32-bit differences). */
#define RM_HEATER_PERIOD_MAX_US 2147483647
/* The power check's averages of the applied duty and of the reading: exponential, over 2^6
 * updates (32 s at the 0.5 s control period, which heat_tau's ">> 5" assumes), so the PID's
 * sample-to-sample ripple and the ADC's noise do not count. */
#define RM_HEATER_POWER_AVG_SHIFT 6

typedef struct rm_heater_config {
    int16_t maxtemp_c_q8;        /* at or above: MAXTEMP fault */
    int16_t max_target_c_q8;     /* setpoints above are rejected (RM_ERR_RANGE) */
    int16_t watch_increase_c_q8; /* rise demanded per watch period after a new setpoint */
    int16_t hysteresis_c_q8;     /* runaway timer re-armed while T >= target - this */
    int16_t duty_max_q15;        /* power limit enforced here too (defence in depth) */
    uint32_t watch_period_us;
    uint32_t runaway_period_us;
    uint32_t stale_us;        /* a sample older than this at an update: STALE */
    uint32_t max_duration_us; /* no update for longer: the tick forces 0, DEADLINE */
    /* Power plausibility (HEATER_POWER): the element's steady state is
     * T = ambient + P * r_th, so a reading T needs about (T - ambient) / r_th of power, plus
     * C dT/dt while it rises. In the runaway check's band (T >= target - hysteresis), a
     * 32 s average P of the applied power with
     *     P * r_th > power_margin * ((Tavg - ambient) + heat_tau * max(0, T - Tavg) / 32 s)
     * for power_us latches the fault (Tavg: the reading's 32 s average; for a first-order
     * element, T - Tavg is 32 s times its rise rate, and heat_tau = r_th C). */
    int16_t ambient_c_q8;    /* ambient estimate (Q8 C): the coldest one specified */
    int16_t r_th_c_per_w_q8; /* thermal resistance to ambient (Q8 K/W), 1..127.99 */
    int16_t full_power_w_q8; /* heater power at 100 % duty (Q8 W), 1..127.99 */
    int16_t power_margin_q8; /* plausible up to this times the model's need (Q8), 1..4 */
    int16_t stuck_duty_q15;  /* "drives hard": duty at or above this (Q1.15), > 0 */
    uint16_t heat_tau_s;     /* r_th C of the heaviest element (s), 0..4096: credits
                                  * a rising reading with the power its heat capacity takes */
    uint32_t power_us;       /* implausible power sustained this long: HEATER_POWER */
    uint32_t stuck_us;       /* ADC code unchanged this long while driving hard: STUCK */
} rm_heater_config_t;

typedef struct rm_heater {
    /* Bytes first: Thumb-1 reaches byte fields only within 31 bytes of the pointer. */
    uint8_t fault;    /* enum rm_heater_fault, latched */
    uint8_t tr_state; /* enum rm_heater_tr_state */
    uint8_t watch_armed;
    uint8_t watch_pending; /* new setpoint: start the watch at the next update */
    uint8_t has_sample;
    uint8_t deadline_tripped; /* written by rm_heater_pwm_tick only (and cleared by clear) */
    int16_t temp_c_q8;        /* last sample's temperature (meaningless if not in limits) */
    int16_t target_c_q8;      /* 0: off */
    int16_t watch_temp_c_q8;  /* temperature the watch demands by watch_deadline_us */
    uint16_t adc_counts;      /* last raw sample */
    int16_t duty_q15;         /* duty allowed by the last update (the tick applies it) */
    rm_heater_config_t cfg;
    uint32_t last_sample_us;
    uint32_t last_update_us;
    uint32_t watch_deadline_us;
    uint32_t runaway_deadline_us;
    int32_t duty_avg_q23;    /* average applied duty, Q1.15 << 8 (0..32767 << 8) */
    int32_t temp_avg_c_q16;  /* average reading, Q8 C << 8 (same 32 s average) */
    uint32_t power_since_us; /* the power has been implausible since (re-armed otherwise) */
    uint32_t stuck_since_us; /* the ADC code or a light duty was last seen then */
} rm_heater_t;

void rm_heater_config_default(rm_heater_config_t *cfg);

/* Validate `cfg` (periods in 1..2^31-1 us, maxtemp > max_target > 0, increase and
 * hysteresis > 0, duty_max in 0..32767, r_th and full_power > 0, power_margin in
 * 1.0..4.0, stuck_duty > 0, heat_tau <= 4096 s) and start with the heater off, no fault, and the
 * stale/deadline clocks running from `now_us`. RM_OK or RM_ERR_INVAL (h untouched). */
int32_t rm_heater_init(rm_heater_t *h, const rm_heater_config_t *cfg, uint32_t now_us);

/* New setpoint (Q8 C; 0 = off). RM_ERR_RANGE outside [0, max_target], RM_ERR_FAULT while a
 * fault is latched (the target is then left unchanged). A changed target restarts the
 * runaway state machine and, at the next rm_heater_update (so from a fresh sample), the
 * watch, if the element is then more than watch_increase + hysteresis below the target. */
int32_t rm_heater_set_target(rm_heater_t *h, int16_t target_c_q8, uint32_t now_us);

/* Record a raw ADC sample taken at `now_us`: converts it, and latches SENSOR_OPEN,
 * SENSOR_SHORT or MAXTEMP at once. Returns the latched fault (0 if none). */
int32_t rm_heater_sample(rm_heater_t *h, uint16_t adc_counts, uint32_t now_us);

/* The control loop's step: runs the stale, watch, runaway, power and stuck checks, then
 * returns (and stores for the tick) the duty to apply: `duty_request_q15` clamped to
 * [0, duty_max], or 0 when off or faulted. Also re-arms the refresh deadline. */
q1_15_t rm_heater_update(rm_heater_t *h, q1_15_t duty_request_q15, uint32_t now_us);

/* PWM timer side: the duty to apply now; 0 if faulted or if the last update is more than
 * max_duration_us old (then also flags the DEADLINE fault, latched at the next update). */
q1_15_t rm_heater_pwm_tick(rm_heater_t *h, uint32_t now_us);

/* Clear a latched fault if its cause is gone: RM_OK (also when no fault was latched) or
 * RM_ERR_FAULT (fault kept). The cause is gone when the last sample is fresh (within
 * stale_us), inside the raw limits and below maxtemp. */
int32_t rm_heater_clear(rm_heater_t *h, uint32_t now_us);

uint8_t rm_heater_fault(const rm_heater_t *h);
int16_t rm_heater_temp_c_q8(const rm_heater_t *h);
int16_t rm_heater_target_c_q8(const rm_heater_t *h);
/* The last sample's raw ADC code (what a sensor fault reports). */
uint16_t rm_heater_adc_counts(const rm_heater_t *h);
/* cffi:end */

#endif
