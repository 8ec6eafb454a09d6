/* rm_pid.c - see rm_pid.h. */
#include "rm_pid.h"

#include "rm_err.h"

/* Defaults for dt = 0.5 s (see docs/heater.md for the derivation):
 * kp = 0.1 * 2^24, ki = 0.1 * 0.5 / 240 * 2^24, kd = 0.1 * 20 / 0.5 * 2^24,
 * alpha = 0.5 / (10 + 0.5) * 2^15. */
#define RM_PID_DEFAULT_KP_Q24 1677722
#define RM_PID_DEFAULT_KI_Q24 3495
#define RM_PID_DEFAULT_KD_Q24 67108864
#define RM_PID_DEFAULT_ALPHA_Q15 1560
#define RM_PID_DEFAULT_BAND_C_Q8 (8 * 256)

void rm_pid_config_default(rm_pid_config_t *cfg)
{
    cfg->kp_q24 = RM_PID_DEFAULT_KP_Q24;
    cfg->ki_q24 = RM_PID_DEFAULT_KI_Q24;
    cfg->kd_q24 = RM_PID_DEFAULT_KD_Q24;
    cfg->d_alpha_q15 = RM_PID_DEFAULT_ALPHA_Q15;
    cfg->duty_max_q15 = RM_PID_DUTY_MAX_1W_Q15;
    cfg->band_c_q8 = RM_PID_DEFAULT_BAND_C_Q8;
}

void rm_pid_reset(rm_pid_t *pid)
{
    pid->i_duty_q24 = 0;
    pid->rate_c_q24 = 0;
    pid->p_duty_q24 = 0;
    pid->d_duty_q24 = 0;
    pid->last_temp_c_q8 = 0;
    pid->primed = 0;
    pid->in_band = 0;
}

int32_t rm_pid_init(rm_pid_t *pid, const rm_pid_config_t *cfg)
{
    if (cfg->kp_q24 < 0 || cfg->ki_q24 < 0 || cfg->kd_q24 < 0) return RM_ERR_INVAL;
    if (cfg->d_alpha_q15 < 1 || cfg->duty_max_q15 < 0) return RM_ERR_INVAL;
    pid->cfg = *cfg;
    rm_pid_reset(pid);
    return RM_OK;
}

/* GCC inlines rm_fix.h's 64-bit saturating steps into every use (about 1 KiB of Thumb
 * here); one out-of-line copy of each, and the additions in 32 bits, give the same
 * results bit for bit. */

/* a + b, a - b saturated to int32 (same results as rm_add_sat32 / rm_sub_sat32): the sum
 * overflowed iff both operands of the addition share a sign the result lacks. */
static RM_NOINLINE int32_t rm_pid_add(int32_t a, int32_t b)
{
    uint32_t s = (uint32_t)a + (uint32_t)b;
    if (((s ^ (uint32_t)a) & (s ^ (uint32_t)b)) >> 31) return a < 0 ? INT32_MIN : INT32_MAX;
    return (int32_t)s;
}

static RM_NOINLINE int32_t rm_pid_sub(int32_t a, int32_t b)
{
    uint32_t s = (uint32_t)a - (uint32_t)b;
    if ((((uint32_t)a ^ (uint32_t)b) & (s ^ (uint32_t)a)) >> 31) {
        return a < 0 ? INT32_MIN : INT32_MAX;
    }
    return (int32_t)s;
}

/*
 * rm_mul_shift out of line: (a * b + 2^(shift-1)) >> shift, saturated to int32, for shift
 * 1..31. Bit for bit rm_mul_shift, with the 64-bit shift done on the two halves (no libgcc
 * shift calls): p >> shift fits int32 iff bits shift+31..63 of p, which are
 * hi >> (shift - 1), are all equal. |a * b| <= 2^62, so the rounding cannot overflow.
 */
static RM_NOINLINE int32_t rm_pid_mul(int32_t a, int32_t b, unsigned shift)
{
    int64_t p = (int64_t)a * b + (int64_t)((uint32_t)1 << (shift - 1u));
    int32_t hi = (int32_t)(p >> 32);
    int32_t top = hi >> (shift - 1u);
    if (top != 0 && top != -1) return hi < 0 ? INT32_MIN : INT32_MAX;
    return (int32_t)(((uint32_t)p >> shift) | ((uint32_t)hi << (32u - shift)));
}

static int32_t rm_pid_clamp(int32_t x, int32_t lo, int32_t hi)
{
    if (x < lo) return lo;
    if (x > hi) return hi;
    return x;
}

/* Q8.24 duty fraction -> Q1.15, rounded, for x in [0, Q1_15_MAX << 9] (the result is then
 * within 0..Q1_15_MAX: no clamp needed). */
static q1_15_t rm_pid_q24_to_q15(int32_t duty_q24)
{
    return (q1_15_t)((duty_q24 + 256) >> 9);
}

q1_15_t rm_pid_update(rm_pid_t *pid, int16_t target_c_q8, int16_t temp_c_q8)
{
    const rm_pid_config_t *cfg = &pid->cfg;
    const int32_t max_q24 = (int32_t)cfg->duty_max_q15 << 9;
    int32_t err_c_q8;
    int32_t out_q24;

    /* The derivative filter tracks the measurement in every mode, so D is valid the
     * moment the error enters the band. The raw difference of two int16 fits int32;
     * << 16 to Q24 saturates only beyond +-128 C per sample (a sensor fault). */
    if (pid->primed) {
        int32_t step_c_q8 = (int32_t)temp_c_q8 - pid->last_temp_c_q8;
        /* Q8 -> Q24 saturated: (step * 2^24 + 2^7) >> 8 is exactly step * 2^16 */
        int32_t raw_q24 = rm_pid_mul(step_c_q8, (int32_t)1 << 24, 8u);
        int32_t diff_q24 = rm_pid_sub(raw_q24, pid->rate_c_q24);
        pid->rate_c_q24 = rm_pid_add(pid->rate_c_q24, rm_pid_mul(diff_q24, cfg->d_alpha_q15, 15u));
    }
    pid->last_temp_c_q8 = temp_c_q8;
    pid->primed = 1;

    err_c_q8 = (int32_t)target_c_q8 - (int32_t)temp_c_q8;
    if (target_c_q8 <= 0
        || (cfg->band_c_q8 > 0
            && (err_c_q8 < -(int32_t)cfg->band_c_q8 || err_c_q8 > cfg->band_c_q8))) {
        /* off, or bang-bang: full allowed power below the band, none above it */
        int32_t p_q24 = (target_c_q8 > 0 && err_c_q8 > 0) ? max_q24 : 0;
        pid->in_band = 0;
        pid->p_duty_q24 = p_q24;
        pid->d_duty_q24 = 0;
        return (q1_15_t)(p_q24 >> 9); /* duty_max_q15 or 0 */
    }
    if (!pid->in_band) {
        pid->i_duty_q24 = 0;
        pid->in_band = 1;
    }

    pid->p_duty_q24 = rm_pid_mul(cfg->kp_q24, err_c_q8, 8u);
    pid->d_duty_q24 = rm_pid_mul(cfg->kd_q24, pid->rate_c_q24, 24u);
    out_q24 = rm_pid_sub(rm_pid_add(pid->p_duty_q24, pid->i_duty_q24), pid->d_duty_q24);
    /* Conditional integration: integrate unless the output is already pinned at the
     * limit the error pushes toward. */
    if (!((out_q24 >= max_q24 && err_c_q8 > 0) || (out_q24 <= 0 && err_c_q8 < 0))) {
        int32_t step_q24 = rm_pid_mul(cfg->ki_q24, err_c_q8, 8u);
        pid->i_duty_q24 = rm_pid_clamp(rm_pid_add(pid->i_duty_q24, step_q24), 0, max_q24);
        out_q24 = rm_pid_sub(rm_pid_add(pid->p_duty_q24, pid->i_duty_q24), pid->d_duty_q24);
    }
    /* max_q24 = duty_max_q15 << 9 <= Q1_15_MAX << 9 */
    return rm_pid_q24_to_q15(rm_pid_clamp(out_q24, 0, max_q24));
}
