/* rm_host_board.c - rm_hal_t over buffers, for the simulator (see rm_host_board.h). */
#include "rm_host_board.h"

#include <string.h>

#include "rm_err.h"

/* The cffi block spells the sizes as literals: fail the build if they drift apart. */
typedef char
    rm_host_ring_size_check[(sizeof(((rm_host_ring_t *)0)->data) == RM_HOST_TX_BYTES) ? 1 : -1];
typedef char rm_host_port_count_check
    [(sizeof(((rm_host_board_t *)0)->tx) / sizeof(rm_host_ring_t) == RM_PORT_COUNT) ? 1 : -1];

typedef char
    rm_host_flash_size_check[(sizeof(((rm_host_board_t *)0)->flash_inv) == RM_HOST_FLASH_BYTES
                              && RM_HOST_FLASH_BYTES == RM_STORE_PAGES * RM_STORE_PAGE_BYTES)
                                 ? 1
                                 : -1];

#define RM_HOST_ADC_MAX 4095u

static int32_t host_uart_write(void *context, uint8_t port, const uint8_t *data, uint16_t len)
{
    rm_host_board_t *board = context;
    rm_host_ring_t *ring;
    uint16_t accepted = 0;
    uint16_t tail;

    if (board == 0 || port >= RM_PORT_COUNT || (data == 0 && len != 0)) return RM_ERR_INVAL;
    if (board->powered_off) return len; /* the wire is dead: the bytes go nowhere */
    ring = &board->tx[port];
    /* All or nothing when the write could fit at all: a link frame cut short on the wire
     * is garbage the receiver must resynchronise past, while a refused one is simply
     * retransmitted. Only a write longer than the whole ring is accepted in part. */
    if (len <= RM_HOST_TX_BYTES && len > RM_HOST_TX_BYTES - ring->count) {
        board->tx_refused[port] += len;
        return 0;
    }
    tail = (uint16_t)((ring->head + ring->count) % RM_HOST_TX_BYTES);
    while (accepted < len && ring->count < RM_HOST_TX_BYTES) {
        ring->data[tail] = data[accepted];
        tail = (uint16_t)((tail + 1u) % RM_HOST_TX_BYTES);
        ring->count++;
        accepted++;
    }
    /* A full ring is the HAL's documented back-pressure, not an error: count what was
     * refused so a simulation can tell a stalled link from a quiet one. */
    board->tx_refused[port] += (uint32_t)(len - accepted);
    return accepted;
}

static uint16_t host_adc_read(void *context)
{
    const rm_host_board_t *board = context;
    return board->adc_counts;
}

static void host_pwm_set(void *context, q1_15_t duty_q15)
{
    rm_host_board_t *board = context;
    board->pwm_duty_q15 = duty_q15 < 0 ? 0 : duty_q15;
    board->pwm_set_calls++;
}

static uint32_t host_now_us(void *context)
{
    const rm_host_board_t *board = context;
    return board->now_us;
}

/* One flash operation: 1 if it may happen in full, 0 if the power is cut in it (it is torn
 * by the caller) or already gone (nothing happens). */
static int flash_op(rm_host_board_t *board, int *torn)
{
    *torn = 0;
    if (board->powered_off) return 0;
    board->flash_ops++;
    if (board->flash_cut_at != 0u && board->flash_ops == board->flash_cut_at) {
        board->powered_off = 1;
        *torn = 1;
        return 0;
    }
    return 1;
}

static int32_t host_store_erase(void *context, uint8_t page)
{
    rm_host_board_t *board = context;
    uint8_t *at;
    int torn;
    uint16_t n = RM_STORE_PAGE_BYTES;
    if (page >= RM_STORE_PAGES) return RM_ERR_INVAL;
    at = &board->flash_inv[(uint16_t)(page * RM_STORE_PAGE_BYTES)];
    if (!flash_op(board, &torn)) {
        if (!torn) return RM_ERR_TIMEOUT;
        n = RM_STORE_PAGE_BYTES / 2u; /* the cut stops the erase half-way */
    }
    memset(at, 0, n);
    return board->powered_off ? RM_ERR_TIMEOUT : RM_OK;
}

static int32_t host_store_program(void *context, uint8_t page, uint16_t offset, const uint8_t *data,
                                  uint16_t len)
{
    rm_host_board_t *board = context;
    uint8_t *at;
    uint16_t i;
    if (page >= RM_STORE_PAGES || data == 0 || (offset | len) & 1u
        || (uint32_t)offset + len > RM_STORE_PAGE_BYTES) {
        return RM_ERR_INVAL;
    }
    at = &board->flash_inv[(uint16_t)(page * RM_STORE_PAGE_BYTES + offset)];
    for (i = 0; i < len; i += 2u) {
        int torn;
        int whole = flash_op(board, &torn);
        if (!whole && !torn) return RM_ERR_TIMEOUT;
        /* flash only turns bits 1 -> 0: a half-word that is not erased is the F042's PGERR */
        if (at[i] != 0u || at[i + 1u] != 0u) return RM_ERR_RANGE;
        at[i] = (uint8_t)~data[i];
        if (torn) return RM_ERR_TIMEOUT; /* the cut: only the low byte made it */
        at[i + 1u] = (uint8_t)~data[i + 1u];
    }
    return RM_OK;
}

static int32_t host_store_read(void *context, uint8_t page, uint16_t offset, uint8_t *data,
                               uint16_t len)
{
    const rm_host_board_t *board = context;
    const uint8_t *at;
    uint16_t i;
    if (page >= RM_STORE_PAGES || data == 0 || (uint32_t)offset + len > RM_STORE_PAGE_BYTES) {
        return RM_ERR_INVAL;
    }
    at = &board->flash_inv[(uint16_t)(page * RM_STORE_PAGE_BYTES + offset)];
    for (i = 0; i < len; i++) data[i] = (uint8_t)~at[i];
    return RM_OK;
}

/* The same functions for every board (the board is the context): a constant. */
static const rm_hal_store_t host_store = {host_store_erase, host_store_program, host_store_read};

void rm_host_board_init(rm_host_board_t *board)
{
    unsigned port;

    for (port = 0; port < RM_PORT_COUNT; port++) {
        board->tx[port].head = 0;
        board->tx[port].count = 0;
        board->tx_refused[port] = 0;
    }
    board->adc_counts = 0;
    board->pwm_duty_q15 = 0;
    board->pwm_set_calls = 0;
    board->now_us = 0;
    board->flash_ops = 0;
    board->flash_cut_at = 0;
    board->powered_off = 0;
    board->hal.context = board;
    board->hal.uart_write = host_uart_write;
    board->hal.adc_read = host_adc_read;
    board->hal.pwm_set = host_pwm_set;
    board->hal.now_us = host_now_us;
    board->hal.store = &host_store;
}

const rm_hal_t *rm_host_board_hal(const rm_host_board_t *board)
{
    return &board->hal;
}

uint16_t rm_host_board_drain(rm_host_board_t *board, uint8_t port, uint8_t *out, uint16_t max)
{
    rm_host_ring_t *ring;
    uint16_t moved = 0;

    if (port >= RM_PORT_COUNT || out == 0) return 0;
    ring = &board->tx[port];
    while (moved < max && ring->count > 0) {
        out[moved++] = ring->data[ring->head];
        ring->head = (uint16_t)((ring->head + 1u) % RM_HOST_TX_BYTES);
        ring->count--;
    }
    return moved;
}

uint16_t rm_host_board_tx_pending(const rm_host_board_t *board, uint8_t port)
{
    if (port >= RM_PORT_COUNT) return 0;
    return board->tx[port].count;
}

void rm_host_board_set_adc(rm_host_board_t *board, uint16_t counts)
{
    board->adc_counts = counts > RM_HOST_ADC_MAX ? (uint16_t)RM_HOST_ADC_MAX : counts;
}

q1_15_t rm_host_board_pwm(const rm_host_board_t *board)
{
    return board->pwm_duty_q15;
}

void rm_host_board_set_now(rm_host_board_t *board, uint32_t now_us)
{
    board->now_us = now_us;
}

void rm_host_board_advance(rm_host_board_t *board, uint32_t dt_us)
{
    board->now_us += dt_us; /* unsigned: wraps at 2^32 by definition */
}

int32_t rm_host_board_flash_dump(const rm_host_board_t *board, uint8_t *out, uint16_t len)
{
    if (out == 0 || len > RM_HOST_FLASH_BYTES) return RM_ERR_INVAL;
    for (uint16_t i = 0; i < len; i++) out[i] = (uint8_t)~board->flash_inv[i];
    return RM_OK;
}

int32_t rm_host_board_flash_load(rm_host_board_t *board, const uint8_t *data, uint16_t len)
{
    if ((data == 0 && len != 0u) || len > RM_HOST_FLASH_BYTES) return RM_ERR_INVAL;
    memset(board->flash_inv, 0, sizeof(board->flash_inv));
    for (uint16_t i = 0; i < len; i++) board->flash_inv[i] = (uint8_t)~data[i];
    return RM_OK;
}
