/* regs.h - the STM32F405/F407 and Cortex-M4 registers this port uses, written from RM0090 (rev 19) and the
 * Cortex-M4 Generic User Guide. Only what the drivers need; addresses and bit positions are checked against the
 * manual's register maps. Access through the REG32() macro so every access is volatile. */
#ifndef PN_STM32_REGS_H
#define PN_STM32_REGS_H

#include <stdint.h>

#define REG32(addr) (*(volatile uint32_t *)(uintptr_t)(addr))
#define REG8(addr)  (*(volatile uint8_t *)(uintptr_t)(addr))

/* ---- Cortex-M4 system control space ---- */
#define SCB_ICSR                 REG32(0xE000ED04u)
#define SCB_VTOR                 REG32(0xE000ED08u)
#define SCB_AIRCR                REG32(0xE000ED0Cu)
#define SCB_SCR                  REG32(0xE000ED10u)
#define SCB_CCR                  REG32(0xE000ED14u)
#define SCB_SHCSR                REG32(0xE000ED24u)
#define SCB_CFSR                 REG32(0xE000ED28u)
#define SCB_HFSR                 REG32(0xE000ED2Cu)
#define SCB_CPACR                REG32(0xE000ED88u)
#define SCB_AIRCR_VECTKEY        (0x05FAu << 16)
#define SCB_AIRCR_SYSRESETREQ    (1u << 2)
#define SCB_CPACR_CP10_CP11_FULL (0xFu << 20)   /* CP10 + CP11 full access = FPU on */

#define SYST_CSR           REG32(0xE000E010u)
#define SYST_RVR           REG32(0xE000E014u)
#define SYST_CVR           REG32(0xE000E018u)
#define SYST_CSR_ENABLE    (1u << 0)
#define SYST_CSR_TICKINT   (1u << 1)
#define SYST_CSR_CLKSOURCE (1u << 2)            /* 1 = processor clock */
#define SYST_CSR_COUNTFLAG (1u << 16)

#define NVIC_ISER(n) REG32(0xE000E100u + 4u * (n))
#define NVIC_ICER(n) REG32(0xE000E180u + 4u * (n))
#define NVIC_ICPR(n) REG32(0xE000E280u + 4u * (n))
#define NVIC_IPR8(n) REG8(0xE000E400u + (n))

/* IRQ numbers (RM0090 table 61) */
#define IRQ_EXTI0     6u
#define IRQ_CAN1_TX   19u
#define IRQ_CAN1_RX0  20u
#define IRQ_CAN1_RX1  21u
#define IRQ_CAN1_SCE  22u
#define IRQ_EXTI9_5   23u
#define IRQ_TIM2      28u
#define IRQ_SPI2      36u
#define IRQ_USART1    37u
#define IRQ_USART2    38u
#define IRQ_EXTI15_10 40u
#define IRQ_USART6    71u
#define IRQ_COUNT     82u

/* ---- RCC (0x4002 3800) ---- */
#define RCC_BASE            0x40023800u
#define RCC_CR              REG32(RCC_BASE + 0x00u)
#define RCC_PLLCFGR         REG32(RCC_BASE + 0x04u)
#define RCC_CFGR            REG32(RCC_BASE + 0x08u)
#define RCC_AHB1ENR         REG32(RCC_BASE + 0x30u)
#define RCC_APB1ENR         REG32(RCC_BASE + 0x40u)
#define RCC_APB2ENR         REG32(RCC_BASE + 0x44u)
#define RCC_CSR             REG32(RCC_BASE + 0x74u)
#define RCC_CR_HSION        (1u << 0)
#define RCC_CR_HSIRDY       (1u << 1)
#define RCC_CR_HSEON        (1u << 16)
#define RCC_CR_HSERDY       (1u << 17)
#define RCC_CR_PLLON        (1u << 24)
#define RCC_CR_PLLRDY       (1u << 25)
#define RCC_PLLCFGR_SRC_HSE (1u << 22)
#define RCC_CFGR_SW_PLL     (2u << 0)
#define RCC_CFGR_SWS_MASK   (3u << 2)
#define RCC_CFGR_SWS_PLL    (2u << 2)
#define RCC_CSR_LSION       (1u << 0)
#define RCC_CSR_LSIRDY      (1u << 1)
#define RCC_CSR_IWDGRSTF    (1u << 29)
#define RCC_CSR_RMVF        (1u << 24)
#define RCC_AHB1ENR_GPIO(n) (1u << (n))         /* n = 0 (A) .. 8 (I) */
#define RCC_APB1ENR_TIM2    (1u << 0)
#define RCC_APB1ENR_SPI2    (1u << 14)
#define RCC_APB1ENR_CAN1    (1u << 25)
#define RCC_APB1ENR_PWR     (1u << 28)
#define RCC_APB2ENR_USART1  (1u << 4)
#define RCC_APB2ENR_USART6  (1u << 5)
#define RCC_APB2ENR_SYSCFG  (1u << 14)

#define PWR_CR     REG32(0x40007000u)
#define PWR_CR_VOS (1u << 14)                 /* scale 1: needed above 144 MHz */

/* ---- FLASH interface (0x4002 3C00) ---- */
#define FLASH_BASE_R          0x40023C00u
#define FLASH_ACR             REG32(FLASH_BASE_R + 0x00u)
#define FLASH_KEYR            REG32(FLASH_BASE_R + 0x04u)
#define FLASH_SR              REG32(FLASH_BASE_R + 0x0Cu)
#define FLASH_CR              REG32(FLASH_BASE_R + 0x10u)
#define FLASH_ACR_LATENCY(ws) ((uint32_t)(ws) & 7u)
#define FLASH_ACR_PRFTEN      (1u << 8)
#define FLASH_ACR_ICEN        (1u << 9)
#define FLASH_ACR_DCEN        (1u << 10)
#define FLASH_ACR_DCRST       (1u << 12)
#define FLASH_KEY1            0x45670123u
#define FLASH_KEY2            0xCDEF89ABu
#define FLASH_SR_EOP          (1u << 0)
#define FLASH_SR_OPERR        (1u << 1)
#define FLASH_SR_WRPERR       (1u << 4)
#define FLASH_SR_PGAERR       (1u << 5)
#define FLASH_SR_PGPERR       (1u << 6)
#define FLASH_SR_PGSERR       (1u << 7)
#define FLASH_SR_BSY          (1u << 16)
#define FLASH_SR_ERRORS       (FLASH_SR_OPERR | FLASH_SR_WRPERR | FLASH_SR_PGAERR | FLASH_SR_PGPERR | FLASH_SR_PGSERR)
#define FLASH_CR_PG           (1u << 0)
#define FLASH_CR_SER          (1u << 1)
#define FLASH_CR_SNB(n)       (((uint32_t)(n) & 0xFu) << 3)
#define FLASH_CR_PSIZE_X32    (2u << 8)
#define FLASH_CR_STRT         (1u << 16)
#define FLASH_CR_LOCK         (1u << 31)

/* ---- GPIO (A at 0x4002 0000, 0x400 apart) ---- */
#define GPIO_BASE(p)    (0x40020000u + 0x400u * (uint32_t)(p))
#define GPIO_MODER(p)   REG32(GPIO_BASE(p) + 0x00u)
#define GPIO_OTYPER(p)  REG32(GPIO_BASE(p) + 0x04u)
#define GPIO_OSPEEDR(p) REG32(GPIO_BASE(p) + 0x08u)
#define GPIO_PUPDR(p)   REG32(GPIO_BASE(p) + 0x0Cu)
#define GPIO_IDR(p)     REG32(GPIO_BASE(p) + 0x10u)
#define GPIO_ODR(p)     REG32(GPIO_BASE(p) + 0x14u)
#define GPIO_BSRR(p)    REG32(GPIO_BASE(p) + 0x18u)
#define GPIO_AFR(p, i)  REG32(GPIO_BASE(p) + 0x20u + 4u * (uint32_t)(i))
#define GPIO_PORT_A     0u
#define GPIO_PORT_B     1u
#define GPIO_PORT_C     2u
#define GPIO_PORT_D     3u
#define GPIO_PORT_E     4u
#define GPIO_MODE_IN    0u
#define GPIO_MODE_OUT   1u
#define GPIO_MODE_AF    2u
#define GPIO_PULL_NONE  0u
#define GPIO_PULL_UP    1u
#define GPIO_PULL_DOWN  2u

/* ---- USART (USART1 0x4001 1000, USART6 0x4001 1400) ---- */
#define USART1_BASE      0x40011000u
#define USART6_BASE      0x40011400u
#define USART_SR(b)      REG32((b) + 0x00u)
#define USART_DR(b)      REG32((b) + 0x04u)
#define USART_BRR(b)     REG32((b) + 0x08u)
#define USART_CR1(b)     REG32((b) + 0x0Cu)
#define USART_CR2(b)     REG32((b) + 0x10u)
#define USART_CR3(b)     REG32((b) + 0x14u)
#define USART_SR_PE      (1u << 0)
#define USART_SR_FE      (1u << 1)
#define USART_SR_NF      (1u << 2)
#define USART_SR_ORE     (1u << 3)
#define USART_SR_RXNE    (1u << 5)
#define USART_SR_TC      (1u << 6)
#define USART_SR_TXE     (1u << 7)
#define USART_CR1_RE     (1u << 2)
#define USART_CR1_TE     (1u << 3)
#define USART_CR1_RXNEIE (1u << 5)
#define USART_CR1_TXEIE  (1u << 7)
#define USART_CR1_UE     (1u << 13)

/* ---- SPI (SPI2 0x4000 3800) ---- */
#define SPI2_BASE     0x40003800u
#define SPI_CR1(b)    REG32((b) + 0x00u)
#define SPI_CR2(b)    REG32((b) + 0x04u)
#define SPI_SR(b)     REG32((b) + 0x08u)
#define SPI_DR(b)     REG32((b) + 0x0Cu)
#define SPI_CR1_CPHA  (1u << 0)
#define SPI_CR1_CPOL  (1u << 1)
#define SPI_CR1_MSTR  (1u << 2)
#define SPI_CR1_BR(n) (((uint32_t)(n) & 7u) << 3)   /* f_pclk / 2^(n+1) */
#define SPI_CR1_SPE   (1u << 6)
#define SPI_CR1_SSI   (1u << 8)
#define SPI_CR1_SSM   (1u << 9)
#define SPI_SR_RXNE   (1u << 0)
#define SPI_SR_TXE    (1u << 1)
#define SPI_SR_BSY    (1u << 7)

/* ---- EXTI (0x4001 3C00) and SYSCFG (0x4001 3800) ---- */
#define EXTI_IMR         REG32(0x40013C00u)
#define EXTI_RTSR        REG32(0x40013C08u)
#define EXTI_FTSR        REG32(0x40013C0Cu)
#define EXTI_PR          REG32(0x40013C14u)
#define SYSCFG_EXTICR(i) REG32(0x40013808u + 4u * (uint32_t)(i))   /* i = 0..3 -> EXTICR1..4 */

/* ---- TIM2 (0x4000 0000), 32-bit general-purpose timer ---- */
#define TIM2_CR1    REG32(0x40000000u)
#define TIM2_EGR    REG32(0x40000014u)
#define TIM2_CNT    REG32(0x40000024u)
#define TIM2_PSC    REG32(0x40000028u)
#define TIM2_ARR    REG32(0x4000002Cu)
#define TIM_CR1_CEN (1u << 0)
#define TIM_EGR_UG  (1u << 0)

/* ---- IWDG (0x4000 3000) ---- */
#define IWDG_KR         REG32(0x40003000u)
#define IWDG_PR         REG32(0x40003004u)
#define IWDG_RLR        REG32(0x40003008u)
#define IWDG_SR         REG32(0x4000300Cu)
#define IWDG_KEY_START  0xCCCCu
#define IWDG_KEY_RELOAD 0xAAAAu
#define IWDG_KEY_UNLOCK 0x5555u
#define IWDG_SR_PVU     (1u << 0)
#define IWDG_SR_RVU     (1u << 1)

/* ---- bxCAN (CAN1 0x4000 6400) ---- */
#define CAN1_BASE      0x40006400u
#define CAN_MCR        REG32(CAN1_BASE + 0x000u)
#define CAN_MSR        REG32(CAN1_BASE + 0x004u)
#define CAN_TSR        REG32(CAN1_BASE + 0x008u)
#define CAN_RF0R       REG32(CAN1_BASE + 0x00Cu)
#define CAN_IER        REG32(CAN1_BASE + 0x014u)
#define CAN_ESR        REG32(CAN1_BASE + 0x018u)
#define CAN_BTR        REG32(CAN1_BASE + 0x01Cu)
#define CAN_TIR(m)     REG32(CAN1_BASE + 0x180u + 0x10u * (uint32_t)(m))
#define CAN_TDTR(m)    REG32(CAN1_BASE + 0x184u + 0x10u * (uint32_t)(m))
#define CAN_TDLR(m)    REG32(CAN1_BASE + 0x188u + 0x10u * (uint32_t)(m))
#define CAN_TDHR(m)    REG32(CAN1_BASE + 0x18Cu + 0x10u * (uint32_t)(m))
#define CAN_RI0R       REG32(CAN1_BASE + 0x1B0u)
#define CAN_RDT0R      REG32(CAN1_BASE + 0x1B4u)
#define CAN_RDL0R      REG32(CAN1_BASE + 0x1B8u)
#define CAN_RDH0R      REG32(CAN1_BASE + 0x1BCu)
#define CAN_FMR        REG32(CAN1_BASE + 0x200u)
#define CAN_FM1R       REG32(CAN1_BASE + 0x204u)
#define CAN_FS1R       REG32(CAN1_BASE + 0x20Cu)
#define CAN_FFA1R      REG32(CAN1_BASE + 0x214u)
#define CAN_FA1R       REG32(CAN1_BASE + 0x21Cu)
#define CAN_FR1(i)     REG32(CAN1_BASE + 0x240u + 8u * (uint32_t)(i))
#define CAN_FR2(i)     REG32(CAN1_BASE + 0x244u + 8u * (uint32_t)(i))
#define CAN_MCR_INRQ   (1u << 0)
#define CAN_MCR_SLEEP  (1u << 1)
#define CAN_MCR_TXFP   (1u << 2)
#define CAN_MCR_ABOM   (1u << 6)
#define CAN_MSR_INAK   (1u << 0)
#define CAN_MSR_SLAK   (1u << 1)
#define CAN_TSR_TME(m) (1u << (26u + (m)))
#define CAN_RF0R_FMP0  (3u << 0)
#define CAN_RF0R_FOVR0 (1u << 4)
#define CAN_RF0R_RFOM0 (1u << 5)
#define CAN_IER_FMPIE0 (1u << 1)
#define CAN_TIR_TXRQ   (1u << 0)
#define CAN_TIR_IDE    (1u << 2)
#define CAN_RIR_IDE    (1u << 2)
#define CAN_RIR_RTR    (1u << 1)
#define CAN_FMR_FINIT  (1u << 0)

#endif /* PN_STM32_REGS_H */
