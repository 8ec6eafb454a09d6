/*
 * main.c - the element's main loop on the STM32F042: bytes in, ticks out.
 *
 * Everything the element does is the core's rm_node_t; the board only feeds it the bytes
 * the UART interrupts received and calls rm_node_tick every RM_NODE_TICK_US. A completed
 * tick is the loop's proof of life: it re-arms the heater deadline (board.c, SysTick) and
 * refreshes the independent watchdog, so a hung loop first loses its heater (100 ms) and
 * then resets the chip (about 0.5 s). The first ticks also confirm the image to the chain
 * bootloader, and BOOT_ENTER ends the loop with a restart into it (boot_abi.h).
 */
#include <stdint.h>

#include "board.h"
#include "boot_abi.h"
#include "reboot.h"
#include "rm_node.h"
#include "rm_node_boot.h"

/* Bytes handed to rm_node_rx per call: small, so the chunk lives on the stack cheaply. */
#define RX_CHUNK_BYTES 8u

int main(void)
{
    /* Static, not on the stack: the node is the biggest object in RAM and belongs in the
     * static-RAM budget, where the link map measures it, not in the 1 KiB stack budget. */
    static rm_node_t node;
    uint8_t chunk[RX_CHUNK_BYTES];
    rm_board_t *board = rm_board_init();
    const rm_hal_t *hal = rm_board_hal(board);
    uint32_t next_tick_us;
    uint8_t port;

    if (rm_node_init(&node, hal) != 0) {
        /* Cannot happen with a valid HAL; if it does, heater off and let the IWDG reset. */
        rm_board_heater_kill();
        rm_board_watchdog_start();
        for (;;) {
        }
    }
    rm_board_watchdog_start();
    next_tick_us = hal->now_us(hal->context) + RM_NODE_TICK_US;
    for (;;) {
        uint32_t now_us;

        /* Every port until its ring is empty, one chunk at a time (one loop: GCC
         * unrolls a nested one per port). */
        for (port = 0; port < RM_PORT_COUNT;) {
            uint16_t n = rm_board_rx_take(board, port, chunk, RX_CHUNK_BYTES);
            if (n == 0u) {
                port++;
            } else {
                rm_node_rx(&node, port, chunk, n);
            }
        }
        now_us = hal->now_us(hal->context);
        if ((int32_t)(now_us - next_tick_us) >= 0) {
            rm_node_tick(&node);
            /* A tick that ran long: skip the missed ones rather than burst to catch up. */
            next_tick_us += RM_NODE_TICK_US;
            if ((int32_t)(now_us - next_tick_us) >= 0) next_tick_us = now_us + RM_NODE_TICK_US;
            rm_board_loop_alive(board); /* heater deadline and watchdog */
            /* the chain bootloader started this image on trial: it works */
            if (node.ticks == RM_BOOT_CONFIRM_TICKS) rm_board_boot_confirm();
            if (rm_node_boot_due(&node)) rm_board_reboot_to_bootloader();
        } else {
            /* Nothing to do until a byte or the next tick: a spinning M0 at 48 MHz draws
             * several mA, a beam of 100 elements shares one supply. */
            rm_board_sleep_until(board, next_tick_us);
        }
    }
}
