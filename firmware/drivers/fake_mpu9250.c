/* fake_mpu9250.c - register-level MPU-9250 + AK8963 model (see fake_mpu9250.h). */
#include "fake_mpu9250.h"

#include <math.h>
#include <string.h>

#define NEVER UINT64_MAX

static void chip_reset_regs(fake_chip_t *c)
{
    memset(c->regs, 0, sizeof c->regs);
    c->regs[MPU_REG_PWR_MGMT_1] = 0x01u;   /* reset values per the register map */
    c->regs[MPU_REG_WHO_AM_I] = c->who_am_i;
}

static void ak_reset(fake_chip_t *c)
{
    memset(c->ak, 0, sizeof c->ak);
    c->ak[AK_REG_WIA] = AK_WIA_VALUE;
}

void fake_chip_power_on(fake_bus_t *fb, unsigned cs)
{
    if (cs >= 4u) {
        return;
    }
    fake_chip_t *c = &fb->chip[cs];
    chip_reset_regs(c);
    c->regs[MPU_REG_PWR_MGMT_1] = 0x41u; /* asleep: the driver must wake it */
    ak_reset(c);
    c->busy_until_us = 0u;
    c->next_sample_us = c->next_mag_us = 0u;
    c->n_log = 0u;
    c->early_access = c->fast_writes = 0u;
    c->samples = c->int_pulses = c->mag_samples = c->xfers = c->fuse_reads_ok = c->burst_reads = c->reg_writes = 0u;
}

void fake_bus_init(fake_bus_t *fb)
{
    memset(fb, 0, sizeof *fb);
    for (unsigned i = 0; i < 4; ++i) {
        fake_chip_t *c = &fb->chip[i];
        c->present = 1;
        c->who_am_i = MPU_WHO_AM_I_9250;
        c->mag_present = 1;
        c->asa[0] = c->asa[1] = c->asa[2] = 128u;
        c->stuck_reg = -1;
        c->acc_g[2] = 1.0f;
        c->temp_c = 25.0f;
        c->raw_fs = 0x33u;
        fake_chip_power_on(fb, i); /* left asleep by whoever ran before: the driver must wake it */
    }
}

static int16_t sat(double v)
{
    if (v > 32767.0) {
        return 32767;
    }
    if (v < -32768.0) {
        return -32768;
    }
    return (int16_t)lrint(v);
}

static uint64_t sample_period_us(const fake_chip_t *c)
{
    unsigned dlpf = c->regs[MPU_REG_CONFIG] & 7u;
    unsigned fchoice_b = c->regs[MPU_REG_GYRO_CONFIG] & 3u;
    uint64_t div = 1u + c->regs[MPU_REG_SMPLRT_DIV];
    if (fchoice_b || dlpf == 0u || dlpf == 7u) {
        return 125u; /* 8 kHz internal rate, the divider does not apply (rounded to us) */
    }
    return 1000u * div;
}

static uint8_t ak_read_reg(fake_chip_t *c, uint8_t r)
{
    if (r >= AK_REG_ASAX && r <= AK_REG_ASAX + 2u) {
        if ((c->ak[AK_REG_CNTL1] & 0x0Fu) == AK_MODE_FUSE_ROM) {
            c->fuse_reads_ok++;
            return c->asa[r - AK_REG_ASAX];
        }
        return 0u; /* the fuse ROM is not readable outside fuse-ROM mode */
    }
    if (r >= sizeof c->ak) {
        return 0u;
    }
    uint8_t v = c->ak[r];
    if (r == AK_REG_ST2) { /* end of a read cycle: data can be replaced again */
        c->ak[AK_REG_ST1] = 0u;
    }
    return v;
}

static void ak_write_reg(fake_chip_t *c, uint8_t r, uint8_t v)
{
    if (r == AK_REG_CNTL2 && (v & 1u)) {
        ak_reset(c);
        return;
    }
    if (r == AK_REG_CNTL1) {
        c->ak[AK_REG_CNTL1] = v;
    }
}

static void ak_measure(fake_chip_t *c)
{
    int bit16 = (c->ak[AK_REG_CNTL1] & AK_CNTL1_16BIT) != 0;
    double lsb = bit16 ? 0.15 : 0.6;
    int over = c->mag_overflow;
    /* accel axes -> AK8963 axes: x_ak = y_acc, y_ak = x_acc, z_ak = -z_acc */
    double h[3] = {(double)c->mag_ut[1], (double)c->mag_ut[0], -(double)c->mag_ut[2]};
    for (unsigned i = 0; i < 3; ++i) {
        double adj = ((double)c->asa[i] - 128.0) / 256.0 + 1.0;
        double v = c->raw_input ? (double)c->raw_mag[i] / (bit16 ? 1.0 : 4.0) : h[i] / (lsb * adj);
        over |= fabs(v) > (bit16 ? 32760.0 : 8190.0); /* beyond +-4912 uT: the AK8963 flags HOFL */
        int16_t raw = sat(v);
        c->ak[AK_REG_HXL + 2 * i] = (uint8_t)((uint16_t)raw & 0xFFu);
        c->ak[AK_REG_HXL + 2 * i + 1] = (uint8_t)((uint16_t)raw >> 8);
    }
    c->ak[AK_REG_ST1] = (uint8_t)(AK_ST1_DRDY | ((c->ak[AK_REG_ST1] & AK_ST1_DRDY) ? 0x02u : 0u));
    c->ak[AK_REG_ST2] = (uint8_t)((over ? AK_ST2_HOFL : 0u) | (bit16 ? 0x10u : 0u));
    c->mag_samples++;
}

/* One I2C-master slave-0 transaction (happens once per sample). */
static void i2c_master(fake_chip_t *c)
{
    uint8_t ctrl = c->regs[MPU_REG_I2C_SLV0_CTRL];
    if (!(c->regs[MPU_REG_USER_CTRL] & MPU_USER_I2C_MST_EN) || !(ctrl & MPU_I2C_SLV_EN)) {
        return;
    }
    uint8_t addr = c->regs[MPU_REG_I2C_SLV0_ADDR];
    uint8_t reg = c->regs[MPU_REG_I2C_SLV0_REG];
    if ((addr & 0x7Fu) != AK_I2C_ADDR || !c->mag_present) {
        c->regs[MPU_REG_I2C_MST_STATUS] |= MPU_I2C_SLV0_NACK;
        return;
    }
    if (addr & 0x80u) {
        for (unsigned k = 0; k < (ctrl & 0x0Fu); ++k) {
            c->regs[MPU_REG_EXT_SENS_DATA_00 + k] = ak_read_reg(c, (uint8_t)(reg + k));
        }
    } else {
        ak_write_reg(c, reg, c->regs[MPU_REG_I2C_SLV0_DO]);
    }
}

static void put_be16(uint8_t *p, int16_t v)
{
    p[0] = (uint8_t)((uint16_t)v >> 8);
    p[1] = (uint8_t)((uint16_t)v & 0xFFu);
}

/* The data registers of one sample: from the raw counts (rescaled from their full scale to the configured one) or
 * from the physical truth. */
static void latch_data(fake_chip_t *c)
{
    unsigned afs = (c->regs[MPU_REG_ACCEL_CONFIG] >> 3) & 3u, gfs = (c->regs[MPU_REG_GYRO_CONFIG] >> 3) & 3u;
    for (unsigned i = 0; i < 3; ++i) {
        int16_t a, g;
        if (c->raw_input) {
            a = sat((double)c->raw_acc[i] * (double)(1u << (c->raw_fs & 3u)) / (double)(1u << afs));
            g = sat((double)c->raw_gyr[i] * (double)(1u << ((c->raw_fs >> 4) & 3u)) / (double)(1u << gfs));
        } else {
            a = sat((double)c->acc_g[i] * 32768.0 / (double)(2u << afs));
            g = sat((double)c->gyr_dps[i] * 32768.0 / (double)(250u << gfs));
        }
        put_be16(&c->regs[MPU_REG_ACCEL_XOUT_H + 2 * i], a);
        put_be16(&c->regs[MPU_REG_GYRO_XOUT_H + 2 * i], g);
    }
    put_be16(&c->regs[MPU_REG_TEMP_OUT_H], c->raw_input ? c->raw_temp : sat(((double)c->temp_c - 21.0) * 333.87));
}

static void chip_sample(fake_bus_t *fb, unsigned cs)
{
    fake_chip_t *c = &fb->chip[cs];
    if (c->drdy_fault == FAKE_DRDY_STOPPED) {
        return; /* no sample: data, INT_STATUS and INT all stay as they are */
    }
    if (!c->freeze_data) {
        latch_data(c);
    }
    i2c_master(c);
    c->regs[MPU_REG_INT_STATUS] |= MPU_INT_RAW_RDY;
    c->samples++;
    if ((c->regs[MPU_REG_INT_ENABLE] & MPU_INT_RAW_RDY) && fb->on_int && c->drdy_fault != FAKE_DRDY_INT_DEAD) {
        c->int_pulses++;
        fb->on_int(fb, cs);
    }
}

static int mag_continuous(const fake_chip_t *c)
{
    return c->mag_present && (c->ak[AK_REG_CNTL1] & 0x0Fu) == AK_MODE_CONT_100HZ;
}

/* The next microsecond after `now` at which chip c does something (NEVER if nothing until a register write). */
static uint64_t chip_next_event(const fake_chip_t *c, uint64_t now)
{
    if (!c->present || (c->regs[MPU_REG_PWR_MGMT_1] & MPU_PWR1_SLEEP)) {
        return NEVER;
    }
    if (now + 1u < c->busy_until_us) {
        return c->busy_until_us;
    }
    uint64_t t = c->next_sample_us == 0u ? now + 1u : c->next_sample_us;
    uint64_t m = NEVER;
    if (mag_continuous(c)) {
        m = c->next_mag_us == 0u ? now + 1u : c->next_mag_us;
    } else if (c->next_mag_us != 0u) {
        m = now + 1u;
    }
    if (m < t) {
        t = m;
    }
    return t > now ? t : now + 1u;
}

/* What chip c does at microsecond fb->t_us (the model's per-microsecond step). */
static void chip_step(fake_bus_t *fb, unsigned cs)
{
    fake_chip_t *c = &fb->chip[cs];
    if (!c->present || fb->t_us < c->busy_until_us || (c->regs[MPU_REG_PWR_MGMT_1] & MPU_PWR1_SLEEP)) {
        return;
    }
    if (c->next_sample_us == 0u) {
        c->next_sample_us = fb->t_us - 1u + sample_period_us(c);
    }
    if (fb->t_us >= c->next_sample_us) {
        chip_sample(fb, cs);
        c->next_sample_us = fb->t_us + sample_period_us(c);
    }
    if (mag_continuous(c)) {
        if (c->next_mag_us == 0u || fb->t_us >= c->next_mag_us) {
            if (c->next_mag_us != 0u) {
                ak_measure(c);
            }
            c->next_mag_us = fb->t_us + 10000u;
        }
    } else {
        c->next_mag_us = 0u;
    }
}

void fake_bus_advance(fake_bus_t *fb, uint64_t us)
{
    uint64_t end = fb->t_us + us;
    while (fb->t_us < end) {
        uint64_t next = end;
        for (unsigned cs = 0; cs < 4; ++cs) {
            uint64_t t = chip_next_event(&fb->chip[cs], fb->t_us);
            if (t < next) {
                next = t;
            }
        }
        fb->t_us = next;
        for (unsigned cs = 0; cs < 4; ++cs) {
            chip_step(fb, cs);
        }
    }
}

static uint8_t reg_read(fake_chip_t *c, uint8_t r)
{
    r &= 0x7Fu;
    uint8_t v = c->regs[r];
    if (r == MPU_REG_INT_STATUS) {
        c->regs[r] = 0u;            /* cleared by reading */
    }
    if (r == MPU_REG_I2C_MST_STATUS) {
        c->regs[r] = 0u;
    }
    return v;
}

static void reg_write(fake_bus_t *fb, fake_chip_t *c, uint8_t r, uint8_t v)
{
    r &= 0x7Fu;
    c->reg_writes++;
    if (c->n_log < FAKE_LOG_MAX) {
        c->log[c->n_log].reg = r;
        c->log[c->n_log].val = v;
        c->log[c->n_log].t_us = fb->t_us;
        c->n_log++;
    }
    if (fb->fast) {
        c->fast_writes++;
    }
    if ((int)r == c->stuck_reg) {
        return;
    }
    if (r == MPU_REG_WHO_AM_I || r == MPU_REG_INT_STATUS) {
        return; /* read-only */
    }
    if (r == MPU_REG_PWR_MGMT_1 && (v & MPU_PWR1_H_RESET)) {
        chip_reset_regs(c);
        c->busy_until_us = fb->t_us + 100000u;
        c->next_sample_us = c->busy_until_us + sample_period_us(c);
        return;
    }
    c->regs[r] = v;
    if (r == MPU_REG_SMPLRT_DIV || r == MPU_REG_CONFIG) {
        c->next_sample_us = fb->t_us + sample_period_us(c);
    }
}

static int fake_xfer(void *ctx, unsigned cs, const uint8_t *tx, uint8_t *rx, size_t n)
{
    fake_bus_t *fb = ctx;
    if (cs >= 4 || n == 0) {
        return -1;
    }
    fake_chip_t *c = &fb->chip[cs];
    uint8_t junk[64];
    if (!rx) {
        if (n > sizeof junk) {
            return -1;
        }
        rx = junk;
    }
    if (!c->present) {
        memset(rx, 0xFF, n); /* MISO pulled up, nobody drives it */
        return 0;
    }
    c->xfers++;
    if (fb->t_us < c->busy_until_us) {
        c->early_access++;
        memset(rx, 0x00, n);
        return 0;
    }
    rx[0] = 0u;
    uint8_t addr = tx[0] & 0x7Fu;
    int read = (tx[0] & MPU_SPI_READ) != 0;
    if (read && addr == MPU_REG_INT_STATUS && n > 2u) {
        c->burst_reads++;
    }
    for (size_t i = 1; i < n; ++i, addr = (uint8_t)((addr + 1u) & 0x7Fu)) {
        if (read) {
            rx[i] = reg_read(c, addr);
        } else {
            reg_write(fb, c, addr, tx[i]);
        }
    }
    return 0;
}

static void fake_delay(void *ctx, uint32_t us)
{
    fake_bus_t *fb = ctx;
    fb->total_delay_us += us;
    fake_bus_advance(fb, us);
}

static void fake_set_fast(void *ctx, int fast) { ((fake_bus_t *)ctx)->fast = fast; }

mpu_bus_t fake_bus_port(fake_bus_t *fb)
{
    mpu_bus_t b = {fb, fake_xfer, fake_delay, fake_set_fast};
    return b;
}

int fake_last_write(const fake_chip_t *c, uint8_t reg)
{
    for (unsigned i = c->n_log; i-- > 0;) {
        if (c->log[i].reg == reg) {
            return c->log[i].val;
        }
    }
    return -1;
}
