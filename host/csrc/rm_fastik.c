/* rm_fastik: double-precision centralized IK, a mirror of robomat.reference.ik (see rm_fastik.h).
 *
 * Every formula follows the numpy reference operation for operation (same association,
 * same branches, same constants), so the two agree to rounding: where numpy's order is
 * kept here it is kept on purpose. The one deliberate difference is the chain product:
 * numpy multiplies frames by a parallel prefix scan, this code in sequence (O(n) instead
 * of O(n log n)); both are exact to rounding.
 *
 * Cost per iteration: forward kinematics, Jacobian and the r x r normal matrix
 * (r <= 6 rows) are each O(n); the solve is O(r^3). The bend-limit active set repeats the
 * O(n) normal matrix once per pass; passes beyond the first happen only when elements sit
 * at the limit.
 */
#include "rm_fastik.h"

#include <float.h>
#include <math.h>
#include <string.h>

#define RM_PI 3.14159265358979323846

/* numpy.sinc(x / pi): numpy computes y = pi * (x / pi), and replaces y = 0 by eps. */
static double sinc_unnorm(double x)
{
    double y = RM_PI * (x / RM_PI);
    if (y == 0.0) {
        y = DBL_EPSILON;
    }
    return sin(y) / y;
}

static double norm3(const double v[3])
{
    return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
}

static double clip(double x, double lo, double hi)
{
    return x < lo ? lo : (x > hi ? hi : x);
}

/* Transform of one element, 3x4 row-major (kinematics.element_transforms). */
static void element(double kappa_per_m, double tau_rad, double length_m, double t[12])
{
    double theta = kappa_per_m * length_m;
    double c = cos(theta), s = sin(theta);
    double ct = cos(tau_rad), st = sin(tau_rad);
    double half = 0.5 * theta;
    double sh = sinc_unnorm(half);
    double x_local = length_m * half * (sh * sh);
    double z_local = length_m * sinc_unnorm(theta);
    t[0] = ct * c;  t[1] = -st; t[2] = ct * s;  t[3] = ct * x_local;
    t[4] = st * c;  t[5] = ct;  t[6] = st * s;  t[7] = st * x_local;
    t[8] = -s;      t[9] = 0.0; t[10] = c;      t[11] = z_local;
}

/* out = a @ b for 3x4 affine transforms (implied last row 0 0 0 1). */
static void affine_mul(const double a[12], const double b[12], double out[12])
{
    int r;
    for (r = 0; r < 3; r++) {
        const double *ar = a + 4 * r;
        out[4 * r + 0] = ar[0] * b[0] + ar[1] * b[4] + ar[2] * b[8];
        out[4 * r + 1] = ar[0] * b[1] + ar[1] * b[5] + ar[2] * b[9];
        out[4 * r + 2] = ar[0] * b[2] + ar[1] * b[6] + ar[2] * b[10];
        out[4 * r + 3] = ar[0] * b[3] + ar[1] * b[7] + ar[2] * b[11] + ar[3];
    }
}

static const double IDENTITY[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};

void rm_fastik_frames(int n, const double *kappa_per_m, const double *tau_rad,
                      double length_m, double *frames_out)
{
    int i;
    double t[12];
    memcpy(frames_out, IDENTITY, sizeof IDENTITY);
    for (i = 0; i < n; i++) {
        element(kappa_per_m[i], tau_rad[i], length_m, t);
        affine_mul(frames_out + 12 * i, t, frames_out + 12 * (i + 1));
    }
}

/* Frames from bend angles: the reference calls frames(theta / l, tau, l). */
static void frames_theta(int n, const double *theta_rad, const double *tau_rad,
                         double length_m, double *frames_out)
{
    int i;
    double t[12];
    memcpy(frames_out, IDENTITY, sizeof IDENTITY);
    for (i = 0; i < n; i++) {
        element(theta_rad[i] / length_m, tau_rad[i], length_m, t);
        affine_mul(frames_out + 12 * i, t, frames_out + 12 * (i + 1));
    }
}

static void cross(const double a[3], const double b[3], double out[3])
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

/* kinematics._arc_velocity_factors: d/dk of the arc's end point over l^2 (x, z). */
static void arc_velocity_factors(double theta, double *fx, double *fz)
{
    double half = 0.5 * theta;
    double sh = sinc_unnorm(half);
    double t2 = theta * theta;
    *fx = sh * (cos(half) - 0.5 * sh);
    if (fabs(theta) < 0.05) {
        *fz = -theta / 3.0 * (1.0 - t2 / 10.0 * (1.0 - t2 / 28.0 * (1.0 - t2 / 54.0)));
    } else {
        *fz = (theta * cos(theta) - sin(theta)) / (theta * theta);
    }
}

/* Jacobian with kappa_i = theta_i / l when theta is given (the solver's path). */
static void jacobian_impl(int n, const double *kappa_per_m, const double *theta_rad,
                          const double *tau_rad, double length_m, const double *frames,
                          double *jac)
{
    const double *tip = frames + 12 * n;
    const double p_tip[3] = {tip[3], tip[7], tip[11]};
    const double l2 = length_m * length_m;
    const int cols = 2 * n;
    int i, r;
    for (i = 0; i < n; i++) {
        const double *f = frames + 12 * i;
        const double *g = frames + 12 * (i + 1);
        double kappa = theta_rad != NULL ? theta_rad[i] / length_m : kappa_per_m[i];
        double ct = cos(tau_rad[i]), st = sin(tau_rad[i]);
        double z_axis[3], gx[3], gy[3], to_tip[3], from_end[3], lin_tau[3], lin_k[3];
        double ang_k[3], fx, fz;
        for (r = 0; r < 3; r++) {
            double x_col = f[4 * r + 0], y_col = f[4 * r + 1];
            z_axis[r] = f[4 * r + 2];
            gx[r] = x_col * ct + y_col * st;
            gy[r] = -x_col * st + y_col * ct;
            to_tip[r] = p_tip[r] - f[4 * r + 3];
            from_end[r] = p_tip[r] - g[4 * r + 3];
        }
        cross(z_axis, to_tip, lin_tau);
        arc_velocity_factors(kappa * length_m, &fx, &fz);
        for (r = 0; r < 3; r++) {
            ang_k[r] = gy[r] * length_m;
        }
        cross(ang_k, from_end, lin_k);
        for (r = 0; r < 3; r++) {
            double end_velocity = gx[r] * (l2 * fx) + z_axis[r] * (l2 * fz);
            jac[r * cols + 2 * i] = end_velocity + lin_k[r];
            jac[(r + 3) * cols + 2 * i] = ang_k[r];
            jac[r * cols + 2 * i + 1] = lin_tau[r];
            jac[(r + 3) * cols + 2 * i + 1] = z_axis[r];
        }
    }
}

void rm_fastik_jacobian(int n, const double *kappa_per_m, const double *tau_rad,
                        double length_m, const double *frames, double *jac_out)
{
    jacobian_impl(n, kappa_per_m, NULL, tau_rad, length_m, frames, jac_out);
}

/* kinematics.rotation_log of a row-major 3x3. */
static void rotation_log(const double r[9], double out[3])
{
    double skew[3], cos_angle, sin_angle, angle, sym[9], axis[3], d, an;
    int i, col;
    skew[0] = (r[7] - r[5]) * 0.5;
    skew[1] = (r[2] - r[6]) * 0.5;
    skew[2] = (r[3] - r[1]) * 0.5;
    cos_angle = clip((r[0] + r[4] + r[8] - 1.0) * 0.5, -1.0, 1.0);
    sin_angle = norm3(skew);
    angle = atan2(sin_angle, cos_angle);
    if (angle < 1e-12) {
        memcpy(out, skew, sizeof skew);
        return;
    }
    if (cos_angle > -0.99) {
        double f = angle / sin_angle;
        for (i = 0; i < 3; i++) {
            out[i] = skew[i] * f;
        }
        return;
    }
    /* Near pi the skew part vanishes: the axis comes from the symmetric part. */
    for (i = 0; i < 9; i++) {
        sym[i] = (r[i] + r[3 * (i % 3) + i / 3]) * 0.5;
    }
    for (i = 0; i < 3; i++) {
        sym[4 * i] -= cos_angle;
    }
    col = 0;
    for (i = 1; i < 3; i++) {
        if (sym[4 * i] > sym[4 * col]) {
            col = i;
        }
    }
    d = sqrt(sym[4 * col] > 1e-300 ? sym[4 * col] : 1e-300);
    for (i = 0; i < 3; i++) {
        axis[i] = sym[3 * i + col] / d;
    }
    an = norm3(axis);
    for (i = 0; i < 3; i++) {
        axis[i] /= an;
    }
    if (axis[0] * skew[0] + axis[1] * skew[1] + axis[2] * skew[2] < 0.0) {
        for (i = 0; i < 3; i++) {
            axis[i] = -axis[i];
        }
    }
    for (i = 0; i < 3; i++) {
        out[i] = axis[i] * angle;
    }
}

/* kinematics.twist_error: [p_goal - p; log(R_goal R^T)]. */
static void twist_error(const double tip[12], const double goal[16], double out[6])
{
    double rel[9];
    int i, j;
    for (i = 0; i < 3; i++) {
        out[i] = goal[4 * i + 3] - tip[4 * i + 3];
        for (j = 0; j < 3; j++) {
            rel[3 * i + j] = goal[4 * i + 0] * tip[4 * j + 0] + goal[4 * i + 1] * tip[4 * j + 1]
                             + goal[4 * i + 2] * tip[4 * j + 2];
        }
    }
    rotation_log(rel, out + 3);
}

/* The rows the problem weighs (ik._problem), at most 6. */
static int problem_rows(const rm_fastik_problem_t *p, int rows[6])
{
    static const int planar_rows[3] = {0, 2, 4};
    int i, count;
    if (p->planar) {
        count = p->position_only ? 2 : 3;
        for (i = 0; i < count; i++) {
            rows[i] = planar_rows[i];
        }
    } else {
        count = p->position_only ? 3 : 6;
        for (i = 0; i < count; i++) {
            rows[i] = i;
        }
    }
    return count;
}

/* _Problem.scaled_error; returns the cost e . e. */
static double scaled_error(const rm_fastik_problem_t *p, const int *rows, int nrows,
                           const double tip[12], double *e)
{
    double full[6], cost = 0.0;
    int i;
    twist_error(tip, p->goal, full);
    for (i = 0; i < 3; i++) {
        full[i] /= p->position_scale_m;
    }
    for (i = 0; i < nrows; i++) {
        e[i] = full[rows[i]];
        cost += e[i] * e[i];
    }
    return cost;
}

/* kinematics.pose_error: (position error [m], orientation error [rad]) of tip vs goal. */
static void pose_error(const double tip[12], const double goal[16], double *dp, double *dw)
{
    double d[3], rel[9], skew[3], cos_angle;
    int i, j;
    for (i = 0; i < 3; i++) {
        d[i] = tip[4 * i + 3] - goal[4 * i + 3];
        for (j = 0; j < 3; j++) {
            /* rel = R_goal^T R */
            rel[3 * i + j] = goal[i] * tip[j] + goal[4 + i] * tip[4 + j]
                             + goal[8 + i] * tip[8 + j];
        }
    }
    *dp = norm3(d);
    cos_angle = clip((rel[0] + rel[4] + rel[8] - 1.0) * 0.5, -1.0, 1.0);
    skew[0] = rel[7] - rel[5];
    skew[1] = rel[2] - rel[6];
    skew[2] = rel[3] - rel[1];
    *dw = atan2(0.5 * norm3(skew), cos_angle);
}

/* _Problem.done: the tip meets the tolerances (in-plane parts only when planar). */
static int done(const rm_fastik_problem_t *p, const double tip[12])
{
    double dp, dw;
    if (p->planar) {
        double e[6];
        twist_error(tip, p->goal, e);
        dp = hypot(e[0], e[2]);
        dw = fabs(e[4]);
    } else {
        pose_error(tip, p->goal, &dp, &dw);
    }
    return dp <= p->pos_tol_m && (p->position_only || dw <= p->ori_tol_rad);
}

/* Solve a (m x m, row-major, m <= 6) x = b in place by LU with partial pivoting, like
 * LAPACK's gesv behind numpy.linalg.solve. A zero pivot leaves that unknown 0 (cannot
 * happen with damping > 0: the matrix is J J^T + lambda^2 I). */
static void solve_small(double *a, double *b, int m)
{
    int k, i, j;
    for (k = 0; k < m; k++) {
        int piv = k;
        for (i = k + 1; i < m; i++) {
            if (fabs(a[i * m + k]) > fabs(a[piv * m + k])) {
                piv = i;
            }
        }
        if (piv != k) {
            double tmp;
            for (j = 0; j < m; j++) {
                tmp = a[k * m + j];
                a[k * m + j] = a[piv * m + j];
                a[piv * m + j] = tmp;
            }
            tmp = b[k];
            b[k] = b[piv];
            b[piv] = tmp;
        }
        if (a[k * m + k] == 0.0) {
            continue;
        }
        for (i = k + 1; i < m; i++) {
            double f = a[i * m + k] / a[k * m + k];
            for (j = k + 1; j < m; j++) {
                a[i * m + j] -= f * a[k * m + j];
            }
            b[i] -= f * b[k];
        }
    }
    for (k = m - 1; k >= 0; k--) {
        double s = b[k];
        for (j = k + 1; j < m; j++) {
            s -= a[k * m + j] * b[j];
        }
        b[k] = a[k * m + k] != 0.0 ? s / a[k * m + k] : 0.0;
    }
}

/* ik.dls_step over the active columns of js (column-major, nrows x ncols):
 * dq = J^T (J J^T + lambda^2 I)^-1 e, inactive entries 0. */
static void dls_step(const double *js, int nrows, int ncols, const unsigned char *active,
                     const double *e, double damping, double *dq)
{
    double a[36], y[6];
    int i, j, c;
    memset(a, 0, sizeof a);
    for (c = 0; c < ncols; c++) {
        const double *col = js + (size_t)c * (size_t)nrows;
        if (!active[c]) {
            continue;
        }
        for (i = 0; i < nrows; i++) {
            for (j = 0; j <= i; j++) {
                a[i * nrows + j] += col[i] * col[j];
            }
        }
    }
    for (i = 0; i < nrows; i++) {
        for (j = 0; j < i; j++) {
            a[j * nrows + i] = a[i * nrows + j];
        }
        a[i * nrows + i] += damping * damping;
        y[i] = e[i];
    }
    solve_small(a, y, nrows);
    for (c = 0; c < ncols; c++) {
        const double *col = js + (size_t)c * (size_t)nrows;
        double s = 0.0;
        if (active[c]) {
            for (i = 0; i < nrows; i++) {
                s += col[i] * y[i];
            }
        }
        dq[c] = s;
    }
}

/* The workspace, carved from the caller's doubles. */
typedef struct {
    double *frames_cur, *frames_new;   /* 12 (n + 1) each */
    double *theta_new, *tau_new;       /* n each */
    double *theta_kept, *tau_kept;     /* n each: the best pose over all escapes */
    double *jac;                       /* 6 x 2n row-major */
    double *js;                        /* scaled, selected: column-major nrows x ncols */
    double *dq;                        /* 2n */
    unsigned char *active;             /* 2n flags */
    unsigned char *at_limit;           /* n flags */
} work_t;

size_t rm_fastik_work_doubles(int n)
{
    size_t m = n > 0 ? (size_t)n : 0;
    /* frames 2 x 12 (n + 1), theta/tau new and kept 4n, jac 12n, js 12n, dq 2n, flags 3n
     * bytes. */
    return 24 * (m + 1) + 4 * m + 12 * m + 12 * m + 2 * m + (3 * m + sizeof(double) - 1)
           / sizeof(double);
}

static void carve(double *work, size_t n, work_t *w)
{
    w->frames_cur = work;
    w->frames_new = w->frames_cur + 12 * (n + 1);
    w->theta_new = w->frames_new + 12 * (n + 1);
    w->tau_new = w->theta_new + n;
    w->theta_kept = w->tau_new + n;
    w->tau_kept = w->theta_kept + n;
    w->jac = w->tau_kept + n;
    w->js = w->jac + 12 * n;
    w->dq = w->js + 12 * n;
    w->active = (unsigned char *)(w->dq + 2 * n);
    w->at_limit = w->active + 2 * n;
}

/* ik._constrained_step: bend-limited DLS step from (theta, tau) into (theta_new, tau_new). */
static void constrained_step(const rm_fastik_problem_t *p, const work_t *w, int nrows,
                             int ncols, const double *e, double damping,
                             const double *theta, const double *tau)
{
    const int n = p->n;
    const int stride = p->planar ? 1 : 2;   /* dq index of element i's bend: stride * i */
    const double limit = p->theta_max_rad;
    double biggest = 0.0;
    int pass, i;
    /* The firmware's rule (one wire LSB of slack), as the reference: a relative 1e-12 test
     * moved bends the C nodes freeze. */
    for (i = 0; i < n; i++) {
        w->at_limit[i] = fabs(theta[i]) >= limit - p->limit_slack_rad;
    }
    memset(w->active, 1, (size_t)ncols);
    for (pass = 0; pass < n + 1; pass++) {
        int pushing = 0;
        dls_step(w->js, nrows, ncols, w->active, e, damping, w->dq);
        for (i = 0; i < n; i++) {
            double d = w->dq[stride * i];
            if (w->at_limit[i] && d != 0.0 && ((d > 0.0) == (theta[i] > 0.0))) {
                w->active[stride * i] = 0;
                pushing = 1;
            }
        }
        if (!pushing) {
            break;
        }
    }
    for (i = 0; i < ncols; i++) {
        double a = fabs(w->dq[i]);
        if (a > biggest) {
            biggest = a;
        }
    }
    if (biggest > p->max_step_rad) {
        double f = p->max_step_rad / biggest;
        for (i = 0; i < ncols; i++) {
            w->dq[i] *= f;
        }
    }
    for (i = 0; i < n; i++) {
        w->theta_new[i] = clip(theta[i] + w->dq[stride * i], -limit, limit);
        w->tau_new[i] = p->planar ? tau[i] + 0.0 : tau[i] + w->dq[2 * i + 1];
    }
}

/* _Problem.scaled_jacobian into w->js (column-major): position rows / scale, bend
 * columns / l (the unknown is theta = kappa l), tau columns dropped when planar. */
static void scaled_jacobian(const rm_fastik_problem_t *p, const work_t *w, const int *rows,
                            int nrows, int ncols)
{
    const int cols = 2 * p->n;
    int c, r;
    for (c = 0; c < ncols; c++) {
        int src = p->planar ? 2 * c : c;
        for (r = 0; r < nrows; r++) {
            double v = w->jac[rows[r] * cols + src];
            if (rows[r] < 3) {
                v /= p->position_scale_m;
            }
            if (src % 2 == 0) {
                v /= p->length_m;
            }
            w->js[(size_t)c * (size_t)nrows + (size_t)r] = v;
        }
    }
}

int rm_fastik_solve(const rm_fastik_problem_t *p, const double *kappa_per_m,
                    double *tau_rad, double *theta_out, double *history, double *work,
                    size_t work_doubles, rm_fastik_result_t *result)
{
    work_t w;
    int rows[6], nrows, ncols, n, it, best_at, converged, stalled, escapes, i;
    double damping, cost, best_cost, kept_cost, e[6];
    double *theta = theta_out, *tau = tau_rad;
    if (p == NULL || kappa_per_m == NULL || tau_rad == NULL || theta_out == NULL
        || history == NULL || work == NULL || result == NULL || p->n < 1
        || !(p->length_m > 0.0) || p->max_iterations < 0 || p->stall_iterations < 1
        || p->max_escapes < 0) {
        return RM_FASTIK_EBADARG;
    }
    n = p->n;
    if (work_doubles < rm_fastik_work_doubles(n)) {
        return RM_FASTIK_EWORK;
    }
    carve(work, (size_t)n, &w);
    nrows = problem_rows(p, rows);
    ncols = p->planar ? n : 2 * n;
    for (i = 0; i < n; i++) {
        theta[i] = kappa_per_m[i] * p->length_m;
    }
    damping = p->damping;
    frames_theta(n, theta, tau, p->length_m, w.frames_cur);
    cost = scaled_error(p, rows, nrows, w.frames_cur + 12 * n, e);
    history[0] = sqrt(cost);
    best_cost = cost;
    best_at = 0;
    /* The kept pose is a copy: theta and tau change in place, the reference rebinds. */
    kept_cost = cost;
    memcpy(w.theta_kept, theta, sizeof(double) * (size_t)n);
    memcpy(w.tau_kept, tau, sizeof(double) * (size_t)n);
    converged = done(p, w.frames_cur + 12 * n);
    stalled = 0;
    it = 0;
    escapes = 0;
    while (!converged && it < p->max_iterations) {
        double new_cost, *swap;
        it++;
        jacobian_impl(n, NULL, theta, tau, p->length_m, w.frames_cur, w.jac);
        scaled_jacobian(p, &w, rows, nrows, ncols);
        scaled_error(p, rows, nrows, w.frames_cur + 12 * n, e);
        constrained_step(p, &w, nrows, ncols, e, damping, theta, tau);
        frames_theta(n, w.theta_new, w.tau_new, p->length_m, w.frames_new);
        new_cost = scaled_error(p, rows, nrows, w.frames_new + 12 * n, e);
        if (new_cost < cost) {
            memcpy(theta, w.theta_new, sizeof(double) * (size_t)n);
            memcpy(tau, w.tau_new, sizeof(double) * (size_t)n);
            swap = w.frames_cur;
            w.frames_cur = w.frames_new;
            w.frames_new = swap;
            cost = new_cost;
            damping = damping * 0.5 > p->damping_min ? damping * 0.5 : p->damping_min;
            converged = done(p, w.frames_cur + 12 * n);
        } else {
            damping *= 4.0;
        }
        history[it] = sqrt(cost);
        if (cost < best_cost * (1.0 - p->progress_relative)) {
            best_cost = cost;
            best_at = it;
        }
        if (cost < kept_cost) {
            kept_cost = cost;
            memcpy(w.theta_kept, theta, sizeof(double) * (size_t)n);
            memcpy(w.tau_kept, tau, sizeof(double) * (size_t)n);
        }
        if (!converged && (damping > p->damping_max || it - best_at >= p->stall_iterations)) {
            if (escapes < p->max_escapes && p->within_reach) {
                /* The stall escape: every bend mirrored (the beam turned by pi about the
                 * base axis) and the damping and progress bookkeeping restarted. */
                escapes++;
                for (i = 0; i < n; i++) {
                    theta[i] = -theta[i];
                }
                frames_theta(n, theta, tau, p->length_m, w.frames_cur);
                cost = scaled_error(p, rows, nrows, w.frames_cur + 12 * n, e);
                damping = p->damping;
                best_cost = cost;
                best_at = it;
                converged = done(p, w.frames_cur + 12 * n);
                continue;
            }
            stalled = 1;
            break;
        }
    }
    if (!converged && kept_cost < cost) {
        /* An escape led somewhere worse than a pose before it: return the better one, with
         * its frames for the errors below. */
        memcpy(theta, w.theta_kept, sizeof(double) * (size_t)n);
        memcpy(tau, w.tau_kept, sizeof(double) * (size_t)n);
        frames_theta(n, theta, tau, p->length_m, w.frames_cur);
        cost = kept_cost;
    }
    result->converged = converged;
    result->stalled = stalled;
    result->iterations = it;
    result->escapes = escapes;
    result->cost = cost;
    pose_error(w.frames_cur + 12 * n, p->goal, &result->position_error_m,
               &result->orientation_error_rad);
    return RM_FASTIK_OK;
}
