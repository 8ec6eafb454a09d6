/* rm_node_calib.c - calibration upload and read-back: CALIB_BEGIN, CALIB_POINTS,
 * CALIB_COMMIT and CALIB_READ (docs/node.md, "Calibration upload"), and the persisted
 * record: CALIB_STORE, CALIB_INFO_REQUEST, CALIB_STORED_READ ("Persisted calibration"). */
#include "rm_node_internal.h"

#include "rm_store.h"

#define CALIB_DATA_MAX                                                                             \
    (RM_MSG_CALIB_DATA_SIZE + RM_MSG_CALIB_DATA_MAX_ITEMS * RM_MSG_CALIB_DATA_ITEM_SIZE)

/*
 * CALIB_READ (stored = 0): a chunk of the active table of direction `dir` (checked) as
 * CALIB_DATA; CALIB_STORED_READ (stored = 1): of the newest valid record in flash, read
 * point by point (total 0 without one).
 */
void node_send_calib_data(rm_node_t *node, uint8_t dir, uint8_t start, uint8_t count, int stored)
{
    uint8_t buf[CALIB_DATA_MAX];
    const rm_calib_curve_t *curve = &node->calib.dir[dir];
    uint8_t *item = &buf[RM_MSG_CALIB_DATA_POINTS_AT];
    rm_store_info_t info;
    int32_t page = stored ? rm_store_find(node->hal, &info) : 0;
    uint8_t total = stored ? info.count[dir] : curve->count; /* find zeroes info on failure */
    if (count > RM_MSG_CALIB_DATA_MAX_ITEMS) count = RM_MSG_CALIB_DATA_MAX_ITEMS;
    if (start >= total)
        count = 0;
    else if (count > total - start)
        count = (uint8_t)(total - start);
    buf[RM_MSG_CALIB_DATA_DIRECTION_AT] = dir;
    buf[RM_MSG_CALIB_DATA_TOTAL_AT] = total;
    buf[RM_MSG_CALIB_DATA_START_AT] = start;
    buf[RM_MSG_CALIB_DATA_COUNT_AT] = count;
    for (unsigned i = 0; i < count; i++, item += RM_MSG_CALIB_DATA_ITEM_SIZE) {
        int16_t t = curve->temp_c_q8[start + i];
        int16_t k = curve->kappa_q10[start + i];
        /* a failed read leaves the active point: the record was valid a moment ago, and the
         * host compares the downloaded table with CALIB_INFO's counts anyway */
        if (stored)
            (void)rm_store_point(node->hal, (uint8_t)page, dir, (uint8_t)(start + i), &t, &k);
        rm_put_le16(&item[RM_ITEM_CALIB_POINT_TEMP_C_AT], (uint16_t)t);
        rm_put_le32(&item[RM_ITEM_CALIB_POINT_KAPPA_AT], (uint32_t)((q16_16_t)k * 64));
    }
    node_reply(node, buf, RM_MSG_CALIB_DATA,
               (uint16_t)(RM_MSG_CALIB_DATA_SIZE + RM_MSG_CALIB_DATA_ITEM_SIZE * count));
}

/* The CALIB_* requests (checked). */
void node_calib_begin(rm_node_t *node, const uint8_t *p)
{
    rm_node_upload_t *up = &node->upload;
    memset(up, 0, sizeof(*up));
    up->direction = p[RM_MSG_CALIB_BEGIN_DIRECTION_AT];
    up->points = p[RM_MSG_CALIB_BEGIN_POINTS_AT];
    if (up->direction >= RM_CALIB_DIR_COUNT || up->points < 2u
        || up->points > RM_CALIB_MAX_POINTS) {
        up->points = 0; /* nothing open: the commit answers RM_ERR_INVAL */
    }
}

void node_calib_points(rm_node_t *node, const uint8_t *p)
{
    rm_node_upload_t *up = &node->upload;
    unsigned at = p[RM_MSG_CALIB_POINTS_START_AT];
    unsigned end = at + p[RM_MSG_CALIB_POINTS_COUNT_AT];
    const uint8_t *item = &p[RM_MSG_CALIB_POINTS_POINTS_AT];
    if (p[RM_MSG_CALIB_POINTS_DIRECTION_AT] != up->direction || end > up->points) {
        up->bad = 1;
        return;
    }
    for (; at < end; at++, item += RM_MSG_CALIB_POINTS_ITEM_SIZE) {
        q16_16_t k = (q16_16_t)rm_get_le32(&item[RM_ITEM_CALIB_POINT_KAPPA_AT]);
        /* Q16.16 -> Q5.10 rounded; beyond +-32 1/m it cannot be valid anyway */
        if (k > (32 << 16) - 64 || k < -(32 << 16)) {
            up->bad = 1;
            continue;
        }
        up->temp_c_q8[at] = (int16_t)rm_get_le16(&item[RM_ITEM_CALIB_POINT_TEMP_C_AT]);
        up->kappa_q10[at] = (int16_t)((k + 32) >> 6);
        up->received |= (uint16_t)(1u << at);
    }
}

/* CALIB_COMMIT: the code its ERROR answers (the upload is closed either way). */
int32_t node_calib_commit(rm_node_t *node, const uint8_t *p)
{
    rm_node_upload_t *up = &node->upload;
    int32_t code;
    if (up->points == 0u || p[RM_MSG_CALIB_COMMIT_POINTS_AT] != up->points
        || p[RM_MSG_CALIB_COMMIT_DIRECTION_AT] != up->direction
        || up->received != (uint16_t)((1u << up->points) - 1u)) {
        code = RM_ERR_INVAL;
    } else if (up->bad) {
        code = RM_ERR_RANGE;
    } else {
        code = rm_calib_load(&node->calib, up->direction, up->temp_c_q8, up->kappa_q10, up->points);
    }
    up->points = 0;
    return code;
}

/* CALIB_STORE: the code its ERROR answers. */
int32_t node_calib_store(rm_node_t *node, const uint8_t *p)
{
    return rm_store_write(node->hal, &node->calib, rm_get_le32(&p[RM_MSG_CALIB_STORE_ID_AT]),
                          rm_get_le32(&p[RM_MSG_CALIB_STORE_DATE_AT]));
}

/* CALIB_INFO_REQUEST: the newest valid record's header as CALIB_INFO (valid 0 without). */
void node_send_calib_info(rm_node_t *node)
{
    uint8_t buf[RM_MSG_CALIB_INFO_SIZE];
    rm_store_info_t info;
    /* any failure (no store, no record, a HAL error) reads as "no valid record": info is
     * zeroed then */
    buf[RM_MSG_CALIB_INFO_VALID_AT] = rm_store_find(node->hal, &info) >= 0;
    buf[RM_MSG_CALIB_INFO_PAGE_AT] = info.page;
    rm_put_le32(&buf[RM_MSG_CALIB_INFO_SEQ_AT], info.seq);
    rm_put_le32(&buf[RM_MSG_CALIB_INFO_ID_AT], info.id);
    rm_put_le32(&buf[RM_MSG_CALIB_INFO_DATE_AT], info.date);
    buf[RM_MSG_CALIB_INFO_POSITIVE_AT] = info.count[RM_CALIB_DIR_POS];
    buf[RM_MSG_CALIB_INFO_NEGATIVE_AT] = info.count[RM_CALIB_DIR_NEG];
    node_reply(node, buf, RM_MSG_CALIB_INFO, sizeof(buf));
}
