/*
 * boot_start.c - the chain bootloader's vector table, reset handler and main loop
 * (docs/board.md, "Boot sequence").
 *
 * At reset: copy .data, zero .bss, 48 MHz clock, then read the boot mailbox (boot_abi.h).
 * Unless the application asked for the bootloader (STAY) or did not confirm its last
 * start (TRIAL: it crashed or hung, and the watchdog or a fault reset the chip), and if
 * the application's record and CRC check out, the bootloader leaves TRIAL in the mailbox,
 * starts the independent watchdog (so an application that hangs before its own start-up
 * still resets) and jumps to the application's reset vector with every peripheral as
 * reset left it. Otherwise it stays: both links up, rm_boot.c's protocol, until BOOT_RUN
 * restarts the chip into a valid application.
 */
#include <stdint.h>

#include "board.h"
#include "boot_abi.h"
#include "boot_board.h"
#include "clock.h"
#include "flash.h"
#include "rm_boot.h"
#include "stm32f042.h"

extern uint32_t _sdata;
extern uint32_t _edata;
extern uint32_t _ebss;
extern uint32_t _estack;

void Reset_Handler(void);
void Default_Handler(void);

typedef void (*rm_vector_t)(void);
/* Up to the last interrupt the bootloader enables (USART2, IRQ 28): nothing beyond it can
 * fire, and every word counts in 4 KiB. */
typedef struct rm_vector_table {
    uint32_t *initial_sp;
    rm_vector_t exceptions[15];
    rm_vector_t irqs[IRQ_USART2 + 1u];
} rm_vector_table_t;

#define D Default_Handler
__attribute__((section(".isr_vector"), used)) const rm_vector_table_t rm_boot_vectors = {
    &_estack,
    {Reset_Handler, D, D, 0, 0, 0, 0, 0, 0, 0, D, 0, 0, D, SysTick_Handler},
    {D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     D,
     USART1_IRQHandler,
     USART2_IRQHandler},
};
#undef D

/* The heater gate is an input with its pull-down here: nothing to switch off. A fault in
 * the bootloader waits for a reset (power, NRST). */
void Default_Handler(void)
{
    for (;;) {
    }
}

/* Restart into the application: an empty mailbox makes the next reset start it. */
static void run_app(void)
{
    RM_BOOT_MAILBOX->magic = 0;
    __asm volatile("dsb" ::: "memory");
    RM_SCB_AIRCR = RM_AIRCR_SYSRESETREQ;
    for (;;) {
    }
}

static const rm_boot_config_t boot_config = {
    rm_flash_erase_page, rm_flash_program,  run_app,
    RM_APP_BASE,         RM_APP_SLOT_BYTES, RM_BOARD_ID_F042,
};

/* The application's watchdog settings (board.h): it takes the IWDG over as it runs. */
static void watchdog_start(void)
{
    IWDG_KR = IWDG_KEY_START;
    IWDG_KR = IWDG_KEY_UNLOCK;
    IWDG_PR = RM_BOARD_IWDG_PRESCALER_CODE;
    IWDG_RLR = RM_BOARD_IWDG_RELOAD;
    IWDG_KR = IWDG_KEY_REFRESH;
}

static void jump_to_app(void)
{
    const uint32_t *vectors = (const uint32_t *)RM_APP_BASE;

    __asm volatile("msr msp, %0\n\tbx %1" : : "r"(vectors[0]), "r"(vectors[1]) : "memory");
}

static void boot_main(uint8_t flags)
{
    static rm_boot_t boot; /* static: in the RAM budget, not the stack's */
    const rm_hal_t *hal = rm_boot_board_init();
    uint8_t port;

    if (rm_boot_init(&boot, hal, &boot_config, flags) != 0) Default_Handler();
    for (;;) {
        uint8_t wanted = 0;
        /* byte by byte: a payload the protocol cannot pass on yet stops the port there */
        for (port = 0; port < RM_PORT_COUNT; port++) {
            for (;;) {
                int32_t c;
                uint8_t byte;
                if (!rm_boot_can_take(&boot, port)) break;
                c = rm_boot_board_getc(port);
                if (c < 0) {
                    wanted |= (uint8_t)(1u << port);
                    break;
                }
                byte = (uint8_t)c;
                (void)rm_boot_rx(&boot, port, &byte, 1);
            }
        }
        rm_boot_poll(&boot);
        rm_boot_board_sleep(wanted);
    }
}

void Reset_Handler(void)
{
    uint32_t *dst;
    uint32_t why;

    /* no initialised data (boot.ld asserts it): .bss only */
    for (dst = &_sdata; dst < &_ebss; dst++) *dst = 0u;
    rm_clock_pll48();
    why = RM_BOOT_MAILBOX->magic == RM_BOOT_MB_MAGIC ? RM_BOOT_MAILBOX->state : 0u;
    RM_BOOT_MAILBOX->magic = 0;
    if (why != RM_BOOT_MB_STAY && why != RM_BOOT_MB_TRIAL && rm_boot_app_valid(&boot_config)) {
        RM_BOOT_MAILBOX->state = RM_BOOT_MB_TRIAL;
        RM_BOOT_MAILBOX->magic = RM_BOOT_MB_MAGIC;
        watchdog_start();
        jump_to_app();
    }
    boot_main(why == RM_BOOT_MB_TRIAL ? RM_BOOT_FLAG_UNCONFIRMED : 0u);
}
