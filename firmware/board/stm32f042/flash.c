/*
 * flash.c - the STM32F042 main flash: unlock, page erase, half-word programming (see
 * flash.h). The register sequences are those of RM0091 rev. 10, section 3.2.2 (unlocking:
 * KEY1 then KEY2 into FLASH_KEYR; a wrong key locks the interface until reset), 3.2.4
 * (page erase: check BSY, set PER, write the page address to FLASH_AR, set STRT, wait for
 * BSY to clear, check EOP, clear PER) and 3.2.3 (programming: check BSY, set PG, store one
 * half-word at its address, wait for BSY, check EOP, clear PG). PGERR and WRPRTERR are
 * write-1-to-clear, like EOP; they are cleared before each operation so that an old
 * error does not fail a new one. The interface is unlocked and locked again around every
 * operation (each half-word too): a stray store to flash between them faults.
 */
#include "flash.h"

#include "rm_err.h"
#include "stm32f042.h"

/* BSY polls before giving up: an erase takes at most 40 ms (datasheet tERASE), which is
 * far fewer polls at 48 MHz than this; the bound only keeps a broken part from hanging. */
#define FLASH_WAIT_SPINS 4000000u

#define FLASH_SR_ERRORS (FLASH_SR_PGERR | FLASH_SR_WRPRTERR)
#define FLASH_KEY1 0x45670123u /* FLASH_KEYR unlock sequence (RM0091 3.2.2) */
#define FLASH_KEY2 0xCDEF89ABu
#define FLASH_PAGE_BYTES 1024u
#define FLASH_SIZE_BYTES 32768u /* STM32F042x6 */

/*
 * One operation, start to end: unlock, wait for BSY to clear, clear the flags, set `mode`
 * (PER or PG) in FLASH_CR, start it (PER: the page address into FLASH_AR, then STRT; PG:
 * the half-word store itself), wait for BSY, check EOP and the error flags, clear `mode`,
 * lock. One shared sequence: the bootloader's 4 KiB hold it once.
 */
static int32_t flash_op(uint32_t mode, uint32_t address, uint16_t half)
{
    uint32_t spins = FLASH_WAIT_SPINS;
    int32_t err = RM_ERR_TIMEOUT;
    uint32_t sr;

    if ((FLASH_CR & FLASH_CR_LOCK) != 0u) {
        FLASH_KEYR = FLASH_KEY1;
        FLASH_KEYR = FLASH_KEY2;
    }
    while ((FLASH_SR & FLASH_SR_BSY) != 0u && --spins != 0u) {
    }
    if (spins != 0u) {
        FLASH_SR = FLASH_SR_EOP | FLASH_SR_ERRORS;
        FLASH_CR |= mode;
        if (mode == FLASH_CR_PER) {
            FLASH_AR = address;
            FLASH_CR |= FLASH_CR_STRT;
        } else {
            *(volatile uint16_t *)address = half;
        }
        spins = FLASH_WAIT_SPINS;
        while ((FLASH_SR & FLASH_SR_BSY) != 0u && --spins != 0u) {
        }
        sr = FLASH_SR;
        FLASH_SR = sr & (FLASH_SR_EOP | FLASH_SR_ERRORS);
        if (spins != 0u)
            err = ((sr & FLASH_SR_ERRORS) != 0u || (sr & FLASH_SR_EOP) == 0u) ? RM_ERR_FAULT : 0;
        FLASH_CR &= ~mode;
    }
    FLASH_CR |= FLASH_CR_LOCK;
    return err;
}

/* RM_ERR_INVAL unless [address, address + len_bytes) lies in main flash and, for
 * programming, is half-word aligned. */
static int32_t check_range(uint32_t address, uint32_t len_bytes, uint32_t align_mask)
{
    uint32_t offset = address - FLASH_BASE_ADDR; /* below the base: wraps, out of range */
    if (((address | len_bytes) & align_mask) != 0u || offset >= FLASH_SIZE_BYTES
        || len_bytes > FLASH_SIZE_BYTES - offset)
        return RM_ERR_INVAL;
    return 0;
}

int32_t rm_flash_erase_page(uint32_t address)
{
    int32_t err = check_range(address, 0, 0);

    /* EOP, no PGERR/WRPRTERR: the page reads 0xFF (RM0091 3.2.4); a cell that does not
     * is found by rm_flash_program's read-back */
    if (err == 0) err = flash_op(FLASH_CR_PER, address & ~(FLASH_PAGE_BYTES - 1u), 0);
    return err;
}

int32_t rm_flash_program(uint32_t address, const uint8_t *data, uint32_t len_bytes)
{
    uint32_t i;
    int32_t err = check_range(address, len_bytes, 1u);

    for (i = 0; err == 0 && i < len_bytes; i += 2u) {
        uint16_t half = (uint16_t)(data[i] | ((uint16_t)data[i + 1u] << 8));
        err = flash_op(FLASH_CR_PG, address + i, half);
        if (err == 0 && *(const volatile uint16_t *)(address + i) != half) err = RM_ERR_FAULT;
    }
    return err;
}
