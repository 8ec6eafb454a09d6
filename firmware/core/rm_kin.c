/* rm_kin.c - element transform, composition, quaternion conversions (formats: rm_kin.h). */
#include "rm_kin.h"

#include "rm_err.h"

/* RM_NOINLINE here keeps a helper out of line where that shortens the deepest stack path
 * (see its use). */

#define TURNS_PER_RAD_Q29 1367130551LL  /* round(8 / pi * 2^29) */
#define SQRT2_Q30 1518500250            /* round(sqrt(2) * 2^30) */
#define SINC_SERIES_LIMIT_Q28 (1 << 27) /* |h| <= 0.5 rad: series; beyond: sin(h) / h */

void rm_pose_identity(rm_pose_t *out)
{
    for (unsigned i = 0; i < 3u; i++) {
        for (unsigned j = 0; j < 3u; j++) out->r[i][j] = i == j ? Q2_30_ONE : 0;
        out->p_q32[i] = 0;
    }
}

/* round(sum_k a[k] b[k stride] / 2^30), k < 3: one rounding per entry, saturated. */
int32_t rm_dot3_q30(const int32_t *a, const int32_t *b, unsigned b_stride)
{
    int64_t acc = 0;
    for (unsigned k = 0; k < 3u; k++) acc += (int64_t)a[k] * b[k * b_stride];
    return rm_round_sat32(acc, 30u);
}

/* round((a b + c d) / 2^30), saturated: the two-term product of every rotation entry (one
 * out-of-line copy: GCC would otherwise inline it into each of its call sites; four
 * arguments, all in registers). */
static RM_NOINLINE int32_t dot2_q30(int32_t a, int32_t b, int32_t c, int32_t d)
{
    return rm_round_sat32((int64_t)a * b + (int64_t)c * d, 30u);
}

/* out = a b; out may alias a (computed row by row: row i of the product needs only row i
 * of a), never b. Rotation entries rounded once per entry; positions p = p_a + R_a p_b
 * with one rounding per product. Saturates (never wraps). */
void rm_pose_mul(rm_pose_t *out, const rm_pose_t *a, const rm_pose_t *b)
{
    for (unsigned i = 0; i < 3u; i++) {
        int32_t row[3];
        int64_t p = a->p_q32[i];
        for (unsigned k = 0; k < 3u; k++) {
            row[k] = rm_dot3_q30(a->r[i], &b->r[0][k], 3u);
            p += rm_mul64x32_shift(b->p_q32[k], a->r[i][k], 30);
        }
        for (unsigned j = 0; j < 3u; j++) out->r[i][j] = row[j];
        out->p_q32[i] = p;
    }
}

/* sin(h)/h for h in rad Q4.28 (|h| <= 2 after the theta saturation); Q2.30 out. */
static q2_30_t sinc_q30(q4_28_t h_q28, q2_30_t sin_h_q30)
{
    int32_t ah = h_q28 < 0 ? -h_q28 : h_q28;
    if (ah <= SINC_SERIES_LIMIT_Q28) {
        int32_t h30 = h_q28 * 4;                          /* |h| <= 0.5: exact in Q2.30 */
        return rm_sinc_series_q30(rm_mul_q30r(h30, h30)); /* omitted terms < 3e-11 */
    }
    /* |h| > 0.5: a plain quotient is well conditioned; one reciprocal (no division). */
    int32_t s = h_q28 < 0 ? -sin_h_q30 : sin_h_q30;
    return rm_sat32(rm_recip_apply(s, rm_recip_u64((uint64_t)ah), 28));
}

/*
 * f = f T with the element transform T = Rz(tau) Arc(theta / l, l), in place and without
 * forming T: the columns of f Rz(tau) are g = (gx, gy, gz) (what the Jacobian needs), then
 * the arc turns gx, gz about gy by theta and moves the origin by x gx + z gz with the
 * half-angle forms
 *   x = (1 - cos t)/k = l sin(h) sinc(h),  z = sin(t)/k = l sinc(h) cos(h),  h = t / 2,
 * exact and smooth through theta = 0 (no division by the curvature); the move is
 * l sinc(h) (sin(h) gx + cos(h) gz). 5 x 3 rounded two-term products and 3 64 x 32 ones
 * instead of a full pose product (27 + 9).
 * theta: rad Q4.28, saturated to +-4 rad; tau: rad Q4.28, any value; length (0, 2) m Q2.30.
 * arc and g (either may be NULL) receive the trig values and columns g[0..2][row] for
 * the Jacobian.
 */
/* The trig values of one element (theta clamped to +-4 rad here): sin and cos of h = theta / 2
 * and of tau, and sinc(h). Turns of h come straight from theta (halving a wrapped angle
 * would not do); |theta| <= 4 rad keeps them below 2^31 (no saturation) and the
 * int32 -> uint32 conversion is the exact modular one. noinline (with arc_apply): the
 * deep sin/cos and reciprocal calls then sit on a small frame, not on the loop's. */
static RM_NOINLINE void arc_trig(rm_kin_arc_t *t, q4_28_t theta, q4_28_t tau)
{
    if (theta > RM_KIN_THETA_LIMIT_Q28) theta = RM_KIN_THETA_LIMIT_Q28;
    if (theta < -RM_KIN_THETA_LIMIT_Q28) theta = -RM_KIN_THETA_LIMIT_Q28;
    rm_sincos_turns_q30((rm_turns_t)rm_mul_shift(theta, TURNS_PER_RAD_Q29, 30u), &t->sin_half,
                        &t->cos_half);
    rm_sincos_turns_q30(rm_turns_from_q28(tau), &t->sin_tau, &t->cos_tau);
    /* h = theta / 2: exact for even theta; the 1-LSB rounding (3.7e-9) is harmless */
    t->sinc_half = sinc_q30(theta / 2, t->sin_half);
}

/* f = f T from the element's trig values (the body of rm_kin_advance, formats there). */
static RM_NOINLINE void arc_apply(rm_pose_t *f, const rm_kin_arc_t *t, q2_30_t length_m_q30,
                                  q2_30_t g[3][3])
{
    q2_30_t sh = t->sin_half, ch = t->cos_half, st = t->sin_tau, ct = t->cos_tau;
    q2_30_t c = dot2_q30(ch, ch, -sh, sh);
    q2_30_t s = rm_mul_shift(sh, ch, 29u); /* 2 sin(h) cos(h) */
    /* x gx + z gz = l sinc(h) (sin(h) gx + cos(h) gz): l sinc(h) in Q32 (rounded) times a
     * unit-bounded Q30 combination of the columns */
    int64_t l_sinc = rm_mul64x32_shift(length_m_q30, t->sinc_half, 28);
    for (unsigned a = 0; a < 3u; a++) {
        int32_t *r = f->r[a];
        int32_t gx = dot2_q30(r[0], ct, r[1], st);
        int32_t gy = dot2_q30(r[1], ct, -r[0], st);
        int32_t gz = r[2];
        if (g != 0) {
            g[0][a] = gx;
            g[1][a] = gy;
            g[2][a] = gz;
        }
        f->p_q32[a] += rm_mul64x32_shift(l_sinc, dot2_q30(sh, gx, ch, gz), 30);
        r[0] = dot2_q30(c, gx, -s, gz);
        r[1] = gy;
        r[2] = dot2_q30(s, gx, c, gz);
    }
}

/* rm_kin_advance's body, inlined into rm_kin_advance_kappa too (one frame less there). */
static inline void advance(rm_pose_t *f, q4_28_t theta_rad_q28, q4_28_t tau_rad_q28,
                           q2_30_t length_m_q30, rm_kin_arc_t *arc, q2_30_t g[3][3])
{
    rm_kin_arc_t local;
    rm_kin_arc_t *t = arc != 0 ? arc : &local; /* the trig values are written in place */
    arc_trig(t, theta_rad_q28, tau_rad_q28);
    arc_apply(f, t, length_m_q30, g);
}

void rm_kin_advance(rm_pose_t *f, q4_28_t theta_rad_q28, q4_28_t tau_rad_q28, q2_30_t length_m_q30,
                    rm_kin_arc_t *arc, q2_30_t g[3][3])
{
    advance(f, theta_rad_q28, tau_rad_q28, length_m_q30, arc, g);
}

/* The element transform T itself: the identity advanced by one element (exact: the
 * products with 0 and 1 round to the single products of T's entries). */
void rm_kin_element(rm_pose_t *out, q4_28_t theta_rad_q28, q4_28_t tau_rad_q28,
                    q2_30_t length_m_q30, rm_kin_arc_t *arc)
{
    rm_pose_identity(out);
    rm_kin_advance(out, theta_rad_q28, tau_rad_q28, length_m_q30, arc, 0);
}

/* theta = kappa * l: kappa [1/m] Q16.16 times l [m] Q2.30 -> rad Q4.28, rounded.
 * Returns RM_ERR_RANGE (and the saturated value +-4 rad) if |theta| > 4 rad. */
int32_t rm_kin_theta_q28(q16_16_t kappa_per_m_q16, q2_30_t length_m_q30, q4_28_t *theta_q28)
{
    int32_t t = rm_mul_shift(kappa_per_m_q16, length_m_q30, 18u); /* saturated beyond +-8 */
    int32_t err = RM_ERR_RANGE;
    if (t > RM_KIN_THETA_LIMIT_Q28)
        t = RM_KIN_THETA_LIMIT_Q28;
    else if (t < -RM_KIN_THETA_LIMIT_Q28)
        t = -RM_KIN_THETA_LIMIT_Q28;
    else
        err = RM_OK;
    *theta_q28 = t;
    return err;
}

/* Element transform from the wire values (kappa [1/m] Q16.16, tau [rad] Q16.16, any
 * value: the twist is wrapped exactly). RM_ERR_RANGE when |kappa l| > 4 rad (saturated). */
int32_t rm_kin_element_kappa(rm_pose_t *out, q16_16_t kappa_per_m_q16, q16_16_t tau_rad_q16,
                             q2_30_t length_m_q30)
{
    rm_pose_identity(out);
    return rm_kin_advance_kappa(out, kappa_per_m_q16, tau_rad_q16, length_m_q30);
}

/* f = f T from the wire values (rm_kin_advance after rm_kin_element_kappa's conversion). */
int32_t rm_kin_advance_kappa(rm_pose_t *f, q16_16_t kappa_per_m_q16, q16_16_t tau_rad_q16,
                             q2_30_t length_m_q30)
{
    q4_28_t theta;
    int32_t err = rm_kin_theta_q28(kappa_per_m_q16, length_m_q30, &theta);
    advance(f, theta, rm_wrap_pi_q16_to_q28(tau_rad_q16), length_m_q30, 0, 0);
    return err;
}

/* Tip pose F_n of a chain, re-orthonormalised every RM_KIN_ORTHO_EVERY elements so that
 * rounding cannot make the rotation drift away from a rotation. RM_ERR_RANGE if an
 * element's bend saturated (the pose is still computed), RM_ERR_INVAL on NULL input. */
int32_t rm_kin_chain(rm_pose_t *tip, const q16_16_t *kappa_per_m_q16, const q16_16_t *tau_rad_q16,
                     uint32_t n, q2_30_t length_m_q30)
{
    int32_t status = RM_OK;
    if (tip == 0 || (n > 0 && (kappa_per_m_q16 == 0 || tau_rad_q16 == 0))) return RM_ERR_INVAL;
    rm_pose_identity(tip);
    for (uint32_t i = 0; i < n; i++) {
        if (rm_kin_advance_kappa(tip, kappa_per_m_q16[i], tau_rad_q16[i], length_m_q30) != 0) {
            status = RM_ERR_RANGE;
        }
        if ((i + 1u) % RM_KIN_ORTHO_EVERY == 0u) rm_pose_orthonormalise(tip);
    }
    rm_pose_orthonormalise(tip);
    return status;
}

/* sum of v[i]^2, i < n (n <= 4 Q30 values: exact in uint64); one copy for two users. */
static RM_NOINLINE uint64_t sum_sq(const int32_t *v, unsigned n)
{
    uint64_t acc = 0;
    for (unsigned i = 0; i < n; i++) acc += (uint64_t)((int64_t)v[i] * v[i]);
    return acc;
}

/* out = q (Q2.30) scaled to unit length with w >= 0 (out may be q); the zero quaternion
 * becomes the identity. One reciprocal square root; its saturated 1/0 scales 0 to 0.
 * noinline: one copy for rm_quat_normalise, rm_quat_from_rot and rm_rot_from_quat. */
static RM_NOINLINE void quat_unit(q2_30_t out[4], const q2_30_t q[4])
{
    uint64_t n2 = sum_sq(q, 4u);
    rm_recip_t rec = rm_rsqrt_u64(n2); /* 1 / |q| with |q| in Q30 */
    if (q[0] < 0) rec.m = -rec.m;      /* w >= 0: the sign goes into the scale */
    for (unsigned i = 0; i < 4u; i++) out[i] = rm_sat32(rm_recip_apply(q[i], rec, 30));
    if (n2 == 0) out[0] = Q2_30_ONE;
}

void rm_quat_normalise(q2_30_t q[4])
{
    quat_unit(q, q);
}

/* round((u + v) / 4), or round((u - v) / 4) if minus, for Q30 u, v (|u -+ v| < 2^32:
 * int64). noinline: GCC spills the 64-bit sum badly in shepperd's loop. */
static RM_NOINLINE int32_t quarter_sum(int32_t u, int32_t v, int minus)
{
    return rm_round_sat32(minus ? (int64_t)u - v : (int64_t)u + v, 2u);
}

/*
 * Quaternion of a rotation matrix, scaled by its largest component: Shepperd's method
 * without its square root and reciprocal. The largest of w, x, y, z (the argmax of
 * trace, r00, r11, r22, first on ties, as ik.pose_to_wire) comes from the diagonal,
 * 4 w^2 = 1 + tr, 4 q_a^2 = 1 + 2 r_aa - tr, the products of the others with it from
 * sums and differences of the off-diagonal pairs, 4 q_i q_j = r[u] -+ r[v]; dividing
 * every 4 q_i q_big by 4 gives q q_big: the same direction as the unit quaternion, robust
 * for every rotation including half turns, with |q q_big| = q_big in [1/2, 1] for a
 * rotation (the four 1 + e sum to 4, so the largest is >= 1: never the zero quaternion).
 * Its callers only use ratios (normalisation, the rotation log's atan2 and v / |v|).
 * Each component is one rounding of an exact sum (Q30 / 4: 4.7e-10 absolute).
 */
static void shepperd(q2_30_t q[4], const rm_pose_t *rot)
{
    /* flat row-major index of r[u]; r[v] is its transpose: (1, 2), (0, 2), (0, 1) */
    static const uint8_t U[4] = {0, 7, 2, 3}, V[4] = {0, 5, 6, 1};
    const int32_t *r = &rot->r[0][0];
    int32_t d0 = r[0], d1 = r[4], d2 = r[8];
    unsigned big = 0;
    /* trace < d0 <=> d1 + d2 < 0, and so on (|d| <= 1 in Q30: no int32 overflow) */
    if (d1 < -d2 || d0 < -d2 || d0 < -d1) big = d0 >= d1 && d0 >= d2 ? 1u : d1 >= d2 ? 2u : 3u;
    /* 4 q_big^2 = 1 + tr (w) or 1 + r_aa - r_bb - r_cc (axis a), in Q30 (<= 4), / 4:
     * saturates only for a matrix far from a rotation */
    int64_t n = Q2_30_ONE;
    for (unsigned k = 0; k < 3u; k++) {
        int64_t d = r[4u * k];
        n += big == 0u || k + 1u == big ? d : -d;
    }
    q[big] = rm_round_sat32(n, 2u);
    /* the transposed off-diagonal pair of q_i q_j depends only on i ^ j: (w,x) and (y,z):
     * r21, r12; (w,y) and (x,z): r02, r20; (w,z) and (x,y): r10, r01; minus when one of
     * the two is w */
    for (unsigned j = 0; j < 4u; j++) {
        if (j == big) continue;
        unsigned x = j ^ big;
        q[j] = quarter_sum(r[U[x]], r[V[x]], big == 0u || j == 0u);
    }
}

void rm_quat_from_rot(q2_30_t q[4], const rm_pose_t *rot)
{
    shepperd(q, rot);
    quat_unit(q, q); /* also makes w >= 0 */
}

/* Rotation matrix of a quaternion (normalised first, as ik.pose_from_wire does). For each
 * axis a with its cyclic successors b, c: r_aa = 1 - 2 (q_b^2 + q_c^2),
 * r_ab = 2 (q_a q_b - w q_c), r_ba = 2 (q_a q_b + w q_c); each entry one rounded two-term
 * product (Q60 -> Q30) of the quaternion scaled to length sqrt(2). */
void rm_rot_from_quat(rm_pose_t *rot, const q2_30_t q_in[4])
{
    /* w, x, y, z, then x, y again: the cyclic successors of axis a are q[a + 2], q[a + 3] */
    q2_30_t q[6];
    quat_unit(q, q_in);
    /* |q| = sqrt(2) (components < 1.5 in Q2.30): the products below are then 2 q_i q_j */
    for (unsigned i = 0; i < 4u; i++) q[i] = rm_mul_q30r(q[i], SQRT2_Q30);
    q[4] = q[1];
    q[5] = q[2];
    for (unsigned a = 0; a < 3u; a++) {
        unsigned b = a == 2u ? 0u : a + 1u;
        int32_t qa = q[a + 1u], qb = q[a + 2u], qc = q[a + 3u];
        rot->r[a][a] = Q2_30_ONE - dot2_q30(qb, qb, qc, qc);
        rot->r[a][b] = dot2_q30(qa, qb, -q[0], qc);
        rot->r[b][a] = dot2_q30(qa, qb, q[0], qc);
    }
}

/* Project the rotation back onto the rotations (quaternion round trip); position kept. */
void rm_pose_orthonormalise(rm_pose_t *pose)
{
    q2_30_t q[4];
    rm_quat_from_rot(q, pose);
    rm_rot_from_quat(pose, q);
}

void rm_pose_to_wire(rm_wire_pose_t *out, const rm_pose_t *pose)
{
    rm_quat_from_rot(out->quat_q30, pose);
    for (unsigned i = 0; i < 3u; i++) {
        out->position_q16[i] = rm_round_sat32(pose->p_q32[i], 16u);
    }
}

void rm_pose_from_wire(rm_pose_t *out, const rm_wire_pose_t *wire)
{
    rm_rot_from_quat(out, wire->quat_q30);
    for (unsigned i = 0; i < 3u; i++) out->p_q32[i] = (int64_t)wire->position_q16[i] * 65536;
}

/*
 * Rotation vector (axis * angle, angle in [0, pi]) of r, in rad Q4.28; returns the angle.
 * From shepperd()'s quaternion q q_big (unnormalised: everything below is a ratio):
 * v = q_big sin(angle / 2) axis, s = |v|, angle = atan2(2 s w, w^2 - s^2) (one CORDIC,
 * robust through half turns where the skew part of r vanishes), vector = v angle / s,
 * also for small angles (the vector's error stays the CORDIC's, absolute).
 */
q4_28_t rm_rot_log_q28(q4_28_t rotvec_rad_q28[3], const rm_pose_t *rot)
{
    q2_30_t q[4];
    int32_t *v = &q[1];
    shepperd(q, rot); /* w of either sign: -q is the same rotation, see the return */
    /* s = |v| in Q30 and 1/s from one reciprocal square root of |v|^2 (Q60): s = |v|^2 / |v|
     * (relative error ~1e-9; |v|^2 = 0 gives s = 0). |q| = q_big <= 1 keeps s < 2^31. */
    uint64_t s2 = sum_sq(v, 3u);
    rm_recip_t rec = rm_rsqrt_u64(s2);
    int32_t s = rm_sat32(rm_mul64x32_shift((int64_t)s2, rec.m, rec.shift));
    q4_28_t angle = rm_atan2_q28(rm_mul_shift(s, q[0], 29u), dot2_q30(q[0], q[0], -s, s));
    /* angle Q28 * 2^30 / s (Q30) = angle / s in Q28 (1/s = rec 2^30): with |q| = q_big in
     * [1/2, 1], in [2, 2 pi] but for the CORDIC's absolute error (1.7e-8 rad) at tiny s,
     * which the product with v below turns back into an absolute error of the vector;
     * s = 0 gives f = 0 */
    int32_t f = rm_sat32(rm_recip_apply(angle, rec, 30));
    for (unsigned i = 0; i < 3u; i++) rotvec_rad_q28[i] = rm_mul_shift(f, v[i], 30u);
    /* for w < 0 the angle is negative and the vector still v angle / s, that of -q */
    return angle < 0 ? -angle : angle;
}
