/* Semihosting test/budget images, QEMU only (never flashed): the netduinoplus2 model maps 192 KiB of SRAM at
 * 0x20000000, which the core's cmocka suites (with their capture buffers) need. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 192K
}
PN_STACK_SIZE = 24K;
_estack = ORIGIN(RAM) + LENGTH(RAM);
INCLUDE sections.ld
ASSERT(_enoinit + PN_STACK_SIZE <= _estack, "RAM overflow: .data + .bss leave less than PN_STACK_SIZE for the stack")
