/* rm_ik_window.c - the window solve of one IK node step: the window's Jacobian, the damped
 * least-squares step with its limits, the trial measurement (robomat.reference.ik's
 * Node._solve_window; formats in rm_ik.h). rm_ik.c holds the node's setup, messages and
 * stall rule. */
#include "rm_ik_internal.h"

#define FZ_SERIES_LIMIT_Q28 (1 << 27) /* |theta| <= 0.5 rad: series for sinc'(theta) */

/* d/dt sinc(t) = -t/3 + t^3/30 - t^5/840 + t^7/45360 (omitted term < 5e-10 at 0.5). */
static const int32_t FZ_Q30[4] = {-357913941, 35791394, -1278264, 23672};

/* The window's unknowns in the Jacobian's column order: q[2 i] = theta_i (bend), q[2 i + 1]
 * = tau_i (twist), rad Q4.28. */
typedef struct window {
    q4_28_t q[COLS_MAX];
} window_t;

/*
 * One window solve's state, in one struct so that the helpers take a single pointer and
 * the phases of a step share memory (the M0 has a 1 KiB stack): the Jacobian and y live
 * from its pass through the step, the relative rotation and the trial's error only while
 * a trial is measured (those in the node's scratch, rm_ik.h); the running frame lives in
 * the Jacobian pass and the measurement, the Cholesky factor only in dls_solve, the trial
 * values from the end of the step through the measurement (after the factor is spent).
 * No window frames are kept: each pass recomputes them from the prefix (rm_kin_advance,
 * in place).
 */
typedef struct solve {
    /* the pointers and bytes first: Thumb-1 byte loads reach 31 bytes in */
    const rm_ik_node_t *node;
    const rm_pose_t *prefix;
    const rm_pose_t *suffix; /* the chain after the window */
    const uint8_t *rows;     /* the problem's rows (rm_ik_rows) */
    rm_ik_scratch_t *a;      /* the node's scratch: Jacobian and y, or measurement */
    uint8_t m, nrows, ncols, planar;
    int8_t y_shift;      /* dq = J^T y 2^-y_shift (the normalisation of A) */
    int64_t lambda2_q32; /* (lambda / POSITION_WEIGHT)^2, Q32 */
    window_t w;          /* current values */
    tip_error_t err;     /* of w, with its tip position */
    union {
        struct {
            rm_pose_t frame; /* prefix T_0 ... T_i */
            window_t trial;  /* the step's values, written after dls_solve */
        } run;
        struct {
            int32_t l[ROWS_MAX * (ROWS_MAX + 1) / 2]; /* L(i, j); diagonal: m of 1/L(j, j) */
            int8_t shift[ROWS_MAX];                   /* 1/L(j, j) = (diagonal entry) 2^-shift[j] */
        } chol;
    } b;
} solve_t;

/* round((a b - c d) 2^-30) for |a|, |c| <= 2^30 (exact in int64), saturated to int32. */
static RM_NOINLINE int32_t cross2_q30(int32_t a, int32_t b, int32_t c, int32_t d)
{
    return rm_ik_clamp32(rm_rshift_round64((int64_t)a * b - (int64_t)c * d, 30u), INT32_MAX);
}

/* d/dtheta of sin(theta)/theta (kinematics._arc_velocity_factors' fz), Q2.30. */
static q2_30_t arc_fz_q30(q4_28_t theta, const rm_kin_arc_t *arc)
{
    int32_t at = theta < 0 ? -theta : theta;
    if (at <= FZ_SERIES_LIMIT_Q28) {
        int32_t t30 = theta * 4;
        int32_t u = rm_mul_q30r(t30, t30);
        int32_t p = 0;
        for (unsigned k = 4u; k-- > 0;) p = FZ_Q30[k] + rm_mul_q30r(p, u); /* Horner */
        return rm_mul_q30r(p, t30);
    }
    /* (cos t - sinc t) / t, well conditioned away from 0: one reciprocal. cos t - sinc t =
     * cos^2 h - sin^2 h - sinc h cos h = cos h (cos h - sinc h) - sin^2 h, in [-1.3, 1]
     * (Q60 exact, one rounding to Q30). */
    int32_t num =
        cross2_q30(arc->cos_half, arc->cos_half - arc->sinc_half, arc->sin_half, arc->sin_half);
    if (theta < 0) num = -num;
    rm_recip_t r = rm_recip_u64((uint64_t)at);
    return rm_ik_mul_sat(num, r.m, r.shift - 28);
}

/*
 * Jacobian column `col` into js (selected rows, |J| <= 2): the scaled twist
 * [g x d + extra; g / 4] with d = (tip - p) / (n l), g Q30, extra Q28.
 * Only the problem's rows are formed.
 */
static RM_NOINLINE void put_column(solve_t *s, unsigned col, const q2_30_t g[3],
                                   const int64_t p_q32[3], const int32_t *extra)
{
    int32_t d[3];
    for (unsigned a = 0; a < 3u; a++) d[a] = rm_ik_scaled_q28(s->node, s->err.tip_p[a] - p_q32[a]);
    for (unsigned k = 0; k < s->nrows; k++) {
        unsigned i = s->rows[k];
        int32_t v;
        if (i < 3u) {
            /* (g x d)_i, Q30 x Q28 -> Q28, |.| <= 4 sqrt(2) (|g| <= 1, |d| <= 4), plus
             * |extra| <= sqrt(2): < 8, no int32 overflow. */
            unsigned j = i == 2u ? 0u : i + 1u, h = j == 2u ? 0u : j + 1u;
            v = rm_ik_clamp32(cross2_q30(g[j], d[h], g[h], d[j]) + extra[i], J_LIMIT_Q28);
        } else {
            v = rm_ik_mul_sat(g[i - 3u], TENTH_Q32, 34); /* Q30 -> Q28, / 4 / 10: |v| <= 1/40 */
        }
        s->a->step.js[k][col] = v;
    }
}

/* The bend column's own term (gx fx + gz fz) (l / (n l)), Q28, fx = sinc(h) (cos h -
 * sinc(h) / 2), fz = sinc'(theta): the factors scaled to Q28 first (|f| <= 1 / n, one
 * rounding of 2^-29 each), then one rounded two-term product per row. */
static RM_NOINLINE void bend_term(const solve_t *s, q2_30_t g[3][3], const rm_kin_arc_t *arc,
                                  q4_28_t theta, int32_t out[3])
{
    q2_30_t lob = s->node->l_over_beam_q30;
    int32_t fx =
        rm_ik_mul_sat(rm_mul_q30r(arc->sinc_half, arc->cos_half - arc->sinc_half / 2), lob, 32);
    int32_t fz = rm_ik_mul_sat(arc_fz_q30(theta, arc), lob, 32);
    for (unsigned a = 0; a < 3u; a++) out[a] = cross2_q30(g[0][a], fx, -g[2][a], fz);
}

/*
 * kinematics.jacobian_from_frames scaled as _Problem.scaled_jacobian (position rows /
 * (n l), kappa columns / l: the unknown is theta; rows selected) at s->w, with the frames
 * recomputed from the prefix on the way. In planar mode the tau columns are zero.
 */
static RM_NOINLINE void window_jacobian(solve_t *s)
{
    rm_pose_t *f = &s->b.run.frame;
    *f = *s->prefix;
    for (unsigned i = 0; i < s->m; i++) {
        q2_30_t g[3][3]; /* columns gx, gy, gz of F_i Rz(tau_i) */
        int32_t extra[3];
        rm_kin_arc_t arc;
        /* The twist turns about F_i's z axis through F_i's origin (gz is that axis: Rz
         * leaves it alone), so its column comes before the frame moves on. In planar
         * mode the column is zero: the twist stays out of the problem (dq = 0 keeps tau). */
        for (unsigned a = 0; a < 3u; a++) {
            g[2][a] = s->planar ? 0 : f->r[a][2];
            extra[a] = 0;
        }
        put_column(s, 2u * i + 1u, g[2], f->p_q32, extra);
        rm_kin_advance(f, s->w.q[2u * i], s->w.q[2u * i + 1u], s->node->length_m_q30, &arc, g);
        bend_term(s, g, &arc, s->w.q[2u * i], extra);
        put_column(s, 2u * i, g[1], f->p_q32, extra);
    }
}

/* Evaluate the current values (trial = 0: s->w, error into s->err) or the step's
 * (s->b.run.trial, error into the scratch): frame = prefix T_0 .. T_{m-1} suffix (the
 * tip), and its error. */
static RM_NOINLINE void window_error(solve_t *s, unsigned trial)
{
    rm_pose_t *f = &s->b.run.frame;
    const window_t *w = trial ? &s->b.run.trial : &s->w;
    tip_error_t *out = trial ? &s->a->eval.err : &s->err;
    *f = *s->prefix;
    for (unsigned i = 0; i < s->m; i++) {
        rm_kin_advance(f, w->q[2u * i], w->q[2u * i + 1u], s->node->length_m_q30, 0, 0);
    }
    rm_pose_mul(f, f, s->suffix);
    rm_ik_tip_error(s->node, f, &s->a->eval.rel, out);
}

/* (J J^T + lambda^2 I)_ij (frozen columns are zero), Q56 -> Q32 (|J| <= 2: no
 * overflow; lambda^2 <= 2^16 / 100 in Q32). */
static RM_NOINLINE int64_t a_entry_q32(const solve_t *s, unsigned i, unsigned j)
{
    int64_t acc = 0;
    const int32_t *ji = s->a->step.js[i], *jj = s->a->step.js[j];
    for (const int32_t *end = ji + s->ncols; ji != end;) acc += (int64_t)*ji++ * *jj++;
    return rm_rshift_round64(acc, 24u) + (i == j ? s->lambda2_q32 : 0);
}

/*
 * ik.dls_step up to J^T: y = (J J^T + lambda^2 I)^-1 e, r x r with r <= 6, by Cholesky
 * into s->a->step.y (Q28 2^(sh-2) in int64, sh from the normalisation). A is formed
 * exactly in int64 (Q56 -> Q32) entry by entry, block-normalised so its largest diagonal
 * entry lies in [0.5, 1) as Q2.30: the factor entries are then bounded by 1, and the
 * smallest pivot (>= lambda^2 / max diag) keeps ~20 significant bits. One reciprocal
 * square root per pivot, kept in the packed factor's diagonal. The factor is packed by
 * rows (row i: L(i, 0..i)) and every loop walks a row, so no index arithmetic.
 * A frozen column is zero in the Jacobian (constrained_step), so it drops out of A and dq.
 */
static void dls_solve(solve_t *s)
{
    int32_t *l = s->b.chol.l, *li;
    int8_t *shift = s->b.chol.shift;
    int64_t *z = s->a->step.y;
    unsigned nrows = s->nrows;
    int64_t maxdiag = 0;
    for (unsigned i = 0; i < nrows; i++) {
        int64_t d = a_entry_q32(s, i, i);
        if (d > maxdiag) maxdiag = d;
        z[i] = s->err.e[s->rows[i]];
    }
    s->y_shift = 28;
    /* A = 0: every column left is zero (or frozen), so dq = J^T y = 0 whatever y is. */
    if (maxdiag == 0) return;
    int32_t sh = -30; /* A' = A 2^-sh in Q30 <=> A 2^(2-sh): sh = bit length - 30 */
    while (maxdiag >> (sh + 30) != 0) sh++;
    /* Row by row (Cholesky-Banachiewicz): L(i, j) = (A'(i, j) - sum_k<j L(i, k) L(j, k))
     * / L(j, j); the pivot L(i, i) = sqrt(...) is only ever divided by, so it is kept as
     * 1/L(i, i) from one reciprocal square root. Row i of L is all that L z = e needs for
     * z(i), so the forward substitution runs as each row is done (z in place; values Q28
     * in int64). */
    li = l;
    for (unsigned i = 0; i < nrows; i++) {
        const int32_t *lj = l;
        for (unsigned j = 0; j <= i; j++) {
            /* A' in Q60, exact: |A| <= maxdiag < 2^(30 + sh), sh <= 10 (J J^T <= 24 and
             * lambda^2 <= 25.6^2, Q32 < 2^40) */
            int64_t acc = a_entry_q32(s, i, j) * ((int64_t)1 << (30 - sh));
            for (const int32_t *a = li, *b = lj; b != lj + j;) {
                acc = rm_ik_sub_sat64(acc, (int64_t)*a++ * *b++);
            }
            if (j < i) {
                li[j] = rm_ik_mul_sat(acc, lj[j], shift[j]);
            } else {
                if (acc < 1) acc = 1;
                rm_recip_t r = rm_rsqrt_u64((uint64_t)acc);
                li[i] = r.m;
                shift[i] = (int8_t)r.shift;
            }
            lj += j + 1u;
        }
        int64_t acc = z[i];
        for (unsigned k = 0; k < i; k++) {
            acc = rm_ik_sub_sat64(acc, rm_mul64x32_shift(z[k], li[k], 30));
        }
        z[i] = rm_mul64x32_shift(acc, li[i], shift[i] - 30);
        li += i + 1u;
    }
    /* L^T y = z backward, by columns of L^T = rows of L: y(i) = z(i) / L(i, i), then
     * z(k) -= L(i, k) y(i). */
    for (unsigned i = nrows; i-- > 0;) {
        li -= i + 1u;
        z[i] = rm_mul64x32_shift(z[i], li[i], shift[i] - 30);
        for (unsigned k = 0; k < i; k++) {
            z[k] = rm_ik_sub_sat64(z[k], rm_mul64x32_shift(z[i], li[k], 30));
        }
    }
    /* y = z 2^(2-sh): the normalisation is undone in dq_of's shift. */
    s->y_shift = (int8_t)(26 + sh);
}

/* Column k of dq = J^T y (Q4.28 in int64, large before the step clamp); 0 if frozen
 * (the column is zero). */
static int64_t dq_of(const solve_t *s, unsigned k)
{
    int64_t acc = 0;
    const int64_t *y = s->a->step.y, *end = y + s->nrows;
    const int32_t *j = &s->a->step.js[0][k]; /* down column k */
    for (; y != end; y++, j += COLS_MAX) {
        acc = rm_ik_add_sat64(acc, rm_mul64x32_shift(*y, *j, s->y_shift));
    }
    return acc;
}

/* ik._constrained_step: one bend-limited DLS step from s->w into s->b.run.trial (dq is
 * formed column by column from y and J, never stored). */
static RM_NOINLINE void constrained_step(solve_t *s)
{
    const rm_ik_options_t *o = &s->node->opts;
    q4_28_t limit = o->theta_max_rad_q28;
    q4_28_t at_limit = limit - s->node->limit_slack_q28;
    uint64_t biggest;
    /* Solve; freeze the elements at the bend limit whose step pushes further out and solve
     * again, until none does: each pass freezes at least one, so at most m more solves.
     * One pass was not enough at the workspace's extremes (every element at the limit),
     * where freezing some makes the next ones push out. The same walk over the columns
     * finds the largest |dq|. Freezing zeroes the column in the Jacobian: it then drops
     * out of A and of dq = J^T y, its dq is exactly 0 and it is never frozen twice, so
     * the m bend columns bound the passes without a count. */
    for (;;) {
        unsigned pushing = 0;
        dls_solve(s);
        biggest = 0;
        for (unsigned k = 0; k < s->ncols; k++) {
            int64_t d = dq_of(s, k);
            q4_28_t th = s->w.q[k];
            if (!(k & 1u) && (th < 0 ? -th : th) >= at_limit
                && ((th > 0 && d > 0) || (th < 0 && d < 0))) {
                int32_t *j = &s->a->step.js[0][k];
                for (unsigned i = 0; i < s->nrows; i++, j += COLS_MAX) *j = 0;
                pushing = 1;
            }
            uint64_t ad = d < 0 ? 0u - (uint64_t)d : (uint64_t)d;
            if (ad > biggest) biggest = ad;
        }
        if (!pushing) break;
    }
    int32_t f = Q2_30_ONE;
    if (biggest > (uint64_t)o->max_step_rad_q28) {
        /* factor = max_step / biggest < 1 (Q30): the one reciprocal of the step. */
        rm_recip_t r = rm_recip_u64(biggest);
        f = rm_ik_mul_sat(o->max_step_rad_q28, r.m, r.shift - 30);
    }
    /* The scaled step is within max_step <= 4 rad (clamped at it against the rounding):
     * int32 Q4.28. tau + dq stays within pi + 4 < 8 (tau is wrapped); theta + dq may reach
     * 4 + 4 (a start beyond the limit), so it is clipped by comparing theta with
     * +-limit - dq (|limit - dq| < 2^31) and summed only inside the limits. */
    for (unsigned k = 0; k < s->ncols; k++) {
        int32_t d = rm_ik_clamp32(rm_mul64x32_shift(dq_of(s, k), f, 30), o->max_step_rad_q28);
        int32_t v = s->w.q[k];
        if (k & 1u) {
            /* Wrapping here instead of at the end (ik wraps after the solve) keeps the
             * twist in Q4.28's range; the transform is periodic, so nothing else changes. */
            v += d;
            if (v >= Q4_28_PI)
                v -= Q4_28_TWO_PI;
            else if (v < -Q4_28_PI)
                v += Q4_28_TWO_PI;
        } else {
            v = v > limit - d ? limit : v < -limit - d ? -limit : v + d;
        }
        s->b.run.trial.q[k] = v;
    }
}

/*
 * Node._solve_window on values[0..m-1] (read and written): at most local_iterations LM
 * steps, prefix and suffix (the chain before and after the window) fixed, damping halved on success (not below DAMPING_MIN) and
 * quadrupled on failure up to ik.WINDOW_DAMPING_MAX = 256 (here the largest Q8.24 value,
 * 256 - 2^-24).
 */
RM_NOINLINE void solve_window(rm_ik_node_t *node, const rm_pose_t *prefix, const rm_pose_t *suffix,
                              rm_ik_pair_t *values, unsigned m)
{
    solve_t s;
    s.node = node;
    s.a = &node->scratch;
    s.prefix = prefix;
    s.suffix = suffix;
    s.m = (uint8_t)m;
    s.ncols = (uint8_t)(2u * m);
    s.planar = node->flags & RM_IK_FLAG_PLANAR;
    s.rows = rm_ik_rows[s.planar];
    s.nrows = rm_ik_nrows[node->flags];
    for (unsigned i = 0; i < m; i++) {
        (void)rm_kin_theta_q28(values[i].kappa_q16, node->length_m_q30, &s.w.q[2u * i]);
        s.w.q[2u * i + 1u] = rm_wrap_pi_q16_to_q28(values[i].tau_q16);
    }
    window_error(&s, 0);
    uint32_t damping = node->opts.damping_q24;
    for (unsigned it = 0; it < node->opts.local_iterations && !s.err.done; it++) {
        /* (lambda / POSITION_WEIGHT)^2 in Q32 (the rotation rows carry the weight) */
        s.lambda2_q32 =
            rm_mul64x32_shift((int64_t)(((uint64_t)damping * damping) >> 16), HUNDREDTH_Q32, 32);
        window_jacobian(&s);
        constrained_step(&s);
        window_error(&s, 1);
        if (s.a->eval.err.cost < s.err.cost) {
            s.w = s.b.run.trial;
            s.err = s.a->eval.err;
            damping /= 2u;
            if (damping < RM_IK_DAMPING_MIN_Q24) damping = RM_IK_DAMPING_MIN_Q24;
        } else {
            damping = damping > RM_IK_DAMPING_MAX_Q24 / 4u ? (uint32_t)RM_IK_DAMPING_MAX_Q24
                                                           : damping * 4u;
        }
    }
    for (unsigned i = 0; i < m; i++) {
        /* kappa = theta / l: Q28 * 2^18 / Q30 -> Q16.16, by the setup reciprocal. */
        values[i].kappa_q16 =
            rm_ik_mul_sat(s.w.q[2u * i], node->inv_length.m, node->inv_length.shift - 18);
        /* [-pi, pi) in Q4.28 rounds into [-pi, pi) in Q16.16 (pi = 205887.4 LSB); no
         * overflow: |tau| + 2^11 < 2^31. */
        values[i].tau_q16 = (s.w.q[2u * i + 1u] + (1 << 11)) >> 12;
    }
}
