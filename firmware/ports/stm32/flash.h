/* flash.h - internal flash erase/program for the two calibration sectors (STM32F407: sector 10 at 0x080C0000 and
 * sector 11 at 0x080E0000, 128 KiB each; only the first FLASH_SLOT_SIZE bytes of each are used). Program size x32
 * (2.7-3.6 V). Erasing a 128 KiB sector takes 1-2 s (up to 4 s): the waits kick the watchdog and are bounded. */
#ifndef PN_STM32_FLASH_H
#define PN_STM32_FLASH_H

#include <stddef.h>
#include <stdint.h>

#define FLASH_SLOT_SIZE     16384u
#define FLASH_SLOT_A_ADDR   0x080C0000u
#define FLASH_SLOT_B_ADDR   0x080E0000u
#define FLASH_SLOT_A_SECTOR 10u
#define FLASH_SLOT_B_SECTOR 11u

typedef struct {
    void (*kick)(void);   /* watchdog kick during long waits (may be NULL) */
    uint32_t errors;
    uint32_t last_sr;
} flash_t;

int flash_slot_read(const flash_t *f, unsigned slot, uint32_t off, uint8_t *buf, size_t n);
int flash_slot_erase(flash_t *f, unsigned slot);
/* Programs bytes (flash can only clear bits); unaligned heads and tails are merged with the current contents. */
int flash_slot_write(flash_t *f, unsigned slot, uint32_t off, const uint8_t *buf, size_t n);

#endif
