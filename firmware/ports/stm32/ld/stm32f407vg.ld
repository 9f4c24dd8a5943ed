/* STM32F407VG (STM32F4-Discovery): 1 MiB flash in sectors 0-3 16 KiB, 4 64 KiB, 5-11 128 KiB. Sectors 10 and 11
 * (0x080C0000, 0x080E0000) hold the calibration slots A and B, so code may use sectors 0-9 = 768 KiB.
 * SRAM1+SRAM2 = 128 KiB at 0x20000000 for data and the stack (top). The 64 KiB CCM at 0x10000000 is left free:
 * keeping the stack out of it lets the same image boot on QEMU's netduinoplus2 (which has no CCM) as a smoke test
 * that no wait on a stubbed peripheral is unbounded. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 768K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
    CCM   (rw)  : ORIGIN = 0x10000000, LENGTH = 64K
}
PN_STACK_SIZE = 16K;
_estack = ORIGIN(RAM) + LENGTH(RAM);
INCLUDE sections.ld
ASSERT(_enoinit + PN_STACK_SIZE <= _estack, "RAM overflow: .data + .bss leave less than PN_STACK_SIZE for the stack")
