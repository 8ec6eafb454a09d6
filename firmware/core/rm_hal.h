/*
 * rm_hal.h - the hardware abstraction of one element (littlefs' lfs_config style).
 *
 * The core never touches a register: everything it does to the outside world goes through
 * one rm_hal_t, a struct of function pointers plus an opaque context pointer that each
 * function receives back. firmware/board/<name>/ fills it with register code; the host
 * library's caller (Python, through cffi callbacks or C shims) fills it for simulation.
 * A node keeps a const pointer to its HAL; the HAL outlives the node.
 */
#ifndef RM_HAL_H
#define RM_HAL_H

#include <stdint.h>

#include "rm_fix.h"

/* cffi:begin */
/* UART ports of an element: one toward the base (node index - 1), one toward the tip. */
enum rm_port { RM_PORT_BASE = 0, RM_PORT_TIP = 1, RM_PORT_COUNT = 2 };

/*
 * The persisted calibration: RM_STORE_PAGES pages of RM_STORE_PAGE_BYTES that survive
 * power-off (the F042's two flash pages at __rm_calib_page0/1; an array per host board),
 * behind one pointer of rm_hal_t (a board without them, the chain bootloader, pays 4 bytes
 * of flash, not 12). rm_store.c is their only user. With hal->store == 0 (or a 0 function)
 * the node runs without a stored table and CALIB_STORE answers RM_ERR_UNSUPPORTED.
 * `context` is rm_hal_t's; `page` is 0 or 1, anything else is RM_ERR_INVAL. They may
 * block: an erase stalls the F042 for up to 40 ms (its bus waits on the flash; UART bytes
 * arriving meanwhile can be lost and are retransmitted by the link), a half-word about
 * 60 us.
 *
 * erase: every byte of the page reads 0xFF afterwards. 0 or a negative RM_ERR_*.
 * program: write `len` bytes at `offset` of the page; offset and len even (half-word
 *   programming), offset + len <= RM_STORE_PAGE_BYTES, and only onto erased half-words
 *   (flash turns bits 1 -> 0 only). 0 or a negative RM_ERR_*.
 * read: copy `len` bytes from `offset` of the page (any alignment; erased bytes read
 *   0xFF). 0 or a negative RM_ERR_*.
 * A power loss during an erase or a write leaves the page's content undefined (part old,
 * part erased, part written); rm_store.c never trusts such a page.
 */
typedef struct rm_hal_store {
    int32_t (*erase)(void *context, uint8_t page);
    int32_t (*program)(void *context, uint8_t page, uint16_t offset, const uint8_t *data,
                       uint16_t len);
    int32_t (*read)(void *context, uint8_t page, uint16_t offset, uint8_t *data, uint16_t len);
} rm_hal_store_t;

typedef struct rm_hal {
    /* Opaque pointer handed back to every call (board state, or the simulator's node). */
    void *context;
    /*
     * Queue `len` bytes for transmission on `port`. Returns the number of bytes accepted
     * (0..len; fewer when the TX buffer is full, the caller retries later) or a negative
     * RM_ERR_* code. Must not block.
     */
    int32_t (*uart_write)(void *context, uint8_t port, const uint8_t *data, uint16_t len);
    /* Latest 12-bit sample (0..4095) of the thermistor divider. Must not block. */
    uint16_t (*adc_read)(void *context);
    /* Set the heater PWM duty: 0 = off .. Q1_15_MAX = always on. Negative means off. */
    void (*pwm_set)(void *context, q1_15_t duty_q15);
    /* Free-running microsecond counter (wraps at 2^32, about 71.6 min: compare by difference). */
    uint32_t (*now_us)(void *context);
    /* The persisted calibration's pages (below), or 0 for a board without them. */
    const struct rm_hal_store *store;
} rm_hal_t;
/* cffi:end */

#endif
