/* boot_board.c - the chain bootloader's UARTs and clocks (see boot_board.h; the pins and
 * the UART setup are the application's, board.c). */
#include "boot_board.h"

#include "board.h"
#include "stm32f042.h"

#define RING_BYTES 128u /* per direction and port: two link frames */
#define RING_MASK ((uint16_t)(RING_BYTES - 1u))

typedef struct boot_uart {
    uint32_t base;
    volatile uint16_t rx_in;  /* written by the ISR */
    volatile uint16_t rx_out; /* written by the main loop */
    volatile uint16_t tx_in;  /* written by the main loop */
    volatile uint16_t tx_out; /* written by the ISR */
    volatile uint8_t tx_on;   /* TXEIE is set: CR1 is not read back for it (each access
                               * is a register read, and in the image engine a callback) */
    uint8_t rx[RING_BYTES];
    uint8_t tx[RING_BYTES];
} boot_uart_t;

/* The one board of this chip, shared with the interrupts (as board.c's). */
static boot_uart_t uarts[RM_PORT_COUNT];

static void uart_isr(boot_uart_t *u)
{
    uint32_t base = u->base;
    uint32_t isr = USART_ISR(base);

    if (isr & (USART_ISR_ORE | USART_ISR_FE | USART_ISR_NF | USART_ISR_PE))
        USART_ICR(base) = USART_ICR_ERRORS; /* the link's CRC and retransmission recover */
    if (isr & USART_ISR_RXNE) {
        uint8_t byte = (uint8_t)USART_RDR(base);
        uint16_t in = u->rx_in;
        if ((uint16_t)(in - u->rx_out) < RING_BYTES) {
            u->rx[in & RING_MASK] = byte;
            u->rx_in = (uint16_t)(in + 1u);
        }
    }
    if (isr & USART_ISR_TXE) {
        uint16_t out = u->tx_out;
        if (out != u->tx_in) {
            USART_TDR(base) = u->tx[out & RING_MASK];
            u->tx_out = (uint16_t)(out + 1u);
        } else if (u->tx_on) {
            USART_CR1(base) &= ~USART_CR1_TXEIE;
            u->tx_on = 0;
        }
    }
}

void USART1_IRQHandler(void)
{
    uart_isr(&uarts[RM_PORT_BASE]);
}

void USART2_IRQHandler(void)
{
    uart_isr(&uarts[RM_PORT_TIP]);
}

/* Only a wake-up for the link timers. */
void SysTick_Handler(void)
{
}

/* All or nothing, as the application's board: a refused frame is retransmitted. */
/* All or nothing, as the application's board: a refused frame is retransmitted. */
static int32_t uart_write(void *context, uint8_t port, const uint8_t *data, uint16_t len)
{
    boot_uart_t *u = &uarts[port];
    uint16_t in = u->tx_in;
    uint16_t i;

    (void)context;
    if (len > (uint16_t)(RING_BYTES - (uint16_t)(in - u->tx_out))) return 0;
    for (i = 0; i < len; i++) u->tx[(uint16_t)(in + i) & RING_MASK] = data[i];
    u->tx_in = (uint16_t)(in + len);
    if (!u->tx_on) {
        u->tx_on = 1;
        USART_CR1(u->base) |= USART_CR1_TXEIE;
    }
    return len;
}

static uint32_t now_us(void *context)
{
    (void)context;
    return TIM_CNT(TIM2_BASE);
}

/* the link needs the UART and the clock only (no ADC, PWM or calibration store) */
static const rm_hal_t hal = {0, uart_write, 0, 0, now_us, 0};

static void uart_setup(boot_uart_t *u, uint32_t base)
{
    u->base = base;
    USART_BRR(base) = (RM_BOARD_SYSCLK_HZ + RM_BOARD_UART_BAUD / 2u) / RM_BOARD_UART_BAUD;
    USART_CR1(base) = USART_CR1_UE | USART_CR1_RE | USART_CR1_TE | USART_CR1_RXNEIE;
}

#define F2(pin, v) ((uint32_t)(v) << (2u * (pin)))
#define F4(pin, v) ((uint32_t)(v) << (4u * ((pin) & 7u)))
/* GPIOA's reset values (RM0091 8.4): PA13/PA14 (SWD) in AF mode, PA13 pulled up, PA14
 * down, everything else input, no pull, AF0. The bootloader runs straight from reset, so
 * it writes whole registers: the reset bits, then PA2/PA3 (USART2) and PA9/PA10 (USART1)
 * in AF1, RX pulled up (board.c's pins). */
#define GPIOA_MODER_RESET 0x28000000u
#define GPIOA_PUPDR_RESET 0x24000000u
#define PINS_MODER                                                                                 \
    (F2(2, GPIO_MODE_AF) | F2(3, GPIO_MODE_AF) | F2(9, GPIO_MODE_AF) | F2(10, GPIO_MODE_AF))
#define PINS_PUPDR (F2(3, GPIO_PUPD_UP) | F2(10, GPIO_PUPD_UP))

const rm_hal_t *rm_boot_board_init(void)
{
    RCC_AHBENR |= RCC_AHBENR_IOPAEN;
    RCC_APB2ENR |= RCC_APB2ENR_USART1EN;
    RCC_APB1ENR |= RCC_APB1ENR_TIM2EN | RCC_APB1ENR_USART2EN;
    /* 1 MHz from 48: the prescaler takes effect at the update event; ARR resets to
     * 0xFFFFFFFF, the 32-bit wrap the HAL's clock needs */
    TIM_PSC(TIM2_BASE) = RM_BOARD_SYSCLK_HZ / 1000000u - 1u;
    TIM_EGR(TIM2_BASE) = TIM_EGR_UG;
    TIM_CR1(TIM2_BASE) = TIM_CR1_CEN;
    uart_setup(&uarts[RM_PORT_BASE], USART1_BASE);
    uart_setup(&uarts[RM_PORT_TIP], USART2_BASE);
    GPIOA_PUPDR = GPIOA_PUPDR_RESET | PINS_PUPDR;
    GPIOA_AFRL = F4(2, 1) | F4(3, 1);
    GPIOA_AFRH = F4(9, 1) | F4(10, 1);
    GPIOA_MODER = GPIOA_MODER_RESET | PINS_MODER;
    /* the link timers' wake-up; the first period may be short (CVR starts anywhere) */
    SYST_RVR = RM_BOARD_SYSCLK_HZ / 1000u - 1u;
    SYST_CSR = SYST_CSR_ENABLE | SYST_CSR_TICKINT | SYST_CSR_CLKSOURCE;
    NVIC_ISER = (1u << IRQ_USART1) | (1u << IRQ_USART2);
    return &hal;
}

int32_t rm_boot_board_getc(uint8_t port)
{
    boot_uart_t *u = &uarts[port];
    uint16_t out = u->rx_out;

    if (out == u->rx_in) return -1;
    u->rx_out = (uint16_t)(out + 1u);
    return u->rx[out & RING_MASK];
}

void rm_boot_board_sleep(uint8_t ports)
{
    __asm volatile("cpsid i" ::: "memory");
    if (!((ports & 1u) && uarts[RM_PORT_BASE].rx_in != uarts[RM_PORT_BASE].rx_out)
        && !((ports & 2u) && uarts[RM_PORT_TIP].rx_in != uarts[RM_PORT_TIP].rx_out))
        __asm volatile("wfi" ::: "memory");
    __asm volatile("cpsie i" ::: "memory");
}
