/* usart.h - interrupt-driven USART: the RXNE interrupt fills a receive ring, the TXE interrupt drains a transmit
 * ring. Single producer / single consumer per ring (ISR vs main loop), so no locks beyond volatile indices. */
#ifndef PN_STM32_USART_H
#define PN_STM32_USART_H

#include <stddef.h>
#include <stdint.h>

#define USART_RX_RING 2048u  /* power of two; ~20 ms at 921600 baud of main-loop latency */
#define USART_TX_RING 4096u  /* power of two */

typedef struct {
    uint32_t base;                 /* USART1_BASE, USART6_BASE, ... */
    int tx_direct;                 /* 1: write DR while TXE is set, no TX interrupt (QEMU raises none) */
    volatile uint32_t rx_head;     /* written by ISR */
    volatile uint32_t rx_tail;     /* written by main loop */
    volatile uint32_t tx_head;     /* written by main loop */
    volatile uint32_t tx_tail;     /* written by ISR */
    volatile uint32_t rx_overflow; /* bytes lost because the ring was full */
    volatile uint32_t rx_errors;   /* hardware overrun / framing / parity / noise events */
    uint8_t rx[USART_RX_RING];
    uint8_t tx[USART_TX_RING];
} usart_t;

/* BRR value for `baud` from the peripheral clock (16x oversampling, rounded to nearest). */
uint32_t usart_brr(uint32_t pclk_hz, uint32_t baud);
/* Configure 8N1, enable RX interrupt. The caller enables the peripheral clock, pins and the NVIC line.
 * tx_direct = 1 sends from usart_write() while TXE is set instead of through the TX ring and TXE interrupt:
 * QEMU 7.2's USART model never raises a TX interrupt but keeps TXE set (output is instant). */
void usart_init(usart_t *u, uint32_t base, uint32_t brr, int tx_direct);
/* Main loop side. Both never block. */
size_t usart_read(usart_t *u, uint8_t *buf, size_t max);
size_t usart_write(usart_t *u, const uint8_t *buf, size_t n);
size_t usart_tx_pending(const usart_t *u);
/* ISR side: call from the USARTx_IRQHandler. */
void usart_isr(usart_t *u);

#endif /* PN_STM32_USART_H */
