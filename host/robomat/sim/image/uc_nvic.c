/*
 * uc_nvic.c - the native wake's NVIC: pending and enabled bits, priorities, exception entry
 * (the 8-word frame, IPSR, EXC_RETURN) and return, as mcu.py's Exceptions part does.
 */
#include <string.h>

#include "uc_chip.h"

/* ---- the NVIC */
uint32_t uc_irq_lines(const rm_chip_t *c)
{
    uint32_t lines = c->py_lines;
    int k;
    for (k = 0; k < 2; k++) {
        const rm_timer_t *t = &c->tim[k];
        if (t->regs[T_DIER] & t->regs[T_SR] & t->cc1if) lines |= 1u << t->irq;
    }
    return lines;
}

int uc_any_pending(const rm_chip_t *c)
{
    return c->systick_pending || ((c->pending | uc_irq_lines(c)) & c->enabled) != 0;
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
    uint32_t best = 0, bits = (c->pending | uc_irq_lines(c)) & c->enabled, irq;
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
    for (k = 0; k < 8; k++) v[k] = uc_reg(c, k);
    sp = uc_reg(c, R_SP);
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
    uc_set_reg(c, R_SP, sp);
    uc_set_reg(c, R_LR, ipsr == 0 ? 0xFFFFFFF9u : 0xFFFFFFF1u);
    uc_set_reg(c, R_XPSR, 0x01000000u | exc);
    uc_set_reg(c, R_PC, vector & ~1u);
    if (c->nactive < RM_ACTIVE) c->active[c->nactive++] = exc;
    c->sleeping = c->busy_waiting = 0;
    c->exceptions_taken++;
    c->clk.cycles += 16;
    c->clk.executed += 16;
    return 0;
}

int uc_take_exception(rm_chip_t *c)
{
    uint32_t lowest, best, k;
    int current = 4;

    if (!uc_any_pending(c)) return 0;
    best = best_pending(c, &lowest);
    if (!best) return 0;
    for (k = 0; k < c->nactive; k++) {
        int p = priority(c, c->active[k]);
        if (p < current) current = p;
    }
    if ((uc_reg(c, R_PRIMASK) & 1) && current > 0) current = 0;
    if (priority(c, best) >= current) return 0;
    return rm_enter(c, best);
}

/* 0, or RUN_ERROR with info set */
int uc_do_return(rm_chip_t *c, uint32_t pc)
{
    uint32_t v[8], sp;
    int k;

    if (!c->nactive) { c->info[0] = ERR_RETURN_THREAD; c->info[1] = pc; return RUN_ERROR; }
    if ((pc & 0xF) != 0x8 && (pc & 0xF) != 0x0) {
        c->info[0] = ERR_RETURN_PSP; c->info[1] = pc; return RUN_ERROR;
    }
    sp = uc_reg(c, R_SP);
    if (c->clk.mem_read(c->uc, sp, v, 32) != 0) {
        c->info[0] = ERR_FRAME; c->info[1] = sp; return RUN_ERROR;
    }
    sp += 32 + ((v[R_XPSR] & (1u << 9)) ? 4 : 0);
    v[R_PC] &= ~1u;
    v[R_XPSR] &= ~(1u << 9);
    for (k = 0; k < 8; k++) uc_set_reg(c, k, v[k]);
    uc_set_reg(c, R_SP, sp);
    c->nactive--;
    c->clk.cycles += 16;
    c->clk.executed += 16;
    return 0;
}

/* UC_HOOK_INTR: mcu.Mcu._intr */
void uc_intr_hook(void *uc, uint32_t intno, void *user)
{
    rm_chip_t *c = user;

    (void)uc;
    if (intno != 8) {
        c->intr_other = (int32_t)intno;
        c->clk.stopped = 1;
        c->clk.emu_stop(c->uc);
        return;
    }
    if (uc_do_return(c, uc_reg(c, R_PC)) != 0) {
        c->clk.stopped = 1;
        if (!c->error) c->error = 1;
        c->clk.emu_stop(c->uc);
        return;
    }
    if (c->error || c->reset_request || c->halted || uc_any_pending(c)) {
        c->clk.stopped = 1;
        c->clk.emu_stop(c->uc);
        return;
    }
    c->clk.stop_cycles = c->nev && c->queue[0].cycle < c->run_limit ? c->queue[0].cycle
                                                                     : c->run_limit;
}
