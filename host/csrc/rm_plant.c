/* rm_plant: BeamPlant.step and BeamPlant.adc_counts in C (see rm_plant.h).
 *
 * Every expression below is written in the association and order of the numpy code of
 * robomat/sim/plant.py that it mirrors (quoted beside it), so that the two differ only where
 * libm's exp, tanh and atanh differ from numpy's. The file is compiled with
 * -ffp-contract=off besides -std=c99: a fused multiply-add would round differently.
 */
#include "rm_plant.h"

#include <math.h>
#include <string.h>

/* np.maximum / np.minimum of two numbers that are not NaN (none here is). */
static double max_d(double a, double b)
{
    return a > b ? a : b;
}
static double min_d(double a, double b)
{
    return a < b ? a : b;
}

void rm_plant_step(const rm_plant_t *p, double tension_net_n, double relax_offset)
{
    const double lim = p->bend_limit_per_m;
    /* _moment_term: no tendon moment is the scalar 0.0, else net * gain (pos or neg) */
    const double *gain = tension_net_n > 0.0 ? p->gain_pos : p->gain_neg;
    /* the old temperature of element i - 1: the thermal step freezes the neighbours */
    double prev_c = 0.0;
    for (int i = 0; i < p->n; i++) {
        const double old_c = p->temp_c[i];
        double nb, steady, temp, eff, s, ln_e, e_total, e_p, raw, k_qs, rate, moment;
        /* nb[0] = 0; nb[1:] = T[:-1]; nb[:-1] += T[1:]; nb[0] += ambient (the base mount) */
        nb = i == 0 ? 0.0 : prev_c;
        if (i + 1 < p->n) nb = nb + p->temp_c[i + 1];
        if (i == 0) nb = nb + p->ambient_c;
        /* steady = ((power + G_a T_a) + nb * g_r) / G; T = steady + (T - steady) * decay */
        steady = ((p->power_w[i] + p->ambient_w[i]) + nb * p->rib_conductance_w_per_k)
                 / p->g_total_w_per_k[i];
        temp = steady + (old_c - steady) * p->thermal_decay[i];
        prev_c = old_c;
        p->temp_c[i] = temp;
        /* eff = minimum(maximum(T_eff, T), T + lag) */
        eff = min_d(max_d(p->temp_eff_c[i], temp), temp + p->crystallisation_lag_k);
        p->temp_eff_c[i] = eff;
        /* _ln_modulus: ((0.5 - 0.5 tanh((T_eff - mid) * (0.5 / w))) * span + lo), floored
         * at the melt plateau */
        s = tanh((eff - p->mid_c[i]) * p->sigmoid_scale_per_k);
        s = (0.5 - s * 0.5) * p->ln_e_span + p->ln_e_lo;
        ln_e = max_d(s, p->ln_e_ref);
        e_total = exp(ln_e);
        e_p = max_d(e_total - p->e_c_pa, 0.0);
        if (e_p > p->e_p_pa[i]) {
            /* the new crystals form stress-free in the current shape */
            const double e_old = p->e_p_pa[i];
            double unit =
                min_d(max_d(p->kappa_per_m[i] * p->inv_bend_limit_m, -p->tanh_max), p->tanh_max);
            double raw_now = lim * atanh(unit);
            p->frozen_per_m[i] =
                (e_old * p->frozen_per_m[i] + (e_p - e_old) * raw_now) / max_d(e_p, p->tiny_pa);
        }
        p->e_p_pa[i] = e_p;
        /* _kappa_quasi_static: lim tanh(((M + e_p frozen) / E) * (1 / lim)) */
        moment = tension_net_n == 0.0 ? 0.0 : tension_net_n * gain[i];
        raw = (moment + e_p * p->frozen_per_m[i]) / e_total;
        k_qs = lim * tanh(raw * p->inv_bend_limit_m);
        /* rate = exp(ln E * -p + offset); kappa = k_qs + (kappa - k_qs) * exp(-rate) */
        rate = exp(ln_e * -p->relax_exponent + relax_offset);
        p->kappa_per_m[i] = k_qs + (p->kappa_per_m[i] - k_qs) * exp(-rate);
    }
}

/* One element's code: adc_ratio_from_temperature, times full scale, plus the noise, floored
 * and clamped to 0..full - 1. */
static double adc_code(const rm_plant_t *p, double temp_c, double noise)
{
    double x = 1.0 / (temp_c + p->kelvin);
    double analog;
    x = exp((x - p->inv_t25_per_k) * p->beta_k) * p->r25_ohm;
    analog = x / (x + p->pullup_ohm) * p->adc_full_scale;
    analog = floor(analog + noise);
    return min_d(max_d(analog, 0.0), p->adc_full_scale - 1.0);
}

void rm_plant_adc_counts(const rm_plant_t *p, const double *noise, int64_t *counts_out)
{
    for (int i = 0; i < p->n; i++) {
        /* without noise the reference adds nothing; + 0.0 changes no positive code */
        double code = adc_code(p, p->temp_c[i], noise != NULL ? noise[i] : 0.0);
        counts_out[i] = (int64_t)code;
    }
}

int rm_plant_couple(const rm_plant_t *p, const rm_plant_boards_t *b, double tension_net_n,
                    double relax_offset, const double *noise)
{
    const unsigned char *pwm = (const unsigned char *)b->pwm_addr;
    const unsigned char *running = (const unsigned char *)b->running_addr;
    unsigned char *adc = (unsigned char *)b->adc_addr;
    for (int i = 0; i < p->n; i++) {
        int16_t duty_q15;
        uint8_t on;
        memcpy(&duty_q15, pwm + (ptrdiff_t)i * b->pwm_stride, sizeof duty_q15);
        memcpy(&on, running + (ptrdiff_t)i * b->running_stride, sizeof on);
        if (on && duty_q15 < 0) return RM_PLANT_EDUTY;
    }
    for (int i = 0; i < p->n; i++) {
        int16_t duty_q15;
        uint8_t on;
        memcpy(&duty_q15, pwm + (ptrdiff_t)i * b->pwm_stride, sizeof duty_q15);
        memcpy(&on, running + (ptrdiff_t)i * b->running_stride, sizeof on);
        /* Chain.duties: where(running, pwm / 32768, 0); then power = duty * V^2 / R */
        p->power_w[i] = (on ? (double)duty_q15 / 32768.0 : 0.0) * p->full_power_w;
    }
    rm_plant_step(p, tension_net_n, relax_offset);
    for (int i = 0; i < p->n; i++) {
        double code = adc_code(p, p->temp_c[i], noise != NULL ? noise[i] : 0.0);
        /* Chain.set_adc_all's clamp to the 12-bit range */
        uint16_t counts = (uint16_t)min_d(max_d(code, 0.0), 4095.0);
        memcpy(adc + (ptrdiff_t)i * b->adc_stride, &counts, sizeof counts);
    }
    return RM_PLANT_OK;
}
