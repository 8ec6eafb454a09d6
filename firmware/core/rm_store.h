/*
 * rm_store.h - the persisted calibration: both tables of an element, with an id and a date,
 * in the HAL's two store pages (rm_hal.h: rm_hal_store_t's erase / program / read).
 *
 * One record per page, the layout in shared/facts.json "calib_store" (RM_STORE_*_AT):
 *
 *   0   magic u32      RM_STORE_MAGIC, programmed LAST: the record's commit
 *   4   seq u32        one more than the record it supersedes
 *   8   id u32         chosen by the host
 *   12  date u32       chosen by the host
 *   16  count u8[2]    points of the positive, the negative table (0 = none)
 *   18  points         12 slots per direction, positive first: temp_c_q8 i16, kappa_q10 i16;
 *                      the slots beyond a table's count stay erased (0xFF)
 *   114 crc u16        CRC-16/CCITT-FALSE (rm_crc16) of bytes 0 .. 114
 *
 * A page holds a valid record when its magic matches, its CRC matches and both counts are
 * 0 or 2..RM_CALIB_MAX_POINTS; of two valid pages the one with the newer seq (by wrapping
 * difference) is the record. A write goes to the other page (page 0 when none is valid):
 * erase, program seq .. points, read the page back and check the CRC, program the CRC,
 * program the magic. A power cut at any point of that leaves the target page without its
 * magic (or with only half of it), so the previous record stays the newest valid one; the
 * next write simply starts again on the same page.
 *
 * RAM: nothing of its own. The tables are programmed straight from the caller's rm_calib_t
 * and loaded straight into it; the pages are read through the HAL in chunks of
 * RM_STORE_CHUNK_BYTES on the stack (no copy of a page or a table anywhere).
 */
#ifndef RM_STORE_H
#define RM_STORE_H

#include <stdint.h>

#include "rm_calib.h"
#include "rm_hal.h"

/* cffi:begin */
#define RM_STORE_CHUNK_BYTES 16

/* What rm_store_find reports of the newest valid record. */
typedef struct rm_store_info {
    uint32_t seq;
    uint32_t id;
    uint32_t date;
    uint8_t page;     /* 0 or 1 */
    uint8_t count[2]; /* RM_CALIB_DIR_COUNT: points per direction, 0 = none */
} rm_store_info_t;

/* The newest valid record: its page (0 or 1, also in info->page) and its header in `info`;
 * RM_ERR_CRC when neither page holds one (info zeroed), RM_ERR_UNSUPPORTED without store
 * functions in the HAL, or the HAL's error. */
int32_t rm_store_find(const rm_hal_t *hal, rm_store_info_t *info);

/*
 * Persist both directions of `calib` (a direction with count 0 is stored as none) with `id`
 * and `date`, superseding the newest record. RM_OK once the new record verified;
 * RM_ERR_INVAL when `calib` holds no table at all; RM_ERR_CRC when the page read back
 * differs from what was programmed; RM_ERR_UNSUPPORTED without store functions; or the
 * HAL's error. On any error the previous record is still the newest valid one.
 */
int32_t rm_store_write(const rm_hal_t *hal, const rm_calib_t *calib, uint32_t id, uint32_t date);

/*
 * Load the newest record into `calib` (at boot, after rm_calib_init): each direction the
 * record holds replaces the one in `calib` (read straight into it), the others are left as
 * they were. RM_OK; rm_store_find's error (calib untouched); or a direction's
 * rm_calib_validate code (a record of other rules than this firmware's: that direction is
 * left empty, the ones before it loaded).
 */
int32_t rm_store_load(const rm_hal_t *hal, rm_calib_t *calib);

/* Point `index` of direction `dir` of the record on `page` (checked by the caller through
 * rm_store_find): temperature Q8 C and curvature Q5.10 1/m. 0 or the HAL's error. */
int32_t rm_store_point(const rm_hal_t *hal, uint8_t page, uint8_t dir, uint8_t index,
                       int16_t *temp_c_q8, int16_t *kappa_q10);
/* cffi:end */

#endif
