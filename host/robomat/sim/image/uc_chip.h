/*
 * uc_chip.h - what the image engine's native files share (uc_clock.c: the clock, the event
 * queue, the chip's set-up and run loop; uc_nvic.c: exception entry, return and the pending
 * logic; uc_periph.c: SysTick, TIM2/TIM3, the IWDG and their memory-mapped registers).
 * Compiled together into one shared library by clock.py; see uc_clock.c for why.
 */
#ifndef UC_CHIP_H
#define UC_CHIP_H

#include <stdint.h>

typedef int (*rm_uc_stop_fn)(void *uc);
typedef int (*rm_uc_read_fn)(void *uc, uint64_t address, void *bytes, uint64_t size);
typedef int (*rm_uc_write_fn)(void *uc, uint64_t address, const void *bytes, uint64_t size);
typedef int (*rm_uc_start_fn)(void *uc, uint64_t begin, uint64_t until, uint64_t timeout,
                              uint64_t count);
typedef int (*rm_uc_reg_fn)(void *uc, int regid, void *value);
typedef int (*rm_uc_hook_add_fn)(void *uc, uint64_t *hh, int type, void *callback,
                                 void *user_data, uint64_t begin, uint64_t end, ...);
typedef int (*rm_uc_mmio_map_fn)(void *uc, uint64_t address, uint64_t size, void *read_cb,
                                 void *read_ud, void *write_cb, void *write_ud);

/* ------------------------------------------------------------------ the clock */
typedef struct rm_uc_clock {
    uint64_t cycles;        /* the chip's clock */
    uint64_t executed;      /* cycles spent executing (not asleep) */
    uint64_t stop_cycles;   /* end the run at the first block starting at or after this */
    uint32_t stopped;
    uint32_t spin;
    rm_uc_stop_fn emu_stop; /* uc_emu_stop */
    rm_uc_read_fn mem_read; /* uc_mem_read */
} rm_uc_clock_t;

/* ------------------------------------------------------------------ the native wake */
enum { EV_PY, EV_TICK, EV_TIM2, EV_TIM3, EV_IWDG };
enum { RUN_DONE, RUN_PY_EVENT, RUN_RESET, RUN_ERROR, RUN_HARDFAULT, RUN_LOCKUP, RUN_NOREASON };
/* error kinds (info[0] with RUN_ERROR) */
enum { ERR_PYTHON = 1, ERR_UNIMPLEMENTED, ERR_RETURN_THREAD, ERR_RETURN_PSP, ERR_FRAME,
       ERR_QUEUE, ERR_VECTOR };
/* reset requests: the RCC_CSR flag, numbered for mcu.py */
enum { RESET_NONE, RESET_IWDG, RESET_SOFT, RESET_PIN };
/* register ids (Unicorn's numbers come from Python): frame order, then SP and PRIMASK */
enum { R_R0, R_R1, R_R2, R_R3, R_R12, R_LR, R_PC, R_XPSR, R_SP, R_PRIMASK, R_COUNT };
enum { T_CR1, T_CR2, T_SMCR, T_DIER, T_SR, T_EGR, T_CCMR1, T_CCMR2, T_CCER, T_CNT, T_PSC,
       T_ARR, T_CCR1, T_CCR2, T_CCR3, T_CCR4, T_COUNT };
enum { W_KR, W_PR, W_RLR, W_SR, W_WINR, W_COUNT };
enum { P_TIM2, P_TIM3, P_IWDG, P_SCS };

#define RM_QUEUE 256      /* first allocation; the queue grows */
#define RM_ACTIVE 16
#define HARDFAULT 3
#define SYSTICK 15
#define SRAM_BASE 0x20000000u
#define FLASH_BASE 0x08000000u
#define FLASH_BYTES 0x8000u
#define SRAM_BYTES 0x1800u
#define CLOCK_HZ 48000000u
#define NONE UINT64_MAX

typedef struct { uint64_t cycle, seq; uint32_t kind, gen; } rm_event_t;

typedef struct {
    uint32_t regs[T_COUNT];
    uint32_t reset[T_COUNT];
    int8_t index[256];      /* word offset -> register, -1: not implemented */
    uint32_t width_mask, cen, ug, cc1ie, cc1if;
    uint64_t origin, cnt0;
    uint32_t psc, running, gen, sched_gen, sched_valid, irq;
    uint64_t sched_at;
} rm_timer_t;

typedef struct {
    uint32_t regs[W_COUNT];
    uint32_t reset[W_COUNT];
    int8_t index[256];
    uint32_t started, unlocked, gen, refreshes;
    uint64_t expiry;
} rm_iwdg_t;

typedef struct rm_chip {
    /* the prefix clock.py's _Chip mirrors: keep the order */
    rm_uc_clock_t clk;
    uint64_t run_limit, exceptions_taken, runs, py_seq, seq;
    uint32_t sleeping, busy_waiting, idle, halted;
    uint32_t reset_request, error, py_lines, nactive;
    uint32_t active[RM_ACTIVE];
    uint32_t info[4];
    uint32_t vector_base, nev;
    /* private */
    void *uc;
    rm_uc_start_fn emu_start;
    rm_uc_write_fn mem_write;
    rm_uc_reg_fn reg_read, reg_write;
    int regid[R_COUNT];
    int err_exception;
    int32_t intr_other;
    /* SCS: SysTick, NVIC, SCB */
    uint32_t stk_csr, rvr, stk_gen, enabled, pending, shpr2, shpr3, scr, systick_pending;
    uint32_t ipr[8];
    uint64_t stk_origin;
    rm_timer_t tim[2];
    rm_iwdg_t iwdg;
    /* the queue keeps stale events as Python's heap does (they bound runs when they are its
     * head), also the compare matches 2^32 us ahead that a CCR1 already passed schedules,
     * so it grows: about 100 entries per simulated second while the board sleeps */
    rm_event_t *queue;
    uint32_t cap;
    /* flash and SRAM as mapped (uc_mem_map_ptr): the block hook reads code from here, not
     * through uc_mem_read's lookup of the mapping (a tenth of the run time) */
    const uint8_t *flash_host, *sram_host;
} rm_chip_t;

/* shared between the three files */
/* uc_clock.c */
void uc_chip_reset(rm_chip_t *c, uint32_t flag);
uint32_t uc_reg(rm_chip_t *c, int r);
void uc_set_reg(rm_chip_t *c, int r, uint32_t v);
/* uc_nvic.c */
uint32_t rm_icsr(const rm_chip_t *c);
int rm_enter(rm_chip_t *c, uint32_t exc);
int uc_any_pending(const rm_chip_t *c);
int uc_do_return(rm_chip_t *c, uint32_t pc);
void uc_intr_hook(void *uc, uint32_t intno, void *user);
uint32_t uc_irq_lines(const rm_chip_t *c);
int uc_take_exception(rm_chip_t *c);
/* uc_periph.c */
uint64_t uc_iwdg_mmio_read(void *uc, uint64_t offset, unsigned size, void *user);
void uc_iwdg_mmio_write(void *uc, uint64_t offset, unsigned size, uint64_t value,
                        void *user);
void uc_iwdg_reset(rm_iwdg_t *w);
uint64_t uc_scs_read(void *uc, uint64_t offset, unsigned size, void *user);
void uc_scs_write(void *uc, uint64_t offset, unsigned size, uint64_t value, void *user);
void uc_tick(rm_chip_t *c, uint32_t gen);
void uc_tim_match(rm_chip_t *c, rm_timer_t *t, uint32_t kind, uint32_t gen);
uint64_t uc_tim_mmio_read(void *uc, uint64_t offset, unsigned size, void *user);
void uc_tim_mmio_write(void *uc, uint64_t offset, unsigned size, uint64_t value,
                       void *user);
void uc_tim_reset(rm_timer_t *t);
uint64_t rm_push(rm_chip_t *c, uint64_t cycle, uint32_t kind, uint32_t gen);

#endif
