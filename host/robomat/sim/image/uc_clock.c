/*
 * uc_clock.c - the image engine's hot path in native code: the cycle clock (a Unicorn block
 * hook) and, for the native wake, the chip's run loop, NVIC entry and return, SysTick, TIM2,
 * TIM3, IWDG and the event queue.
 *
 * Why: a chip wakes about 250 times a simulated second (SysTick, the TIM2 wake-up, UART
 * interrupts) and executes a few hundred instructions each time; with the run loop, the
 * exception entry and return and the timer registers in Python, the harness around each
 * wake cost five times Unicorn's own emulation. Here a wake that ends at the next WFI never
 * enters Python. The rules are mcu.py's and peripherals.py's, line for line (the Python
 * versions stay as the fallback when no C compiler is found; tests compare the two):
 *   - a block is charged one cycle per half-word of code, when it starts;
 *   - at or after stop_cycles the run ends before the block (stopped = 1);
 *   - a block that is one `b .` (0xE7FE) ends the run too (spin = 1): nothing changes until
 *     an interrupt, so the harness sleeps through it as through WFI;
 *   - events are one queue ordered by (cycle, sequence number), the Python models' events
 *     (USART bytes) in the same queue as the native ones, stale events included, because
 *     where a run stops depends on the queue's head.
 * Nothing here decodes or executes an instruction: Unicorn does. Unicorn's C API is reached
 * through function pointers the Python binding's library exports (no link-time dependency).
 */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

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

uint32_t rm_chip_size(void) { return (uint32_t)sizeof(rm_chip_t); }

/* the block hook: the cycle charge, the run's end, `b .` (see the top of the file); the
 * half-word of a 2-byte block is read from the host's copy of flash or SRAM */
static void chip_block(void *uc, uint64_t address, uint32_t size, void *user)
{
    rm_chip_t *c = user;
    uint16_t hw = 0;

    if (c->clk.cycles >= c->clk.stop_cycles) {
        c->clk.stopped = 1;
        c->clk.emu_stop(uc);
        return;
    }
    if (size == 2) {
        if (address >= FLASH_BASE && address < FLASH_BASE + FLASH_BYTES - 1)
            hw = (uint16_t)(c->flash_host[address - FLASH_BASE]
                            | c->flash_host[address - FLASH_BASE + 1] << 8);
        else if (address >= SRAM_BASE && address < SRAM_BASE + SRAM_BYTES - 1)
            hw = (uint16_t)(c->sram_host[address - SRAM_BASE]
                            | c->sram_host[address - SRAM_BASE + 1] << 8);
        else if (c->clk.mem_read(uc, address, &hw, 2) != 0)
            hw = 0;
        if (hw == 0xE7FEu) {
            c->clk.spin = 1;
            c->clk.stopped = 1;
            c->clk.emu_stop(uc);
            return;
        }
    }
    c->clk.cycles += size >> 1;
    c->clk.executed += size >> 1;
}

/* ---- the event queue: a binary heap on (cycle, seq), as Python's heapq */
static int ev_less(const rm_event_t *a, const rm_event_t *b)
{
    return a->cycle < b->cycle || (a->cycle == b->cycle && a->seq < b->seq);
}

uint64_t rm_push(rm_chip_t *c, uint64_t cycle, uint32_t kind, uint32_t gen)
{
    uint32_t k;
    rm_event_t e;

    c->seq++;
    if (c->nev >= c->cap) {
        uint32_t cap = c->cap ? 2 * c->cap : RM_QUEUE;
        rm_event_t *q = cap > c->cap ? realloc(c->queue, cap * sizeof *q) : NULL;
        if (q == NULL) {
            c->error = 1;
            c->info[0] = ERR_QUEUE;
            return c->seq;
        }
        c->queue = q;
        c->cap = cap;
    }
    e.cycle = cycle; e.seq = c->seq; e.kind = kind; e.gen = gen;
    k = c->nev++;
    while (k > 0) {
        uint32_t parent = (k - 1) / 2;
        if (!ev_less(&e, &c->queue[parent])) break;
        c->queue[k] = c->queue[parent];
        k = parent;
    }
    c->queue[k] = e;
    return c->seq;
}

static rm_event_t ev_pop(rm_chip_t *c)
{
    rm_event_t top = c->queue[0], last = c->queue[--c->nev];
    uint32_t k = 0, n = c->nev;

    for (;;) {
        uint32_t l = 2 * k + 1, m = k;
        const rm_event_t *best = &last;
        if (l < n && ev_less(&c->queue[l], best)) { m = l; best = &c->queue[l]; }
        if (l + 1 < n && ev_less(&c->queue[l + 1], best)) m = l + 1;
        if (m == k) break;
        c->queue[k] = c->queue[m];
        k = m;
    }
    if (n) c->queue[k] = last;
    return top;
}

uint64_t rm_next_event(const rm_chip_t *c) { return c->nev ? c->queue[0].cycle : NONE; }

static uint32_t reg(rm_chip_t *c, int r)
{
    uint32_t v = 0;
    c->reg_read(c->uc, c->regid[r], &v);
    return v;
}

static void set_reg(rm_chip_t *c, int r, uint32_t v) { c->reg_write(c->uc, c->regid[r], &v); }

static void chip_reset(rm_chip_t *c, uint32_t flag)
{
    c->reset_request = flag;
    c->clk.emu_stop(c->uc);
}

/* ---- SysTick */
static void schedule_tick(rm_chip_t *c)
{
    uint64_t period, k;

    c->stk_gen++;
    if (!(c->stk_csr & 1) || c->rvr == 0) return;
    period = (uint64_t)(c->rvr & 0xFFFFFF) + 1;
    k = (c->clk.cycles - c->stk_origin) / period + 1;
    rm_push(c, c->stk_origin + k * period, EV_TICK, c->stk_gen);
}

static void tick(rm_chip_t *c, uint32_t gen)
{
    if (gen != c->stk_gen) return;
    c->stk_csr |= 1u << 16;
    if (c->stk_csr & 2) c->systick_pending = 1;
    schedule_tick(c);
}

/* ---- TIM2 / TIM3 (peripherals.Timer) */
static uint64_t tim_cnt(rm_chip_t *c, rm_timer_t *t)
{
    uint64_t ticks, arr;

    if (!t->running) return t->cnt0;
    ticks = (c->clk.cycles - t->origin) / ((uint64_t)t->psc + 1);
    arr = t->regs[T_ARR] & t->width_mask;
    return arr ? (t->cnt0 + ticks) % (arr + 1) : 0;
}

static void tim_schedule(rm_chip_t *c, rm_timer_t *t, uint32_t kind)
{
    uint64_t arr, target, now, ticks, tick_cycles, elapsed, at;

    if (!t->running || !(t->regs[T_DIER] & t->cc1ie)) { t->gen++; return; }
    arr = t->regs[T_ARR] & t->width_mask;
    target = t->regs[T_CCR1];
    if (target > arr) { t->gen++; return; }
    now = tim_cnt(c, t);
    ticks = (target + (arr + 1) - now % (arr + 1)) % (arr + 1);
    if (ticks == 0) ticks = arr + 1;
    tick_cycles = (uint64_t)t->psc + 1;
    elapsed = (c->clk.cycles - t->origin) / tick_cycles;
    at = t->origin + (elapsed + ticks) * tick_cycles;
    if (t->sched_valid && at == t->sched_at && t->sched_gen == t->gen) return;
    t->gen++;
    t->sched_gen = t->gen;
    t->sched_at = at;
    t->sched_valid = 1;
    rm_push(c, at, kind, t->gen);
}

static void tim_match(rm_chip_t *c, rm_timer_t *t, uint32_t kind, uint32_t gen)
{
    if (gen != t->gen) return;
    t->sched_valid = 0;
    t->regs[T_SR] |= t->cc1if;
    tim_schedule(c, t, kind);
}

static void tim_rebase(rm_chip_t *c, rm_timer_t *t, uint32_t kind, uint64_t cnt)
{
    t->cnt0 = cnt;
    t->origin = c->clk.cycles;
    tim_schedule(c, t, kind);
}

static uint32_t tim_read(rm_chip_t *c, rm_timer_t *t, int r)
{
    return r == T_CNT ? (uint32_t)tim_cnt(c, t) : t->regs[r];
}

static void tim_write(rm_chip_t *c, rm_timer_t *t, uint32_t kind, int r, uint32_t v)
{
    uint64_t cnt;

    switch (r) {
    case T_CNT: tim_rebase(c, t, kind, v & t->width_mask); break;
    case T_PSC: t->regs[T_PSC] = v & 0xFFFF; break;
    case T_EGR:
        if (v & t->ug) { t->psc = t->regs[T_PSC]; tim_rebase(c, t, kind, 0); }
        break;
    case T_CR1:
        cnt = tim_cnt(c, t);
        t->regs[T_CR1] = v;
        t->running = (v & t->cen) != 0;
        tim_rebase(c, t, kind, cnt);
        break;
    case T_CCR1: t->regs[T_CCR1] = v & t->width_mask; tim_schedule(c, t, kind); break;
    case T_DIER: t->regs[T_DIER] = v; tim_schedule(c, t, kind); break;
    case T_SR: t->regs[T_SR] &= v; break;
    case T_ARR: t->regs[T_ARR] = v & t->width_mask; tim_schedule(c, t, kind); break;
    default: t->regs[r] = v; break;
    }
}

static void tim_reset(rm_timer_t *t)
{
    memcpy(t->regs, t->reset, sizeof t->regs);
    t->origin = t->cnt0 = 0;
    t->psc = t->running = 0;
    t->gen++;
    t->sched_valid = 0;
    t->sched_gen = UINT32_MAX;
}

/* ---- IWDG */
static void iwdg_reload(rm_chip_t *c)
{
    rm_iwdg_t *w = &c->iwdg;
    uint32_t pr = w->regs[W_PR] < 6 ? w->regs[W_PR] : 6;
    uint64_t divider = 4u << pr;

    w->gen++;
    w->expiry = c->clk.cycles + ((uint64_t)w->regs[W_RLR] + 1) * divider * CLOCK_HZ / 40000u;
    rm_push(c, w->expiry, EV_IWDG, w->gen);
}

static void iwdg_write(rm_chip_t *c, int r, uint32_t v)
{
    rm_iwdg_t *w = &c->iwdg;
    uint32_t key;

    switch (r) {
    case W_KR:
        key = v & 0xFFFF;
        if (key == 0xCCCC) { w->started = 1; iwdg_reload(c); }
        else if (key == 0xAAAA) { w->refreshes++; if (w->started) iwdg_reload(c); }
        else if (key == 0x5555) w->unlocked = 1;
        else w->unlocked = 0;
        break;
    case W_PR: if (w->unlocked) w->regs[W_PR] = v & 7; break;
    case W_RLR: if (w->unlocked) w->regs[W_RLR] = v & 0xFFF; break;
    case W_WINR: if (w->unlocked) w->regs[W_WINR] = v & 0xFFF; break;
    default: break; /* SR: read-only */
    }
}

static void iwdg_reset(rm_iwdg_t *w)
{
    memcpy(w->regs, w->reset, sizeof w->regs);
    w->started = w->unlocked = 0;
    w->gen++;
    w->expiry = 0;
    w->refreshes = 0;
}

/* ---- the NVIC */
static uint32_t irq_lines(const rm_chip_t *c)
{
    uint32_t lines = c->py_lines;
    int k;
    for (k = 0; k < 2; k++) {
        const rm_timer_t *t = &c->tim[k];
        if (t->regs[T_DIER] & t->regs[T_SR] & t->cc1if) lines |= 1u << t->irq;
    }
    return lines;
}

static int any_pending(const rm_chip_t *c)
{
    return c->systick_pending || ((c->pending | irq_lines(c)) & c->enabled) != 0;
}

static int priority(const rm_chip_t *c, uint32_t exc)
{
    if (exc == 2) return -2;
    if (exc == HARDFAULT) return -1;
    if (exc == SYSTICK) return (c->shpr3 >> 30) & 3;
    if (exc >= 16) {
        uint32_t irq = exc - 16;
        return (c->ipr[irq / 4] >> (8 * (irq % 4) + 6)) & 3;
    }
    return exc == 11 ? (int)(c->shpr2 >> 30) : 0;
}

/* the lowest-numbered pending exception of the best priority, 0 if none */
static uint32_t best_pending(const rm_chip_t *c, uint32_t *lowest)
{
    uint32_t best = 0, bits = (c->pending | irq_lines(c)) & c->enabled, irq;
    int best_p = 99;

    *lowest = 0;
    if (c->systick_pending) {
        best = *lowest = SYSTICK;
        best_p = priority(c, SYSTICK);
    }
    for (irq = 0; bits; irq++, bits >>= 1) {
        if (bits & 1) {
            int p = priority(c, 16 + irq);
            if (!*lowest) *lowest = 16 + irq;
            if (p < best_p) { best_p = p; best = 16 + irq; }
        }
    }
    return best;
}

uint32_t rm_icsr(const rm_chip_t *c)
{
    uint32_t lowest;
    uint32_t active = c->nactive ? c->active[c->nactive - 1] : 0;
    best_pending(c, &lowest);
    return active | (lowest << 12) | (c->systick_pending ? 1u << 26 : 0);
}

/* 0, RUN_LOCKUP (stack overflow: info = exc, sp) or RUN_ERROR (the vector table is not
 * readable where SYSCFG's MEM_MODE puts address 0: info = ERR_VECTOR, exc, address) */
int rm_enter(rm_chip_t *c, uint32_t exc)
{
    uint32_t v[8], sp, xpsr, ipsr, vector = 0;
    int k;

    if (exc == SYSTICK) c->systick_pending = 0;
    else if (exc >= 16) c->pending &= ~(1u << (exc - 16));
    for (k = 0; k < 8; k++) v[k] = reg(c, k);
    sp = reg(c, R_SP);
    xpsr = v[R_XPSR] | 0x01000000u;
    if (sp & 4) { sp -= 4; xpsr |= 1u << 9; }
    sp -= 32;
    if (sp < SRAM_BASE) {
        c->halted = 1;
        c->info[0] = exc;
        c->info[1] = sp;
        return RUN_LOCKUP;
    }
    v[R_XPSR] = xpsr;
    c->mem_write(c->uc, sp, v, 32);
    ipsr = xpsr & 0x1FF;
    /* the vector through the block at 0x00000000 (SYSCFG CFGR1 MEM_MODE: main flash or
     * SRAM), as the core fetches it; mcu.py keeps vector_base */
    if (c->clk.mem_read(c->uc, c->vector_base + 4 * exc, &vector, 4) != 0) {
        c->error = 1;
        c->info[0] = ERR_VECTOR;
        c->info[1] = exc;
        c->info[2] = c->vector_base + 4 * exc;
        return RUN_ERROR;
    }
    set_reg(c, R_SP, sp);
    set_reg(c, R_LR, ipsr == 0 ? 0xFFFFFFF9u : 0xFFFFFFF1u);
    set_reg(c, R_XPSR, 0x01000000u | exc);
    set_reg(c, R_PC, vector & ~1u);
    if (c->nactive < RM_ACTIVE) c->active[c->nactive++] = exc;
    c->sleeping = c->busy_waiting = 0;
    c->exceptions_taken++;
    c->clk.cycles += 16;
    c->clk.executed += 16;
    return 0;
}

static int take_exception(rm_chip_t *c)
{
    uint32_t lowest, best, k;
    int current = 4;

    if (!any_pending(c)) return 0;
    best = best_pending(c, &lowest);
    if (!best) return 0;
    for (k = 0; k < c->nactive; k++) {
        int p = priority(c, c->active[k]);
        if (p < current) current = p;
    }
    if ((reg(c, R_PRIMASK) & 1) && current > 0) current = 0;
    if (priority(c, best) >= current) return 0;
    return rm_enter(c, best);
}

/* 0, or RUN_ERROR with info set */
static int do_return(rm_chip_t *c, uint32_t pc)
{
    uint32_t v[8], sp;
    int k;

    if (!c->nactive) { c->info[0] = ERR_RETURN_THREAD; c->info[1] = pc; return RUN_ERROR; }
    if ((pc & 0xF) != 0x8 && (pc & 0xF) != 0x0) {
        c->info[0] = ERR_RETURN_PSP; c->info[1] = pc; return RUN_ERROR;
    }
    sp = reg(c, R_SP);
    if (c->clk.mem_read(c->uc, sp, v, 32) != 0) {
        c->info[0] = ERR_FRAME; c->info[1] = sp; return RUN_ERROR;
    }
    sp += 32 + ((v[R_XPSR] & (1u << 9)) ? 4 : 0);
    v[R_PC] &= ~1u;
    v[R_XPSR] &= ~(1u << 9);
    for (k = 0; k < 8; k++) set_reg(c, k, v[k]);
    set_reg(c, R_SP, sp);
    c->nactive--;
    c->clk.cycles += 16;
    c->clk.executed += 16;
    return 0;
}

/* UC_HOOK_INTR: mcu.Mcu._intr */
static void intr_hook(void *uc, uint32_t intno, void *user)
{
    rm_chip_t *c = user;

    (void)uc;
    if (intno != 8) {
        c->intr_other = (int32_t)intno;
        c->clk.stopped = 1;
        c->clk.emu_stop(c->uc);
        return;
    }
    if (do_return(c, reg(c, R_PC)) != 0) {
        c->clk.stopped = 1;
        if (!c->error) c->error = 1;
        c->clk.emu_stop(c->uc);
        return;
    }
    if (c->error || c->reset_request || c->halted || any_pending(c)) {
        c->clk.stopped = 1;
        c->clk.emu_stop(c->uc);
        return;
    }
    c->clk.stop_cycles = c->nev && c->queue[0].cycle < c->run_limit ? c->queue[0].cycle
                                                                     : c->run_limit;
}

/* ---- memory-mapped registers: TIM2, TIM3 (0x40000000, 2 KiB), IWDG, the SCS */
static void unimplemented(rm_chip_t *c, uint32_t periph, uint64_t offset, unsigned size,
                          int write)
{
    if (!c->error) {
        c->error = 1;
        c->info[0] = ERR_UNIMPLEMENTED;
        c->info[1] = periph | (write ? 0x100u : 0);
        c->info[2] = (uint32_t)offset;
        c->info[3] = size;
    }
    c->clk.emu_stop(c->uc);
}

static uint32_t narrow_read(uint32_t value, uint64_t offset, unsigned size)
{
    unsigned shift = 8 * (offset & 3);
    if (size == 4 && !(offset & 3)) return value;
    return (value >> shift) & (uint32_t)((1ull << (8 * size)) - 1);
}

static uint32_t narrow_merge(uint32_t stored, uint64_t offset, unsigned size, uint32_t value)
{
    unsigned shift = 8 * (offset & 3);
    uint32_t mask;
    if (size >= 4) return value;
    mask = (uint32_t)(((1ull << (8 * size)) - 1) << shift);
    return (stored & ~mask) | ((value << shift) & mask);
}

static uint64_t tim_mmio_read(void *uc, uint64_t offset, unsigned size, void *user)
{
    rm_chip_t *c = user;
    uint32_t p = (uint32_t)(offset >> 10);
    uint64_t off = offset & 0x3FF;
    int r = c->tim[p].index[off >> 2];

    (void)uc;
    if (r < 0) { unimplemented(c, p, off, size, 0); return 0; }
    return narrow_read(tim_read(c, &c->tim[p], r), off, size);
}

static void tim_mmio_write(void *uc, uint64_t offset, unsigned size, uint64_t value,
                           void *user)
{
    rm_chip_t *c = user;
    uint32_t p = (uint32_t)(offset >> 10);
    uint64_t off = offset & 0x3FF;
    int r = c->tim[p].index[off >> 2];

    (void)uc;
    if (r < 0) { unimplemented(c, p, off, size, 1); return; }
    tim_write(c, &c->tim[p], p == P_TIM2 ? EV_TIM2 : EV_TIM3, r,
              narrow_merge(c->tim[p].regs[r], off, size, (uint32_t)value));
}

static uint64_t iwdg_mmio_read(void *uc, uint64_t offset, unsigned size, void *user)
{
    rm_chip_t *c = user;
    int r = c->iwdg.index[offset >> 2];

    (void)uc;
    if (r < 0) { unimplemented(c, P_IWDG, offset, size, 0); return 0; }
    return narrow_read(r == W_KR ? 0 : c->iwdg.regs[r], offset, size);
}

static void iwdg_mmio_write(void *uc, uint64_t offset, unsigned size, uint64_t value,
                            void *user)
{
    rm_chip_t *c = user;
    int r = c->iwdg.index[offset >> 2];

    (void)uc;
    if (r < 0) { unimplemented(c, P_IWDG, offset, size, 1); return; }
    iwdg_write(c, r, narrow_merge(c->iwdg.regs[r], offset, size, (uint32_t)value));
}

static uint64_t scs_read(void *uc, uint64_t offset, unsigned size, void *user)
{
    rm_chip_t *c = user;
    uint64_t period;
    uint32_t v;

    (void)uc;
    if (size != 4 || (offset & 3)) { unimplemented(c, P_SCS, offset, size, 0); return 0; }
    switch (offset) {
    case 0x010: v = c->stk_csr; c->stk_csr &= ~(1u << 16); return v;
    case 0x014: return c->rvr;
    case 0x018:
        if (!(c->stk_csr & 1)) return 0;
        period = (uint64_t)(c->rvr & 0xFFFFFF) + 1;
        return (period - 1 - (c->clk.cycles - c->stk_origin) % period) & 0xFFFFFF;
    case 0x01C: return 0x40000000u | (CLOCK_HZ / 100 - 1);
    case 0x100: case 0x180: return c->enabled;
    case 0x200: case 0x280: return c->pending | irq_lines(c);
    case 0xD00: return 0x410CC200u;
    case 0xD04: return rm_icsr(c);
    case 0xD0C: return 0xFA050000u;
    case 0xD10: return c->scr;
    case 0xD1C: return c->shpr2;
    case 0xD20: return c->shpr3;
    default:
        if (offset >= 0x400 && offset < 0x420) return c->ipr[(offset - 0x400) / 4];
        unimplemented(c, P_SCS, offset, size, 0);
        return 0;
    }
}

static void scs_write(void *uc, uint64_t offset, unsigned size, uint64_t value, void *user)
{
    rm_chip_t *c = user;
    uint32_t v = (uint32_t)value;

    (void)uc;
    if (size != 4 || (offset & 3)) { unimplemented(c, P_SCS, offset, size, 1); return; }
    switch (offset) {
    case 0x010: c->stk_csr = v & 7; c->stk_origin = c->clk.cycles; schedule_tick(c); break;
    case 0x014: c->rvr = v & 0xFFFFFF; break;
    case 0x018:
        c->stk_origin = c->clk.cycles;
        c->stk_csr &= ~(1u << 16);
        schedule_tick(c);
        break;
    case 0x100: c->enabled |= v; break;
    case 0x180: c->enabled &= ~v; break;
    case 0x200: c->pending |= v; break;
    case 0x280: c->pending &= ~v; break;
    case 0xD04:
        if (v & (1u << 25)) c->systick_pending = 0;
        if (v & (1u << 26)) c->systick_pending = 1;
        break;
    case 0xD0C: if ((v >> 16) == 0x05FA && (v & 4)) chip_reset(c, RESET_SOFT); break;
    case 0xD10: c->scr = v & 0x16; break;
    case 0xD1C: c->shpr2 = v & 0xC0000000u; break;
    case 0xD20: c->shpr3 = v & 0xC0C00000u; break;
    default:
        if (offset >= 0x400 && offset < 0x420) {
            c->ipr[(offset - 0x400) / 4] = v & 0xC0C0C0C0u;
            break;
        }
        unimplemented(c, P_SCS, offset, size, 1);
    }
}

/* the SCS and the native peripherals to their reset state (mcu.Mcu._do_reset) */
void rm_chip_reset(rm_chip_t *c)
{
    c->nev = 0;
    c->stk_csr = c->rvr = 0;
    c->stk_origin = 0;
    c->stk_gen++;
    c->enabled = c->pending = 0;
    memset(c->ipr, 0, sizeof c->ipr);
    c->shpr2 = c->shpr3 = c->scr = c->systick_pending = 0;
    tim_reset(&c->tim[0]);
    tim_reset(&c->tim[1]);
    iwdg_reset(&c->iwdg);
}

/* the core after reset: mcu.Mcu._core_reset's state (the registers are written by mcu.py) */
void rm_core_reset(rm_chip_t *c)
{
    c->nactive = 0;
    c->sleeping = c->busy_waiting = c->idle = 0;
}

/*
 * cfg: the uc handle and Unicorn's functions, the register ids, the timers' and IWDG's
 * register tables from the SVD (see clock.py), then the mappings and hooks are installed.
 */
typedef struct {
    void *uc;
    void *emu_start, *emu_stop, *mem_read, *mem_write, *reg_read, *reg_write, *hook_add,
         *mmio_map;
    int regid[R_COUNT];
    int err_exception, hook_intr, hook_block;
    uint32_t irq[2];
    int8_t tim_index[2][256];
    uint32_t tim_reset[2][T_COUNT];
    uint32_t tim_width[2], tim_cen, tim_ug, tim_cc1ie, tim_cc1if;
    int8_t iwdg_index[256];
    uint32_t iwdg_reset[W_COUNT];
    uint32_t apb_base, iwdg_base, scs_base;
    const uint8_t *flash_host, *sram_host;
} rm_chip_cfg_t;

uint32_t rm_chip_cfg_size(void) { return (uint32_t)sizeof(rm_chip_cfg_t); }

void rm_chip_free(rm_chip_t *c)
{
    free(c->queue);
    c->queue = NULL;
    c->cap = c->nev = 0;
}

int rm_chip_init(rm_chip_t *c, const rm_chip_cfg_t *cfg)
{
    uint64_t hh;
    int k, status;

    memset(c, 0, sizeof *c);
    c->uc = cfg->uc;
    c->clk.emu_stop = (rm_uc_stop_fn)cfg->emu_stop;
    c->clk.mem_read = (rm_uc_read_fn)cfg->mem_read;
    c->emu_start = (rm_uc_start_fn)cfg->emu_start;
    c->mem_write = (rm_uc_write_fn)cfg->mem_write;
    c->reg_read = (rm_uc_reg_fn)cfg->reg_read;
    c->reg_write = (rm_uc_reg_fn)cfg->reg_write;
    memcpy(c->regid, cfg->regid, sizeof c->regid);
    c->err_exception = cfg->err_exception;
    c->intr_other = -1;
    c->vector_base = FLASH_BASE;
    c->flash_host = cfg->flash_host;
    c->sram_host = cfg->sram_host;
    for (k = 0; k < 2; k++) {
        rm_timer_t *t = &c->tim[k];
        memcpy(t->index, cfg->tim_index[k], sizeof t->index);
        memcpy(t->reset, cfg->tim_reset[k], sizeof t->reset);
        t->width_mask = cfg->tim_width[k];
        t->cen = cfg->tim_cen; t->ug = cfg->tim_ug;
        t->cc1ie = cfg->tim_cc1ie; t->cc1if = cfg->tim_cc1if;
        t->irq = cfg->irq[k];
    }
    memcpy(c->iwdg.index, cfg->iwdg_index, sizeof c->iwdg.index);
    memcpy(c->iwdg.reset, cfg->iwdg_reset, sizeof c->iwdg.reset);
    rm_chip_reset(c);
    status = ((rm_uc_mmio_map_fn)cfg->mmio_map)(c->uc, cfg->apb_base, 0x800,
                                                (void *)tim_mmio_read, c,
                                                (void *)tim_mmio_write, c);
    if (status) return status;
    status = ((rm_uc_mmio_map_fn)cfg->mmio_map)(c->uc, cfg->iwdg_base, 0x400,
                                                (void *)iwdg_mmio_read, c,
                                                (void *)iwdg_mmio_write, c);
    if (status) return status;
    status = ((rm_uc_mmio_map_fn)cfg->mmio_map)(c->uc, cfg->scs_base, 0x1000,
                                                (void *)scs_read, c, (void *)scs_write, c);
    if (status) return status;
    status = ((rm_uc_hook_add_fn)cfg->hook_add)(c->uc, &hh, cfg->hook_block,
                                                (void *)chip_block, c, 1, 0);
    if (status) return status;
    return ((rm_uc_hook_add_fn)cfg->hook_add)(c->uc, &hh, cfg->hook_intr, (void *)intr_hook,
                                              c, 1, 0);
}

/* ---- the run loop: mcu.Mcu.run_until / _run_events / _cpsie / _execute */
static int run_events(rm_chip_t *c)
{
    c->idle = 0;
    while (c->nev && c->queue[0].cycle <= c->clk.cycles) {
        rm_event_t e = ev_pop(c);
        switch (e.kind) {
        case EV_PY: c->py_seq = e.seq; return RUN_PY_EVENT;
        case EV_TICK: tick(c, e.gen); break;
        case EV_TIM2: tim_match(c, &c->tim[0], EV_TIM2, e.gen); break;
        case EV_TIM3: tim_match(c, &c->tim[1], EV_TIM3, e.gen); break;
        case EV_IWDG:
            if (e.gen == c->iwdg.gen && c->iwdg.started) chip_reset(c, RESET_IWDG);
            break;
        default: break;
        }
        if (c->error) return RUN_ERROR;
        if (c->reset_request) return RUN_RESET;
    }
    return 0;
}

static int cpsie(rm_chip_t *c)
{
    uint32_t pc = reg(c, R_PC);
    uint16_t hw = 0;

    if (!(pc >= FLASH_BASE && pc < FLASH_BASE + FLASH_BYTES - 2)) return 0;
    if (c->clk.mem_read(c->uc, pc, &hw, 2) != 0 || hw != 0xB662u) return 0;
    c->idle = 0;
    set_reg(c, R_PRIMASK, 0);
    set_reg(c, R_PC, pc + 2);
    c->clk.cycles += 1;
    c->clk.executed += 1;
    return 1;
}

static int execute(rm_chip_t *c, uint64_t stop)
{
    uint32_t pc;
    uint16_t hw = 0;
    int err;

    c->clk.stop_cycles = c->run_limit = stop;
    c->clk.stopped = c->clk.spin = 0;
    c->idle = 0;
    c->intr_other = -1;
    pc = reg(c, R_PC);
    c->runs++;
    err = c->emu_start(c->uc, pc | 1, 0, 0, 0);
    if (c->intr_other >= 0 && !c->error) {
        c->intr_other = -1;
        err = c->err_exception;
    }
    if (err) {
        c->intr_other = -1;
        pc = reg(c, R_PC);
        if (c->error) {
            /* reported below */
        } else if (err == c->err_exception && pc >= 0xFFFFFFF0u) {
            return do_return(c, pc);
        } else {
            c->info[0] = (uint32_t)err;
            c->info[1] = pc;
            return RUN_HARDFAULT;
        }
    }
    if (c->error) return RUN_ERROR;
    if (c->reset_request) return RUN_RESET;
    if (c->clk.spin) { c->sleeping = c->busy_waiting = 1; return 0; }
    if (c->clk.stopped) return 0;
    pc = reg(c, R_PC);
    c->clk.mem_read(c->uc, pc - 2, &hw, 2);
    if (hw == 0xBF30u) { c->sleeping = 1; return 0; }
    c->info[1] = pc;
    return RUN_NOREASON;
}

int rm_run_until(rm_chip_t *c, uint64_t end)
{
    int r;

    if (c->idle && !c->halted) {
        uint64_t nxt = rm_next_event(c);
        if (nxt == NONE || nxt > end) {
            if (c->busy_waiting && end > c->clk.cycles) c->clk.executed += end - c->clk.cycles;
            if (end > c->clk.cycles) c->clk.cycles = end;
            return RUN_DONE;
        }
    }
    while (!c->halted) {
        if (c->nev && c->queue[0].cycle <= c->clk.cycles && (r = run_events(c)) != 0)
            return r;
        if (c->clk.cycles >= end) return RUN_DONE;
        if (c->sleeping) {
            if (!any_pending(c)) {
                uint64_t nxt = rm_next_event(c), to = nxt == NONE || nxt > end ? end : nxt;
                c->idle = 1;
                if (c->busy_waiting) c->clk.executed += to - c->clk.cycles;
                c->clk.cycles = to;
                continue;
            }
            c->sleeping = c->busy_waiting = 0;
            if (reg(c, R_PRIMASK) & 1) {
                if (!cpsie(c) && (r = execute(c, c->clk.cycles + 1)) != 0) return r;
                continue;
            }
        }
        if ((r = take_exception(c)) != 0) return r;
        if (c->halted) return RUN_LOCKUP;
        {
            uint64_t nxt = rm_next_event(c);
            if ((r = execute(c, nxt == NONE || nxt > end ? end : nxt)) != 0) return r;
        }
    }
    if (end > c->clk.cycles) c->clk.cycles = end;
    return RUN_DONE;
}

/*
 * The chain's lock step (chain.ImageChain._advance): every running chip to `end`; returns
 * the index of the first chip whose run needs Python (its code in *code), or -1 when all
 * are there. Chips not running only have their clock moved on.
 */
int rm_advance(rm_chip_t **chips, const uint8_t *running, int n, int first, uint64_t end,
               int *code)
{
    int i;
    for (i = first; i < n; i++) {
        rm_chip_t *c = chips[i];
        if (!running[i]) {
            if (end > c->clk.cycles) c->clk.cycles = end;
            continue;
        }
        *code = rm_run_until(c, end);
        if (*code != RUN_DONE) return i;
    }
    return -1;
}

/* chain.ImageChain._earliest_awake_us [us]: NONE if every chip sleeps with nothing queued,
 * now_us if one is awake */
uint64_t rm_earliest_awake(rm_chip_t **chips, const uint8_t *running, int n, uint64_t now_us)
{
    uint64_t best = NONE;
    int i;
    for (i = 0; i < n; i++) {
        const rm_chip_t *c = chips[i];
        uint64_t e;
        if (!running[i] || c->halted) continue;
        if (!c->sleeping) return now_us;
        e = rm_next_event(c);
        if (e != NONE && e / (CLOCK_HZ / 1000000u) < best) best = e / (CLOCK_HZ / 1000000u);
    }
    return best;
}

/* a timer's register (T_COUNT: whether it runs), for the plant's heater duty */
uint32_t rm_tim_get(const rm_chip_t *c, int k, int r)
{
    return r == T_COUNT ? c->tim[k].running : c->tim[k].regs[r];
}

/* the IWDG's state: 0 refreshes, 1 started */
uint32_t rm_iwdg_get(const rm_chip_t *c, int what)
{
    return what == 0 ? c->iwdg.refreshes : c->iwdg.started;
}
