/* clock.h - the 48 MHz system clock of the application and the chain bootloader. */
#ifndef RM_BOARD_STM32F042_CLOCK_H
#define RM_BOARD_STM32F042_CLOCK_H

/* SYSCLK = HCLK = PCLK = 48 MHz from the HSI and the PLL; one flash wait state. From any
 * clock state (the application's start-up: it may follow a bootloader). */
void rm_clock_setup(void);
/* The same from the reset state (SYSCLK = HSI, PLL off), as the chain bootloader starts. */
void rm_clock_pll48(void);

#endif
