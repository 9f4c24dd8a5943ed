/* semihost.h - ARM semihosting calls used by the QEMU test and budget images (never flash these to a board
 * without a debugger: bkpt 0xAB then HardFaults). */
#ifndef PN_STM32_SEMIHOST_H
#define PN_STM32_SEMIHOST_H

#include <stdint.h>

/* SYS_EXIT_EXTENDED (0x20): QEMU exits with `code` as its process exit status. */
__attribute__((noreturn)) void semihost_exit(uint32_t code);

/* Entry point of the suite linked into a test image (the suite's main(), renamed by the build). */
int pn_suite_main(void);

#endif
