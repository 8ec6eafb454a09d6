/*
 * rm_host_board.h - the host "board": an rm_hal_t backed by plain buffers (Klipper's stub
 * board, littlefs' RAM block device).
 *
 * One rm_host_board_t stands for one element's hardware in the simulator: per UART port a
 * TX ring buffer that uart_write fills and the host drains, the ADC counts the host sets
 * (from its thermal model), the PWM duty the node last set, and a microsecond clock the
 * host sets or advances. The HAL's context is the board itself, so N boards (and N nodes)
 * coexist in one process and the simulator moves bytes between them in C-sized chunks,
 * with no Python callback per byte.
 *
 * uart_write is all or nothing: a write that does not fit in the free space is refused
 * whole (returns 0, counted in tx_refused), so a link frame is never cut short on the
 * wire; only a write longer than the whole ring is accepted in part. The MCU board does
 * the same.
 *
 * The store pages (rm_hal.h's rm_hal_store_t): RM_HOST_FLASH_BYTES of emulated flash per board,
 * RM_STORE_PAGES pages of RM_STORE_PAGE_BYTES, with the F042's rules (erase to 0xFF by
 * page, program aligned half-words onto erased ones only). It is non-volatile: init leaves
 * it alone, so a node restarted on the same board (the simulator's reset, a power cycle)
 * finds what it wrote. The array holds the complement of each byte, so a zeroed board
 * (cffi's ffi.new) is an erased, factory-fresh one.
 *
 * Power cuts: with flash_cut_at = k > 0, the k-th flash operation of the board (an erase
 * or one half-word; flash_ops counts them from init) is torn - an erase clears only the
 * first half of the page, a half-word gets only its low byte - and the power is
 * gone from then on: every later erase or program fails with RM_ERR_TIMEOUT and nothing
 * the node writes to a UART leaves the board, until the next rm_host_board_init (the
 * power coming back; it clears flash_cut_at too).
 *
 * Ownership: the caller allocates the board (cffi: ffi.new("rm_host_board_t *") or an
 * array of them), calls rm_host_board_init once, and keeps it alive as long as any node
 * that was given rm_host_board_hal(board). Nothing here allocates or blocks.
 */
#ifndef RM_HOST_BOARD_H
#define RM_HOST_BOARD_H

#include <stdint.h>

#include "rm_facts.h"
#include "rm_fix.h"
#include "rm_hal.h"

/* cffi:begin */
/* Capacity of each TX ring in bytes: several 64-byte link frames per port and tick. */
#define RM_HOST_TX_BYTES 512
/* The emulated store: RM_STORE_PAGES * RM_STORE_PAGE_BYTES. */
#define RM_HOST_FLASH_BYTES 2048

typedef struct rm_host_ring {
    uint8_t data[512]; /* RM_HOST_TX_BYTES (cffi needs the literal) */
    uint16_t head;     /* index of the oldest byte */
    uint16_t count;    /* bytes queued, 0..RM_HOST_TX_BYTES */
} rm_host_ring_t;

typedef struct rm_host_board {
    rm_hal_t hal;            /* context = this board */
    rm_host_ring_t tx[2];    /* RM_PORT_COUNT, indexed by enum rm_port */
    uint32_t tx_refused[2];  /* bytes uart_write refused (ring too full) */
    uint16_t adc_counts;     /* what adc_read returns: 0..4095 */
    q1_15_t pwm_duty_q15;    /* last duty given to pwm_set, negatives stored as 0 */
    uint32_t pwm_set_calls;  /* pwm_set calls since init (refresh checks) */
    uint32_t now_us;         /* what now_us returns */
    uint32_t flash_ops;      /* erases and half-words programmed since init */
    uint32_t flash_cut_at;   /* 0, or the operation (1, 2, ...) the power is cut in */
    uint8_t powered_off;     /* the cut happened: no flash, no UART until init */
    uint8_t flash_inv[2048]; /* RM_HOST_FLASH_BYTES, each byte complemented (0 = erased) */
} rm_host_board_t;

/* Empty rings, ADC 0, duty 0, time 0, power on, no cut planned, and the HAL filled with this
 * board as context; the flash keeps its content. */
void rm_host_board_init(rm_host_board_t *board);
/* The HAL to hand to rm_node_init; valid as long as the board. */
const rm_hal_t *rm_host_board_hal(const rm_host_board_t *board);
/*
 * Move up to `max` queued TX bytes of `port` into `out` (oldest first) and return how
 * many were moved (0 when the ring is empty or the port is out of range).
 */
uint16_t rm_host_board_drain(rm_host_board_t *board, uint8_t port, uint8_t *out, uint16_t max);
/* Bytes queued on `port` (0 for a port out of range). */
uint16_t rm_host_board_tx_pending(const rm_host_board_t *board, uint8_t port);
/* Set the ADC value; counts above 4095 are clamped to 4095 (a 12-bit converter). */
void rm_host_board_set_adc(rm_host_board_t *board, uint16_t counts);
q1_15_t rm_host_board_pwm(const rm_host_board_t *board);
void rm_host_board_set_now(rm_host_board_t *board, uint32_t now_us);
/* now_us += dt_us, wrapping at 2^32 like the MCU's free-running counter. */
void rm_host_board_advance(rm_host_board_t *board, uint32_t dt_us);
/* Copy the whole store out (RM_HOST_FLASH_BYTES as the node reads them) or in (a file the
 * simulator kept, a test's image; `len` bytes, the rest erased). RM_OK or RM_ERR_INVAL. */
int32_t rm_host_board_flash_dump(const rm_host_board_t *board, uint8_t *out, uint16_t len);
int32_t rm_host_board_flash_load(rm_host_board_t *board, const uint8_t *data, uint16_t len);
/* cffi:end */

#endif
