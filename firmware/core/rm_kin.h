/*
 * rm_kin.h - element transform, pose composition and re-orthonormalisation in fixed point.
 *
 * Convention: DESIGN.md. T_i = Rz(tau_i) Arc(kappa_i, l), F_{i+1} = F_i T_i, tip = F_n.
 *
 * Formats:
 *   rm_pose_t.r      q2_30_t   rotation entries (row-major), |r| <= 1
 *   rm_pose_t.p_q32  int64     position [m] Q32.32: +-2^31 m at 2.3e-10 m, so a 10,000
 *                              element chain keeps sub-micrometre resolution
 *   theta, tau       q4_28_t   bend angle kappa*l and twist [rad]
 *   length_m_q30     q2_30_t   element arc length [m], 0 < l < 2 m
 *   rm_wire_pose_t   the wire form (shared/protocol.json): unit quaternion w,x,y,z Q2.30
 *                    with w >= 0, position [m] Q16.16 (+-32 km at 1.5e-5 m)
 *
 * Rounding: every product is rounded to nearest; saturation (never wrap) on overflow.
 */
#ifndef RM_KIN_H
#define RM_KIN_H

#include <stdint.h>

#include "rm_fix.h"
#include "rm_math.h"

/* cffi:begin */
#define RM_KIN_THETA_LIMIT_Q28 1073741824 /* |kappa * l| is saturated at 4 rad */

typedef struct rm_pose {
    q2_30_t r[3][3];
    int64_t p_q32[3];
} rm_pose_t;

typedef struct rm_wire_pose {
    q2_30_t quat_q30[4];      /* w, x, y, z; w >= 0 */
    q16_16_t position_q16[3]; /* [m] */
} rm_wire_pose_t;

/* What the Jacobian needs of one element besides its transform. */
typedef struct rm_kin_arc {
    q2_30_t cos_tau, sin_tau;   /* of the twist */
    q2_30_t sin_half, cos_half; /* of theta / 2 */
    q2_30_t sinc_half;          /* sin(h) / h, h = theta / 2 */
} rm_kin_arc_t;

void rm_pose_identity(rm_pose_t *out);
void rm_pose_mul(rm_pose_t *out, const rm_pose_t *a, const rm_pose_t *b);
void rm_kin_element(rm_pose_t *out, q4_28_t theta_rad_q28, q4_28_t tau_rad_q28,
                    q2_30_t length_m_q30, rm_kin_arc_t *arc);
void rm_kin_advance(rm_pose_t *f, q4_28_t theta_rad_q28, q4_28_t tau_rad_q28, q2_30_t length_m_q30,
                    rm_kin_arc_t *arc, q2_30_t g[3][3]);
int32_t rm_kin_advance_kappa(rm_pose_t *f, q16_16_t kappa_per_m_q16, q16_16_t tau_rad_q16,
                             q2_30_t length_m_q30);
int32_t rm_kin_theta_q28(q16_16_t kappa_per_m_q16, q2_30_t length_m_q30, q4_28_t *theta_q28);
int32_t rm_kin_element_kappa(rm_pose_t *out, q16_16_t kappa_per_m_q16, q16_16_t tau_rad_q16,
                             q2_30_t length_m_q30);
int32_t rm_kin_chain(rm_pose_t *tip, const q16_16_t *kappa_per_m_q16, const q16_16_t *tau_rad_q16,
                     uint32_t n, q2_30_t length_m_q30);
void rm_quat_normalise(q2_30_t q[4]);
void rm_quat_from_rot(q2_30_t q[4], const rm_pose_t *rot);
void rm_rot_from_quat(rm_pose_t *rot, const q2_30_t q[4]);
void rm_pose_orthonormalise(rm_pose_t *pose);
void rm_pose_to_wire(rm_wire_pose_t *out, const rm_pose_t *pose);
void rm_pose_from_wire(rm_pose_t *out, const rm_wire_pose_t *wire);
q4_28_t rm_rot_log_q28(q4_28_t rotvec_rad_q28[3], const rm_pose_t *rot);
/* cffi:end */

int32_t rm_dot3_q30(const int32_t *a, const int32_t *b, unsigned b_stride);

/* Re-orthonormalise a running chain product this often (elements). */
#define RM_KIN_ORTHO_EVERY 16u

#endif
