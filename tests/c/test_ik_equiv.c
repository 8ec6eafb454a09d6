/*
 * test_ik_equiv.c - the fixed-point distributed IK on pseudo-random goals, as the M0 runs it
 * (both schedules: the symmetric one in every other case).
 *
 * Built at -Os for Thumb by `make fw-qemu-test` (the image's compiler, flags and libgcc)
 * and run under qemu-arm. For each case it prints its inputs and every output of
 * rm_ik_chain_solve as integers; tests/test_image_qemu.py runs the same cases through the
 * host library (cffi) and requires the same numbers, bit for bit. Alone (make
 * fw-qemu-test) it only checks that every case runs without an error code.
 */
#include <stdint.h>
#include <stdio.h>

#include "rm_ik.h"
#include "rm_kin.h"

#define CASES 24u
#define N_MAX 7u
#define NODE_BYTES 640u /* >= rm_ik_node_size(), checked at run time */

static uint32_t state = 0x2545F491u;

static uint32_t rnd(void)
{
    state ^= state << 13;
    state ^= state >> 17;
    state ^= state << 5;
    return state;
}

/* uniform in [-span, span] (span < 2^30) */
static int32_t sym(int32_t span)
{
    return (int32_t)(rnd() % (2u * (uint32_t)span + 1u)) - span;
}

static uint64_t node_buf[N_MAX * NODE_BYTES / 8u];

int main(void)
{
    const q2_30_t length_q30 = (q2_30_t)(0.05 * (1 << 30));          /* 5 cm elements */
    const int32_t kappa_span_q16 = (int32_t)(0.45 / 0.05 * 65536.0); /* |kappa l| <= 0.45 */
    const int32_t tau_span_q16 = (int32_t)(0.5 * 65536.0);
    rm_ik_options_t opts;
    unsigned failures = 0;
    uint32_t c;

    if (rm_ik_node_size() > NODE_BYTES) {
        fprintf(stderr, "rm_ik_node_size %u > %u\n", (unsigned)rm_ik_node_size(), NODE_BYTES);
        return 1;
    }
    rm_ik_options_default(&opts);
    for (c = 0; c < CASES; c++) {
        uint32_t n = 3u + rnd() % (N_MAX - 2u);
        uint8_t window = (uint8_t)(2u + rnd() % 2u);
        uint8_t planar = (uint8_t)(rnd() & 1u);
        uint8_t schedule = (uint8_t)(c % 2u ? RM_IK_FLAG_SYMMETRIC : 0u); /* both, alternating */
        q16_16_t kappa[N_MAX], tau[N_MAX];
        rm_ik_pair_t start[N_MAX];
        rm_pose_t tip;
        rm_wire_pose_t wire;
        rm_ik_goal_msg_t goal;
        rm_ik_chain_result_t res;
        rm_ik_node_t *nodes = (rm_ik_node_t *)node_buf;
        uint32_t i;
        int32_t err;

        for (i = 0; i < n; i++) {
            kappa[i] = sym(kappa_span_q16);
            tau[i] = planar ? 0 : sym(tau_span_q16);
            start[i].kappa_q16 = sym(kappa_span_q16 / 4);
            start[i].tau_q16 = planar ? 0 : sym(tau_span_q16 / 4);
        }
        err = rm_kin_chain(&tip, kappa, tau, n, length_q30);
        rm_pose_to_wire(&wire, &tip);
        for (i = 0; i < 4u; i++) goal.quat_q30[i] = wire.quat_q30[i];
        for (i = 0; i < 3u; i++) goal.position_q16[i] = wire.position_q16[i];
        goal.flags = (uint8_t)((planar ? RM_IK_FLAG_PLANAR : 0u) | schedule);
        for (i = 0; i < n && err == 0; i++) {
            err =
                rm_ik_node_init(rm_ik_node_at(nodes, i), i, n, window, length_q30, start[i], &opts);
        }
        if (err == 0) err = rm_ik_chain_solve(nodes, n, &goal, 100u, 0, &res);
        if (err != 0) {
            failures++;
            fprintf(stderr, "case %u: error %ld\n", (unsigned)c, (long)err);
            continue;
        }
        printf("case %u n %u window %u flags %u goal", (unsigned)c, (unsigned)n, (unsigned)window,
               (unsigned)goal.flags);
        for (i = 0; i < 4u; i++) printf(" %ld", (long)goal.quat_q30[i]);
        for (i = 0; i < 3u; i++) printf(" %ld", (long)goal.position_q16[i]);
        printf(" start");
        for (i = 0; i < n; i++)
            printf(" %ld %ld", (long)start[i].kappa_q16, (long)start[i].tau_q16);
        printf(" result %lu %lu %lu %lu %u %u values", (unsigned long)res.sweeps,
               (unsigned long)res.local_solves, (unsigned long)res.messages,
               (unsigned long)res.error_q24, (unsigned)res.converged, (unsigned)res.stalled);
        for (i = 0; i < n; i++) {
            rm_ik_pair_t v = rm_ik_node_value(rm_ik_node_at(nodes, i));
            printf(" %ld %ld", (long)v.kappa_q16, (long)v.tau_q16);
        }
        printf("\n");
    }
    return failures ? 1 : 0;
}
