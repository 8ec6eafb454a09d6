/*
 * boot_board.h - the chain bootloader's board: both USARTs at 115200 baud with interrupt
 * driven rings, TIM2 as the microsecond clock and SysTick as a 1 kHz wake-up, nothing
 * else (the heater gate stays an input, held low by its pull-down: no PWM, no ADC).
 */
#ifndef RM_BOOT_BOARD_H
#define RM_BOOT_BOARD_H

#include <stdint.h>

#include "rm_hal.h"

/* Configure the USARTs, TIM2 and SysTick (the clock is already at 48 MHz). */
const rm_hal_t *rm_boot_board_init(void);
/* The next received byte of `port` (0..255), or -1 when there is none. */
int32_t rm_boot_board_getc(uint8_t port);
/* Sleep until an interrupt (a byte, the 1 ms SysTick) unless a byte is waiting on one of
 * `ports` (bit 0 base, bit 1 tip): bytes the protocol cannot take yet do not keep it awake. */
void rm_boot_board_sleep(uint8_t ports);

void USART1_IRQHandler(void);
void USART2_IRQHandler(void);
void SysTick_Handler(void);

#endif
