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
#include <stdlib.h>
#include <string.h>

#include "uc_chip.h"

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

uint32_t uc_reg(rm_chip_t *c, int r)
{
    uint32_t v = 0;
    c->reg_read(c->uc, c->regid[r], &v);
    return v;
}

void uc_set_reg(rm_chip_t *c, int r, uint32_t v) { c->reg_write(c->uc, c->regid[r], &v); }

void uc_chip_reset(rm_chip_t *c, uint32_t flag)
{
    c->reset_request = flag;
    c->clk.emu_stop(c->uc);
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
    uc_tim_reset(&c->tim[0]);
    uc_tim_reset(&c->tim[1]);
    uc_iwdg_reset(&c->iwdg);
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
                                                (void *)uc_tim_mmio_read, c,
                                                (void *)uc_tim_mmio_write, c);
    if (status) return status;
    status = ((rm_uc_mmio_map_fn)cfg->mmio_map)(c->uc, cfg->iwdg_base, 0x400,
                                                (void *)uc_iwdg_mmio_read, c,
                                                (void *)uc_iwdg_mmio_write, c);
    if (status) return status;
    status = ((rm_uc_mmio_map_fn)cfg->mmio_map)(c->uc, cfg->scs_base, 0x1000,
                                                (void *)uc_scs_read, c, (void *)uc_scs_write, c);
    if (status) return status;
    status = ((rm_uc_hook_add_fn)cfg->hook_add)(c->uc, &hh, cfg->hook_block,
                                                (void *)chip_block, c, 1, 0);
    if (status) return status;
    return ((rm_uc_hook_add_fn)cfg->hook_add)(c->uc, &hh, cfg->hook_intr, (void *)uc_intr_hook,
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
        case EV_TICK: uc_tick(c, e.gen); break;
        case EV_TIM2: uc_tim_match(c, &c->tim[0], EV_TIM2, e.gen); break;
        case EV_TIM3: uc_tim_match(c, &c->tim[1], EV_TIM3, e.gen); break;
        case EV_IWDG:
            if (e.gen == c->iwdg.gen && c->iwdg.started) uc_chip_reset(c, RESET_IWDG);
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
    uint32_t pc = uc_reg(c, R_PC);
    uint16_t hw = 0;

    if (!(pc >= FLASH_BASE && pc < FLASH_BASE + FLASH_BYTES - 2)) return 0;
    if (c->clk.mem_read(c->uc, pc, &hw, 2) != 0 || hw != 0xB662u) return 0;
    c->idle = 0;
    uc_set_reg(c, R_PRIMASK, 0);
    uc_set_reg(c, R_PC, pc + 2);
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
    pc = uc_reg(c, R_PC);
    c->runs++;
    err = c->emu_start(c->uc, pc | 1, 0, 0, 0);
    if (c->intr_other >= 0 && !c->error) {
        c->intr_other = -1;
        err = c->err_exception;
    }
    if (err) {
        c->intr_other = -1;
        pc = uc_reg(c, R_PC);
        if (c->error) {
            /* reported below */
        } else if (err == c->err_exception && pc >= 0xFFFFFFF0u) {
            return uc_do_return(c, pc);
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
    pc = uc_reg(c, R_PC);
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
            if (!uc_any_pending(c)) {
                uint64_t nxt = rm_next_event(c), to = nxt == NONE || nxt > end ? end : nxt;
                c->idle = 1;
                if (c->busy_waiting) c->clk.executed += to - c->clk.cycles;
                c->clk.cycles = to;
                continue;
            }
            c->sleeping = c->busy_waiting = 0;
            if (uc_reg(c, R_PRIMASK) & 1) {
                if (!cpsie(c) && (r = execute(c, c->clk.cycles + 1)) != 0) return r;
                continue;
            }
        }
        if ((r = uc_take_exception(c)) != 0) return r;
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
