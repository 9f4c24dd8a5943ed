/* startup.c - vector table and reset handler for the STM32F405/F407 images (no vendor startup file).
 *
 * Reset_Handler: FPU on first (CPACR), because the compiler may use VFP registers anywhere after this; then copy
 * .data from flash, zero .bss, run C++-style constructors (newlib needs them in the semihosting image), call main().
 * Every interrupt defaults to Default_Handler, which hands the active vector number to pn_fault() (weak: spins;
 * boards override it to report the fault and reset, the semihosting image exits QEMU with an error code). */
#include <stdint.h>

#include "regs.h"
#include "stm32_sys.h"

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
extern void (*__preinit_array_start[])(void);
extern void (*__preinit_array_end[])(void);
extern void (*__init_array_start[])(void);
extern void (*__init_array_end[])(void);

int main(void);
void Reset_Handler(void);
void Default_Handler(void);

__attribute__((weak)) void pn_fault(uint32_t vector)
{
    (void)vector;
    for (;;) {
    }
}

void Default_Handler(void)
{
    uint32_t ipsr;
    __asm volatile("mrs %0, ipsr" : "=r"(ipsr));
    pn_fault(ipsr & 0x1FFu);
}

/* Weak aliases: a driver defines the handler it needs by name. */
#define WEAK_HANDLER(name) void name(void) __attribute__((weak, alias("Default_Handler")))
WEAK_HANDLER(NMI_Handler);
WEAK_HANDLER(HardFault_Handler);
WEAK_HANDLER(MemManage_Handler);
WEAK_HANDLER(BusFault_Handler);
WEAK_HANDLER(UsageFault_Handler);
WEAK_HANDLER(SVC_Handler);
WEAK_HANDLER(DebugMon_Handler);
WEAK_HANDLER(PendSV_Handler);
WEAK_HANDLER(SysTick_Handler);
WEAK_HANDLER(EXTI0_IRQHandler);
WEAK_HANDLER(EXTI9_5_IRQHandler);
WEAK_HANDLER(EXTI15_10_IRQHandler);
WEAK_HANDLER(CAN1_TX_IRQHandler);
WEAK_HANDLER(CAN1_RX0_IRQHandler);
WEAK_HANDLER(CAN1_SCE_IRQHandler);
WEAK_HANDLER(TIM2_IRQHandler);
WEAK_HANDLER(SPI2_IRQHandler);
WEAK_HANDLER(USART1_IRQHandler);
WEAK_HANDLER(USART6_IRQHandler);

typedef void (*vector_t)(void);

/* 16 system vectors + IRQ_COUNT peripheral vectors (RM0090 table 61). Slot 0 is the initial stack pointer.
 * Every slot starts as Default_Handler (GNU range initialiser), then the named ones override it. */
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Woverride-init"
__attribute__((section(".isr_vector"), used)) const vector_t pn_vectors[16 + IRQ_COUNT] = {
    [1 ... 16 + IRQ_COUNT - 1] = Default_Handler,
    [0] = (vector_t)(uintptr_t)&_estack,
    [1] = Reset_Handler,
    [2] = NMI_Handler,
    [3] = HardFault_Handler,
    [4] = MemManage_Handler,
    [5] = BusFault_Handler,
    [6] = UsageFault_Handler,
    [11] = SVC_Handler,
    [12] = DebugMon_Handler,
    [14] = PendSV_Handler,
    [15] = SysTick_Handler,
    [16 + IRQ_CAN1_TX] = CAN1_TX_IRQHandler,
    [16 + IRQ_CAN1_RX0] = CAN1_RX0_IRQHandler,
    [16 + IRQ_CAN1_SCE] = CAN1_SCE_IRQHandler,
    [16 + IRQ_EXTI9_5] = EXTI9_5_IRQHandler,
    [16 + IRQ_TIM2] = TIM2_IRQHandler,
    [16 + IRQ_SPI2] = SPI2_IRQHandler,
    [16 + IRQ_USART1] = USART1_IRQHandler,
    [16 + IRQ_EXTI15_10] = EXTI15_10_IRQHandler,
    [16 + IRQ_USART6] = USART6_IRQHandler,
};
#pragma GCC diagnostic pop

__attribute__((noreturn)) void Reset_Handler(void)
{
    /* FPU access before any C code that might touch s-registers (UsageFault NOCP otherwise). */
    SCB_CPACR |= SCB_CPACR_CP10_CP11_FULL;
    __asm volatile("dsb\n\tisb" ::: "memory");

    uint32_t *src = &_sidata;
    for (uint32_t *dst = &_sdata; dst < &_edata;) {
        *dst++ = *src++;
    }
    for (uint32_t *dst = &_sbss; dst < &_ebss;) {
        *dst++ = 0u;
    }
    SCB_VTOR = (uint32_t)(uintptr_t)pn_vectors;

    for (void (**f)(void) = __preinit_array_start; f < __preinit_array_end; ++f) {
        (*f)();
    }
    for (void (**f)(void) = __init_array_start; f < __init_array_end; ++f) {
        (*f)();
    }
    (void)main();
    pn_fault(0u); /* main() must not return on a board; the semihosting image exits before this */
    for (;;) {
    }
}
