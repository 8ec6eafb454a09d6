/*
 * clock.c - SYSCLK = HSI (8 MHz RC) / 2 * 12 = 48 MHz through the PLL, for the application
 * and the chain bootloader alike (both run their UARTs at 115200 baud from it).
 *
 * Not HSI48: that oscillator is meant to be trimmed from USB start-of-frame packets (CRS)
 * and is less accurate untrimmed, while two neighbours' UARTs each run from their own RC
 * oscillator.
 */
#include "clock.h"

#include "stm32f042.h"

void rm_clock_setup(void)
{
    /* The PLL can only be configured while off; after the ROM bootloader's Go or the chain
     * bootloader it may run as SYSCLK, so fall back to the HSI first (a no-op after a
     * plain reset). */
    RCC_CFGR &= ~RCC_CFGR_SW_MASK;
    while ((RCC_CFGR & RCC_CFGR_SWS_MASK) != 0u) {
    }
    RCC_CR &= ~RCC_CR_PLLON;
    while ((RCC_CR & RCC_CR_PLLRDY) != 0u) {
    }
    rm_clock_pll48();
}

void rm_clock_pll48(void)
{
    /* One wait state and the prefetch buffer before SYSCLK exceeds 24 MHz (RM0091 3.5.1). */
    FLASH_ACR = FLASH_ACR_PRFTBE | FLASH_ACR_LATENCY_1WS;
    RCC_CFGR =
        (RCC_CFGR
         & ~(RCC_CFGR_PLLSRC_MASK | RCC_CFGR_PLLMUL_MASK | RCC_CFGR_HPRE_MASK | RCC_CFGR_PPRE_MASK))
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
