/*
 * stm32f042.h - the few STM32F042 and Cortex-M0 registers this board touches.
 *
 * Written by hand from the reference manual RM0091 (STM32F0x1/x2/x8, rev. 10: memory map
 * section 2.2.2, RCC section 6.4, GPIO 8.4, SYSCFG 9.1, ADC 13.12, TIM2/TIM3 18.4, IWDG
 * 26.4, USART 27.8, flash 3.5) and the ARMv6-M Architecture Reference Manual (SysTick,
 * NVIC), because CMSIS and the ST device headers are not a dependency of this project.
 * Only what board.c and startup.c use is here; each address was checked against the
 * manual's register map, each bit against its register description.
 */
#ifndef STM32F042_H
#define STM32F042_H

#include <stdint.h>

/*
 * Register `off` (bytes) of the peripheral at `base`. Spelled as a word of a struct rather
 * than *(volatile uint32_t *)(base + off): GCC then keeps base + offset and reaches every
 * register of a peripheral from one base register (Thumb-1 str/ldr take offsets up to
 * 124), instead of loading each register's absolute address from its own literal.
 */
typedef struct rm_reg_block {
    volatile uint32_t word[256];
} rm_reg_block_t;
#define RM_REG(base, off) (((rm_reg_block_t *)(uintptr_t)(base))->word[(off) / 4u])

/* ---- Memory map (RM0091 2.2.2) ---- */
#define FLASH_BASE_ADDR 0x08000000u
#define SRAM_BASE_ADDR 0x20000000u
#define TIM2_BASE 0x40000000u
#define TIM3_BASE 0x40000400u
#define IWDG_BASE 0x40003000u
#define USART2_BASE 0x40004400u
#define SYSCFG_BASE 0x40010000u
#define ADC_BASE 0x40012400u
#define USART1_BASE 0x40013800u
#define RCC_BASE 0x40021000u
#define FLASH_R_BASE 0x40022000u
#define GPIOA_BASE 0x48000000u

/* ---- RCC (RM0091 6.4) ---- */
#define RCC_CR RM_REG(RCC_BASE, 0x00u)
#define RCC_CFGR RM_REG(RCC_BASE, 0x04u)
#define RCC_AHBENR RM_REG(RCC_BASE, 0x14u)
#define RCC_APB2ENR RM_REG(RCC_BASE, 0x18u)
#define RCC_APB1ENR RM_REG(RCC_BASE, 0x1Cu)
#define RCC_CSR RM_REG(RCC_BASE, 0x24u)

#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_CFGR_SW_MASK 0x3u         /* SW[1:0]: system clock switch */
#define RCC_CFGR_SW_PLL 0x2u          /* 10: PLL */
#define RCC_CFGR_SWS_MASK (0x3u << 2) /* SWS[1:0]: switch status */
#define RCC_CFGR_SWS_PLL (0x2u << 2)
#define RCC_CFGR_HPRE_MASK (0xFu << 4)    /* AHB prescaler: 0 = /1 */
#define RCC_CFGR_PPRE_MASK (0x7u << 8)    /* APB prescaler: 0 = /1 */
#define RCC_CFGR_PLLSRC_MASK (0x3u << 15) /* PLLSRC[1:0]: 00 = HSI/2 */
#define RCC_CFGR_PLLMUL_MASK (0xFu << 18) /* PLLMUL[3:0]: factor - 2 */
#define RCC_CFGR_PLLMUL12 (0xAu << 18)    /* x12: 4 MHz * 12 = 48 MHz */
#define RCC_CSR_LSION (1u << 0)
#define RCC_CSR_LSIRDY (1u << 1)
#define RCC_CSR_IWDGRSTF (1u << 29)
#define RCC_CSR_RMVF (1u << 24)

#define RCC_AHBENR_IOPAEN (1u << 17)
#define RCC_APB2ENR_SYSCFGEN (1u << 0)
#define RCC_APB2ENR_ADCEN (1u << 9)
#define RCC_APB2ENR_USART1EN (1u << 14)
#define RCC_APB1ENR_TIM2EN (1u << 0)
#define RCC_APB1ENR_TIM3EN (1u << 1)
#define RCC_APB1ENR_USART2EN (1u << 17)

/* ---- Flash interface (RM0091 3.5.1) ---- */
#define FLASH_ACR RM_REG(FLASH_R_BASE, 0x00u)
#define FLASH_ACR_LATENCY_1WS 0x1u /* one wait state: 24 MHz < SYSCLK <= 48 MHz */
#define FLASH_ACR_PRFTBE (1u << 4) /* prefetch buffer enable */
#define FLASH_KEYR RM_REG(FLASH_R_BASE, 0x04u)
#define FLASH_SR RM_REG(FLASH_R_BASE, 0x0Cu)
#define FLASH_CR RM_REG(FLASH_R_BASE, 0x10u)
#define FLASH_AR RM_REG(FLASH_R_BASE, 0x14u)
#define FLASH_SR_BSY (1u << 0)
#define FLASH_SR_PGERR (1u << 2)    /* programming a half-word that is not erased */
#define FLASH_SR_WRPRTERR (1u << 4) /* write to a write-protected page */
#define FLASH_SR_EOP (1u << 5)      /* end of operation; rc_w1 */
#define FLASH_CR_PG (1u << 0)
#define FLASH_CR_PER (1u << 1)
#define FLASH_CR_STRT (1u << 6)
#define FLASH_CR_LOCK (1u << 7)

/* ---- SYSCFG (RM0091 9.1.1) ---- */
#define SYSCFG_CFGR1 RM_REG(SYSCFG_BASE, 0x00u)
#define SYSCFG_CFGR1_MEM_MODE_MASK 0x3u /* 00: main flash mapped at 0x00000000 */
#define SYSCFG_CFGR1_MEM_MODE_SRAM 0x3u /* 11: SRAM mapped at 0x00000000 */

/* ---- GPIOA (RM0091 8.4) ---- */
#define GPIOA_MODER RM_REG(GPIOA_BASE, 0x00u)
#define GPIOA_OTYPER RM_REG(GPIOA_BASE, 0x04u)
#define GPIOA_OSPEEDR RM_REG(GPIOA_BASE, 0x08u)
#define GPIOA_PUPDR RM_REG(GPIOA_BASE, 0x0Cu)
#define GPIOA_BSRR RM_REG(GPIOA_BASE, 0x18u)
#define GPIOA_AFRL RM_REG(GPIOA_BASE, 0x20u)
#define GPIOA_AFRH RM_REG(GPIOA_BASE, 0x24u)
#define GPIO_MODE_INPUT 0x0u
#define GPIO_MODE_OUTPUT 0x1u
#define GPIO_MODE_AF 0x2u
#define GPIO_MODE_ANALOG 0x3u
#define GPIO_PUPD_UP 0x1u
#define GPIO_PUPD_DOWN 0x2u

/* ---- USART1 / USART2 (RM0091 27.8); same layout, base differs ---- */
#define USART_CR1(base) RM_REG(base, 0x00u)
#define USART_CR2(base) RM_REG(base, 0x04u)
#define USART_CR3(base) RM_REG(base, 0x08u)
#define USART_BRR(base) RM_REG(base, 0x0Cu)
#define USART_ISR(base) RM_REG(base, 0x1Cu)
#define USART_ICR(base) RM_REG(base, 0x20u)
#define USART_RDR(base) RM_REG(base, 0x24u)
#define USART_TDR(base) RM_REG(base, 0x28u)
#define USART_CR1_UE (1u << 0)
#define USART_CR1_RE (1u << 2)
#define USART_CR1_TE (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE (1u << 7)
#define USART_ISR_PE (1u << 0)
#define USART_ISR_FE (1u << 1)
#define USART_ISR_NF (1u << 2)
#define USART_ISR_ORE (1u << 3)
#define USART_ISR_RXNE (1u << 5)
#define USART_ISR_TXE (1u << 7)
/* ICR: PECF, FECF, NCF, ORECF are bits 0..3, same positions as the ISR flags. */
#define USART_ICR_ERRORS 0xFu

/* ---- ADC (RM0091 13.12) ---- */
#define ADC_ISR RM_REG(ADC_BASE, 0x00u)
#define ADC_CR RM_REG(ADC_BASE, 0x08u)
#define ADC_CFGR1 RM_REG(ADC_BASE, 0x0Cu)
#define ADC_CFGR2 RM_REG(ADC_BASE, 0x10u)
#define ADC_SMPR RM_REG(ADC_BASE, 0x14u)
#define ADC_CHSELR RM_REG(ADC_BASE, 0x28u)
#define ADC_DR RM_REG(ADC_BASE, 0x40u)
#define ADC_ISR_ADRDY (1u << 0)
#define ADC_CR_ADEN (1u << 0)
#define ADC_CR_ADSTART (1u << 2)
#define ADC_CR_ADCAL (1u << 31)
#define ADC_CFGR1_OVRMOD (1u << 12) /* overrun: keep the newest sample in DR */
#define ADC_CFGR1_CONT (1u << 13)   /* continuous conversion */
#define ADC_CFGR2_CKMODE_PCLK_DIV4 (0x2u << 30)
#define ADC_SMPR_239_5 0x7u /* 239.5 ADC clock cycles sampling time */

/* ---- TIM2 (32-bit) and TIM3 (16-bit) general-purpose timers (RM0091 18.4) ---- */
#define TIM_CR1(base) RM_REG(base, 0x00u)
#define TIM_DIER(base) RM_REG(base, 0x0Cu)
#define TIM_SR(base) RM_REG(base, 0x10u)
#define TIM_EGR(base) RM_REG(base, 0x14u)
#define TIM_CCMR1(base) RM_REG(base, 0x18u)
#define TIM_CCER(base) RM_REG(base, 0x20u)
#define TIM_CNT(base) RM_REG(base, 0x24u)
#define TIM_PSC(base) RM_REG(base, 0x28u)
#define TIM_ARR(base) RM_REG(base, 0x2Cu)
#define TIM_CCR1(base) RM_REG(base, 0x34u)
#define TIM_CR1_CEN (1u << 0)
#define TIM_CR1_ARPE (1u << 7)
#define TIM_DIER_CC1IE (1u << 1) /* compare 1 interrupt: the main loop's wake-up */
#define TIM_SR_CC1IF (1u << 1)   /* rc_w0: write 0 clears, 1 leaves as is */
#define TIM_EGR_UG (1u << 0)
#define TIM_CCMR1_OC1M_PWM1 (0x6u << 4) /* OC1M = 110: PWM mode 1 (high while CNT < CCR1) */
#define TIM_CCMR1_OC1PE (1u << 3)       /* CCR1 preload: new duty at the next period */
#define TIM_CCER_CC1E (1u << 0)

/* ---- IWDG (RM0091 26.4), clocked by the ~40 kHz LSI (30..50 kHz) ---- */
#define IWDG_KR RM_REG(IWDG_BASE, 0x00u)
#define IWDG_PR RM_REG(IWDG_BASE, 0x04u)
#define IWDG_RLR RM_REG(IWDG_BASE, 0x08u)
#define IWDG_SR RM_REG(IWDG_BASE, 0x0Cu)
#define IWDG_KEY_START 0xCCCCu
#define IWDG_KEY_REFRESH 0xAAAAu
#define IWDG_KEY_UNLOCK 0x5555u

/* ---- Cortex-M0 system control space (ARMv6-M ARM B3.3, B3.4) ---- */
#define SCS_BASE 0xE000E000u /* system control space */
#define SYST_CSR RM_REG(SCS_BASE, 0x010u)
#define SYST_RVR RM_REG(SCS_BASE, 0x014u)
#define SYST_CVR RM_REG(SCS_BASE, 0x018u)
#define SYST_CSR_ENABLE (1u << 0)
#define SYST_CSR_TICKINT (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2) /* 1: processor clock */
#define NVIC_ISER RM_REG(SCS_BASE, 0x100u)

/* IRQ numbers of the STM32F04x vector table (RM0091 table 37). */
#define IRQ_TIM2 15u
#define IRQ_USART1 27u
#define IRQ_USART2 28u
#define IRQ_COUNT 32u

#endif
