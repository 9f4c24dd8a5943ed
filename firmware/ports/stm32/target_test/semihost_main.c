/* semihost_main.c - main() of the on-target test images: runs one core cmocka suite (its main() renamed to
 * pn_suite_main by the build) on the emulated Cortex-M4F and exits QEMU with the number of failed tests. */
#include <stdint.h>
#include <stdio.h>

#include "semihost.h"
#include "stm32_sys.h"

void initialise_monitor_handles(void); /* newlib rdimon: opens the semihosting stdin/stdout/stderr */

void semihost_exit(uint32_t code)
{
    /* ADP_Stopped_ApplicationExit + code; plain SYS_EXIT (0x18) could only report 0 or 1 */
    volatile uint32_t block[2] = {0x20026u, code};
    register uint32_t r0 __asm("r0") = 0x20u;
    register volatile uint32_t *r1 __asm("r1") = block;
    __asm volatile("bkpt 0xAB" : : "r"(r0), "r"(r1) : "memory");
    for (;;) {
    }
}

/* A fault inside a suite ends the run with a distinct exit code (255) instead of hanging QEMU. */
void pn_fault(uint32_t vector)
{
    printf("\n[  FAULT   ] exception %u, CFSR %#lx HFSR %#lx\n", (unsigned)vector, (unsigned long)SCB_CFSR,
           (unsigned long)SCB_HFSR);
    fflush(stdout);
    semihost_exit(255u);
}

int main(void)
{
    initialise_monitor_handles();
    setvbuf(stdout, NULL, _IONBF, 0);
    int failed = pn_suite_main();
    fflush(stdout);
    semihost_exit(failed < 0 ? 254u : (uint32_t)failed);
}
