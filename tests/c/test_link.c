/*
 * test_link.c - the link layer in plain C (built with ASan/UBSan by mk/protocol.mk and run
 * by `make test`): the committed vectors (shared/vectors/frames.json, as the generated
 * rm_link_vectors.h), the CRC check value, and two links exchanging 2,000 payloads over a
 * wire that drops and corrupts frames, delivered in order and exactly once.
 */
#include <stdio.h>
#include <string.h>

#include "rm_link.h"
#include "rm_link_vectors.h"
#include "rm_msgs.h"

static int failures;

#define EXPECT(cond)                                                                               \
    do {                                                                                           \
        if (!(cond)) {                                                                             \
            fprintf(stderr, "%s:%d: expected %s\n", __FILE__, __LINE__, #cond);                    \
            failures++;                                                                            \
        }                                                                                          \
    } while (0)

/* ---- vectors */

static void test_vectors(void)
{
    size_t i;
    const uint8_t check[] = "123456789";
    EXPECT(rm_crc16(0xFFFFu, check, 9) == 0x29B1u);
    for (i = 0; i < RM_LINK_VECTOR_COUNT; i++) {
        const rm_link_vector_t *v = &rm_link_vectors[i];
        uint8_t out[RM_LINK_FRAME_MAX];
        rm_frame_parser_t p;
        uint8_t flen;
        uint16_t used;
        int32_t n = rm_frame_encode(v->kind, v->seq, v->payload, v->payload_len, out, sizeof(out));
        EXPECT(n == v->frame_len && memcmp(out, v->frame, v->frame_len) == 0);
        rm_frame_parser_init(&p);
        used = rm_frame_feed(&p, v->frame, v->frame_len, &flen);
        EXPECT(used == v->frame_len && flen == v->frame_len);
        EXPECT(memcmp(p.buf, v->frame, v->frame_len) == 0);
        if (v->payload_len) {
            rm_msg_t msg;
            uint8_t again[RM_MSG_PAYLOAD_MAX];
            EXPECT(rm_msg_decode(&msg, v->payload, v->payload_len) == RM_OK);
            EXPECT(msg.id == v->payload[0]);
            n = rm_msg_encode(&msg, again, sizeof(again));
            EXPECT(n == v->payload_len && memcmp(again, v->payload, v->payload_len) == 0);
            EXPECT(rm_msg_decode(&msg, v->payload, (uint16_t)(v->payload_len - 1u)) < 0);
            EXPECT(rm_msg_encode(&msg, again, (uint16_t)(v->payload_len - 1u)) == RM_ERR_FULL);
        }
        if (failures) fprintf(stderr, "  (vector %u: %s)\n", (unsigned)i, v->name);
    }
}

/* ---- a lossy wire between two links */

typedef struct wire {
    uint8_t buf[8192];
    uint16_t len;
    uint32_t rng;
    uint32_t writes;
} wire_t;

static uint32_t lcg(uint32_t *s)
{
    *s = *s * 1664525u + 1013904223u;
    return *s >> 8;
}

/* Each uart_write is one frame: drop 8 %, flip a bit in 8 %, else pass. */
static int32_t wire_write(void *context, uint8_t port, const uint8_t *data, uint16_t len)
{
    wire_t *w = (wire_t *)context;
    uint32_t r = lcg(&w->rng) % 100u;
    (void)port;
    w->writes++;
    if (r < 8u || len > sizeof(w->buf) - w->len) return len;
    memcpy(&w->buf[w->len], data, len);
    if (r < 16u) w->buf[w->len + lcg(&w->rng) % len] ^= (uint8_t)(1u << (lcg(&w->rng) % 8u));
    w->len = (uint16_t)(w->len + len);
    return len;
}

/* Deliver what `from` wrote to `to`; payloads must be the counter sequence 0, 1, 2, ... */
static void deliver(wire_t *from, rm_link_t *to, uint32_t now, uint32_t *next_expected)
{
    uint16_t used = 0;
    int32_t plen;
    const uint8_t *payload;
    do {
        used =
            (uint16_t)(used + rm_link_rx(to, from->buf + used, (uint16_t)(from->len - used), now));
        plen = rm_link_recv(to, &payload);
        if (plen > 0) {
            uint32_t got = (uint32_t)payload[0] | (uint32_t)payload[1] << 8;
            EXPECT(got == *next_expected);
            EXPECT(plen == (int32_t)(2u + got % 50u));
            *next_expected = got + 1u;
        }
    } while (plen > 0 || used < from->len);
    from->len = 0;
}

static void test_lossy_pair(void)
{
    rm_link_t a, b;
    rm_hal_t hal_a, hal_b;
    wire_t wa, wb; /* what a wrote (goes to b), what b wrote */
    uint32_t sent_a = 0, sent_b = 0, got_a = 0, got_b = 0;
    uint32_t now = 0xFFF00000u; /* the clock wraps during the run */
    uint32_t step;
    const uint32_t total = 2000u;
    memset(&wa, 0, sizeof(wa));
    memset(&wb, 0, sizeof(wb));
    wa.rng = 1u;
    wb.rng = 2u;
    memset(&hal_a, 0, sizeof(hal_a));
    memset(&hal_b, 0, sizeof(hal_b));
    hal_a.context = &wa;
    hal_a.uart_write = wire_write;
    hal_b.context = &wb;
    hal_b.uart_write = wire_write;
    EXPECT(rm_link_init(&a, &hal_a, RM_PORT_TIP, now) == RM_OK);
    EXPECT(rm_link_init(&b, &hal_b, RM_PORT_BASE, now) == RM_OK);
    EXPECT(rm_link_init(&b, 0, RM_PORT_BASE, now) == RM_ERR_INVAL);
    EXPECT(rm_link_init(&b, &hal_b, 2, now) == RM_ERR_INVAL);
    EXPECT(rm_link_init(&b, &hal_b, RM_PORT_BASE, now) == RM_OK);
    for (step = 0; step < 2000000u && (got_a < total || got_b < total); step++) {
        uint8_t msg[52];
        uint8_t i;
        if (sent_a < total) {
            uint8_t len = (uint8_t)(2u + sent_a % 50u);
            msg[0] = (uint8_t)sent_a;
            msg[1] = (uint8_t)(sent_a >> 8);
            for (i = 2; i < len; i++) msg[i] = (uint8_t)(i * 7u);
            if (rm_link_send(&a, msg, len, now) == RM_OK) sent_a++;
        }
        if (sent_b < total) {
            uint8_t len = (uint8_t)(2u + sent_b % 50u);
            msg[0] = (uint8_t)sent_b;
            msg[1] = (uint8_t)(sent_b >> 8);
            for (i = 2; i < len; i++) msg[i] = (uint8_t)(i * 7u);
            if (rm_link_send(&b, msg, len, now) == RM_OK) sent_b++;
        }
        rm_link_poll(&a, now);
        rm_link_poll(&b, now);
        EXPECT(rm_link_in_flight(&a) <= RM_LINK_WINDOW);
        deliver(&wa, &b, now, &got_b);
        deliver(&wb, &a, now, &got_a);
        now += 1000u; /* 1 ms per step */
    }
    EXPECT(got_a == total && got_b == total);
    EXPECT(a.stats.retransmits > 0
           && b.stats.crc_errors + b.stats.length_errors + b.stats.sync_errors > 0);
    EXPECT(a.stats.tx_frames == total && b.stats.tx_frames == total);
    printf("test_link: 2 x %u payloads through a lossy wire in %u ms: a retransmits %u, "
           "timeouts %u, naks rx %u; b crc %u, length %u, sync %u, duplicates %u, "
           "out of order %u; rto a %u us; sizeof(rm_link_t) %u\n",
           (unsigned)total, (unsigned)step, (unsigned)a.stats.retransmits,
           (unsigned)a.stats.timeouts, (unsigned)a.stats.naks_received,
           (unsigned)b.stats.crc_errors, (unsigned)b.stats.length_errors,
           (unsigned)b.stats.sync_errors, (unsigned)b.stats.duplicates,
           (unsigned)b.stats.out_of_order, (unsigned)a.rto_us, (unsigned)sizeof(rm_link_t));
}

/* The typed wrappers: an IK_PREFIX through its own struct, and the errors. */
static void test_typed_messages(void)
{
    rm_msg_ik_prefix_t m, back;
    uint8_t buf[RM_MSG_PAYLOAD_MAX];
    uint8_t i;
    memset(&m, 0, sizeof(m));
    for (i = 0; i < 4; i++) m.quat[i] = (q2_30_t)(0x40000000 - 12345 * i);
    for (i = 0; i < 3; i++) m.pos[i] = (q16_16_t)(-65536 * (int32_t)i - 7);
    m.sweep = 513;
    m.count = 2;
    m.pairs[0].kappa = -131072;
    m.pairs[1].tau = 205887; /* pi Q16.16 */
    EXPECT(rm_msg_ik_prefix_encode(&m, buf, sizeof(buf)) == RM_MSG_IK_PREFIX_SIZE + 16);
    EXPECT(buf[0] == RM_MSG_IK_PREFIX && buf[29] == 1 && buf[30] == 2 && buf[31] == 2);
    EXPECT(buf[32] == 0x00 && buf[33] == 0x00 && buf[34] == 0xFE && buf[35] == 0xFF);
    memset(&back, 0x55, sizeof(back));
    EXPECT(rm_msg_ik_prefix_decode(&back, buf, RM_MSG_IK_PREFIX_SIZE + 16) == RM_OK);
    EXPECT(back.sweep == 513 && back.count == 2 && back.pairs[0].kappa == -131072);
    EXPECT(back.pairs[1].tau == 205887 && back.pos[2] == -131079);
    EXPECT(back.quat[3] == 0x40000000 - 37035);
    EXPECT(rm_msg_ik_prefix_decode(&back, buf, RM_MSG_IK_PREFIX_SIZE + 8) == RM_ERR_FRAME);
    m.count = 3;
    EXPECT(rm_msg_ik_prefix_encode(&m, buf, sizeof(buf)) == RM_ERR_INVAL);
    buf[31] = 3;
    EXPECT(rm_msg_ik_prefix_decode(&back, buf, RM_MSG_IK_PREFIX_SIZE + 24) == RM_ERR_RANGE);
    buf[0] = RM_MSG_IK_SUFFIX;
    EXPECT(rm_msg_ik_prefix_decode(&back, buf, RM_MSG_IK_PREFIX_SIZE) == RM_ERR_INVAL);
    EXPECT(rm_msg_size(RM_MSG_IK_SUFFIX, 2) == 53 && rm_msg_size(0, 0) == RM_ERR_UNSUPPORTED);
    EXPECT(rm_msg_is_routed(RM_MSG_PING) == 1 && rm_msg_is_routed(RM_MSG_IK_GOAL) == 0);
}

static int32_t discard_write(void *context, uint8_t port, const uint8_t *data, uint16_t len)
{
    (void)context;
    (void)port;
    (void)data;
    return len;
}

/* A bogus length swallows two frames; both come out of the re-scan queue, the second one
 * from a call with no new bytes at all (data NULL, len 0). */
static void test_rescan_queue_drains_without_input(void)
{
    uint8_t stream[64];
    uint8_t f1[8], f2[8];
    rm_link_t link;
    rm_hal_t hal;
    const uint8_t *payload;
    uint16_t used;
    memset(stream, 0, sizeof(stream));
    memset(&hal, 0, sizeof(hal));
    hal.uart_write = discard_write;
    EXPECT(rm_link_init(&link, &hal, RM_PORT_BASE, 0) == RM_OK);
    EXPECT(rm_frame_encode(RM_LINK_KIND_DATA, 0, (const uint8_t *)"AAA", 3, f1, 8) == 8);
    EXPECT(rm_frame_encode(RM_LINK_KIND_DATA, 1, (const uint8_t *)"BBB", 3, f2, 8) == 8);
    stream[0] = 48; /* claims 48 bytes: ends on a zero, a sync error */
    stream[1] = RM_LINK_KIND_DATA;
    stream[2] = RM_LINK_SYNC;
    memcpy(&stream[3], f1, 8);
    memcpy(&stream[11], f2, 8);
    {
        uint8_t syn[RM_LINK_FRAME_MIN];
        EXPECT(rm_frame_encode(RM_LINK_KIND_SYN, 0, 0, 0, syn, sizeof(syn)) == 5);
        EXPECT(rm_link_rx(&link, syn, sizeof(syn), 0) == sizeof(syn));
    }
    used = rm_link_rx(&link, stream, 48, 0);
    EXPECT(used == 48);
    EXPECT(rm_link_recv(&link, &payload) == 3 && payload[0] == 'A');
    EXPECT(rm_link_rx(&link, 0, 0, 1) == 0);
    EXPECT(rm_link_recv(&link, &payload) == 3 && payload[0] == 'B');
    EXPECT(rm_link_rx(&link, 0, 0, 2) == 0);
    EXPECT(rm_link_recv(&link, &payload) == 0);
    /* the zeros after f2: one length error, then hunting for a sync drops the rest */
    EXPECT(link.stats.sync_errors == 1 && link.stats.length_errors == 1);
}

int main(void)
{
    test_vectors();
    test_typed_messages();
    test_rescan_queue_drains_without_input();
    test_lossy_pair();
    if (failures) {
        fprintf(stderr, "test_link: %d failure(s)\n", failures);
        return 1;
    }
    printf("test_link: %u vectors ok\n", (unsigned)RM_LINK_VECTOR_COUNT);
    return 0;
}
