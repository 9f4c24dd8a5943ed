/* iwdg.c - independent watchdog (RM0090 section 21). */
#include "iwdg.h"

#include "regs.h"
#include "stm32_sys.h"

int iwdg_start(uint32_t ms)
{
    if (ms < 1u) {
        ms = 1u;
    }
    if (ms > 4095u) {
        ms = 4095u;
    }
    IWDG_KR = IWDG_KEY_START;  /* also starts the LSI */
    IWDG_KR = IWDG_KEY_UNLOCK;
    IWDG_PR = 3u;              /* /32: 32 kHz / 32 = 1 kHz */
    IWDG_RLR = ms;
    /* the new prescaler/reload take effect after PVU/RVU clear (a few LSI cycles = ~200 us) */
    int rc = sys_wait_bits(&IWDG_SR, IWDG_SR_PVU | IWDG_SR_RVU, 0u, 200000u);
    IWDG_KR = IWDG_KEY_RELOAD;
    return rc;
}

void iwdg_kick(void) { IWDG_KR = IWDG_KEY_RELOAD; }
