/* rm_store.c - see rm_store.h. */
#include "rm_store.h"

#include <string.h>

#include "rm_err.h"
#include "rm_facts.h"
#include "rm_link.h"
#include "rm_msgs.h"

/* Offset of point slot `i` of direction `dir`. */
#define SLOT_AT(dir, i)                                                                            \
    ((uint16_t)(RM_STORE_POINTS_AT                                                                 \
                + ((unsigned)(dir) * RM_CALIB_MAX_POINTS + (unsigned)(i)) * RM_STORE_POINT_BYTES))

/* The layout of shared/facts.json as this file writes it. */
typedef char
    rm_store_layout_check[(RM_STORE_SEQ_AT == 4u && RM_STORE_ID_AT == 8u && RM_STORE_DATE_AT == 12u
                           && RM_STORE_COUNT_AT == 16u && RM_STORE_POINTS_AT == 18u
                           && RM_STORE_POINT_BYTES == 4u
                           && SLOT_AT(RM_CALIB_DIR_COUNT, 0) == RM_STORE_CRC_AT
                           && RM_STORE_RECORD_BYTES == RM_STORE_CRC_AT + 2u
                           && RM_STORE_RECORD_BYTES <= RM_STORE_PAGE_BYTES && RM_STORE_PAGES == 2u)
                              ? 1
                              : -1];

static int has_store(const rm_hal_t *hal)
{
    const rm_hal_store_t *s = hal->store;
    return s != 0 && s->erase != 0 && s->program != 0 && s->read != 0;
}

/* `crc` continued over bytes [from, RM_STORE_CRC_AT) of the page as it reads now. */
static int32_t crc_from(const rm_hal_t *hal, uint8_t page, uint16_t from, uint16_t *crc)
{
    uint8_t buf[RM_STORE_CHUNK_BYTES];
    while (from < RM_STORE_CRC_AT) {
        uint16_t n = (uint16_t)(RM_STORE_CRC_AT - from);
        int32_t err;
        if (n > RM_STORE_CHUNK_BYTES) n = RM_STORE_CHUNK_BYTES;
        err = hal->store->read(hal->context, page, from, buf, n);
        if (err) return err;
        *crc = rm_crc16(*crc, buf, n);
        from = (uint16_t)(from + n);
    }
    return RM_OK;
}

static int count_ok(uint8_t count)
{
    return count == 0u || (count >= 2u && count <= RM_CALIB_MAX_POINTS);
}

/* 1 and the header in `info` if `page` holds a valid record, 0 if not (info untouched), or
 * the HAL's error. */
static RM_NOINLINE int32_t page_valid(const rm_hal_t *hal, uint8_t page, rm_store_info_t *info)
{
    uint8_t h[RM_STORE_POINTS_AT];
    uint8_t stored[2];
    uint16_t crc;
    int32_t err = hal->store->read(hal->context, page, 0, h, sizeof(h));
    if (err) return err;
    if (rm_get_le32(h) != RM_STORE_MAGIC || !count_ok(h[RM_STORE_COUNT_AT])
        || !count_ok(h[RM_STORE_COUNT_AT + 1u])) {
        return 0;
    }
    err = hal->store->read(hal->context, page, RM_STORE_CRC_AT, stored, sizeof(stored));
    if (err) return err;
    crc = rm_crc16(0xFFFFu, h, sizeof(h));
    err = crc_from(hal, page, sizeof(h), &crc);
    if (err) return err;
    if (crc != rm_get_le16(stored)) return 0;
    info->seq = rm_get_le32(&h[RM_STORE_SEQ_AT]);
    info->id = rm_get_le32(&h[RM_STORE_ID_AT]);
    info->date = rm_get_le32(&h[RM_STORE_DATE_AT]);
    info->page = page;
    info->count[RM_CALIB_DIR_POS] = h[RM_STORE_COUNT_AT];
    info->count[RM_CALIB_DIR_NEG] = h[RM_STORE_COUNT_AT + 1u];
    return 1;
}

int32_t rm_store_find(const rm_hal_t *hal, rm_store_info_t *info)
{
    rm_store_info_t other;
    int32_t v0, v1;
    memset(info, 0, sizeof(*info));
    if (!has_store(hal)) return RM_ERR_UNSUPPORTED;
    v0 = page_valid(hal, 0, info);
    if (v0 < 0) return v0;
    v1 = page_valid(hal, 1, &other);
    if (v1 < 0) return v1;
    /* newer by wrapping difference: seq counts on past 2^32 stores without a reset */
    if (v1 && (!v0 || (int32_t)(other.seq - info->seq) > 0)) {
        *info = other;
        return 1;
    }
    return v0 ? 0 : RM_ERR_CRC;
}

int32_t rm_store_point(const rm_hal_t *hal, uint8_t page, uint8_t dir, uint8_t index,
                       int16_t *temp_c_q8, int16_t *kappa_q10)
{
    uint8_t slot[RM_STORE_POINT_BYTES];
    int32_t err;
    if (!has_store(hal)) return RM_ERR_UNSUPPORTED;
    if (dir >= RM_CALIB_DIR_COUNT || index >= RM_CALIB_MAX_POINTS) return RM_ERR_INVAL;
    err = hal->store->read(hal->context, page, SLOT_AT(dir, index), slot, sizeof(slot));
    if (err) return err;
    *temp_c_q8 = (int16_t)rm_get_le16(slot);
    *kappa_q10 = (int16_t)rm_get_le16(&slot[2]);
    return RM_OK;
}

int32_t rm_store_write(const rm_hal_t *hal, const rm_calib_t *calib, uint32_t id, uint32_t date)
{
    rm_store_info_t info;
    /* the header as it will read (magic included: the CRC covers it), then one slot */
    uint8_t h[RM_STORE_POINTS_AT];
    uint8_t slot[RM_STORE_POINT_BYTES];
    uint16_t crc, check;
    uint8_t page, dir, i;
    int32_t err = rm_store_find(hal, &info);
    if (err < 0 && err != RM_ERR_CRC) return err;
    if (calib->dir[RM_CALIB_DIR_POS].count < 2u && calib->dir[RM_CALIB_DIR_NEG].count < 2u) {
        return RM_ERR_INVAL;
    }
    page = err >= 0 ? (uint8_t)(1 - err) : 0u;
    rm_put_le32(h, RM_STORE_MAGIC);
    rm_put_le32(&h[RM_STORE_SEQ_AT], err >= 0 ? info.seq + 1u : 1u);
    rm_put_le32(&h[RM_STORE_ID_AT], id);
    rm_put_le32(&h[RM_STORE_DATE_AT], date);
    for (dir = 0; dir < RM_CALIB_DIR_COUNT; dir++) {
        uint8_t n = calib->dir[dir].count;
        h[RM_STORE_COUNT_AT + dir] = n >= 2u ? n : 0u;
    }
    crc = rm_crc16(0xFFFFu, h, sizeof(h));
    err = hal->store->erase(hal->context, page);
    if (err) return err;
    err = hal->store->program(hal->context, page, RM_STORE_SEQ_AT, &h[RM_STORE_SEQ_AT],
                              (uint16_t)(sizeof(h) - RM_STORE_SEQ_AT));
    if (err) return err;
    for (dir = 0; dir < RM_CALIB_DIR_COUNT; dir++) {
        const rm_calib_curve_t *c = &calib->dir[dir];
        for (i = 0; i < RM_CALIB_MAX_POINTS; i++) {
            if (i < h[RM_STORE_COUNT_AT + dir]) {
                rm_put_le16(slot, (uint16_t)c->temp_c_q8[i]);
                rm_put_le16(&slot[2], (uint16_t)c->kappa_q10[i]);
                err = hal->store->program(hal->context, page, SLOT_AT(dir, i), slot, sizeof(slot));
                if (err) return err;
            } else {
                memset(slot, 0xFF, sizeof(slot)); /* left erased */
            }
            crc = rm_crc16(crc, slot, sizeof(slot));
        }
    }
    /* read back before the commit: the magic goes only onto a page that holds the table */
    check = rm_crc16(0xFFFFu, h, RM_STORE_SEQ_AT);
    err = crc_from(hal, page, RM_STORE_SEQ_AT, &check);
    if (err) return err;
    if (check != crc) return RM_ERR_CRC;
    rm_put_le16(slot, crc);
    err = hal->store->program(hal->context, page, RM_STORE_CRC_AT, slot, 2);
    if (err) return err;
    err = hal->store->program(hal->context, page, 0, h, RM_STORE_SEQ_AT); /* the commit */
    if (err) return err;
    err = rm_store_find(hal, &info);
    if (err < 0) return err;
    return err == page && info.seq == rm_get_le32(&h[RM_STORE_SEQ_AT]) ? RM_OK : RM_ERR_CRC;
}

int32_t rm_store_load(const rm_hal_t *hal, rm_calib_t *calib)
{
    rm_store_info_t info;
    int32_t page = rm_store_find(hal, &info);
    uint8_t dir, i;
    if (page < 0) return page;
    for (dir = 0; dir < RM_CALIB_DIR_COUNT; dir++) {
        rm_calib_curve_t *c = &calib->dir[dir];
        uint8_t n = info.count[dir];
        int32_t err = RM_OK;
        if (n == 0u) continue;
        /* straight into the table, validated in place: no second copy */
        memset(c, 0, sizeof(*c));
        for (i = 0; i < n && err == RM_OK; i++) {
            err = rm_store_point(hal, (uint8_t)page, dir, i, &c->temp_c_q8[i], &c->kappa_q10[i]);
        }
        if (err == RM_OK) err = rm_calib_validate(dir, c->temp_c_q8, c->kappa_q10, n);
        if (err) {
            memset(c, 0, sizeof(*c));
            return err;
        }
        c->count = n;
    }
    return RM_OK;
}
