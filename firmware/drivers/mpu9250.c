/* mpu9250.c - MPU-9250 + AK8963 driver over SPI (see mpu9250.h); portable: the disco board and the twin build it. */
#include "mpu9250.h"

#include <string.h>

#include "proto_gen.h"

#define MPU_RESET_US 100000u  /* register map: wait 100 ms after H_RESET */
#define MPU_WAKE_US  10000u
#define AK_STEP_US   2000u    /* two I2C-master cycles: mag_init runs the master at the internal 1 kHz */

void mpu_cfg_default(mpu_cfg_t *cfg)
{
    cfg->accel_fs = 3u;
    cfg->gyro_fs = 3u;
    cfg->gyro_dlpf = 1u;
    cfg->accel_dlpf = 1u;
    cfg->rate_hz = 1000u;
    cfg->use_mag = 1u;
}

int mpu_cfg_check(const mpu_cfg_t *cfg)
{
    if (cfg->accel_fs > 3u || cfg->gyro_fs > 3u || cfg->accel_dlpf > 7u) {
        return -1;
    }
    if (cfg->gyro_dlpf < 1u || cfg->gyro_dlpf > 6u) {
        return -1; /* 0 and 7 switch the internal rate to 8 kHz and the divider no longer means what we say */
    }
    if (cfg->rate_hz < 4u || cfg->rate_hz > 1000u || 1000u % cfg->rate_hz != 0u) {
        return -1;
    }
    return 0;
}

float mpu_acc_lsb(const mpu_cfg_t *cfg) { return 9.80665f * (float)(2u << cfg->accel_fs) / 32768.0f; }

float mpu_gyr_lsb(const mpu_cfg_t *cfg)
{
    return (float)(250u << cfg->gyro_fs) / 32768.0f * (3.14159265358979f / 180.0f);
}

float mpu_temp_c(int16_t counts) { return (float)counts / 333.87f + 21.0f; }

static int wr(const mpu_bus_t *bus, unsigned cs, uint8_t reg, uint8_t val)
{
    uint8_t tx[2] = {reg, val};
    return bus->xfer(bus->ctx, cs, tx, NULL, 2u);
}

static int rd(const mpu_bus_t *bus, unsigned cs, uint8_t reg, uint8_t *buf, size_t n)
{
    uint8_t tx[32];
    uint8_t rx[32];
    if (n + 1u > sizeof tx) {
        return -1;
    }
    memset(tx, 0, n + 1u);
    tx[0] = (uint8_t)(reg | MPU_SPI_READ);
    int rc = bus->xfer(bus->ctx, cs, tx, rx, n + 1u);
    if (rc < 0) {
        return rc;
    }
    memcpy(buf, rx + 1, n);
    return 0;
}

static int rd1(const mpu_bus_t *bus, unsigned cs, uint8_t reg, uint8_t *val) { return rd(bus, cs, reg, val, 1u); }

/* Write one AK8963 register through I2C slave 0, check for a NACK. */
static int ak_write(const mpu_bus_t *bus, unsigned cs, uint8_t reg, uint8_t val)
{
    uint8_t st = 0u;
    if (wr(bus, cs, MPU_REG_I2C_SLV0_ADDR, AK_I2C_ADDR) || wr(bus, cs, MPU_REG_I2C_SLV0_REG, reg) ||
        wr(bus, cs, MPU_REG_I2C_SLV0_DO, val) || wr(bus, cs, MPU_REG_I2C_SLV0_CTRL, MPU_I2C_SLV_EN | 1u)) {
        return -1;
    }
    bus->delay_us(bus->ctx, AK_STEP_US);
    (void)wr(bus, cs, MPU_REG_I2C_SLV0_CTRL, 0u);
    if (rd1(bus, cs, MPU_REG_I2C_MST_STATUS, &st) || (st & MPU_I2C_SLV0_NACK)) {
        return -1;
    }
    return 0;
}

/* Read n AK8963 registers through I2C slave 0 into EXT_SENS_DATA, then over SPI. */
static int ak_read(const mpu_bus_t *bus, unsigned cs, uint8_t reg, uint8_t *buf, size_t n)
{
    uint8_t st = 0u;
    if (wr(bus, cs, MPU_REG_I2C_SLV0_ADDR, (uint8_t)(AK_I2C_ADDR | 0x80u)) || wr(bus, cs, MPU_REG_I2C_SLV0_REG, reg) ||
        wr(bus, cs, MPU_REG_I2C_SLV0_CTRL, (uint8_t)(MPU_I2C_SLV_EN | (n & 0x0Fu)))) {
        return -1;
    }
    bus->delay_us(bus->ctx, AK_STEP_US);
    (void)wr(bus, cs, MPU_REG_I2C_SLV0_CTRL, 0u);
    if (rd1(bus, cs, MPU_REG_I2C_MST_STATUS, &st) || (st & MPU_I2C_SLV0_NACK)) {
        return -1;
    }
    return rd(bus, cs, MPU_REG_EXT_SENS_DATA_00, buf, n);
}

static uint16_t mag_init(mpu_dev_t *d, const mpu_bus_t *bus, unsigned cs)
{
    uint8_t wia = 0u;
    uint8_t asa[3];
    if (ak_write(bus, cs, AK_REG_CNTL2, 0x01u) != 0) { /* soft reset */
        return MPU_ST_MAG_MISSING;
    }
    bus->delay_us(bus->ctx, AK_STEP_US);
    if (ak_read(bus, cs, AK_REG_WIA, &wia, 1u) != 0 || wia != AK_WIA_VALUE) {
        return MPU_ST_MAG_MISSING;
    }
    /* Fuse ROM: sensitivity adjustment, readable only in fuse-ROM mode (power down in between, datasheet 6.3). */
    if (ak_write(bus, cs, AK_REG_CNTL1, AK_MODE_POWER_DOWN) || ak_write(bus, cs, AK_REG_CNTL1, AK_MODE_FUSE_ROM) ||
        ak_read(bus, cs, AK_REG_ASAX, asa, 3u) || ak_write(bus, cs, AK_REG_CNTL1, AK_MODE_POWER_DOWN) ||
        ak_write(bus, cs, AK_REG_CNTL1, AK_CNTL1_16BIT | AK_MODE_CONT_100HZ)) {
        return MPU_ST_MAG_MISSING;
    }
    for (unsigned i = 0u; i < 3u; ++i) {
        d->asa[i] = asa[i];
        d->mag_adj[i] = ((float)asa[i] - 128.0f) / 256.0f + 1.0f; /* H_adj = H * ((ASA-128)*0.5/128 + 1) */
    }
    /* From now on slave 0 reads ST1..ST2 (8 bytes) every sample into EXT_SENS_DATA_00..07. */
    if (wr(bus, cs, MPU_REG_I2C_SLV0_ADDR, (uint8_t)(AK_I2C_ADDR | 0x80u)) ||
        wr(bus, cs, MPU_REG_I2C_SLV0_REG, AK_REG_ST1) || wr(bus, cs, MPU_REG_I2C_SLV0_CTRL, MPU_I2C_SLV_EN | 8u)) {
        return MPU_ST_MAG_MISSING;
    }
    return 0u;
}

uint16_t mpu_init(mpu_dev_t *d, const mpu_bus_t *bus, unsigned cs, const mpu_cfg_t *cfg)
{
    memset(d, 0, sizeof *d);
    d->cs = cs;
    d->mag_adj[0] = d->mag_adj[1] = d->mag_adj[2] = 1.0f;
    if (mpu_cfg_check(cfg) != 0) {
        d->status = d->seen = MPU_ST_CONFIG_FAIL | MPU_ST_MISSING;
        return d->status;
    }
    if (bus->set_fast) {
        bus->set_fast(bus->ctx, 0);
    }
    uint8_t who = 0u;
    for (unsigned tries = 0u; tries < 3u; ++tries) {
        if (rd1(bus, cs, MPU_REG_WHO_AM_I, &who) == 0 && (who == MPU_WHO_AM_I_9250 || who == MPU_WHO_AM_I_9255)) {
            break;
        }
        bus->delay_us(bus->ctx, 1000u);
    }
    d->who_am_i = who;
    if (who != MPU_WHO_AM_I_9250 && who != MPU_WHO_AM_I_9255) {
        d->status = d->seen = MPU_ST_MISSING;
        return d->status;
    }
    uint16_t status = 0u;
    if (wr(bus, cs, MPU_REG_PWR_MGMT_1, MPU_PWR1_H_RESET)) {
        status |= MPU_ST_BUS_ERROR;
    }
    bus->delay_us(bus->ctx, MPU_RESET_US);
    /* Wake (SLEEP = 0) with the auto-selected PLL clock, all axes on, SPI only + I2C master on. */
    uint8_t pwr = 0xFFu;
    if (wr(bus, cs, MPU_REG_PWR_MGMT_1, MPU_PWR1_CLK_AUTO) || wr(bus, cs, MPU_REG_PWR_MGMT_2, 0u)) {
        status |= MPU_ST_BUS_ERROR;
    }
    bus->delay_us(bus->ctx, MPU_WAKE_US);
    if (rd1(bus, cs, MPU_REG_PWR_MGMT_1, &pwr) || (pwr & (MPU_PWR1_SLEEP | MPU_PWR1_H_RESET))) {
        status |= MPU_ST_CONFIG_FAIL;
    }
    const uint8_t div = (uint8_t)(1000u / cfg->rate_hz - 1u);
    const uint8_t want[][2] = {
        {MPU_REG_USER_CTRL, (uint8_t)(MPU_USER_I2C_IF_DIS | (cfg->use_mag ? MPU_USER_I2C_MST_EN : 0u))},
        {MPU_REG_CONFIG, cfg->gyro_dlpf},
        {MPU_REG_GYRO_CONFIG, (uint8_t)(cfg->gyro_fs << 3)},              /* FCHOICE_B = 00: DLPF in use */
        {MPU_REG_ACCEL_CONFIG, (uint8_t)(cfg->accel_fs << 3)},
        {MPU_REG_ACCEL_CONFIG2, cfg->accel_dlpf},                         /* ACCEL_FCHOICE_B = 0 */
        {MPU_REG_SMPLRT_DIV, div},
        {MPU_REG_I2C_MST_CTRL, MPU_I2C_MST_400KHZ},
        {MPU_REG_INT_PIN_CFG, MPU_INT_ANYRD_2CLEAR},                      /* active high, push-pull, 50 us pulse */
    };
    for (size_t i = 0u; i < sizeof want / sizeof want[0]; ++i) {
        if (wr(bus, cs, want[i][0], want[i][1])) {
            status |= MPU_ST_BUS_ERROR;
        }
    }
    for (size_t i = 0u; i < sizeof want / sizeof want[0]; ++i) {
        uint8_t got = 0u;
        /* USER_CTRL bit I2C_IF_DIS reads back as 0 on some parts: compare the master-enable bit only */
        uint8_t mask = want[i][0] == MPU_REG_USER_CTRL ? MPU_USER_I2C_MST_EN : 0xFFu;
        if (rd1(bus, cs, want[i][0], &got) || ((got ^ want[i][1]) & mask)) {
            status |= MPU_ST_CONFIG_FAIL;
        }
    }
    if (cfg->use_mag) {
        /* slave-0 transactions happen once per sample: run at 1 kHz while talking to the AK8963 */
        (void)wr(bus, cs, MPU_REG_SMPLRT_DIV, 0u);
        status |= mag_init(d, bus, cs);
        if (wr(bus, cs, MPU_REG_SMPLRT_DIV, div)) {
            status |= MPU_ST_BUS_ERROR;
        }
    } else {
        status |= MPU_ST_MAG_MISSING;
    }
    if (wr(bus, cs, MPU_REG_INT_ENABLE, MPU_INT_RAW_RDY)) {
        status |= MPU_ST_BUS_ERROR;
    }
    if (status & (MPU_ST_BUS_ERROR | MPU_ST_CONFIG_FAIL)) {
        status |= MPU_ST_MISSING; /* a sensor we could not configure is not trusted */
    }
    if (bus->set_fast) {
        bus->set_fast(bus->ctx, 1);
    }
    d->status = d->seen = status;
    return status;
}

static int16_t be16(const uint8_t *p) { return (int16_t)(uint16_t)(((uint16_t)p[0] << 8) | p[1]); }
static int16_t le16(const uint8_t *p) { return (int16_t)(uint16_t)(((uint16_t)p[1] << 8) | p[0]); }

static int16_t sat16(float v)
{
    if (v >= 32767.0f) {
        return 32767;
    }
    if (v <= -32768.0f) {
        return -32768;
    }
    return (int16_t)(v < 0.0f ? v - 0.5f : v + 0.5f);
}

/* AK8963 part of a burst (ST1, HXL..HZH, ST2): a new measurement into out->mag, or the overflow latched. */
static void read_mag(mpu_dev_t *d, const uint8_t *m, mpu_sample_t *out)
{
    if (m[0] & AK_ST1_DRDY) {
        if (m[7] & AK_ST2_HOFL) {
            d->mag_hofl = 1u;
            d->mag_overflows++;
        } else {
            float h[3];
            for (unsigned i = 0u; i < 3u; ++i) {
                h[i] = (float)le16(&m[1 + 2 * i]) * d->mag_adj[i];
            }
            /* AK8963 axes vs accel/gyro axes (MPU-9250 datasheet fig. "orientation of axes"):
             * x_acc = y_mag, y_acc = x_mag, z_acc = -z_mag */
            out->mag[0] = sat16(h[1]);
            out->mag[1] = sat16(h[0]);
            out->mag[2] = sat16(-h[2]);
            out->mag_valid = 1u;
            d->mag_hofl = 0u;
            d->mag_samples++;
            memcpy(d->mag_last, out->mag, sizeof d->mag_last);
            d->mag_fresh = 1u;
        }
    }
    if (d->mag_hofl) {
        out->status |= MPU_ST_MAG_OVERFLOW; /* until a measurement within range arrives */
    }
}

/* Freshness of a good burst: STALE without new data; STUCK once the data has been frozen (no new data, or the same
 * accel and gyro bytes) for MPU_STUCK_LIMIT reads in a row. */
static uint16_t freshness(mpu_dev_t *d, const uint8_t *b)
{
    uint16_t st = 0u;
    uint8_t cur[12];
    memcpy(cur, &b[1], 6u);
    memcpy(cur + 6, &b[9], 6u);
    int same = memcmp(cur, d->prev, sizeof cur) == 0;
    memcpy(d->prev, cur, sizeof cur);
    if (!(b[0] & MPU_INT_RAW_RDY)) {
        st |= MPU_ST_STALE;
        d->stale++;
        if (d->stale_run < 255u) {
            d->stale_run++;
        }
    } else {
        d->stale_run = 0u;
        if (!same) {
            d->same_run = 0u;
        } else if (d->same_run < 255u) {
            d->same_run++;
        }
    }
    if (d->stale_run >= MPU_STUCK_LIMIT || d->same_run >= MPU_STUCK_LIMIT) {
        st |= MPU_ST_STUCK;
        d->stuck_reads++;
    }
    return st;
}

int mpu_read(mpu_dev_t *d, const mpu_bus_t *bus, mpu_sample_t *out)
{
    memset(out, 0, sizeof *out);
    d->drdy = 0u;
    if (d->status & MPU_ST_MISSING) {
        out->status = MPU_ST_MISSING;
        d->last = out->status;
        return -1;
    }
    uint8_t b[23];
    d->reads++;
    int rc = rd(bus, d->cs, MPU_REG_INT_STATUS, b, sizeof b);
    /* A missing chip leaves MISO floating or pulled: all-ones or all-zeros frames are not data. */
    unsigned ones = 0u, zeros = 0u;
    for (size_t i = 0u; i < sizeof b; ++i) {
        ones += b[i] == 0xFFu;
        zeros += b[i] == 0x00u;
    }
    if (rc < 0 || ones == sizeof b || zeros == sizeof b) {
        d->bus_errors++;
        out->status = MPU_ST_BUS_ERROR;
        if (++d->fails >= MPU_FAIL_LIMIT) {
            d->status |= MPU_ST_MISSING;
            out->status |= MPU_ST_MISSING;
        }
        d->last = out->status;
        d->seen |= out->status;
        return -1;
    }
    d->fails = 0u;
    uint16_t st = freshness(d, b);
    for (unsigned i = 0u; i < 3u; ++i) {
        out->acc[i] = be16(&b[1 + 2 * i]);
        out->gyr[i] = be16(&b[9 + 2 * i]);
        if (out->acc[i] == 32767 || out->acc[i] == -32768) {
            st |= MPU_ST_SATURATED;
        }
        if (out->gyr[i] == 32767 || out->gyr[i] == -32768) {
            st |= MPU_ST_GYRO_SAT;
        }
    }
    out->temp = be16(&b[7]);
    out->status = st;
    if (!(d->status & MPU_ST_MAG_MISSING)) {
        read_mag(d, &b[15], out);
    }
    d->last = out->status;
    d->seen |= out->status;
    return 0;
}

unsigned mpu_array_init(mpu_array_t *a, const mpu_bus_t *bus, const mpu_cfg_t *cfg, unsigned n)
{
    memset(a, 0, sizeof *a);
    a->bus = *bus;
    a->cfg = *cfg;
    a->n = (uint8_t)(n > PN_MAX_SENSORS ? PN_MAX_SENSORS : n);
    a->mag_div = cfg->rate_hz >= 100u ? cfg->rate_hz / 100u : 1u;
    unsigned found = 0u;
    for (unsigned i = 0u; i < a->n; ++i) {
        if (!(mpu_init(&a->dev[i], &a->bus, i, cfg) & MPU_ST_MISSING)) {
            found++;
        }
    }
    return found;
}

/* Waited for by mpu_array_ready: present, and not MPU_DRDY_MISS_LIMIT data-ready pulses behind. */
static int waited_for(const mpu_dev_t *d)
{
    return !(d->status & MPU_ST_MISSING) && d->drdy_miss < MPU_DRDY_MISS_LIMIT;
}

int mpu_array_ready(const mpu_array_t *a)
{
    for (unsigned i = 0u; i < a->n; ++i) {
        if (waited_for(&a->dev[i]) && !a->dev[i].drdy) {
            return 0;
        }
    }
    return 1;
}

unsigned mpu_array_present(const mpu_array_t *a)
{
    unsigned k = 0u;
    for (unsigned i = 0u; i < a->n; ++i) {
        k += !(a->dev[i].status & MPU_ST_MISSING);
    }
    return k;
}

/* Driver status -> the protocol's per-sensor flags (what app.c puts on the wire for live samples). */
static uint8_t to_wire_status(uint16_t st)
{
    static const uint16_t map[][2] = {
        {MPU_ST_MISSING, PROTO_SENSOR_STATUS_MISSING},     {MPU_ST_BUS_ERROR, PROTO_SENSOR_STATUS_BUS_ERROR},
        {MPU_ST_SATURATED, PROTO_SENSOR_STATUS_ACCEL_SAT}, {MPU_ST_GYRO_SAT, PROTO_SENSOR_STATUS_GYRO_SAT},
        {MPU_ST_STALE, PROTO_SENSOR_STATUS_STALE},         {MPU_ST_MAG_OVERFLOW, PROTO_SENSOR_STATUS_MAG_OVERFLOW},
        {MPU_ST_NO_DRDY, PROTO_SENSOR_STATUS_NO_DRDY},     {MPU_ST_STUCK, PROTO_SENSOR_STATUS_STUCK},
    };
    uint8_t s = 0u;
    for (size_t i = 0u; i < sizeof map / sizeof map[0]; ++i) {
        if (st & map[i][0]) {
            s = (uint8_t)(s | map[i][1]);
        }
    }
    return s;
}

int mpu_array_read(mpu_array_t *a, uint64_t t_us, pn_raw_sample_t *out)
{
    memset(out, 0, sizeof *out);
    out->t_us = t_us;
    out->n_sensors = a->n;
    for (unsigned i = 0u; i < a->n; ++i) {
        mpu_dev_t *d = &a->dev[i];
        mpu_sample_t s;
        int had_drdy = d->drdy != 0u;
        (void)mpu_read(d, &a->bus, &s);
        if (!had_drdy && !(s.status & MPU_ST_MISSING)) {
            s.status |= MPU_ST_NO_DRDY; /* read late or not waited for: say so */
            d->last = s.status;
            d->seen |= MPU_ST_NO_DRDY;
        }
        out->status[i] = to_wire_status(s.status);
        memcpy(out->acc[i], s.acc, sizeof s.acc);
        memcpy(out->gyr[i], s.gyr, sizeof s.gyr);
    }
    /* The four AK8963s run free at 100 Hz each; report their latest samples together at <= 100 Hz. */
    if (++a->mag_count >= a->mag_div) {
        a->mag_count = 0u;
        int any = 0;
        for (unsigned i = 0u; i < a->n; ++i) {
            if (!(a->dev[i].status & (MPU_ST_MISSING | MPU_ST_MAG_MISSING))) {
                memcpy(out->mag[i], a->dev[i].mag_last, sizeof out->mag[i]); /* latest, even if not new */
                any |= a->dev[i].mag_fresh;
                a->dev[i].mag_fresh = 0u;
            }
        }
        out->mag_valid = (uint8_t)any;
    }
    return 1;
}

int mpu_array_poll(mpu_array_t *a, uint64_t now_us, pn_raw_sample_t *out)
{
    if (!a->period_us) {
        a->period_us = 1000000u / (a->cfg.rate_hz ? a->cfg.rate_hz : 1000u);
    }
    if (!a->started) {
        a->started = 1u;
        a->last_us = now_us;
    }
    unsigned waited = 0u;
    for (unsigned i = 0u; i < a->n; ++i) {
        waited += (unsigned)waited_for(&a->dev[i]);
    }
    uint64_t dt = now_us >= a->last_us ? now_us - a->last_us : 0u; /* a clock that steps back: no time passed */
    int late = dt >= a->period_us + a->period_us / 2u;
    if (waited == 0u ? dt < a->period_us : (!mpu_array_ready(a) && !late)) {
        return 0;
    }
    for (unsigned i = 0u; i < a->n; ++i) {
        mpu_dev_t *d = &a->dev[i];
        if (d->drdy) {
            d->drdy_miss = 0u; /* pulsing (again): waited for */
        } else if (!(d->status & MPU_ST_MISSING) && late) {
            d->late_reads++;
            if (d->drdy_miss < 255u) {
                d->drdy_miss++;
            }
        }
    }
    a->last_us = now_us;
    return mpu_array_read(a, now_us, out);
}

void mpu_array_info(const mpu_array_t *a, pn_sensor_info_t *out)
{
    memset(out, 0, sizeof *out);
    out->acc_lsb = mpu_acc_lsb(&a->cfg);
    out->gyr_lsb = mpu_gyr_lsb(&a->cfg);
    out->mag_lsb = MPU_MAG_LSB_UT;
    out->rate_hz = a->cfg.rate_hz;
    out->n_sensors = a->n;
    for (unsigned i = 0u; i < a->n && i < PN_MAX_SENSORS; ++i) {
        const mpu_dev_t *d = &a->dev[i];
        out->who_am_i[i] = d->who_am_i;
        out->state[i] = to_wire_status((uint16_t)((d->status & MPU_ST_MISSING) | d->last));
        out->seen[i] = to_wire_status(d->seen);
    }
}
