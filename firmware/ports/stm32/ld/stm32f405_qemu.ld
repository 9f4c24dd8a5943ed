/* netduinoplus2 in QEMU 7.2 (STM32F405): flash 1 MiB at 0x08000000; we use 128 KiB of SRAM (what a real F405/F407
 * has outside CCM) even though QEMU maps more, so the image would also fit the real part. No CCM in QEMU. */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}
PN_STACK_SIZE = 16K;
_estack = ORIGIN(RAM) + LENGTH(RAM);
INCLUDE sections.ld
ASSERT(_enoinit + PN_STACK_SIZE <= _estack, "RAM overflow: .data + .bss leave less than PN_STACK_SIZE for the stack")
