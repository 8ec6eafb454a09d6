/*
 * rm_pid.h - the element heater's PID controller in fixed point (Marlin's scheme).
 *
 * u = Kp e + I - D, with
 *   e  = target - T                         (setpoint error, from Q8 C temperatures)
 *   I += Ki e  per sample, clamped to [0, duty_max] and frozen while the output is
 *        saturated in the direction e pushes it (conditional integration: no windup)
 *   D  = Kd * lowpass(T[k] - T[k-1])        (derivative on the measurement, so a setpoint
 *        step gives no kick; first-order low-pass because one ADC count is ~0.04 C at
 *        60 C and the raw difference per sample is mostly 0 or one count)
 * and the output clamped to [0, duty_max_q15] (the element's 1 W power limit). Outside a
 * functional band around the target the controller is bang-bang: full allowed power below
 * target - band, off above target + band; the integral restarts from 0 when the error
 * re-enters the band (as Marlin's PID_FUNCTIONAL_RANGE). A target <= 0 means "heater off".
 *
 * Sampling: call rm_pid_update once per sample period (the gains are per sample; the
 * defaults assume RM_PID_DEFAULT_PERIOD_US = 0.5 s: the element's time constant is ~10
 * minutes, so 2 Hz is ample, and a slower loop leaves the derivative filter usable).
 *
 * Formats (all fields named by their format):
 *   temperatures  int16 Q8 C (see rm_ntc.h)
 *   kp_q24        duty fraction per C, Q8.24 (range +-128 /C, resolution 6e-8)
 *   ki_q24        duty fraction per C per sample (= Kp * dt / Ti), Q8.24
 *   kd_q24        duty fraction per (C per sample) (= Kp * Td / dt), Q8.24
 *   d_alpha_q15   derivative low-pass coefficient per sample, dt / (Tf + dt), Q1.15 in
 *                 (0, 1): 32767 means no filtering
 *   internal terms are duty fractions in Q8.24; the output is a Q1.15 PWM duty.
 * Overflow: every intermediate saturates (rm_fix.h); errors beyond +-127.99 C saturate.
 * A Cortex-M0 step costs a few 32x32->64 multiplies (libgcc __aeabi_lmul) and no division.
 */
#ifndef RM_PID_H
#define RM_PID_H

#include <stdint.h>

#include "rm_fix.h"

/* cffi:begin */
/* 12 V rail switched by a logic-level MOSFET into the ~60 ohm nichrome: 2.4 W at 100 %
 * duty, so the paper's 1 W is a duty of 1/2.4 = 0.41667 -> 13653 in Q1.15. */
#define RM_PID_DUTY_MAX_1W_Q15 13653
#define RM_PID_DEFAULT_PERIOD_US 500000

typedef struct rm_pid_config {
    int32_t kp_q24;
    int32_t ki_q24;
    int32_t kd_q24;
    int16_t d_alpha_q15;
    int16_t duty_max_q15; /* power limit: output clamp, 0..Q1_15_MAX */
    int16_t band_c_q8;    /* functional band half-width (Q8 C); <= 0: PID everywhere */
} rm_pid_config_t;

typedef struct rm_pid {
    /* Small fields first: Thumb-1 reaches bytes only within 31 bytes of the pointer. */
    uint8_t primed;  /* last_temp_c_q8 holds a sample */
    uint8_t in_band; /* last update ran the PID (not bang-bang or off) */
    int16_t last_temp_c_q8;
    rm_pid_config_t cfg;
    int32_t i_duty_q24; /* integral term, in [0, duty_max] */
    int32_t rate_c_q24; /* low-passed measurement change per sample, Q8.24 C */
    int32_t p_duty_q24; /* last terms, for telemetry and tests */
    int32_t d_duty_q24;
} rm_pid_t;

/*
 * Defaults for this element (docs/heater.md): Kp = 0.1 duty/C, Ti = 240 s, Td = 20 s,
 * Tf = 10 s, dt = 0.5 s, 1 W power limit, band 8 C.
 */
void rm_pid_config_default(rm_pid_config_t *cfg);

/* Validate `cfg` (gains >= 0, alpha in 1..32767, duty_max in 0..32767) and reset the
 * state. RM_OK or RM_ERR_INVAL (pid left untouched). */
int32_t rm_pid_init(rm_pid_t *pid, const rm_pid_config_t *cfg);

/* Forget the integral and the derivative history (e.g. after a fault was cleared). */
void rm_pid_reset(rm_pid_t *pid);

/*
 * One sample: setpoint `target_c_q8` (<= 0: off), measurement `temp_c_q8`. Returns the
 * duty to request in Q1.15, always within [0, cfg.duty_max_q15].
 */
q1_15_t rm_pid_update(rm_pid_t *pid, int16_t target_c_q8, int16_t temp_c_q8);
/* cffi:end */

#endif
