/* stm32_sys.h - core-level helpers shared by every STM32F4 image: interrupts, SysTick time base, clock tree,
 * reset, idle. State lives in the caller's structs; nothing here keeps hidden globals. */
#ifndef PN_STM32_SYS_H
#define PN_STM32_SYS_H

#include <stdint.h>

#include "regs.h"

static inline void sys_irq_disable_all(void) { __asm volatile("cpsid i" ::: "memory"); }
static inline void sys_irq_enable_all(void) { __asm volatile("cpsie i" ::: "memory"); }
static inline uint32_t sys_irq_save(void)
{
    uint32_t primask;
    __asm volatile("mrs %0, primask\n\tcpsid i" : "=r"(primask)::"memory");
    return primask;
}
static inline void sys_irq_restore(uint32_t primask) { __asm volatile("msr primask, %0" ::"r"(primask) : "memory"); }
static inline void sys_dsb(void) { __asm volatile("dsb" ::: "memory"); }
/* Sleep until an interrupt; interrupts must be enabled, or the wake-up still happens but no ISR runs. */
static inline void sys_wfi(void) { __asm volatile("dsb\n\twfi" ::: "memory"); }

/* Enable peripheral interrupt `irq` with priority 0 (highest) .. 15 (lowest); STM32F4 implements 4 bits. */
void sys_irq_enable(uint32_t irq, uint32_t prio);
void sys_irq_disable(uint32_t irq);

/* Millisecond time base on SysTick, run from the core clock. */
typedef struct {
    volatile uint32_t ms_lo;  /* incremented by sys_tick_isr() */
    volatile uint32_t ms_hi;
    uint32_t reload;          /* core clocks per ms - 1 */
    uint32_t clocks_per_us;
} sys_tick_t;

void sys_tick_start(sys_tick_t *t, uint32_t core_hz);
void sys_tick_isr(sys_tick_t *t);          /* call from SysTick_Handler */
uint64_t sys_tick_us(const sys_tick_t *t); /* monotonic microseconds */

/* Clock tree of the real board: 168 MHz SYSCLK from the 8 MHz HSE via the PLL (M=8, N=336, P=2, Q=7), AHB 168,
 * APB1 42, APB2 84 MHz, flash 5 wait states. Every ready-bit wait is bounded; if the crystal does not start the PLL
 * runs from the 16 MHz HSI instead (same frequencies) and the function says so. */
typedef enum { SYS_CLOCK_HSE_PLL = 0, SYS_CLOCK_HSI_PLL = 1, SYS_CLOCK_HSI_16MHZ = 2 } sys_clock_src_t;
typedef struct {
    sys_clock_src_t src;
    uint32_t sysclk_hz, apb1_hz, apb2_hz;
} sys_clock_t;
sys_clock_src_t sys_clock_168mhz(sys_clock_t *out);

/* Bounded wait: spin until (REG & mask) == want or `spins` iterations passed; returns 0 on success, -1 on timeout. */
int sys_wait_bits(volatile uint32_t *reg, uint32_t mask, uint32_t want, uint32_t spins);

__attribute__((noreturn)) void sys_reset(void);

/* Interrupt handlers a board or driver may define (weak defaults in startup.c). */
void NMI_Handler(void);
void HardFault_Handler(void);
void MemManage_Handler(void);
void BusFault_Handler(void);
void UsageFault_Handler(void);
void SVC_Handler(void);
void DebugMon_Handler(void);
void PendSV_Handler(void);
void SysTick_Handler(void);
void EXTI9_5_IRQHandler(void);
void EXTI15_10_IRQHandler(void);
void CAN1_TX_IRQHandler(void);
void CAN1_RX0_IRQHandler(void);
void CAN1_SCE_IRQHandler(void);
void TIM2_IRQHandler(void);
void SPI2_IRQHandler(void);
void USART1_IRQHandler(void);
void USART6_IRQHandler(void);

/* Unique fault hook (startup.c): vector number of the exception that ended in Default_Handler, 0 = main returned. */
void pn_fault(uint32_t vector);

#endif /* PN_STM32_SYS_H */
