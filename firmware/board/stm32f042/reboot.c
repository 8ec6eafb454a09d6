/* reboot.c - the application's side of the boot mailbox (boot_abi.h). */
#include "reboot.h"

#include "board.h"
#include "boot_abi.h"
#include "stm32f042.h"

void rm_board_boot_confirm(void)
{
    RM_BOOT_MAILBOX->state = RM_BOOT_MB_CONFIRMED;
    RM_BOOT_MAILBOX->magic = RM_BOOT_MB_MAGIC;
}

void rm_board_reboot_to_bootloader(void)
{
    rm_board_heater_kill();
    RM_BOOT_MAILBOX->state = RM_BOOT_MB_STAY;
    RM_BOOT_MAILBOX->magic = RM_BOOT_MB_MAGIC;
    __asm volatile("dsb" ::: "memory");
    RM_SCB_AIRCR = RM_AIRCR_SYSRESETREQ;
    for (;;) {
    }
}
