/* spi.h - SPI master, 8-bit frames, mode 3 (CPOL = 1, CPHA = 1: what the MPU-9250 expects), software chip
 * selects on GPIO pins. Transfers are polled with bounded waits (a few microseconds per byte); a stuck flag gives
 * an error, never a hang. */
#ifndef PN_STM32_SPI_H
#define PN_STM32_SPI_H

#include <stddef.h>
#include <stdint.h>

#define SPI_MAX_CS 4u

typedef struct {
    uint32_t base;                  /* SPI2_BASE */
    uint32_t cs_port[SPI_MAX_CS];   /* GPIO port index of each chip select */
    uint32_t cs_pin[SPI_MAX_CS];
    unsigned n_cs;
    uint32_t br_slow, br_fast;      /* CR1.BR codes: f_pclk / 2^(BR+1) */
    uint32_t errors;
} spi_bus_t;

/* Configure the peripheral (clock and pins already enabled by the board); all chip selects high. */
void spi_init(spi_bus_t *s);
int spi_xfer(spi_bus_t *s, unsigned cs, const uint8_t *tx, uint8_t *rx, size_t n);
void spi_set_fast(spi_bus_t *s, int fast);

#endif
