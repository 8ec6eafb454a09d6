/* rm_plant: one step of robomat.sim.plant.BeamPlant and its ADC reading, for the host only.
 *
 * An operation-for-operation C mirror of BeamPlant.step (the thermal step with the
 * neighbours frozen, the crystallisation lag, the log-space modulus sigmoid, the frozen
 * curvature of the growing crystalline PCL, the moment balance with its smooth bend limit,
 * the exponential relaxation) and of BeamPlant.adc_counts without injected sensor faults
 * (the NTC divider of adc_ratio_from_temperature, the noise, floor and clamp). Each
 * expression keeps the association and order of the numpy code it mirrors; the numpy code
 * is the reference and tests/test_plant_c.py holds the two together. What differs is libm's
 * exp/tanh/atanh against numpy's SIMD ones (the last bit at most).
 *
 * This is not firmware: it uses double and libm and lives apart from firmware/core/. No
 * allocation and no mutable statics: the state arrays are the plant's own (numpy) arrays,
 * updated in place through the pointers of rm_plant_t.
 */
#ifndef RM_PLANT_H
#define RM_PLANT_H

#include <stddef.h>
#include <stdint.h>

/* cffi:begin */
enum {
    RM_PLANT_OK = 0,
    RM_PLANT_EDUTY = -1 /* a board's PWM duty is negative (outside 0..1 as a fraction) */
};

/* The plant's arrays (n doubles each) and constants, all in SI units. */
typedef struct {
    int n; /* elements */
    /* state, read and written in place */
    double *temp_c;       /* element temperatures T_i */
    double *temp_eff_c;   /* the temperature the modulus follows (lagged) */
    double *kappa_per_m;  /* curvatures */
    double *e_p_pa;       /* modulus of the crystalline PCL */
    double *frozen_per_m; /* its natural (frozen-in, uncapped) curvature */
    double *power_w;      /* heater power: rm_plant_step reads it, rm_plant_couple writes it */
    /* per element, read only */
    const double *thermal_decay;   /* exp(-dt G_i / C_i) of this step's dt */
    const double *ambient_w;       /* G_ambient,i T_ambient */
    const double *g_total_w_per_k; /* G_i: loss to the air plus the ribs */
    const double *mid_c;           /* softening midpoint with the element's offset */
    const double *gain_pos;        /* kappa_lin * E per newton, bending toward +x */
    const double *gain_neg;        /* the same toward -x */
    /* constants */
    double rib_conductance_w_per_k;
    double ambient_c; /* the base mount's temperature */
    double crystallisation_lag_k;
    double sigmoid_scale_per_k; /* 0.5 / softening width (tanh form of the sigmoid) */
    double ln_e_span;           /* ln E_hi - ln E_lo */
    double ln_e_lo;
    double ln_e_ref; /* ln E(60 C): the melt plateau */
    double e_c_pa;   /* E(60 C): casing, foam, liquid PCL */
    double bend_limit_per_m;
    double inv_bend_limit_m; /* 1 / bend limit, as the reference computes it */
    double tanh_max;         /* |kappa / limit| is clamped to this before atanh */
    double tiny_pa;          /* the divisor floor of the frozen-curvature mix */
    double relax_exponent;
    double full_power_w; /* heater power at 100 % duty */
    /* the NTC divider (robomat.reference.thermistor's part) */
    double kelvin;
    double inv_t25_per_k; /* 1 / (T25 + KELVIN), as the reference computes it */
    double beta_k;
    double r25_ohm;
    double pullup_ohm;
    double adc_full_scale; /* 2^bits */
} rm_plant_t;

/* Where n boards keep their heater duty (int16_t Q15), running flag (uint8_t) and ADC
 * code (uint16_t): the address of element 0's field and the stride in bytes. */
typedef struct {
    uintptr_t pwm_addr;
    ptrdiff_t pwm_stride;
    uintptr_t running_addr;
    ptrdiff_t running_stride;
    uintptr_t adc_addr;
    ptrdiff_t adc_stride;
} rm_plant_boards_t;

/* BeamPlant.step after its power = duty * V^2 / R: advance by the dt that thermal_decay
 * was computed for, with power_w as the heater powers. tension_net_n = F_pos - F_neg;
 * relax_offset = relax_exponent * ln_e_ref + ln(dt / tau_hot), computed by the caller. */
void rm_plant_step(const rm_plant_t *plant, double tension_net_n, double relax_offset);

/* BeamPlant.adc_counts without sensor faults: noise holds n draws (NULL: no noise). */
void rm_plant_adc_counts(const rm_plant_t *plant, const double *noise, int64_t *counts_out);

/* One coupling step: every board's duty (0 for a board not running) as the heater power,
 * rm_plant_step, then every element's ADC code (rm_plant_adc_counts, clamped to 0..4095)
 * into its board. RM_PLANT_EDUTY (and nothing changed) when a running board's duty is
 * negative. */
int rm_plant_couple(const rm_plant_t *plant, const rm_plant_boards_t *boards, double tension_net_n,
                    double relax_offset, const double *noise);
/* cffi:end */

#endif
