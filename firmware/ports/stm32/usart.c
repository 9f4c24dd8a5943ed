/* usart.c - interrupt-driven USART rings (see usart.h). */
#include "usart.h"

#include "regs.h"
#include "stm32_sys.h"

uint32_t usart_brr(uint32_t pclk_hz, uint32_t baud)
{
    /* BRR = mantissa << 4 | fraction, i.e. pclk / baud in 1/16 units (OVER8 = 0). */
    return (pclk_hz + baud / 2u) / baud;
}

void usart_init(usart_t *u, uint32_t base, uint32_t brr, int tx_direct)
{
    u->base = base;
    u->tx_direct = tx_direct;
    u->rx_head = u->rx_tail = 0u;
    u->tx_head = u->tx_tail = 0u;
    u->rx_overflow = 0u;
    u->rx_errors = 0u;
    USART_CR1(base) = 0u;
    USART_BRR(base) = brr;
    USART_CR2(base) = 0u;
    USART_CR3(base) = 0u;
    USART_CR1(base) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
}

size_t usart_read(usart_t *u, uint8_t *buf, size_t max)
{
    uint32_t tail = u->rx_tail;
    uint32_t head = u->rx_head;
    size_t n = 0u;
    while (tail != head && n < max) {
        buf[n++] = u->rx[tail & (USART_RX_RING - 1u)];
        tail++;
    }
    u->rx_tail = tail;
    return n;
}

size_t usart_write(usart_t *u, const uint8_t *buf, size_t n)
{
    if (u->tx_direct) {
        size_t k = 0u;
        while (k < n && (USART_SR(u->base) & USART_SR_TXE)) {
            USART_DR(u->base) = buf[k++];
        }
        return k;
    }
    uint32_t head = u->tx_head;
    uint32_t room = USART_TX_RING - (head - u->tx_tail);
    size_t k = n < room ? n : room;
    for (size_t i = 0u; i < k; ++i) {
        u->tx[(head + i) & (USART_TX_RING - 1u)] = buf[i];
    }
    sys_dsb();
    u->tx_head = head + (uint32_t)k;
    if (k > 0u) {
        /* Start sending from here while the data register is free, then let the TXE interrupt do the rest. On
         * the real part TXE drops after a byte or two, so this loop is short; QEMU keeps TXE set and never
         * raises a TX interrupt, so there everything goes out here. Masked: the ISR also moves tx_tail and
         * read-modify-writes CR1. */
        uint32_t pm = sys_irq_save();
        uint32_t tail = u->tx_tail;
        while (tail != u->tx_head && (USART_SR(u->base) & USART_SR_TXE)) {
            USART_DR(u->base) = u->tx[tail & (USART_TX_RING - 1u)];
            tail++;
        }
        u->tx_tail = tail;
        if (tail != u->tx_head) {
            USART_CR1(u->base) |= USART_CR1_TXEIE;
        }
        sys_irq_restore(pm);
    }
    return k;
}

size_t usart_tx_pending(const usart_t *u) { return (size_t)(u->tx_head - u->tx_tail); }

void usart_isr(usart_t *u)
{
    uint32_t base = u->base;
    uint32_t sr = USART_SR(base);
    if (sr & (USART_SR_RXNE | USART_SR_ORE)) {
        if (sr & (USART_SR_ORE | USART_SR_FE | USART_SR_PE | USART_SR_NF)) {
            u->rx_errors = u->rx_errors + 1u;
        }
        uint8_t b = (uint8_t)USART_DR(base); /* reading DR after SR also clears ORE/FE/PE */
        uint32_t head = u->rx_head;
        if (head - u->rx_tail < USART_RX_RING) {
            u->rx[head & (USART_RX_RING - 1u)] = b;
            u->rx_head = head + 1u;
        } else {
            u->rx_overflow = u->rx_overflow + 1u;
        }
    }
    if ((USART_CR1(base) & USART_CR1_TXEIE) && (sr & USART_SR_TXE)) {
        /* Real hardware clears TXE after each byte, so this sends one or two; QEMU keeps TXE set and the loop
         * drains up to 64 bytes per interrupt instead of taking one interrupt per byte. */
        uint32_t tail = u->tx_tail;
        for (unsigned k = 0u; k < 64u && tail != u->tx_head && (USART_SR(base) & USART_SR_TXE); ++k) {
            USART_DR(base) = u->tx[tail & (USART_TX_RING - 1u)];
            tail++;
        }
        u->tx_tail = tail;
        if (tail == u->tx_head) {
            USART_CR1(base) &= ~USART_CR1_TXEIE;
        }
    }
}
