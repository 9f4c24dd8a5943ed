/* spi.c - polled SPI master with bounded waits (see spi.h). */
#include "spi.h"

#include "gpio.h"
#include "regs.h"
#include "stm32_sys.h"

#define SPI_SPINS 2000u  /* per flag: a byte at 656 kHz takes ~12 us = ~2000 core clocks, the loop is ~4 clocks */

void spi_init(spi_bus_t *s)
{
    for (unsigned i = 0u; i < s->n_cs; ++i) {
        gpio_set(s->cs_port[i], s->cs_pin[i]);
        gpio_mode(s->cs_port[i], s->cs_pin[i], GPIO_MODE_OUT);
        gpio_speed_high(s->cs_port[i], s->cs_pin[i]);
    }
    SPI_CR1(s->base) = 0u;
    SPI_CR2(s->base) = 0u;
    SPI_CR1(s->base) =
        SPI_CR1_MSTR | SPI_CR1_SSM | SPI_CR1_SSI | SPI_CR1_CPOL | SPI_CR1_CPHA | SPI_CR1_BR(s->br_slow) | SPI_CR1_SPE;
}

void spi_set_fast(spi_bus_t *s, int fast)
{
    uint32_t cr1 = SPI_CR1(s->base);
    (void)sys_wait_bits(&SPI_SR(s->base), SPI_SR_BSY, 0u, SPI_SPINS);
    SPI_CR1(s->base) = cr1 & ~SPI_CR1_SPE;
    cr1 = (cr1 & ~SPI_CR1_BR(7u)) | SPI_CR1_BR(fast ? s->br_fast : s->br_slow);
    SPI_CR1(s->base) = cr1 | SPI_CR1_SPE;
}

int spi_xfer(spi_bus_t *s, unsigned cs, const uint8_t *tx, uint8_t *rx, size_t n)
{
    if (cs >= s->n_cs) {
        return -1;
    }
    int rc = 0;
    (void)SPI_DR(s->base); /* drop a stale byte */
    gpio_clear(s->cs_port[cs], s->cs_pin[cs]);
    for (size_t i = 0u; i < n; ++i) {
        if (sys_wait_bits(&SPI_SR(s->base), SPI_SR_TXE, SPI_SR_TXE, SPI_SPINS) != 0) {
            rc = -1;
            break;
        }
        SPI_DR(s->base) = tx ? tx[i] : 0u;
        if (sys_wait_bits(&SPI_SR(s->base), SPI_SR_RXNE, SPI_SR_RXNE, SPI_SPINS) != 0) {
            rc = -1;
            break;
        }
        uint8_t b = (uint8_t)SPI_DR(s->base);
        if (rx) {
            rx[i] = b;
        }
    }
    (void)sys_wait_bits(&SPI_SR(s->base), SPI_SR_BSY, 0u, SPI_SPINS);
    gpio_set(s->cs_port[cs], s->cs_pin[cs]);
    if (rc != 0) {
        s->errors++;
    }
    return rc;
}
