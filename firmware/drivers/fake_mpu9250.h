/* fake_mpu9250.h - register-level model of up to four MPU-9250s (each with an AK8963 on its I2C master) behind
 * one SPI bus: the driver's host tests and the twin's simulated unit (firmware/ports/twin/twin_sim.c) run the real
 * driver against it. It implements the parts of the register map the driver relies on: SPI read/write with address
 * auto-increment, H_RESET (registers to reset values, no answer for 100 ms), sleep, full-scale ranges and
 * DLPF/divider-dependent sample timing, INT_STATUS and the data-ready pulse, the I2C master's slave 0 doing one
 * transaction per sample, and the AK8963 (WIA, soft reset, fuse ROM readable only in fuse mode, 14/16-bit
 * continuous mode at 100 Hz, DRDY/DOR/HOFL). Time passes only through delay_us / fake_bus_advance, from event to
 * event (a sample, an AK8963 measurement, the end of a reset), so simulated time costs nothing between events.
 *
 * Inputs: physical truth (acc_g, gyr_dps, mag_ut: the tests), or raw counts (raw_input: the twin's bench computes
 * the register values from its error model and sends them over the control channel): accel/gyro counts at the full
 * scales raw_fs says (rescaled to the configured range), temperature counts, and the AK8963's own X/Y/Z register
 * values (its axes, before the fuse-ROM adjustment the driver applies).
 * Faults: a wrong WHO_AM_I, an absent chip (MISO pulled up), a register that ignores writes, data-ready stopped
 * (INT line dead, or the chip stopped sampling), frozen data registers (sampling and INT go on), AK8963 overflow. */
#ifndef PN_FAKE_MPU9250_H
#define PN_FAKE_MPU9250_H

#include <stddef.h>
#include <stdint.h>

#include "mpu9250.h"

#define FAKE_LOG_MAX 512

/* drdy_fault values */
#define FAKE_DRDY_OK       0
#define FAKE_DRDY_INT_DEAD 1  /* the INT line never pulses; the chip samples on (INT_STATUS still says new data) */
#define FAKE_DRDY_STOPPED  2   /* the chip's sample clock stopped: no new data, no INT pulse, INT_STATUS clear */

typedef struct {
    uint8_t reg, val;
    uint64_t t_us;
} fake_write_t;

typedef struct {
    /* configuration of the fake (set by the test / the twin's control channel) */
    int present;             /* 0: nothing on this chip select, MISO reads 0xFF */
    uint8_t who_am_i;        /* 0x71 for an MPU-9250 */
    int mag_present;         /* AK8963 answers on the auxiliary I2C bus */
    uint8_t asa[3];          /* fuse-ROM values */
    int stuck_reg;           /* >= 0: writes to this register are ignored (a failing chip) */
    float acc_g[3];          /* truth in the chip's accel axes (raw_input = 0) */
    float gyr_dps[3];
    float temp_c;
    float mag_ut[3];         /* truth in the ACCEL axes (the fake maps it to AK8963 axes) */
    int mag_overflow;        /* every AK8963 measurement overflows (HOFL) */
    int raw_input;           /* 1: the raw_* counts below are the input */
    int16_t raw_acc[3], raw_gyr[3], raw_temp;
    uint8_t raw_fs;          /* full scales of raw_acc / raw_gyr: accel_fs | gyro_fs << 4 (0..3 each) */
    int16_t raw_mag[3];      /* AK8963 HX, HY, HZ register values (16-bit mode; 14-bit mode: / 4) */
    int drdy_fault;          /* FAKE_DRDY_* */
    int freeze_data;         /* data registers keep their values (a stuck register); sampling and INT go on */
    /* chip state */
    uint8_t regs[128];
    uint8_t ak[0x20];
    uint64_t busy_until_us;  /* after H_RESET the chip does not answer */
    uint64_t next_sample_us, next_mag_us;
    /* observations for the tests */
    fake_write_t log[FAKE_LOG_MAX];
    unsigned n_log;
    unsigned early_access;   /* SPI transfers while still in reset */
    unsigned fast_writes;    /* register writes while the bus ran the fast clock (> 1 MHz: not allowed) */
    unsigned samples, int_pulses, mag_samples, xfers, fuse_reads_ok, burst_reads, reg_writes;
} fake_chip_t;

typedef struct fake_bus {
    fake_chip_t chip[4];
    uint64_t t_us;
    int fast;
    uint64_t total_delay_us;
    void (*on_int)(struct fake_bus *bus, unsigned cs); /* data-ready pulse (wire it to mpu_on_drdy) */
    void *user;
} fake_bus_t;

/* All four chips present and healthy, neutral truth. */
void fake_bus_init(fake_bus_t *fb);
/* Power-cycle one chip: registers and AK8963 to their reset values, asleep; its configuration, inputs and faults
 * are kept (the twin's POWER message), the observation counters and the write log cleared. */
void fake_chip_power_on(fake_bus_t *fb, unsigned cs);
/* The driver-facing bus (xfer, delay_us, set_fast) on this fake. */
mpu_bus_t fake_bus_port(fake_bus_t *fb);
/* Let time pass: samples, data-ready pulses and AK8963 measurements happen. */
void fake_bus_advance(fake_bus_t *fb, uint64_t us);
/* Last value written to `reg` of chip cs (-1 if never written). */
int fake_last_write(const fake_chip_t *c, uint8_t reg);

#endif
