/* rm_fastik: the centralized IK of robomat.reference.ik in double precision, for the host only.
 *
 * A step-for-step C mirror of robomat.reference.ik._solve_centralized (Levenberg-Marquardt on the
 * 2n bend angles and twists in the 6x6 damped-least-squares form, step clamping, the
 * bend-limit active set with the firmware's one-LSB at-limit slack, the stall escape that
 * mirrors every bend, the best pose kept over all escapes) and of the kinematics it uses
 * (robomat.reference.kinematics: element transforms, frames, the analytic Jacobian, rotation log,
 * pose errors). The numpy code is the reference; tests/test_fastik.py holds the two
 * together to 1e-12.
 *
 * This is not firmware: it uses double and libm and lives apart from firmware/core/
 * (fixed point, no float). No allocation: the caller passes a workspace of
 * rm_fastik_work_doubles(n) doubles. No mutable statics, so calls are reentrant.
 *
 * Layouts: a frame is a 3x4 affine [R | p] in row-major order (12 doubles; the last row
 * 0 0 0 1 of the homogeneous form is implied). The Jacobian is 6 x 2n row-major: rows
 * linear velocity x, y, z then angular velocity x, y, z (world frame), columns
 * kappa_0, tau_0, kappa_1, tau_1, ... (kinematics.jacobian). A goal is a row-major 4x4.
 */
#ifndef RM_FASTIK_H
#define RM_FASTIK_H

#include <stddef.h>

/* cffi:begin */
/* Error codes (negative, returned by rm_fastik_solve). */
enum {
    RM_FASTIK_OK = 0,
    RM_FASTIK_EBADARG = -1,   /* n < 1, length <= 0, a NULL pointer, bad iteration counts */
    RM_FASTIK_EWORK = -2      /* the workspace is smaller than rm_fastik_work_doubles(n) */
};

/* The problem of robomat.reference.ik._Problem plus the solver limits (all in SI units). */
typedef struct {
    int n;                       /* elements */
    double length_m;             /* arc length of one element l */
    double position_scale_m;     /* position rows are divided by this (L / POSITION_WEIGHT) */
    double theta_max_rad;        /* bend limit |kappa * l| <= theta_max */
    double pos_tol_m;            /* tip position tolerance */
    double ori_tol_rad;          /* tip orientation tolerance (unused when position_only) */
    double max_step_rad;         /* largest change of one angle in one step */
    double damping;              /* initial LM damping lambda */
    double damping_min;          /* lambda never falls below this */
    double damping_max;          /* lambda above this: a stall */
    double progress_relative;    /* relative cost decrease that counts as progress */
    double limit_slack_rad;      /* |theta| >= theta_max - this is at the limit
                                    (_Problem.limit_slack) */
    int planar;                  /* 1: twists fixed at 0, rows x, z, rot y only */
    int position_only;           /* 1: position rows only */
    int max_iterations;          /* >= 0 */
    int stall_iterations;        /* iterations without progress -> a stall, >= 1 */
    int max_escapes;             /* stalls escaped by mirroring the bends (ik.MAX_ESCAPES),
                                    >= 0 */
    int within_reach;            /* 1: |p_goal| <= n l, so escapes are tried */
    double goal[16];             /* row-major 4x4 goal pose */
} rm_fastik_problem_t;

typedef struct {
    int converged;               /* the last accepted pose meets the tolerances */
    int stalled;                 /* a stall with no escape left (lack of progress or damping
                                    overflow) */
    int iterations;              /* LM iterations run, over all escapes */
    int escapes;                 /* stall escapes taken (mirrors of the bends) */
    double cost;                 /* scaled cost of the returned configuration */
    double position_error_m;     /* |p - p_goal| of the returned configuration */
    double orientation_error_rad; /* rotation angle of R_goal^T R (kinematics.pose_error) */
} rm_fastik_result_t;

/* Doubles of workspace rm_fastik_solve needs for n elements. */
size_t rm_fastik_work_doubles(int n);

/* Frames F_0 = I .. F_n of the chain: frames_out holds 12 * (n + 1) doubles. */
void rm_fastik_frames(int n, const double *kappa_per_m, const double *tau_rad,
                      double length_m, double *frames_out);

/* Geometric Jacobian (6 x 2n, row-major into jac_out) at the tip F_n of the given frames
 * (from rm_fastik_frames of the same kappa, tau). */
void rm_fastik_jacobian(int n, const double *kappa_per_m, const double *tau_rad,
                        double length_m, const double *frames, double *jac_out);

/* Solve from the start (kappa_per_m, tau_rad), which are replaced by the result as bend
 * angles theta = kappa * l [rad] (theta_out) and raw twists (tau_rad; not wrapped). A solve
 * that does not converge returns the lowest-cost pose met over all its escapes (the
 * result's errors and cost are that pose's).
 * history receives sqrt(cost) before the first and after every iteration
 * (max_iterations + 1 doubles). Returns RM_FASTIK_OK or a negative error code. */
int rm_fastik_solve(const rm_fastik_problem_t *prob, const double *kappa_per_m,
                    double *tau_rad, double *theta_out, double *history, double *work,
                    size_t work_doubles, rm_fastik_result_t *result);
/* cffi:end */

#endif
