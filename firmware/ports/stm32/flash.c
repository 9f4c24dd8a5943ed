/* flash.c - sector erase and word programming (RM0090 section 3.6). */
#include "flash.h"

#include <string.h>

#include "regs.h"
#include "stm32_sys.h"

#define FLASH_ERASE_SPINS 0x4000000u  /* > 4 s at 168 MHz (the RAM loop is ~10 cycles) */
#define FLASH_PROG_SPINS  100000u     /* a word takes ~16 us */

static uint32_t slot_addr(unsigned slot) { return slot == 0u ? FLASH_SLOT_A_ADDR : FLASH_SLOT_B_ADDR; }

/* While a sector erases, every instruction fetch from flash stalls (for seconds): the wait loop runs from RAM
 * (.ramfunc, copied with .data at reset) and reloads the watchdog itself, touching no flash at all. */
__attribute__((section(".ramfunc"), noinline, long_call)) static uint32_t ram_wait_not_busy(uint32_t spins);
static uint32_t ram_wait_not_busy(uint32_t spins)
{
    uint32_t sr = 0u;
    for (uint32_t i = 0u; i < spins; ++i) {
        sr = FLASH_SR;
        if (!(sr & FLASH_SR_BSY)) {
            return sr;
        }
        if ((i & 0xFFFu) == 0u) {
            IWDG_KR = IWDG_KEY_RELOAD; /* harmless when the watchdog is not running */
        }
    }
    return sr | FLASH_SR_BSY;
}

static int wait_idle(flash_t *f, uint32_t spins)
{
    uint32_t sr = ram_wait_not_busy(spins);
    f->last_sr = sr;
    if (sr & (FLASH_SR_BSY | FLASH_SR_ERRORS)) {
        FLASH_SR = FLASH_SR_ERRORS; /* write 1 to clear */
        f->errors++;
        return -1;
    }
    if (f->kick) {
        f->kick();
    }
    return 0;
}

static int unlock(flash_t *f)
{
    if (wait_idle(f, FLASH_PROG_SPINS) != 0) {
        return -1;
    }
    if (FLASH_CR & FLASH_CR_LOCK) {
        FLASH_KEYR = FLASH_KEY1;
        FLASH_KEYR = FLASH_KEY2;
    }
    FLASH_SR = FLASH_SR_EOP | FLASH_SR_ERRORS;
    return (FLASH_CR & FLASH_CR_LOCK) ? -1 : 0;
}

static void lock(void) { FLASH_CR = FLASH_CR_LOCK; }

/* The ART data cache may still hold lines of an erased or reprogrammed sector (RM0090 3.5.2): reset it, which is
 * only allowed while it is disabled. */
static void data_cache_reset(void)
{
    uint32_t acr = FLASH_ACR;
    FLASH_ACR = acr & ~FLASH_ACR_DCEN;
    FLASH_ACR = (acr & ~FLASH_ACR_DCEN) | FLASH_ACR_DCRST;
    FLASH_ACR = acr & ~FLASH_ACR_DCRST;
}

int flash_slot_read(const flash_t *f, unsigned slot, uint32_t off, uint8_t *buf, size_t n)
{
    (void)f;
    if (slot > 1u || off > FLASH_SLOT_SIZE || n > FLASH_SLOT_SIZE - off) {
        return -1;
    }
    memcpy(buf, (const void *)(uintptr_t)(slot_addr(slot) + off), n);
    return 0;
}

int flash_slot_erase(flash_t *f, unsigned slot)
{
    if (slot > 1u || unlock(f) != 0) {
        return -1;
    }
    uint32_t snb = slot == 0u ? FLASH_SLOT_A_SECTOR : FLASH_SLOT_B_SECTOR;
    FLASH_CR = FLASH_CR_PSIZE_X32 | FLASH_CR_SER | FLASH_CR_SNB(snb);
    FLASH_CR |= FLASH_CR_STRT;
    int rc = wait_idle(f, FLASH_ERASE_SPINS);
    lock();
    data_cache_reset();
    /* verify the part of the sector we use: a failed or ignored erase (write-protected sector, or an emulator
     * whose flash controller is a stub) must not pass for an empty slot */
    const volatile uint32_t *w = (const volatile uint32_t *)(uintptr_t)slot_addr(slot);
    for (uint32_t i = 0u; rc == 0 && i < FLASH_SLOT_SIZE / 4u; ++i) {
        if (w[i] != 0xFFFFFFFFu) {
            f->errors++;
            rc = -1;
        }
    }
    return rc;
}

static int program_word(flash_t *f, uint32_t addr, uint32_t word)
{
    FLASH_CR = FLASH_CR_PSIZE_X32 | FLASH_CR_PG;
    *(volatile uint32_t *)(uintptr_t)addr = word;
    sys_dsb();
    int rc = wait_idle(f, FLASH_PROG_SPINS);
    FLASH_CR = 0u;
    if (rc == 0 && *(volatile const uint32_t *)(uintptr_t)addr != word) {
        f->errors++;
        rc = -1; /* programming could not clear the bits: the word was not erased */
    }
    return rc;
}

int flash_slot_write(flash_t *f, unsigned slot, uint32_t off, const uint8_t *buf, size_t n)
{
    if (slot > 1u || off > FLASH_SLOT_SIZE || n > FLASH_SLOT_SIZE - off) {
        return -1;
    }
    if (n == 0u) {
        return 0;
    }
    if (unlock(f) != 0) {
        return -1;
    }
    int rc = 0;
    uint32_t base = slot_addr(slot);
    uint32_t a = (off & ~3u);
    uint32_t end = off + (uint32_t)n;
    for (; a < end && rc == 0; a += 4u) {
        uint8_t w[4];
        memcpy(w, (const void *)(uintptr_t)(base + a), 4u);
        for (uint32_t k = 0u; k < 4u; ++k) {
            uint32_t o = a + k;
            if (o >= off && o < end) {
                w[k] &= buf[o - off];
            }
        }
        uint32_t word;
        memcpy(&word, w, 4u);
        if (word != *(volatile const uint32_t *)(uintptr_t)(base + a)) {
            rc = program_word(f, base + a, word);
        }
    }
    lock();
    data_cache_reset();
    return rc;
}
