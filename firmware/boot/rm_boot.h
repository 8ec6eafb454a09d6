/*
 * rm_boot.h - the chain bootloader's protocol, without hardware (docs/board.md, "Update
 * protocol"; the messages are BOOT_* in shared/protocol.json).
 *
 * The bootloader speaks the application's link (rm_link.c: framing, CRC, sequence numbers,
 * retransmission) on both ports and handles routed messages only. It has no index: a
 * broadcast's hops field is its position in the chain. What comes from the base side is
 * passed on to the tip side (hops + 1) and, if it is a broadcast BOOT_* message, handled
 * too; what comes from the tip side addressed to the host is passed on to the base side.
 * So an image is one stream, BOOT_BEGIN then BOOT_DATA in order, that every node forwards
 * as it arrives (cut-through, one 52-byte chunk at a time) while the selected ones program
 * it: the update of n nodes takes one image time plus n hop latencies, not n image times.
 *
 * Programming: every page is erased and programmed as it completes, page 0 (the vector
 * table and the image record) first, and after the last one the whole image's CRC
 * (rm_image_crc) is checked against BOOT_BEGIN's. At reset the bootloader starts only an
 * image whose own CRC (its last word, over all the bytes before it) checks out, which a
 * mix of new and old pages fails (but by a 2^-16 chance). A power cut at any moment leaves the old
 * application (before BOOT_BEGIN), no valid one (the bootloader stays: run the update
 * again) or the new one.
 *
 * Everything lives in one caller-owned rm_boot_t; flash goes through rm_boot_config_t.
 */
#ifndef RM_BOOT_H
#define RM_BOOT_H

#include <stdint.h>

#include "rm_hal.h"
#include "rm_link.h"

#define RM_BOOT_PAGE_BYTES 1024u
#define RM_BOOT_CHUNK_BYTES 52u /* BOOT_DATA.data */

/* BOOT_INFO.flags */
#define RM_BOOT_FLAG_APP_VALID 0x01u
#define RM_BOOT_FLAG_UNCONFIRMED 0x02u

/* BOOT_INFO.result beyond the RM_ERR_* codes */
#define RM_BOOT_RESULT_RUNNING 0
#define RM_BOOT_RESULT_DONE 1

/* Where the application slot is and what the bootloader answers: the board's (boot_abi.h
 * on the STM32F042), given to rm_boot_init. */
typedef struct rm_boot_config {
    /* Flash: as rm_flash_erase_page / rm_flash_program (0 or a negative RM_ERR_*). */
    int32_t (*erase_page)(uint32_t address);
    int32_t (*program)(uint32_t address, const uint8_t *data, uint32_t len_bytes);
    /* Start the application (a reset into it); returns only if it cannot. */
    void (*run_app)(void);
    uint32_t app_base;       /* the slot's address, where the CPU reads it too */
    uint32_t app_slot_bytes; /* its size */
    uint32_t board_id;       /* BOOT_INFO.board; BOOT_BEGIN.board must match */
} rm_boot_config_t;

typedef struct rm_boot {
    const rm_hal_t *hal;
    const rm_boot_config_t *cfg;
    uint8_t flags;       /* RM_BOOT_FLAG_UNCONFIRMED as found at reset */
    uint8_t updating;    /* between an accepted BOOT_BEGIN and the end of its image */
    uint8_t report_mask; /* BOOT_BEGIN.report_pages - 1 */
    uint8_t pages_done;
    uint8_t run_pending; /* BOOT_RUN arrived */
    int8_t result;       /* BOOT_INFO.result of the current or last update */
    uint16_t position;   /* hops of the latest broadcast */
    uint32_t image_bytes;
    uint32_t image_crc; /* BOOT_BEGIN.crc (rm_image_crc) */
    uint32_t received;  /* image bytes received so far */
    rm_link_t link[2];  /* RM_PORT_COUNT */
    uint8_t page[1024]; /* the page being received */
} rm_boot_t;

/*
 * The image check: CRC-16/CCITT-FALSE (the link's rm_crc16, so the bootloader's 4 KiB hold
 * one CRC routine) of the `len` (< 64 KiB) bytes at `address`, as a 32-bit word (high
 * half 0). A
 * mixed image (new and old pages after a power cut) passes it by a 2^-16 chance; it must
 * then still survive its first ticks, or the watchdog and the boot mailbox bring the node
 * back to its bootloader (boot_abi.h).
 */
uint32_t rm_image_crc(uint32_t address, uint32_t len);

/*
 * Whether the application slot holds a valid image: the version record's magic at + 0xC0,
 * the image record's at + 0xD0, whose end pointer lies inside the slot, and the rm_image_crc of
 * everything before that word equal to it.
 */
int32_t rm_boot_app_valid(const rm_boot_config_t *cfg);

/* Start both links; `flags` says why the bootloader runs (RM_BOOT_FLAG_UNCONFIRMED).
 * `boot` must be zeroed memory (static storage, or memset). */
int32_t rm_boot_init(rm_boot_t *boot, const rm_hal_t *hal, const rm_boot_config_t *cfg,
                     uint8_t flags);

/* Whether rm_boot_rx may take bytes of `port` now: always from the tip; from the base while
 * the tip link has room for a payload passed on (rm_boot.c says why). */
int32_t rm_boot_can_take(const rm_boot_t *boot, uint8_t port);

/* Bytes received on `port`; returns how many were consumed (it stops after a payload that
 * left rm_boot_can_take false: the rest must be offered again once it is true). */
uint16_t rm_boot_rx(rm_boot_t *boot, uint8_t port, const uint8_t *data, uint16_t len);

/* Periodic (every wake-up): link timers, BOOT_RUN. */
void rm_boot_poll(rm_boot_t *boot);

#endif
