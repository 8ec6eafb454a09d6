/*
 * board.h - the STM32F042F6P6 element board: rm_hal_t over USART1/USART2, ADC, TIM3 PWM
 * and the 32-bit TIM2 as a microsecond clock (pin-out and clocks in README.md).
 *
 * There is one board per chip, so its state is one file-scope rm_board_t in board.c: the
 * RX/TX rings are shared with the UART interrupts and the heater deadline with SysTick,
 * the only reason for file-scope mutable state anywhere in the firmware. Each ring has one
 * producer and one consumer (ISR or main loop); the indices are 16-bit free-running
 * counters, written only by their owner, so no interrupt masking is needed on the M0
 * (aligned 16-bit stores are atomic and the core does not reorder memory accesses).
 */
#ifndef RM_BOARD_STM32F042_H
#define RM_BOARD_STM32F042_H

#include <stdint.h>

#include "rm_fix.h"
#include "rm_hal.h"

#define RM_BOARD_SYSCLK_HZ 48000000u /* HSI/2 x 12 PLL, no crystal; HCLK = PCLK */
#define RM_BOARD_UART_BAUD 115200u   /* BRR 417: +0.08 % */
/* Ring sizes, powers of two; overridable (-D) if the node's RAM needs the room. RX must
 * cover the longest rm_node_tick at 11.5 bytes per ms (115200 baud): 64 B = 5.5 ms. */
#ifndef RM_BOARD_RX_BYTES
#define RM_BOARD_RX_BYTES 64u /* one 64-byte link frame */
#endif
#ifndef RM_BOARD_TX_BYTES
#define RM_BOARD_TX_BYTES 128u /* a frame plus acks per port */
#endif
#define RM_BOARD_PWM_TOP 32767u  /* TIM3 ARR: CCR1 = duty_q15, 1.465 kHz at 48 MHz */
#define RM_BOARD_SYSTICK_HZ 100u /* heater-deadline check period: 10 ms */
/*
 * The main loop proves it is alive after every completed rm_node_tick. If it has not for
 * this long, SysTick forces the heater PWM to 0 and pwm_set keeps it there until the loop
 * runs again; the node must then set its duty again. 100 ms = 10 node ticks: far shorter
 * than any thermal time constant of the element (tens of seconds), far longer than a tick.
 */
#define RM_BOARD_HEATER_DEADLINE_US 100000u
/* IWDG: LSI (30..50 kHz, typ. 40) / 64, reload 312: 0.50 s typical, 0.40..0.67 s. */
#define RM_BOARD_IWDG_PRESCALER_CODE 4u
#define RM_BOARD_IWDG_RELOAD 312u

/* Small fields first (Thumb-1 loads reach halfwords within 62 bytes of the pointer), the
 * rings last. */
typedef struct rm_board_uart {
    uint32_t base;                /* USART1_BASE or USART2_BASE */
    volatile uint16_t rx_in;      /* written by the ISR */
    volatile uint16_t rx_out;     /* written by the main loop */
    volatile uint16_t tx_in;      /* written by the main loop */
    volatile uint16_t tx_out;     /* written by the ISR */
    volatile uint16_t rx_dropped; /* bytes lost because the RX ring was full */
    volatile uint16_t rx_errors;  /* overrun, framing, noise, parity events */
    uint8_t rx[RM_BOARD_RX_BYTES];
    uint8_t tx[RM_BOARD_TX_BYTES];
} rm_board_uart_t;

/* Starts as .bss zeros (rm_board_init runs once, after reset); the HAL, whose context is
 * this board, is a constant in flash (rm_board_hal). */
typedef struct rm_board {
    volatile uint32_t loop_alive_us;     /* TIM2 time of the last completed tick */
    volatile uint16_t heater_trips;      /* times the deadline forced the heater off */
    volatile uint8_t heater_forced_off;  /* set by SysTick, cleared by rm_board_loop_alive */
    uint8_t reset_by_watchdog;           /* the last reset came from the IWDG */
    rm_board_uart_t uart[RM_PORT_COUNT]; /* [RM_PORT_BASE] = USART1, [RM_PORT_TIP] = USART2 */
} rm_board_t;

/* Configure every peripheral (clocks are already up, see startup.c); heater off. */
rm_board_t *rm_board_init(void);
const rm_hal_t *rm_board_hal(rm_board_t *board);
/* Move up to `max` received bytes of `port` to `out`; returns the count (main loop only). */
uint16_t rm_board_rx_take(rm_board_t *board, uint8_t port, uint8_t *out, uint16_t max);
/* The main loop completed a tick: re-arm the heater deadline and refresh the watchdog. */
void rm_board_loop_alive(rm_board_t *board);
void rm_board_watchdog_start(void);
/*
 * Sleep (WFI) until a UART interrupt, SysTick or TIM2 reaching `wake_us`, unless a byte
 * arrived since the main loop last looked or `wake_us` has already passed. Interrupts are
 * masked around the check, so a byte or the compare match between the check and the WFI
 * still wakes it (a pending interrupt ends WFI even while masked); their handlers run
 * right after.
 */
void rm_board_sleep_until(rm_board_t *board, uint32_t wake_us);
/* Heater off by the shortest path (PA6 driven low as a GPIO), for fault handlers. */
void rm_board_heater_kill(void);

/* Interrupt handlers, referenced by the vector table in startup.c. */
void USART1_IRQHandler(void);
void USART2_IRQHandler(void);
void SysTick_Handler(void);
void TIM2_IRQHandler(void);

#endif
