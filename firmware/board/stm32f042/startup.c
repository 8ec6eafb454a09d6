/*
 * startup.c - vector table and reset handler of the STM32F042 board, in C.
 *
 * The Cortex-M0 loads SP from word 0 and jumps to word 1, so the reset handler runs in
 * plain C: copy .data, zero .bss (one word loop; the board is built with -ffreestanding and
 * -fno-tree-loop-distribute-patterns, so GCC keeps it a loop instead of calling a memcpy
 * we do not link), run SYSCLK at 48 MHz from the internal 8 MHz RC and the PLL, map
 * flash at address 0 and call main().
 */
#include <stdint.h>

#include "board.h"
#include "stm32f042.h"

/* Linker-script symbols (stm32f042f6.ld). */
extern uint32_t _sidata;
extern uint32_t _sdata;
extern uint32_t _edata;
extern uint32_t _ebss;
extern uint32_t _estack;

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
__attribute__((section(".isr_vector"), used))
const rm_vector_table_t rm_vector_table = {
    &_estack,
    {
        Reset_Handler,
        D,                /* NMI */
        D,                /* HardFault */
        0, 0, 0, 0, 0, 0, 0,  /* reserved on ARMv6-M */
        D,                /* SVCall */
        0, 0,             /* reserved */
        D,                /* PendSV */
        SysTick_Handler,
    },
    {
        D, D, D, D, D, D, D, D,  /* 0..7: WWDG, PVD_VDDIO2, RTC, FLASH, RCC_CRS, EXTI x3 */
        D, D, D, D, D, D, D,     /* 8..14: TSC, DMA x3, ADC_COMP, TIM1 x2 */
        TIM2_IRQHandler,         /* 15: the main loop's wake-up (board.c) */
        D, D, D, D, D, D, D, D,  /* 16..23: TIM3, -, -, TIM14, -, TIM16, TIM17, I2C1 */
        D, D, D,                 /* 24..26: -, SPI1, SPI2 */
        USART1_IRQHandler,       /* 27 */
        USART2_IRQHandler,       /* 28 */
        D, D, D,                 /* 29..31: -, CEC_CAN, USB */
    },
};
#undef D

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

/*
 * SYSCLK = HSI (8 MHz RC) / 2 * 12 = 48 MHz through the PLL. Not HSI48: that oscillator
 * is meant to be trimmed from USB start-of-frame packets (CRS) and is less accurate
 * untrimmed, while two neighbours' UARTs each run from their own RC oscillator.
 */
static void clock_setup(void)
{
    /* One wait state and the prefetch buffer before SYSCLK exceeds 24 MHz (RM0091 3.5.1). */
    FLASH_ACR = FLASH_ACR_PRFTBE | FLASH_ACR_LATENCY_1WS;
    /* The PLL can only be configured while off; after the ROM bootloader's Go it may run
     * as SYSCLK, so fall back to the HSI first (a no-op after a plain reset). */
    RCC_CFGR &= ~RCC_CFGR_SW_MASK;
    while ((RCC_CFGR & RCC_CFGR_SWS_MASK) != 0u) {
    }
    RCC_CR &= ~RCC_CR_PLLON;
    while ((RCC_CR & RCC_CR_PLLRDY) != 0u) {
    }
    RCC_CFGR = (RCC_CFGR & ~(RCC_CFGR_PLLSRC_MASK | RCC_CFGR_PLLMUL_MASK | RCC_CFGR_HPRE_MASK
                             | RCC_CFGR_PPRE_MASK))
               | RCC_CFGR_PLLMUL12;
    RCC_CR |= RCC_CR_PLLON;
    /* No timeout: a part whose PLL never locks on its own RC is broken, and nothing has
     * been switched on yet (the heater gate is an input with its pull-down). */
    while ((RCC_CR & RCC_CR_PLLRDY) == 0u) {
    }
    RCC_CFGR = (RCC_CFGR & ~RCC_CFGR_SW_MASK) | RCC_CFGR_SW_PLL;
    while ((RCC_CFGR & RCC_CFGR_SWS_MASK) != RCC_CFGR_SWS_PLL) {
    }
}

void Reset_Handler(void)
{
    const uint32_t *src = &_sidata;
    uint32_t *dst;

    /* .bss follows .data directly (the linker script asserts _edata == _sbss): one loop
     * copies the first part and zeroes the rest. */
    for (dst = &_sdata; dst < &_ebss; dst++) *dst = (dst < &_edata) ? *src++ : 0u;

    /* After the ROM bootloader's Go command (stm32flash -g) system memory may still be
     * mapped at 0 and the M0 has no VTOR: map flash, or interrupts would vector into ROM. */
    RCC_APB2ENR |= RCC_APB2ENR_SYSCFGEN;
    SYSCFG_CFGR1 &= ~SYSCFG_CFGR1_MEM_MODE_MASK;

    clock_setup();
    (void)main();
    Default_Handler();
}
