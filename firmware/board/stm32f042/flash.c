/*
 * flash.c - the STM32F042 main flash: unlock, page erase, half-word programming (see
 * flash.h). The register sequences are those of RM0091 rev. 10, section 3.2.2 (unlocking:
 * KEY1 then KEY2 into FLASH_KEYR; a wrong key locks the interface until reset), 3.2.4
 * (page erase: check BSY, set PER, write the page address to FLASH_AR, set STRT, wait for
 * BSY to clear, check EOP, clear PER) and 3.2.3 (programming: check BSY, set PG, store one
 * half-word at its address, wait for BSY, check EOP, clear PG). PGERR and WRPRTERR are
 * write-1-to-clear, like EOP; they are cleared before each operation so that an old
 * error does not fail a new one.
 */
#include "flash.h"

#include "rm_err.h"
#include "stm32f042.h"

/* BSY polls before giving up: an erase takes at most 40 ms (datasheet tERASE), which is
 * far fewer polls at 48 MHz than this; the bound only keeps a broken part from hanging. */
#define FLASH_WAIT_SPINS 4000000u

#define FLASH_SR_ERRORS (FLASH_SR_PGERR | FLASH_SR_WRPRTERR)

static void flash_unlock(void)
{
    if ((FLASH_CR & FLASH_CR_LOCK) != 0u) {
        FLASH_KEYR = FLASH_KEY1;
        FLASH_KEYR = FLASH_KEY2;
    }
}

static void flash_lock(void)
{
    FLASH_CR |= FLASH_CR_LOCK;
}

static int32_t flash_wait_idle(void)
{
    uint32_t spins;

    for (spins = 0; spins < FLASH_WAIT_SPINS; spins++) {
        if ((FLASH_SR & FLASH_SR_BSY) == 0u) return 0;
    }
    return RM_ERR_TIMEOUT;
}

/* After an operation: BSY clear, then EOP set and no error flag; leaves the flags clear. */
static int32_t flash_finish(void)
{
    int32_t err = flash_wait_idle();
    uint32_t sr = FLASH_SR;

    FLASH_SR = sr & (FLASH_SR_EOP | FLASH_SR_ERRORS);
    if (err != 0) return err;
    if ((sr & FLASH_SR_ERRORS) != 0u || (sr & FLASH_SR_EOP) == 0u) return RM_ERR_FAULT;
    return 0;
}

static int in_main_flash(uint32_t address, uint32_t len_bytes)
{
    return address >= FLASH_BASE_ADDR && len_bytes <= FLASH_SIZE_BYTES
           && address - FLASH_BASE_ADDR <= FLASH_SIZE_BYTES - len_bytes;
}

int32_t rm_flash_erase_page(uint32_t address)
{
    uint32_t page;
    const volatile uint32_t *word;
    int32_t err;

    if (!in_main_flash(address, 1u)) return RM_ERR_INVAL;
    page = address & ~(FLASH_PAGE_BYTES - 1u);
    flash_unlock();
    err = flash_wait_idle();
    if (err == 0) {
        FLASH_SR = FLASH_SR_EOP | FLASH_SR_ERRORS;
        FLASH_CR |= FLASH_CR_PER;
        FLASH_AR = page;
        FLASH_CR |= FLASH_CR_STRT;
        err = flash_finish();
        FLASH_CR &= ~FLASH_CR_PER;
    }
    flash_lock();
    /* EOP says the interface finished, not that every cell erased (a worn page): check. */
    for (word = (const volatile uint32_t *)page;
         err == 0 && word < (const volatile uint32_t *)(page + FLASH_PAGE_BYTES); word++) {
        if (*word != 0xFFFFFFFFu) err = RM_ERR_FAULT;
    }
    return err;
}

int32_t rm_flash_program(uint32_t address, const uint8_t *data, uint32_t len_bytes)
{
    uint32_t i;
    int32_t err;

    if ((address & 1u) != 0u || (len_bytes & 1u) != 0u || !in_main_flash(address, len_bytes))
        return RM_ERR_INVAL;
    if (len_bytes == 0u) return 0;
    flash_unlock();
    err = flash_wait_idle();
    if (err == 0) {
        FLASH_SR = FLASH_SR_EOP | FLASH_SR_ERRORS;
        FLASH_CR |= FLASH_CR_PG;
    }
    for (i = 0; err == 0 && i < len_bytes; i += 2u) {
        volatile uint16_t *cell = (volatile uint16_t *)(address + i);
        uint16_t half = (uint16_t)(data[i] | ((uint16_t)data[i + 1u] << 8));

        *cell = half;
        err = flash_finish();
        if (err == 0 && *cell != half) err = RM_ERR_FAULT;
    }
    FLASH_CR &= ~FLASH_CR_PG;
    flash_lock();
    return err;
}
