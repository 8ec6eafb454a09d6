/*
 * startup.c - vector table and reset handler of the STM32F042 board, in C.
 *
 * The Cortex-M0 loads SP from word 0 and jumps to word 1, so the reset handler runs in
 * plain C: copy .data, zero .bss (one word loop; the board is built with -ffreestanding and
 * -fno-tree-loop-distribute-patterns, so GCC keeps it a loop instead of calling a memcpy
 * we do not link), copy the vector table to SRAM and map SRAM at address 0, run SYSCLK at
 * 48 MHz from the internal 8 MHz RC and the PLL, and call main().
 *
 * The image sits at 0x08001000, behind the chain bootloader (stm32f042f6.ld). The M0 has
 * no VTOR: it always takes exception vectors from address 0, which aliases the boot
 * memory, the bootloader's vectors at 0x08000000 after a reset. So the application copies
 * its own table to the bottom of SRAM and sets SYSCFG_CFGR1.MEM_MODE = 11 (RM0091 9.1.1:
 * SRAM at 0x00000000) before it enables any interrupt.
 */
#include <stdint.h>

#include "board.h"
#include "boot_abi.h"
#include "clock.h"
#include "stm32f042.h"

/* Linker-script symbols (stm32f042f6.ld). */
extern uint32_t _sidata;
extern uint32_t _sdata;
extern uint32_t _edata;
extern uint32_t _ebss;
extern uint32_t _estack;
extern const uint32_t __rm_image_end;

int main(void);
void Reset_Handler(void);
void Default_Handler(void);

typedef void (*rm_vector_t)(void);

/* Word 0 is the initial stack pointer, then 15 system exceptions and 32 IRQs (0xC0 bytes). */
typedef struct rm_vector_table {
    uint32_t *initial_sp;
    rm_vector_t exceptions[15];
    rm_vector_t irqs[IRQ_COUNT];
} rm_vector_table_t;

#define D Default_Handler
__attribute__((section(".isr_vector"), used)) const rm_vector_table_t rm_vector_table = {
    &_estack,
    {
        Reset_Handler,
        D, /* NMI */
        D, /* HardFault */
        0,
        0,
        0,
        0,
        0,
        0,
        0, /* reserved on ARMv6-M */
        D, /* SVCall */
        0,
        0, /* reserved */
        D, /* PendSV */
        SysTick_Handler,
    },
    {
        D,
        D,
        D,
        D,
        D,
        D,
        D,
        D, /* 0..7: WWDG, PVD_VDDIO2, RTC, FLASH, RCC_CRS, EXTI x3 */
        D,
        D,
        D,
        D,
        D,
        D,
        D,               /* 8..14: TSC, DMA x3, ADC_COMP, TIM1 x2 */
        TIM2_IRQHandler, /* 15: the main loop's wake-up (board.c) */
        D,
        D,
        D,
        D,
        D,
        D,
        D,
        D, /* 16..23: TIM3, -, -, TIM14, -, TIM16, TIM17, I2C1 */
        D,
        D,
        D,                 /* 24..26: -, SPI1, SPI2 */
        USART1_IRQHandler, /* 27 */
        USART2_IRQHandler, /* 28 */
        D,
        D,
        D, /* 29..31: -, CEC_CAN, USB */
    },
};
#undef D

/* The copy at 0x20000000 that MEM_MODE = 11 aliases at address 0 (stm32f042f6.ld). */
__attribute__((section(".ram_vectors"), used)) rm_vector_table_t rm_ram_vectors;

/* Where the image ends, for the bootloader's CRC check (boot_abi.h). */
__attribute__((section(".rm_image"), used))
const rm_image_record_t rm_image_record = {RM_IMAGE_MAGIC, &__rm_image_end};

/*
 * Any unexpected exception (HardFault included): heater off first, then wait for the
 * independent watchdog to reset the chip (or forever, if it was not started yet: the
 * heater is off either way).
 */
void Default_Handler(void)
{
    rm_board_heater_kill();
    for (;;) {
    }
}

void Reset_Handler(void)
{
    const uint32_t *src = &_sidata;
    uint32_t *dst;

    /* .bss follows .data directly (the linker script asserts _edata == _sbss): one loop
     * copies the first part and zeroes the rest. */
    for (dst = &_sdata; dst < &_ebss; dst++) *dst = (dst < &_edata) ? *src++ : 0u;

    /* Address 0 aliases the bootloader's vectors (or, after the ROM bootloader's Go,
     * system memory): take this image's from SRAM instead (see the top of the file). */
    {
        const uint32_t *from = (const uint32_t *)&rm_vector_table;
        uint32_t *to = (uint32_t *)&rm_ram_vectors;
        uint32_t i;
        for (i = 0; i < sizeof(rm_vector_table) / 4u; i++) to[i] = from[i];
    }
    RCC_APB2ENR |= RCC_APB2ENR_SYSCFGEN;
    SYSCFG_CFGR1 |= SYSCFG_CFGR1_MEM_MODE_SRAM;

    rm_clock_setup();
    (void)main();
    Default_Handler();
}
