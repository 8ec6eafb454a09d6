/* rm_host_board.c - rm_hal_t over buffers, for the simulator (see rm_host_board.h). */
#include "rm_host_board.h"

#include "rm_err.h"

/* The cffi block spells the sizes as literals: fail the build if they drift apart. */
typedef char
    rm_host_ring_size_check[(sizeof(((rm_host_ring_t *)0)->data) == RM_HOST_TX_BYTES) ? 1 : -1];
typedef char rm_host_port_count_check
    [(sizeof(((rm_host_board_t *)0)->tx) / sizeof(rm_host_ring_t) == RM_PORT_COUNT) ? 1 : -1];

#define RM_HOST_ADC_MAX 4095u

static int32_t host_uart_write(void *context, uint8_t port, const uint8_t *data, uint16_t len)
{
    rm_host_board_t *board = context;
    rm_host_ring_t *ring;
    uint16_t accepted = 0;
    uint16_t tail;

    if (board == 0 || port >= RM_PORT_COUNT || (data == 0 && len != 0)) return RM_ERR_INVAL;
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
    board->hal.context = board;
    board->hal.uart_write = host_uart_write;
    board->hal.adc_read = host_adc_read;
    board->hal.pwm_set = host_pwm_set;
    board->hal.now_us = host_now_us;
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
