/* iwdg.h - independent watchdog (LSI ~32 kHz). Once started it cannot be stopped; the main loop kicks it. */
#ifndef PN_STM32_IWDG_H
#define PN_STM32_IWDG_H

#include <stdint.h>

/* Start with a timeout of about `ms` (1..4000 ms at prescaler /32: 1 count = 1 ms). Bounded waits. */
int iwdg_start(uint32_t ms);
void iwdg_kick(void);

#endif
