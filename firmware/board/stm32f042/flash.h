/*
 * flash.h - erase and program the STM32F042's main flash (RM0091 3.2), for the chain
 * bootloader (the application's pages) and the application (its calibration pages).
 *
 * Both calls unlock the flash interface, do their work, and lock it again before they
 * return, so a stray store to flash between calls faults instead of programming. They
 * busy-wait: the CPU stalls on any flash fetch while an erase (about 20-40 ms) or a
 * half-word write (about 50 us) runs, so code calling them from flash simply stops for
 * that long (the watchdog must allow it: 0.5 s, board.h).
 */
#ifndef RM_BOARD_STM32F042_FLASH_H
#define RM_BOARD_STM32F042_FLASH_H

#include <stdint.h>

/*
 * Erase the 1 KiB page that contains `address` (any address inside the part's 32 KiB
 * main flash). Returns 0, RM_ERR_INVAL for an address outside main flash, RM_ERR_FAULT
 * when the interface reports WRPRTERR (or no EOP), and RM_ERR_TIMEOUT when BSY does not
 * clear. A cell that did not erase shows in rm_flash_program's read-back.
 */
int32_t rm_flash_erase_page(uint32_t address);

/*
 * Program `len_bytes` bytes of `data` at `address`, by half-words (little-endian pairs of
 * `data`), reading each one back. `address` must be half-word aligned, `len_bytes` even,
 * the range inside main flash and erased (0xFFFF) beforehand. `data` may be anywhere
 * (unaligned is fine: it is read byte by byte). Returns 0, RM_ERR_INVAL for a misaligned
 * or out-of-range request, RM_ERR_FAULT for PGERR (not erased), WRPRTERR or a half-word
 * that reads back different, RM_ERR_TIMEOUT when BSY does not clear. On an error the
 * half-words before it are programmed, the rest untouched.
 */
int32_t rm_flash_program(uint32_t address, const uint8_t *data, uint32_t len_bytes);

#endif
