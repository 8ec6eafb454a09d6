/*
 * boot_abi.h - what the chain bootloader (firmware/boot) and the application agree on:
 * where the application sits, how the bootloader recognises a valid one, and the boot
 * mailbox through which each tells the other why the chip restarted (docs/board.md,
 * "Boot sequence").
 */
#ifndef RM_BOARD_STM32F042_BOOT_ABI_H
#define RM_BOARD_STM32F042_BOOT_ABI_H

#include <stdint.h>

/* The application slot of the flash map (stm32f042f6.ld, boot.ld). */
#define RM_APP_BASE 0x08001000u
#define RM_APP_SLOT_BYTES 0x6000u /* 24 KiB */
#define RM_BOOT_BYTES 0x1000u     /* the bootloader's 4 KiB at 0x08000000 */

/*
 * The application's image record at RM_APP_BASE + 0xD0, right after its version record
 * (RM_FW_INFO_MAGIC "RMFW" at + 0xC0: magic, version, build id, board). `end` is the
 * address of the image's last word: the CRC (rm_image_crc in firmware/boot: the link's
 * CRC-16 in the low half) of every byte from RM_APP_BASE up to it, written after the link
 * by tools/image_crc.py.
 */
#define RM_APP_INFO_OFFSET 0xC0u
#define RM_APP_RECORD_OFFSET 0xD0u
#define RM_IMAGE_MAGIC 0x4D494D52u /* "RMIM" in memory order */
typedef struct rm_image_record {
    uint32_t magic;
    const uint32_t *end;
} rm_image_record_t;

/* The bootloader's own version record, at 0x080000C0 (same layout as the application's). */
#define RM_BOOT_INFO_MAGIC 0x4C424D52u /* "RMBL" */
#define RM_BOARD_ID_F042 0x32343046u   /* "F042" */

/*
 * The boot mailbox: the last 8 bytes of SRAM, which neither image's startup clears, so
 * they survive a system reset (watchdog, SYSRESETREQ); after a power-on they hold
 * garbage, which the magic rejects. `state` is one of RM_BOOT_MB_*.
 */
typedef struct rm_boot_mailbox {
    volatile uint32_t magic; /* RM_BOOT_MB_MAGIC, else the mailbox is empty */
    volatile uint32_t state;
} rm_boot_mailbox_t;
#define RM_BOOT_MAILBOX ((rm_boot_mailbox_t *)0x200017F8u)
#define RM_BOOT_MB_MAGIC 0x544F4F42u /* "BOOT" */
/* The application asked for the bootloader (BOOT_ENTER): stay there. */
#define RM_BOOT_MB_STAY 0x59415453u /* "STAY" */
/* The bootloader started the application, which has not confirmed yet: a reset now means
 * it crashed or hung before its first good ticks, so the bootloader keeps the chip. */
#define RM_BOOT_MB_TRIAL 0x4C495254u /* "TRIL" */
/* The application ran its first good ticks: a later reset restarts it. */
#define RM_BOOT_MB_CONFIRMED 0x464E4F43u /* "CONF" */
/* The system reset both images request (ARMv6-M B3.2.6: SCB AIRCR, VECTKEY 0x05FA with
 * SYSRESETREQ); a core register, so not in ST's SVD nor in stm32f042.h. */
#define RM_SCB_AIRCR (*(volatile uint32_t *)0xE000ED0Cu)
#define RM_AIRCR_SYSRESETREQ 0x05FA0004u

/* Ticks (RM_NODE_TICK_US each) the application completes before it confirms. */
#define RM_BOOT_CONFIRM_TICKS 3u

#endif
