/*
 * fuzz_link.c - libFuzzer target for the link parser, the link state machine and the
 * generated message decoders (clang -fsanitize=fuzzer,address,undefined; mk/protocol.mk).
 *
 * Input layout: byte 0 picks the chunk size the bytes are fed in (the parser must not
 * care), the rest is the received stream. Checked on every input:
 *   - every frame the parser returns has a legal length, a sync byte and a good CRC;
 *   - a payload that decodes re-encodes to the same bytes, and its size is rm_msg_size's;
 *   - the link never has more than RM_LINK_WINDOW frames in flight, delivers 1..59-byte
 *     payloads, and everything it writes parses back as valid frames;
 *   - the counters add up: frames + errors never exceed what the bytes can hold.
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "rm_link.h"
#include "rm_msgs.h"

#define CHECK(cond)                                                                                \
    do {                                                                                           \
        if (!(cond)) abort();                                                                      \
    } while (0)

typedef struct sink {
    uint8_t buf[4096];
    uint16_t len;
} sink_t;

static int32_t sink_write(void *context, uint8_t port, const uint8_t *data, uint16_t len)
{
    sink_t *s = (sink_t *)context;
    (void)port;
    if (len > sizeof(s->buf) - s->len) s->len = 0; /* keep the last writes only */
    memcpy(&s->buf[s->len], data, len);
    s->len = (uint16_t)(s->len + len);
    return len;
}

static void check_frame(const uint8_t *f, uint8_t flen)
{
    uint16_t crc;
    CHECK(flen >= RM_LINK_FRAME_MIN && flen <= RM_LINK_FRAME_MAX);
    CHECK(f[0] == flen && f[flen - 1] == RM_LINK_SYNC);
    crc = rm_crc16(0xFFFFu, f, (uint16_t)(flen - 3u));
    CHECK(f[flen - 3] == (uint8_t)(crc >> 8) && f[flen - 2] == (uint8_t)crc);
}

static void check_payload(const uint8_t *p, uint16_t len)
{
    rm_msg_t msg;
    uint8_t again[RM_MSG_PAYLOAD_MAX];
    int32_t n;
    uint8_t count;
    int sized;
    if (rm_msg_decode(&msg, p, len) != RM_OK) return;
    n = rm_msg_encode(&msg, again, sizeof(again));
    CHECK(n == (int32_t)len && memcmp(again, p, len) == 0);
    for (count = 0, sized = 0; count <= RM_MSG_PAYLOAD_MAX; count++) {
        if (rm_msg_size(p[0], count) == (int32_t)len) sized = 1;
    }
    CHECK(sized);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    rm_frame_parser_t parser;
    rm_link_t link;
    rm_hal_t hal;
    sink_t sink;
    rm_frame_parser_t echo;
    uint16_t chunk, off, used;
    uint8_t flen;
    uint32_t now = 0;
    uint32_t frames = 0;
    if (size < 1u || size > 8192u) return 0;
    chunk = (uint16_t)(data[0] % 67u + 1u);
    data++;
    size--;

    /* 1. the bare parser, and the decoders on everything that looks like a payload */
    rm_frame_parser_init(&parser);
    for (off = 0; off < size;) {
        uint16_t len = (uint16_t)((size - off) < chunk ? (size - off) : chunk);
        used = 0;
        do {
            used = (uint16_t)(used
                              + rm_frame_feed(&parser, data + off + used, (uint16_t)(len - used),
                                              &flen));
            if (flen) {
                check_frame(parser.buf, flen);
                check_payload(&parser.buf[2], (uint16_t)(flen - RM_LINK_FRAME_MIN));
                frames++;
            }
        } while (flen || used < len);
        off = (uint16_t)(off + len);
    }
    CHECK(frames == parser.frames);
    /* a frame consumes its bytes for good, an error at least one byte */
    CHECK((uint32_t)parser.frames * RM_LINK_FRAME_MIN + parser.length_errors + parser.sync_errors
              + parser.crc_errors
          <= size);
    check_payload(data, (uint16_t)(size > 64u ? 64u : size));

    /* 2. the link: the same stream as received bytes, with sends and polls between chunks */
    memset(&sink, 0, sizeof(sink));
    memset(&hal, 0, sizeof(hal));
    hal.context = &sink;
    hal.uart_write = sink_write;
    CHECK(rm_link_init(&link, &hal, RM_PORT_TIP, now) == RM_OK);
    for (off = 0; off < size;) {
        uint16_t len = (uint16_t)((size - off) < chunk ? (size - off) : chunk);
        const uint8_t *payload;
        int32_t plen;
        used = 0;
        do {
            used = (uint16_t)(used
                              + rm_link_rx(&link, data + off + used, (uint16_t)(len - used), now));
            plen = rm_link_recv(&link, &payload);
            CHECK(plen >= 0 && plen <= (int32_t)RM_LINK_PAYLOAD_MAX);
            if (plen > 0) check_payload(payload, (uint16_t)plen);
        } while (plen > 0 || used < len);
        now += (uint32_t)data[off] * 997u;
        (void)rm_link_send(&link, data + off, len > RM_LINK_PAYLOAD_MAX ? 1u : len, now);
        rm_link_poll(&link, now);
        CHECK(rm_link_in_flight(&link) <= RM_LINK_WINDOW);
        CHECK(link.rto_us >= RM_LINK_RTO_MIN_US && link.rto_us <= RM_LINK_RTO_MAX_US);
        off = (uint16_t)(off + len);
    }
    /* everything the link wrote is a clean sequence of valid frames */
    rm_frame_parser_init(&echo);
    used = 0;
    do {
        used =
            (uint16_t)(used
                       + rm_frame_feed(&echo, sink.buf + used, (uint16_t)(sink.len - used), &flen));
        if (flen) check_frame(echo.buf, flen);
    } while (flen || used < sink.len);
    CHECK(echo.length_errors == 0 && echo.sync_errors == 0 && echo.crc_errors == 0);
    return 0;
}
