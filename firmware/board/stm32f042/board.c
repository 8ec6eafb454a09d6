/* board.c - rm_hal_t for the STM32F042F6P6 element (see board.h and README.md). */
#include "board.h"

#include "flash.h"
#include "rm_err.h"
#include "rm_facts.h"
#include "stm32f042.h"

/* The one board of this chip; see board.h for why it is file-scope. */
static rm_board_t board_state;

#define RX_MASK ((uint16_t)(RM_BOARD_RX_BYTES - 1u))
#define TX_MASK ((uint16_t)(RM_BOARD_TX_BYTES - 1u))
typedef char rm_board_ring_pow2_check
    [((RM_BOARD_RX_BYTES & RX_MASK) == 0 && (RM_BOARD_TX_BYTES & TX_MASK) == 0) ? 1 : -1];

/* Pins (README.md): PA0 ADC_IN0, PA2/PA3 USART2 AF1, PA6 TIM3_CH1 AF1, PA9/PA10 USART1 AF1. */
#define PIN_NTC 0u
#define PIN_TIP_TX 2u
#define PIN_TIP_RX 3u
#define PIN_HEATER 6u
#define PIN_BASE_TX 9u
#define PIN_BASE_RX 10u
#define AF1 1u

/* rm_board_sleep_until sleeps only for deadlines further ahead than this. */
#define SLEEP_MARGIN_US 2

/* Busy-waits are bounded: at most this many reads of the status register. */
#define WAIT_SPINS 100000u

static void uart_isr(rm_board_uart_t *uart)
{
    uint32_t base = uart->base;
    uint32_t isr = USART_ISR(base);

    if (isr & (USART_ISR_ORE | USART_ISR_FE | USART_ISR_NF | USART_ISR_PE)) {
        /* An uncleared overrun would re-enter this handler forever. The link's CRC and
         * resync deal with the lost byte; here it is only counted. */
        USART_ICR(base) = USART_ICR_ERRORS;
        uart->rx_errors++;
    }
    if (isr & USART_ISR_RXNE) {
        uint8_t byte = (uint8_t)USART_RDR(base);
        uint16_t in = uart->rx_in;
        if ((uint16_t)(in - uart->rx_out) < RM_BOARD_RX_BYTES) {
            uart->rx[in & RX_MASK] = byte;
            uart->rx_in = (uint16_t)(in + 1u);
        } else {
            uart->rx_dropped++;
        }
    }
    if ((isr & USART_ISR_TXE) && (USART_CR1(base) & USART_CR1_TXEIE)) {
        uint16_t out = uart->tx_out;
        if (out != uart->tx_in) {
            USART_TDR(base) = uart->tx[out & TX_MASK];
            uart->tx_out = (uint16_t)(out + 1u);
        } else {
            USART_CR1(base) &= ~USART_CR1_TXEIE;
        }
    }
}

void USART1_IRQHandler(void)
{
    uart_isr(&board_state.uart[RM_PORT_BASE]);
}

void USART2_IRQHandler(void)
{
    uart_isr(&board_state.uart[RM_PORT_TIP]);
}

void SysTick_Handler(void)
{
    uint32_t idle_us = TIM_CNT(TIM2_BASE) - board_state.loop_alive_us;

    if (idle_us > RM_BOARD_HEATER_DEADLINE_US) {
        TIM_CCR1(TIM3_BASE) = 0;
        if (!board_state.heater_forced_off) board_state.heater_trips++;
        board_state.heater_forced_off = 1;
    }
}

/* Only the wake-up from rm_board_sleep_until: clear the compare flag, nothing else. */
void TIM2_IRQHandler(void)
{
    TIM_SR(TIM2_BASE) = ~TIM_SR_CC1IF;
}

static int32_t board_uart_write(void *context, uint8_t port, const uint8_t *data, uint16_t len)
{
    rm_board_t *board = context;
    rm_board_uart_t *uart;
    uint16_t in;
    uint16_t space;
    uint16_t i;

    if (port >= RM_PORT_COUNT) return RM_ERR_INVAL;
    if (len == 0u) return 0;
    if (data == 0) return RM_ERR_INVAL;
    uart = &board->uart[port];
    in = uart->tx_in;
    space = (uint16_t)(RM_BOARD_TX_BYTES - (uint16_t)(in - uart->tx_out));
    /* All or nothing (as the host board): a frame cut short on the wire is garbage, a
     * refused one is retransmitted by the link. Longer than the ring: a prefix. */
    if (len > space) {
        if (len <= RM_BOARD_TX_BYTES) return 0;
        len = space;
    }
    for (i = 0; i < len; i++) uart->tx[(uint16_t)(in + i) & TX_MASK] = data[i];
    uart->tx_in = (uint16_t)(in + len);
    /* Read-modify-write of CR1 races only with the ISR clearing TXEIE when the ring ran
     * empty; setting it again here is exactly what we want in that case. */
    if (len > 0u) USART_CR1(uart->base) |= USART_CR1_TXEIE;
    return len;
}

static uint16_t board_adc_read(void *context)
{
    (void)context;
    /* Continuous conversion with OVRMOD: DR always holds the newest sample. */
    return (uint16_t)(ADC_DR & 0x0FFFu);
}

static void board_pwm_set(void *context, q1_15_t duty_q15)
{
    rm_board_t *board = context;
    uint32_t ccr;

    if (board->heater_forced_off || duty_q15 <= 0) {
        ccr = 0;
    } else if (duty_q15 >= Q1_15_MAX) {
        ccr = RM_BOARD_PWM_TOP + 1u; /* CCR1 > ARR: output high the whole period */
    } else {
        ccr = (uint32_t)duty_q15;
    }
    TIM_CCR1(TIM3_BASE) = ccr;
}

static uint32_t board_now_us(void *context)
{
    (void)context;
    return TIM_CNT(TIM2_BASE);
}

/* The calibration store (rm_hal.h): the two 1 KiB pages the linker script reserves
 * (__rm_calib_page0, __rm_calib_page1 = page0 + 1 KiB), through flash.c. */
extern const uint8_t __rm_calib_page0[];

static int32_t store_check(uint8_t page, uint16_t offset, uint16_t len)
{
    if (page >= RM_STORE_PAGES || (uint32_t)offset + len > RM_STORE_PAGE_BYTES) {
        return RM_ERR_INVAL;
    }
    return RM_OK;
}

static uint32_t store_address(uint8_t page, uint16_t offset)
{
    return (uint32_t)__rm_calib_page0 + (uint32_t)page * RM_STORE_PAGE_BYTES + offset;
}

static int32_t board_store_erase(void *context, uint8_t page)
{
    (void)context;
    if (page >= RM_STORE_PAGES) return RM_ERR_INVAL;
    return rm_flash_erase_page(store_address(page, 0));
}

static int32_t board_store_program(void *context, uint8_t page, uint16_t offset,
                                   const uint8_t *data, uint16_t len)
{
    int32_t err = store_check(page, offset, len);
    (void)context;
    if (err) return err;
    return rm_flash_program(store_address(page, offset), data, len);
}

/* The pages are memory-mapped: a read is a copy (volatile: the flash changes under the
 * compiler's feet when flash.c programs it). */
static int32_t board_store_read(void *context, uint8_t page, uint16_t offset, uint8_t *data,
                                uint16_t len)
{
    const volatile uint8_t *at;
    uint16_t i;
    int32_t err = store_check(page, offset, len);
    (void)context;
    if (err) return err;
    at = (const volatile uint8_t *)store_address(page, offset);
    for (i = 0; i < len; i++) data[i] = at[i];
    return RM_OK;
}

static const rm_hal_store_t board_store = {
    board_store_erase,
    board_store_program,
    board_store_read,
};

/* The HAL is a constant: its context is the one board. */
static const rm_hal_t board_hal = {
    &board_state, board_uart_write, board_adc_read, board_pwm_set, board_now_us, &board_store,
};

/* Prescaler, auto-reload, an update event to load them, then CR1 (which starts the
 * counter). */
static void timer_start(uint32_t base, uint32_t psc, uint32_t arr, uint32_t cr1)
{
    TIM_PSC(base) = psc;
    TIM_ARR(base) = arr;
    TIM_EGR(base) = TIM_EGR_UG;
    TIM_CR1(base) = cr1;
}

/* 8N1, oversampling by 16: BRR = f_PCLK / baud, rounded. */
static void uart_setup(rm_board_uart_t *uart, uint32_t base)
{
    uart->base = base;
    USART_BRR(base) = (RM_BOARD_SYSCLK_HZ + RM_BOARD_UART_BAUD / 2u) / RM_BOARD_UART_BAUD;
    USART_CR2(base) = 0;
    USART_CR3(base) = 0;
    USART_CR1(base) = USART_CR1_UE | USART_CR1_RE | USART_CR1_TE | USART_CR1_RXNEIE;
}

/* The GPIOA fields of a pin: 2 bits in MODER and PUPDR, 4 bits in AFRL (pins 0..7) or
 * AFRH (8..15). */
#define F2(pin, v) ((uint32_t)(v) << (2u * (pin)))
#define F4(pin, v) ((uint32_t)(v) << (4u * ((pin) & 7u)))
#define PINS_MODER_MASK                                                                            \
    (F2(PIN_NTC, 3) | F2(PIN_TIP_TX, 3) | F2(PIN_TIP_RX, 3) | F2(PIN_HEATER, 3)                    \
     | F2(PIN_BASE_TX, 3) | F2(PIN_BASE_RX, 3))
#define PINS_MODER                                                                                 \
    (F2(PIN_NTC, GPIO_MODE_ANALOG) | F2(PIN_TIP_TX, GPIO_MODE_AF) | F2(PIN_TIP_RX, GPIO_MODE_AF)   \
     | F2(PIN_HEATER, GPIO_MODE_AF) | F2(PIN_BASE_TX, GPIO_MODE_AF)                                \
     | F2(PIN_BASE_RX, GPIO_MODE_AF))
/* RX pulled up: an unplugged neighbour reads as idle; the gate pulled down (the other pins'
 * pulls are left as they are). */
#define PINS_PUPDR_MASK (F2(PIN_TIP_RX, 3) | F2(PIN_HEATER, 3) | F2(PIN_BASE_RX, 3))
#define PINS_PUPDR                                                                                 \
    (F2(PIN_TIP_RX, GPIO_PUPD_UP) | F2(PIN_HEATER, GPIO_PUPD_DOWN) | F2(PIN_BASE_RX, GPIO_PUPD_UP))
#define PINS_AFRL_MASK (F4(PIN_TIP_TX, 0xF) | F4(PIN_TIP_RX, 0xF) | F4(PIN_HEATER, 0xF))
#define PINS_AFRL (F4(PIN_TIP_TX, AF1) | F4(PIN_TIP_RX, AF1) | F4(PIN_HEATER, AF1))
#define PINS_AFRH_MASK (F4(PIN_BASE_TX, 0xF) | F4(PIN_BASE_RX, 0xF))
#define PINS_AFRH (F4(PIN_BASE_TX, AF1) | F4(PIN_BASE_RX, AF1))

/*
 * The order matters where the comments say so: clocks first; the heater timer before its
 * pin; PA0 analog before the ADC converts; each USART configured (8N1, oversampling by 16,
 * BRR = f_PCLK / baud rounded) before its pins leave input mode; SysTick and the
 * interrupts last. The pins of every function are switched in one read-modify-write per
 * GPIO register (PA13/PA14, SWD, keep their reset configuration).
 */
rm_board_t *rm_board_init(void)
{
    rm_board_t *board = &board_state;
    uint32_t spins;

    board->reset_by_watchdog = (RCC_CSR & RCC_CSR_IWDGRSTF) ? 1u : 0u;
    RCC_CSR |= RCC_CSR_RMVF;
    RCC_AHBENR |= RCC_AHBENR_IOPAEN;
    RCC_APB2ENR |= RCC_APB2ENR_ADCEN | RCC_APB2ENR_USART1EN;
    RCC_APB1ENR |= RCC_APB1ENR_TIM2EN | RCC_APB1ENR_TIM3EN | RCC_APB1ENR_USART2EN;
    /* The heater PWM (TIM3 CH1) with compare 0 before anything else: the gate never sees a
     * pulse once PA6 is handed to the timer. */
    TIM_CCR1(TIM3_BASE) = 0;
    TIM_CCMR1(TIM3_BASE) = TIM_CCMR1_OC1M_PWM1 | TIM_CCMR1_OC1PE;
    TIM_CCER(TIM3_BASE) = TIM_CCER_CC1E;
    timer_start(TIM3_BASE, 0, RM_BOARD_PWM_TOP, TIM_CR1_ARPE | TIM_CR1_CEN);
    /* The microsecond clock: TIM2 is 32 bits wide, at 1 MHz it wraps at 2^32 us, exactly
     * the HAL's contract. */
    timer_start(TIM2_BASE, RM_BOARD_SYSCLK_HZ / 1000000u - 1u, 0xFFFFFFFFu, TIM_CR1_CEN);
    TIM_DIER(TIM2_BASE) = TIM_DIER_CC1IE;

    uart_setup(&board->uart[RM_PORT_BASE], USART1_BASE); /* the ROM bootloader's port */
    uart_setup(&board->uart[RM_PORT_TIP], USART2_BASE);
    GPIOA_PUPDR = (GPIOA_PUPDR & ~PINS_PUPDR_MASK) | PINS_PUPDR;
    GPIOA_AFRL = (GPIOA_AFRL & ~PINS_AFRL_MASK) | PINS_AFRL;
    GPIOA_AFRH = (GPIOA_AFRH & ~PINS_AFRH_MASK) | PINS_AFRH;
    GPIOA_MODER = (GPIOA_MODER & ~PINS_MODER_MASK) | PINS_MODER;

    /* PCLK/4 = 12 MHz (<= 14 MHz); CKMODE may only change while the ADC is disabled. */
    ADC_CFGR2 = ADC_CFGR2_CKMODE_PCLK_DIV4;
    ADC_CR = ADC_CR_ADCAL;
    /* A failed calibration or enable leaves DR at 0: the core reads that as a shorted
     * sensor and keeps the heater off, so these waits are bounded, not fatal. */
    for (spins = 0; spins < WAIT_SPINS && (ADC_CR & ADC_CR_ADCAL) != 0u; spins++) {
    }
    /* ADEN is ignored for 4 ADC clocks after ADCAL clears (RM0091 13.4.1): set it until
     * the ADC reports ready. */
    for (spins = 0; spins < WAIT_SPINS && (ADC_ISR & ADC_ISR_ADRDY) == 0u; spins++) {
        ADC_CR = ADC_CR_ADEN;
    }

    /* Continuous 12-bit right-aligned conversions of IN0 with a 239.5-cycle sample (the
     * divider's source impedance is kilo-ohms). */
    ADC_CFGR1 = ADC_CFGR1_CONT | ADC_CFGR1_OVRMOD;
    ADC_SMPR = ADC_SMPR_239_5;
    ADC_CHSELR = 1u << PIN_NTC;
    ADC_CR = ADC_CR_ADEN | ADC_CR_ADSTART;

    /* SysTick and the UART interrupts last, after the board state they use. */
    board->loop_alive_us = TIM_CNT(TIM2_BASE);
    SYST_RVR = RM_BOARD_SYSCLK_HZ / RM_BOARD_SYSTICK_HZ - 1u; /* 479999 < 2^24 */
    SYST_CVR = 0;
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE;
    NVIC_ISER = (1u << IRQ_USART1) | (1u << IRQ_USART2) | (1u << IRQ_TIM2);
    return board;
}

const rm_hal_t *rm_board_hal(rm_board_t *board)
{
    (void)board;
    return &board_hal;
}

uint16_t rm_board_rx_take(rm_board_t *board, uint8_t port, uint8_t *out, uint16_t max)
{
    rm_board_uart_t *uart;
    uint16_t out_idx;
    uint16_t moved = 0;

    if (port >= RM_PORT_COUNT) return 0;
    uart = &board->uart[port];
    out_idx = uart->rx_out;
    while (moved < max && out_idx != uart->rx_in) {
        out[moved++] = uart->rx[out_idx & RX_MASK];
        out_idx++;
    }
    uart->rx_out = out_idx;
    return moved;
}

void rm_board_loop_alive(rm_board_t *board)
{
    board->loop_alive_us = TIM_CNT(TIM2_BASE);
    board->heater_forced_off = 0;
    IWDG_KR = IWDG_KEY_REFRESH;
}

void rm_board_watchdog_start(void)
{
    uint32_t spins;

    IWDG_KR = IWDG_KEY_START; /* also starts the LSI */
    IWDG_KR = IWDG_KEY_UNLOCK;
    IWDG_PR = RM_BOARD_IWDG_PRESCALER_CODE;
    IWDG_RLR = RM_BOARD_IWDG_RELOAD;
    /* PVU/RVU/WVU clear: the prescaler and reload reached the IWDG's clock domain */
    for (spins = 0; spins < WAIT_SPINS && (IWDG_SR & 0x7u) != 0u; spins++) {
    }
    IWDG_KR = IWDG_KEY_REFRESH;
}

void rm_board_sleep_until(rm_board_t *board, uint32_t wake_us)
{
    __asm volatile("cpsid i" ::: "memory");
    /* CC1IF is set when CNT reaches CCR1: a deadline CNT already passed would match only
     * 2^32 us later, so it is not written at all (not even cancelled: a stale compare
     * event piles up in the timer). SLEEP_MARGIN_US covers the few instructions between
     * this check and the CCR1 write. */
    if (board->uart[RM_PORT_BASE].rx_in == board->uart[RM_PORT_BASE].rx_out
        && board->uart[RM_PORT_TIP].rx_in == board->uart[RM_PORT_TIP].rx_out
        && (int32_t)(wake_us - TIM_CNT(TIM2_BASE)) > SLEEP_MARGIN_US) {
        TIM_CCR1(TIM2_BASE) = wake_us;
        TIM_SR(TIM2_BASE) = ~TIM_SR_CC1IF;
        __asm volatile("wfi" ::: "memory");
    }
    __asm volatile("cpsie i" ::: "memory");
}

void rm_board_heater_kill(void)
{
    TIM_CCR1(TIM3_BASE) = 0;
    GPIOA_BSRR = 1u << (PIN_HEATER + 16u); /* BRx: output latch low */
    /* gpio_mode's write spelled out: the fault handlers' stack stays at one frame */
    GPIOA_MODER =
        (GPIOA_MODER & ~(3u << (2u * PIN_HEATER))) | (GPIO_MODE_OUTPUT << (2u * PIN_HEATER));
}
