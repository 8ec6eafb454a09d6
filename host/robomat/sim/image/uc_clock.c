/*
 * uc_clock.c - the image engine's cycle clock as a native Unicorn block hook.
 *
 * Unicorn calls a block hook at the start of every translation block. In Python that costs
 * about a microsecond a call, several times the block's own emulation; this is the same
 * hook in C (mcu.py keeps the Python one as the fallback, with the same rules):
 *   - a block is charged one cycle per half-word of code, when it starts;
 *   - at or after stop_cycles the run ends before the block (stopped = 1);
 *   - a block that is one `b .` (0xE7FE) ends the run too (spin = 1): nothing changes until
 *     an interrupt, so the harness sleeps through it as through WFI.
 * Nothing here decodes or executes an instruction.
 */
#include <stdint.h>

typedef int (*rm_uc_stop_fn)(void *uc);
typedef int (*rm_uc_read_fn)(void *uc, uint64_t address, void *bytes, uint64_t size);

typedef struct rm_uc_clock {
    uint64_t cycles;        /* the chip's clock */
    uint64_t executed;      /* cycles spent executing (not asleep) */
    uint64_t stop_cycles;   /* end the run at the first block starting at or after this */
    uint32_t stopped;
    uint32_t spin;
    rm_uc_stop_fn emu_stop; /* uc_emu_stop */
    rm_uc_read_fn mem_read; /* uc_mem_read */
} rm_uc_clock_t;

void rm_uc_clock_block(void *uc, uint64_t address, uint32_t size, void *user)
{
    rm_uc_clock_t *c = user;
    uint16_t hw = 0;

    if (c->cycles >= c->stop_cycles) {
        c->stopped = 1;
        c->emu_stop(uc);
        return;
    }
    if (size == 2 && c->mem_read(uc, address, &hw, 2) == 0 && hw == 0xE7FEu) {
        c->spin = 1;
        c->stopped = 1;
        c->emu_stop(uc);
        return;
    }
    c->cycles += size >> 1;
    c->executed += size >> 1;
}
