/* reboot.h - the application's side of the boot mailbox (boot_abi.h, docs/board.md). */
#ifndef RM_BOARD_STM32F042_REBOOT_H
#define RM_BOARD_STM32F042_REBOOT_H

/* The application ran its first good ticks: a later reset restarts it (not the bootloader). */
void rm_board_boot_confirm(void);
/* Heater off, leave "stay in the bootloader" in the mailbox, system reset. */
void rm_board_reboot_to_bootloader(void);

#endif
