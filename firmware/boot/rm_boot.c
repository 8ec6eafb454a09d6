/* rm_boot.c - the chain bootloader's protocol (see rm_boot.h). */
#include "rm_boot.h"

#include <string.h>

#include "rm_err.h"
#include "rm_msgs.h"

#define DST_AT 1u
#define HOPS_AT 3u
#define ROUTED_HEADER 4u /* id, dst u16, hops u8 */
#define APP_INFO_OFFSET 0xC0u
#define APP_RECORD_OFFSET 0xD0u
#define APP_IMAGE_MAGIC 0x4D494D52u /* "RMIM" (boot_abi.h) */
#define APP_MIN_BYTES 0x100u        /* vectors and both records at least */

uint32_t rm_image_crc(uint32_t address, uint32_t len)
{
    /* the slot is 24 KiB: the length fits rm_crc16's 16 bits */
    return rm_crc16(0xFFFFu, (const uint8_t *)(uintptr_t)address, (uint16_t)len);
}

/* A word of the application slot (aligned: the CPU reads flash directly). */
static uint32_t app_word(const rm_boot_config_t *cfg, uint32_t offset)
{
    return *(const uint32_t *)(uintptr_t)(cfg->app_base + offset);
}

int32_t rm_boot_app_valid(const rm_boot_config_t *cfg)
{
    uint32_t len = app_word(cfg, APP_RECORD_OFFSET + 4u) - cfg->app_base;

    /* unsigned: an end below the base wraps far beyond the slot */
    if (app_word(cfg, APP_RECORD_OFFSET) != APP_IMAGE_MAGIC || (len & 3u) != 0u
        || len < APP_MIN_BYTES || len > cfg->app_slot_bytes - 4u)
        return 0;
    return rm_image_crc(cfg->app_base, len) == app_word(cfg, len);
}

int32_t rm_boot_init(rm_boot_t *boot, const rm_hal_t *hal, const rm_boot_config_t *cfg,
                     uint8_t flags)
{
    uint8_t port;
    int32_t err = 0;

    boot->hal = hal;
    boot->cfg = cfg;
    boot->flags = flags;
    for (port = 0; port < RM_PORT_COUNT && err == 0; port++)
        err = rm_link_init(&boot->link[port], hal, port, 0);
    return err;
}

static uint32_t now_of(const rm_boot_t *boot)
{
    return boot->hal->now_us(boot->hal->context);
}

/* A port that never heard a valid frame has no neighbour: nothing is sent there (its link
 * would hold the payloads forever and stall the chain). */
static int has_neighbour(const rm_boot_t *boot, uint8_t port)
{
    return boot->link[port].stats.rx_frames != 0u;
}

/* Toward the tip rm_boot_can_take made sure the link has room; toward the base a full
 * link drops the payload (see rm_boot_can_take). */
static void put(rm_boot_t *boot, uint8_t port, const uint8_t *p, uint16_t len)
{
    if (has_neighbour(boot, port)) (void)rm_link_send(&boot->link[port], p, len, now_of(boot));
}

/* BOOT_INFO to the host. A `result` other than RUNNING ends an update (DONE, or the
 * RM_ERR_* code that stopped it: the application then stays invalid). */
static void report(rm_boot_t *boot, int32_t result)
{
    uint8_t buf[RM_MSG_BOOT_INFO_SIZE];
    int32_t valid;

    if (result != RM_BOOT_RESULT_RUNNING) boot->updating = 0;
    boot->result = (int8_t)result;
    valid = rm_boot_app_valid(boot->cfg);
    buf[0] = RM_MSG_BOOT_INFO;
    rm_put_le16(&buf[DST_AT], RM_DST_HOST);
    buf[HOPS_AT] = 0;
    rm_put_le16(&buf[RM_MSG_BOOT_INFO_NODE_AT], boot->position);
    buf[RM_MSG_BOOT_INFO_FLAGS_AT] = (uint8_t)(boot->flags | (valid ? RM_BOOT_FLAG_APP_VALID : 0u));
    buf[RM_MSG_BOOT_INFO_PAGES_AT] = boot->pages_done;
    buf[RM_MSG_BOOT_INFO_RESULT_AT] = (uint8_t)boot->result;
    /* version and build id as the record holds them (little-endian, as on the wire) */
    memset(&buf[RM_MSG_BOOT_INFO_APP_VERSION_AT], 0, 8);
    if (valid)
        memcpy(&buf[RM_MSG_BOOT_INFO_APP_VERSION_AT],
               (const uint8_t *)(uintptr_t)(boot->cfg->app_base + APP_INFO_OFFSET + 4u), 8);
    memcpy(&buf[RM_MSG_BOOT_INFO_BOARD_AT], &boot->cfg->board_id, 4);
    buf[RM_MSG_BOOT_INFO_PROTOCOL_AT] = RM_PROTOCOL_VERSION;
    put(boot, RM_PORT_BASE, buf, RM_MSG_BOOT_INFO_SIZE);
}

/* The host checked board and protocol against BOOT_INFO before it sent the image; a node
 * checks only what keeps its own flash safe: the image fits the slot. */
static void on_begin(rm_boot_t *boot, const uint8_t *p)
{
    uint32_t bytes = rm_get_le32(&p[RM_MSG_BOOT_BEGIN_IMAGE_BYTES_AT]);
    uint16_t pos = boot->position;

    boot->updating = 0;
    if (pos >= 128u || (p[RM_MSG_BOOT_BEGIN_SELECT_AT + pos / 8u] >> (pos % 8u) & 1u) == 0u) return;
    boot->pages_done = 0;
    if (bytes > boot->cfg->app_slot_bytes) {
        report(boot, RM_ERR_RANGE);
        return;
    }
    boot->image_bytes = bytes;
    boot->image_crc = rm_get_le32(&p[RM_MSG_BOOT_BEGIN_CRC_AT]);
    boot->report_mask = (uint8_t)(p[RM_MSG_BOOT_BEGIN_REPORT_PAGES_AT] - 1u);
    boot->received = 0;
    boot->updating = 1;
}

/* The page holding byte `received - 1` is complete: program it; after the last one check
 * the whole image. */
static void page_complete(rm_boot_t *boot, uint32_t start)
{
    const rm_boot_config_t *cfg = boot->cfg;
    uint32_t len = boot->image_bytes - start;
    int32_t err;

    if (len > RM_BOOT_PAGE_BYTES) len = RM_BOOT_PAGE_BYTES;
    err = cfg->erase_page(cfg->app_base + start);
    if (err == 0) err = cfg->program(cfg->app_base + start, boot->page, len);
    boot->pages_done++;
    if (err == 0 && boot->received == boot->image_bytes) {
        err = RM_BOOT_RESULT_DONE;
        if (rm_image_crc(cfg->app_base, boot->image_bytes) != boot->image_crc
            || !rm_boot_app_valid(cfg))
            err = RM_ERR_CRC;
    } else if (err == 0 && (boot->pages_done & boot->report_mask) == 0u) {
    } else if (err == 0) {
        return;
    }
    report(boot, err);
}

static void on_data(rm_boot_t *boot, const uint8_t *p)
{
    uint32_t n = boot->image_bytes - boot->received;
    const uint8_t *src = &p[RM_MSG_BOOT_DATA_DATA_AT];

    if (n > RM_BOOT_CHUNK_BYTES) n = RM_BOOT_CHUNK_BYTES;
    /* a chunk may straddle two pages: up to the page end, program, then the rest */
    while (n > 0u && boot->updating) {
        uint32_t at = boot->received % RM_BOOT_PAGE_BYTES;
        uint32_t k = RM_BOOT_PAGE_BYTES - at;
        if (k > n) k = n;
        memcpy(boot->page + at, src, k);
        src += k;
        n -= k;
        boot->received += k;
        if (at + k == RM_BOOT_PAGE_BYTES || boot->received == boot->image_bytes)
            page_complete(boot, boot->received - at - k);
    }
}

static void on_payload(rm_boot_t *boot, uint8_t port, const uint8_t *p, uint16_t len)
{
    uint8_t buf[RM_LINK_PAYLOAD_MAX];
    uint16_t dst;

    if (len < ROUTED_HEADER) return;
    dst = rm_get_le16(&p[DST_AT]);
    /* from the tip only what goes to the host, from the base everything else: passed on
     * first, so the next node works on a chunk while this one programs it */
    if ((port == RM_PORT_TIP) != (dst == RM_DST_HOST)) return;
    memcpy(buf, p, len);
    if (buf[HOPS_AT] < 0xFFu) buf[HOPS_AT]++;
    put(boot, port == RM_PORT_TIP ? RM_PORT_BASE : RM_PORT_TIP, buf, len);
    if (dst != RM_DST_BROADCAST) return;
    boot->position = p[HOPS_AT];
    if (p[0] == RM_MSG_BOOT_QUERY && len == RM_MSG_BOOT_QUERY_SIZE) {
        report(boot, boot->result);
    } else if (p[0] == RM_MSG_BOOT_BEGIN && len == RM_MSG_BOOT_BEGIN_SIZE) {
        on_begin(boot, p);
    } else if (p[0] == RM_MSG_BOOT_DATA && len == RM_MSG_BOOT_DATA_SIZE && boot->updating) {
        on_data(boot, p);
    } else if (p[0] == RM_MSG_BOOT_RUN) {
        boot->run_pending = 1;
    }
}

/*
 * Flow control, toward the tip only: the base port is read while the tip link has room for
 * the largest payload (the link acknowledges a frame as it delivers it, so the payload
 * must then go somewhere); two unacknowledged payloads of at most 59 B leave room for a
 * third in its 128 B. The tip port is always read, so the acknowledgements that free the
 * tip link always get in (reading neither port while both links were full deadlocked).
 * What travels to the host (BOOT_INFO) is dropped when the base link is full: the host
 * asks again (BOOT_QUERY).
 */
int32_t rm_boot_can_take(const rm_boot_t *boot, uint8_t port)
{
    return port == RM_PORT_TIP || !has_neighbour(boot, RM_PORT_TIP)
           || rm_link_in_flight(&boot->link[RM_PORT_TIP]) < 2u;
}

uint16_t rm_boot_rx(rm_boot_t *boot, uint8_t port, const uint8_t *data, uint16_t len)
{
    uint16_t used = 0;
    uint32_t now_us = now_of(boot);

    while (rm_boot_can_take(boot, port)) {
        const uint8_t *payload;
        int32_t plen;
        used = (uint16_t)(used
                          + rm_link_rx(&boot->link[port], data + used, (uint16_t)(len - used),
                                       now_us));
        plen = rm_link_recv(&boot->link[port], &payload);
        if (plen > 0) {
            on_payload(boot, port, payload, (uint16_t)plen);
        } else if (used >= len) {
            break;
        }
    }
    return used;
}

void rm_boot_poll(rm_boot_t *boot)
{
    uint32_t now_us = now_of(boot);

    rm_link_poll(&boot->link[RM_PORT_BASE], now_us);
    rm_link_poll(&boot->link[RM_PORT_TIP], now_us);
    /* BOOT_RUN: once the copy passed on is acknowledged (at once at the tip), restart */
    if (boot->run_pending && rm_link_in_flight(&boot->link[RM_PORT_TIP]) == 0u) {
        boot->run_pending = 0;
        if (rm_boot_app_valid(boot->cfg)) boot->cfg->run_app();
    }
}
