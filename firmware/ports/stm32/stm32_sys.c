/* stm32_sys.c - interrupts, SysTick time base, clock tree, bounded waits, reset. */
#include "stm32_sys.h"

void sys_irq_enable(uint32_t irq, uint32_t prio)
{
    NVIC_IPR8(irq) = (uint8_t)((prio & 0xFu) << 4);
    NVIC_ICPR(irq >> 5) = 1u << (irq & 31u);
    NVIC_ISER(irq >> 5) = 1u << (irq & 31u);
}

void sys_irq_disable(uint32_t irq)
{
    NVIC_ICER(irq >> 5) = 1u << (irq & 31u);
    sys_dsb();
}

void sys_tick_start(sys_tick_t *t, uint32_t core_hz)
{
    t->ms_lo = 0u;
    t->ms_hi = 0u;
    t->reload = core_hz / 1000u - 1u;
    t->clocks_per_us = core_hz / 1000000u;
    if (t->clocks_per_us == 0u) {
        t->clocks_per_us = 1u;
    }
    SYST_CSR = 0u;
    SYST_RVR = t->reload;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_TICKINT | SYST_CSR_ENABLE;
}

void sys_tick_isr(sys_tick_t *t)
{
    uint32_t lo = t->ms_lo + 1u;
    if (lo == 0u) {
        t->ms_hi = t->ms_hi + 1u;
    }
    t->ms_lo = lo;
}

uint64_t sys_tick_us(const sys_tick_t *t)
{
    uint32_t hi, lo, cvr, again;
    /* Re-read until the ms counter is stable around the sub-ms counter read; a pending tick (COUNTFLAG
     * semantics differ between parts and QEMU) is handled by the retry. */
    do {
        hi = t->ms_hi;
        lo = t->ms_lo;
        cvr = SYST_CVR;
        again = t->ms_lo;
    } while (again != lo);
    uint32_t sub_us = (t->reload - cvr) / t->clocks_per_us;
    return (((uint64_t)hi << 32) | lo) * 1000u + sub_us;
}

int sys_wait_bits(volatile uint32_t *reg, uint32_t mask, uint32_t want, uint32_t spins)
{
    for (uint32_t i = 0u; i < spins; ++i) {
        if ((*reg & mask) == want) {
            return 0;
        }
    }
    return -1;
}

/* ~50 ms of spinning at 168 MHz; HSE start-up is typically 2 ms, the PLL locks in ~0.1 ms. */
#define CLOCK_SPINS 2000000u

sys_clock_src_t sys_clock_168mhz(sys_clock_t *out)
{
    sys_clock_src_t src = SYS_CLOCK_HSE_PLL;
    RCC_APB1ENR |= RCC_APB1ENR_PWR;
    PWR_CR |= PWR_CR_VOS;

    RCC_CR |= RCC_CR_HSEON;
    uint32_t pllm = 8u;
    uint32_t pllsrc = RCC_PLLCFGR_SRC_HSE;
    if (sys_wait_bits(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY, CLOCK_SPINS) != 0) {
        RCC_CR &= ~RCC_CR_HSEON; /* no crystal: same PLL output from the 16 MHz HSI */
        src = SYS_CLOCK_HSI_PLL;
        pllm = 16u;
        pllsrc = 0u;
    }
    /* f_vco = f_in / M * N = 336 MHz; SYSCLK = f_vco / P(2) = 168 MHz; USB 48 MHz = f_vco / Q(7) */
    RCC_PLLCFGR = pllm | (336u << 6) | (0u << 16) | pllsrc | (7u << 24);
    RCC_CR |= RCC_CR_PLLON;
    if (sys_wait_bits(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY, CLOCK_SPINS) != 0) {
        RCC_CR &= ~RCC_CR_PLLON;
        out->src = SYS_CLOCK_HSI_16MHZ;
        out->sysclk_hz = out->apb1_hz = out->apb2_hz = 16000000u;
        return out->src;
    }
    FLASH_ACR = FLASH_ACR_LATENCY(5) | FLASH_ACR_PRFTEN | FLASH_ACR_ICEN | FLASH_ACR_DCEN;
    /* AHB /1, APB1 /4 (PPRE1 = 101), APB2 /2 (PPRE2 = 100), then switch to the PLL */
    RCC_CFGR = (RCC_CFGR & ~0xFCF3u) | (5u << 10) | (4u << 13);
    RCC_CFGR = (RCC_CFGR & ~3u) | RCC_CFGR_SW_PLL;
    if (sys_wait_bits(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL, CLOCK_SPINS) != 0) {
        out->src = SYS_CLOCK_HSI_16MHZ;
        out->sysclk_hz = out->apb1_hz = out->apb2_hz = 16000000u;
        return out->src;
    }
    out->src = src;
    out->sysclk_hz = 168000000u;
    out->apb1_hz = 42000000u;
    out->apb2_hz = 84000000u;
    return src;
}

void sys_reset(void)
{
    sys_dsb();
    SCB_AIRCR = SCB_AIRCR_VECTKEY | SCB_AIRCR_SYSRESETREQ;
    sys_dsb();
    for (;;) {
    }
}
