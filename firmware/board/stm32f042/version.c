/*
 * version.c - the image's version record, at a fixed address right after the vector
 * table (0x080000C0, checked by the linker script), so a tool reads it from the .bin or
 * from a board's flash without symbols: tools/flash_beam.py shows it before flashing.
 * The node reports the same RM_FW_VERSION / RM_FW_BUILD_ID from rm_version.h.
 */
#include <stdint.h>

#include "rm_version.h"

typedef struct rm_fw_info {
    uint32_t magic;    /* RM_FW_INFO_MAGIC: "RMFW" in memory order */
    uint32_t version;  /* RM_FW_VERSION: MAJOR << 16 | MINOR << 8 | PATCH */
    uint32_t build_id; /* RM_FW_BUILD_ID: content hash of the firmware sources */
    uint32_t board;    /* "F042": which board port built it */
} rm_fw_info_t;

__attribute__((section(".rm_version"), used))
const rm_fw_info_t rm_fw_info = {RM_FW_INFO_MAGIC, RM_FW_VERSION, RM_FW_BUILD_ID, 0x32343046u};
