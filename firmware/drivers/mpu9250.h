/* mpu9250.h - InvenSense MPU-9250 (accel + gyro + temperature) with its AK8963 magnetometer behind the MPU's own
 * I2C master, over SPI. Written from the MPU-9250 Register Map rev 1.6 and the AK8963 datasheet.
 *
 * Portable (firmware/drivers): the driver talks to the chip only through mpu_bus_t (one SPI bus, a chip-select index
 * per sensor, a delay) and learns of new data through mpu_on_drdy() (the INT line), so the same code runs on the
 * STM32F4-Discovery (SPI2, EXTI) and in the host twin's simulated unit (firmware/ports/twin/twin_sim.c), both against
 * real registers: the board's chips, or the register-level fake (fake_mpu9250.c). A port's sensors_read() is
 * mpu_array_poll(). Nothing waits unboundedly: every status poll has a retry limit, a sensor that does not answer
 * is reported in its status bits and skipped, a sensor whose data-ready stops is no longer waited for. */
#ifndef PN_MPU9250_H
#define PN_MPU9250_H

#include <stddef.h>
#include <stdint.h>

#include "port.h"

/* ---- MPU-9250 registers ---- */
#define MPU_REG_SMPLRT_DIV         0x19u
#define MPU_REG_CONFIG             0x1Au
#define MPU_REG_GYRO_CONFIG        0x1Bu
#define MPU_REG_ACCEL_CONFIG       0x1Cu
#define MPU_REG_ACCEL_CONFIG2      0x1Du
#define MPU_REG_I2C_MST_CTRL       0x24u
#define MPU_REG_I2C_SLV0_ADDR      0x25u
#define MPU_REG_I2C_SLV0_REG       0x26u
#define MPU_REG_I2C_SLV0_CTRL      0x27u
#define MPU_REG_I2C_MST_STATUS     0x36u
#define MPU_REG_INT_PIN_CFG        0x37u
#define MPU_REG_INT_ENABLE         0x38u
#define MPU_REG_INT_STATUS         0x3Au
#define MPU_REG_ACCEL_XOUT_H       0x3Bu
#define MPU_REG_TEMP_OUT_H         0x41u
#define MPU_REG_GYRO_XOUT_H        0x43u
#define MPU_REG_EXT_SENS_DATA_00   0x49u
#define MPU_REG_I2C_SLV0_DO        0x63u
#define MPU_REG_I2C_MST_DELAY_CTRL 0x67u
#define MPU_REG_USER_CTRL          0x6Au
#define MPU_REG_PWR_MGMT_1         0x6Bu
#define MPU_REG_PWR_MGMT_2         0x6Cu
#define MPU_REG_WHO_AM_I           0x75u

#define MPU_SPI_READ         0x80u   /* address byte bit 7: 1 = read */
#define MPU_WHO_AM_I_9250    0x71u
#define MPU_WHO_AM_I_9255    0x73u
#define MPU_PWR1_H_RESET     0x80u
#define MPU_PWR1_SLEEP       0x40u
#define MPU_PWR1_CLK_AUTO    0x01u   /* PLL when ready, else internal oscillator */
#define MPU_USER_I2C_MST_EN  0x20u
#define MPU_USER_I2C_IF_DIS  0x10u   /* SPI only: disable the chip's I2C slave interface */
#define MPU_USER_I2C_MST_RST 0x02u
#define MPU_I2C_MST_400KHZ   0x0Du
#define MPU_I2C_SLV_EN       0x80u
#define MPU_I2C_SLV0_NACK    0x01u
#define MPU_INT_ANYRD_2CLEAR 0x10u
#define MPU_INT_RAW_RDY      0x01u

/* ---- AK8963 (I2C address 0x0C on the MPU's auxiliary bus) ---- */
#define AK_I2C_ADDR        0x0Cu
#define AK_REG_WIA         0x00u   /* 0x48 */
#define AK_REG_ST1         0x02u   /* bit0 DRDY, bit1 DOR */
#define AK_REG_HXL         0x03u   /* X, Y, Z little-endian int16 */
#define AK_REG_ST2         0x09u   /* bit3 HOFL (overflow); reading ST2 ends a read cycle */
#define AK_REG_CNTL1       0x0Au   /* bit4 BIT (1 = 16-bit), MODE[3:0] */
#define AK_REG_CNTL2       0x0Bu   /* bit0 SRST */
#define AK_REG_ASAX        0x10u   /* fuse-ROM sensitivity adjustment X, Y, Z */
#define AK_WIA_VALUE       0x48u
#define AK_ST1_DRDY        0x01u
#define AK_ST2_HOFL        0x08u
#define AK_MODE_POWER_DOWN 0x00u
#define AK_MODE_CONT_100HZ 0x06u
#define AK_MODE_FUSE_ROM   0x0Fu
#define AK_CNTL1_16BIT     0x10u

/* ---- driver ---- */

/* SPI bus as the driver sees it. xfer clocks n bytes out of tx and into rx (rx may be NULL) with chip select `cs`
 * low for the whole transfer; returns 0, or < 0 on a bus error (timeout). delay_us busy-waits (init only).
 * set_fast (OPTIONAL) switches between <= 1 MHz (register writes, required by the chip) and the fast read clock. */
typedef struct {
    void *ctx;
    int (*xfer)(void *ctx, unsigned cs, const uint8_t *tx, uint8_t *rx, size_t n);
    void (*delay_us)(void *ctx, uint32_t us);
    void (*set_fast)(void *ctx, int fast);
} mpu_bus_t;

typedef struct {
    uint8_t accel_fs;   /* 0..3 = +-2, 4, 8, 16 g */
    uint8_t gyro_fs;    /* 0..3 = +-250, 500, 1000, 2000 deg/s */
    uint8_t gyro_dlpf;  /* CONFIG.DLPF_CFG 1..6 (internal rate 1 kHz); 1 = 184 Hz bandwidth */
    uint8_t accel_dlpf; /* ACCEL_CONFIG2.A_DLPF_CFG 0..7; 1 = 218 Hz bandwidth */
    uint16_t rate_hz;   /* 4..1000, must divide 1000: SMPLRT_DIV = 1000 / rate - 1 */
    uint8_t use_mag;    /* read the AK8963 through the I2C master */
} mpu_cfg_t;

/* Per-sensor status bits (beyond the PN_SENS_* bits the core understands). */
#define MPU_ST_MISSING      0x001u  /* WHO_AM_I wrong or no answer: sensor skipped */
#define MPU_ST_SATURATED    0x002u  /* an accelerometer channel at full scale in the last sample */
#define MPU_ST_STALE        0x004u  /* INT_STATUS said no new data */
#define MPU_ST_BUS_ERROR    0x008u  /* SPI transfer failed or returned an impossible pattern */
#define MPU_ST_CONFIG_FAIL  0x010u  /* configuration read-back mismatch */
#define MPU_ST_MAG_MISSING  0x020u  /* AK8963 did not answer on the I2C master */
#define MPU_ST_MAG_OVERFLOW 0x040u /* AK8963 HOFL: field beyond the measurement range (latched until a good one) */
#define MPU_ST_GYRO_SAT     0x080u  /* a gyroscope channel at full scale in the last sample */
#define MPU_ST_NO_DRDY      0x100u  /* read without its data-ready (late read, or no longer waited for) */
#define MPU_ST_STUCK        0x200u  /* data frozen: no new data or identical accel+gyro for MPU_STUCK_LIMIT reads */

#define MPU_FAIL_LIMIT      3u         /* consecutive failed reads before a sensor is declared missing */
#define MPU_DRDY_MISS_LIMIT 3u    /* consecutive late reads without its data-ready: the array stops waiting for it */
/* Consecutive reads with no new data, or with accel+gyro bytes identical to the previous read, before the data is
 * called frozen. A working MPU-9250 does not repeat all six 16-bit channels 8 times: its noise is >= 1 count rms on
 * every axis (at +-16 g, 300 ug/sqrt(Hz) x sqrt(500 Hz) = 6.7 mg = 1.4 counts; the gyro at +-2000 deg/s 3.6). */
#define MPU_STUCK_LIMIT 8u

typedef struct {
    unsigned cs;              /* chip-select index on the bus */
    uint16_t status;          /* MPU_ST_* of the sensor (missing, config, mag missing: from bring-up) */
    uint16_t seen;            /* every MPU_ST_* bit since bring-up (latched) */
    uint16_t last;            /* MPU_ST_* of the latest sample */
    uint8_t who_am_i;
    uint8_t asa[3];           /* AK8963 fuse-ROM values */
    float mag_adj[3];         /* (ASA - 128) / 256 + 1, applied to the raw mag counts */
    volatile uint8_t drdy;    /* set by mpu_on_drdy() from the data-ready EXTI interrupt */
    uint8_t fails;            /* consecutive failed reads */
    uint8_t drdy_miss;        /* consecutive late reads without data-ready (>= MPU_DRDY_MISS_LIMIT: not waited for) */
    uint8_t stale_run, same_run;  /* consecutive reads without new data / with identical accel+gyro bytes */
    uint8_t mag_hofl;         /* the latest AK8963 measurement overflowed */
    uint8_t mag_fresh;        /* a new AK8963 sample arrived since the array last reported one */
    uint8_t prev[12];         /* accel + gyro bytes of the previous read */
    int16_t mag_last[3];      /* latest magnetometer sample (accel axes, adjusted counts) */
    uint32_t reads, bus_errors, stale, mag_samples, late_reads, stuck_reads, mag_overflows;
} mpu_dev_t;

typedef struct {
    int16_t acc[3];  /* sensor axes, counts */
    int16_t gyr[3];
    int16_t temp;
    int16_t mag[3];  /* remapped into the accel/gyro axes, sensitivity-adjusted counts (0.15 uT each) */
    uint8_t mag_valid;
    uint16_t status; /* MPU_ST_* for this sample */
} mpu_sample_t;

void mpu_cfg_default(mpu_cfg_t *cfg);            /* +-16 g, +-2000 deg/s, DLPF 1, 1 kHz, magnetometer on */
int mpu_cfg_check(const mpu_cfg_t *cfg);         /* 0 = valid, < 0 = out of range */
float mpu_acc_lsb(const mpu_cfg_t *cfg);         /* m/s^2 per count */
float mpu_gyr_lsb(const mpu_cfg_t *cfg);         /* rad/s per count */
#define MPU_MAG_LSB_UT 0.15f                     /* AK8963 16-bit output */
float mpu_temp_c(int16_t counts);                /* deg C: counts / 333.87 + 21 */

/* Probe, reset, wake and configure one sensor (and its AK8963). Returns its status bits: 0 = fully working,
 * MPU_ST_MISSING = absent (skipped from then on), MPU_ST_MAG_MISSING = accel/gyro fine, magnetometer absent. */
uint16_t mpu_init(mpu_dev_t *d, const mpu_bus_t *bus, unsigned cs, const mpu_cfg_t *cfg);

/* One burst read (INT_STATUS, accel, temperature, gyro, AK8963 ST1..ST2) = 23 bytes. Returns 0 with *out filled,
 * or < 0 when the sensor is missing / the read failed (out->status says why). Clears d->drdy. Flags STALE when
 * INT_STATUS has no new data, STUCK when the data has been frozen for MPU_STUCK_LIMIT reads, MAG_OVERFLOW while
 * the AK8963's latest measurement overflowed. */
int mpu_read(mpu_dev_t *d, const mpu_bus_t *bus, mpu_sample_t *out);

/* From the data-ready interrupt of this sensor. */
static inline void mpu_on_drdy(mpu_dev_t *d) { d->drdy = 1u; }

/* ---- the four-sensor array on one bus ---- */
typedef struct {
    mpu_bus_t bus;
    mpu_cfg_t cfg;
    uint8_t n;
    uint8_t started;               /* mpu_array_poll has run (last_us is set) */
    mpu_dev_t dev[PN_MAX_SENSORS];
    uint32_t mag_div, mag_count;   /* report magnetometer every mag_div samples (<= 100 Hz) */
    uint64_t last_us, period_us;   /* time of the last sample read by mpu_array_poll, nominal sample period */
} mpu_array_t;

/* Initialise n sensors on chip selects 0..n-1. Returns the number of sensors found (0..n). */
unsigned mpu_array_init(mpu_array_t *a, const mpu_bus_t *bus, const mpu_cfg_t *cfg, unsigned n);
/* 1 when every present sensor that is waited for has signalled data-ready (or none is waited for: pace by time). A
 * sensor missing MPU_DRDY_MISS_LIMIT data-ready pulses in a row is no longer waited for until it pulses again. */
int mpu_array_ready(const mpu_array_t *a);
/* Number of sensors not (yet) declared missing. */
unsigned mpu_array_present(const mpu_array_t *a);
/* Read all sensors into one four-sensor sample with the protocol's per-sensor status flags (PROTO_SENSOR_STATUS_*:
 * missing, accel_sat, gyro_sat, stale, bus_error, mag_overflow); missing sensors have zero counts.
 * Returns 1 (always produces a sample; status bits carry failures). */
int mpu_array_read(mpu_array_t *a, uint64_t t_us, pn_raw_sample_t *out);
/* A port's sensors_read(): the next sample once every waited-for sensor signalled data-ready; a sensor whose
 * data-ready is late must not stop the others, so 1.5 periods after the last sample the array is read anyway (the
 * late ones flagged no_drdy, their data stale or stuck). With no sensor to wait for, samples come at the nominal
 * rate (all flagged), not as a flood. Returns 1 with *out filled, 0 = not yet. */
int mpu_array_poll(mpu_array_t *a, uint64_t now_us, pn_raw_sample_t *out);
/* Scaling, rate, and per sensor WHO_AM_I, state and latched flags (protocol sensor_status flags). */
void mpu_array_info(const mpu_array_t *a, pn_sensor_info_t *out);

#endif /* PN_MPU9250_H */
