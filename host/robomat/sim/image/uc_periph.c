/*
 * uc_periph.c - the native wake's timers: SysTick, TIM2/TIM3 (peripherals.Timer) and the IWDG,
 * with their memory-mapped registers and the system control space (Unicorn mmio_map
 * callbacks). Register tables come from the SVD through clock.py.
 */
#include <string.h>

#include "uc_chip.h"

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

void uc_tick(rm_chip_t *c, uint32_t gen)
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

void uc_tim_match(rm_chip_t *c, rm_timer_t *t, uint32_t kind, uint32_t gen)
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

void uc_tim_reset(rm_timer_t *t)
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

void uc_iwdg_reset(rm_iwdg_t *w)
{
    memcpy(w->regs, w->reset, sizeof w->regs);
    w->started = w->unlocked = 0;
    w->gen++;
    w->expiry = 0;
    w->refreshes = 0;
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

uint64_t uc_tim_mmio_read(void *uc, uint64_t offset, unsigned size, void *user)
{
    rm_chip_t *c = user;
    uint32_t p = (uint32_t)(offset >> 10);
    uint64_t off = offset & 0x3FF;
    int r = c->tim[p].index[off >> 2];

    (void)uc;
    if (r < 0) { unimplemented(c, p, off, size, 0); return 0; }
    return narrow_read(tim_read(c, &c->tim[p], r), off, size);
}

void uc_tim_mmio_write(void *uc, uint64_t offset, unsigned size, uint64_t value,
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

uint64_t uc_iwdg_mmio_read(void *uc, uint64_t offset, unsigned size, void *user)
{
    rm_chip_t *c = user;
    int r = c->iwdg.index[offset >> 2];

    (void)uc;
    if (r < 0) { unimplemented(c, P_IWDG, offset, size, 0); return 0; }
    return narrow_read(r == W_KR ? 0 : c->iwdg.regs[r], offset, size);
}

void uc_iwdg_mmio_write(void *uc, uint64_t offset, unsigned size, uint64_t value,
                            void *user)
{
    rm_chip_t *c = user;
    int r = c->iwdg.index[offset >> 2];

    (void)uc;
    if (r < 0) { unimplemented(c, P_IWDG, offset, size, 1); return; }
    iwdg_write(c, r, narrow_merge(c->iwdg.regs[r], offset, size, (uint32_t)value));
}

uint64_t uc_scs_read(void *uc, uint64_t offset, unsigned size, void *user)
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
    case 0x200: case 0x280: return c->pending | uc_irq_lines(c);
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

void uc_scs_write(void *uc, uint64_t offset, unsigned size, uint64_t value, void *user)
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
    case 0xD0C: if ((v >> 16) == 0x05FA && (v & 4)) uc_chip_reset(c, RESET_SOFT); break;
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
