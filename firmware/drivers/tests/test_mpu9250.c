/* cmocka: MPU-9250 / AK8963 driver (firmware/drivers) against the register-level fake (fake_mpu9250.c) over the SPI
 * port: bring-up, scaling, timing, the AK8963, and the faults the driver reports (missing, bus errors, data-ready
 * stopped, frozen data, magnetometer overflow). */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "fake_mpu9250.h"
#include "mpu9250.h"
#include "proto_gen.h"

static fake_bus_t fb;
static mpu_bus_t bus;
static mpu_array_t arr;

static void wire_drdy(fake_bus_t *f, unsigned cs)
{
    mpu_array_t *a = f->user;
    if (a && cs < a->n) {
        mpu_on_drdy(&a->dev[cs]);
    }
}

static int setup(void **state)
{
    (void)state;
    fake_bus_init(&fb);
    bus = fake_bus_port(&fb);
    memset(&arr, 0, sizeof arr);
    fb.user = &arr;
    fb.on_int = wire_drdy;
    return 0;
}

static float absf(float x) { return x < 0.0f ? -x : x; }

static void test_who_am_i(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_dev_t d;
    mpu_cfg_default(&cfg);
    assert_int_equal(mpu_init(&d, &bus, 0, &cfg), 0);
    assert_int_equal(d.who_am_i, 0x71);
    fb.chip[1].who_am_i = MPU_WHO_AM_I_9255;
    fb.chip[1].regs[MPU_REG_WHO_AM_I] = MPU_WHO_AM_I_9255;
    assert_int_equal(mpu_init(&d, &bus, 1, &cfg), 0);
    /* an MPU-6050 (0x68) on the bus is not our chip: reported missing, never configured */
    fb.chip[2].regs[MPU_REG_WHO_AM_I] = 0x68;
    unsigned before = fb.chip[2].n_log;
    assert_int_equal(mpu_init(&d, &bus, 2, &cfg) & MPU_ST_MISSING, MPU_ST_MISSING);
    assert_int_equal(fb.chip[2].n_log, before);
}

static void test_reset_and_wake_sequence(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_dev_t d;
    mpu_cfg_default(&cfg);
    fake_chip_t *c = &fb.chip[0];
    assert_true(c->regs[MPU_REG_PWR_MGMT_1] & MPU_PWR1_SLEEP); /* starts asleep */
    assert_int_equal(mpu_init(&d, &bus, 0, &cfg), 0);
    /* first write: H_RESET; next write >= 100 ms later wakes it with the auto clock */
    assert_true(c->n_log >= 2);
    assert_int_equal(c->log[0].reg, MPU_REG_PWR_MGMT_1);
    assert_int_equal(c->log[0].val, MPU_PWR1_H_RESET);
    assert_int_equal(c->log[1].reg, MPU_REG_PWR_MGMT_1);
    assert_int_equal(c->log[1].val, MPU_PWR1_CLK_AUTO);
    assert_true(c->log[1].t_us - c->log[0].t_us >= 100000u);
    assert_int_equal(c->early_access, 0);
    assert_int_equal(c->regs[MPU_REG_PWR_MGMT_1] & MPU_PWR1_SLEEP, 0);
    assert_int_equal(c->regs[MPU_REG_PWR_MGMT_2], 0);
    /* SPI only, I2C master on, data-ready interrupt on; all writes at the slow (<= 1 MHz) clock */
    assert_int_equal(c->regs[MPU_REG_USER_CTRL], MPU_USER_I2C_IF_DIS | MPU_USER_I2C_MST_EN);
    assert_int_equal(c->regs[MPU_REG_INT_ENABLE], MPU_INT_RAW_RDY);
    assert_int_equal(c->fast_writes, 0);
    assert_int_equal(fb.fast, 1); /* left on the fast clock for the burst reads */
}

static void test_full_scale_and_dlpf(void **state)
{
    (void)state;
    for (unsigned fs = 0; fs < 4; ++fs) {
        setup(NULL);
        mpu_cfg_t cfg;
        mpu_dev_t d;
        mpu_sample_t s;
        mpu_cfg_default(&cfg);
        cfg.accel_fs = (uint8_t)fs;
        cfg.gyro_fs = (uint8_t)(3u - fs);
        cfg.gyro_dlpf = 3;
        cfg.accel_dlpf = 5;
        fb.chip[0].acc_g[0] = 0.5f;
        fb.chip[0].acc_g[2] = -1.0f;
        fb.chip[0].gyr_dps[1] = 123.0f;
        assert_int_equal(mpu_init(&d, &bus, 0, &cfg), 0);
        assert_int_equal(fb.chip[0].regs[MPU_REG_ACCEL_CONFIG], fs << 3);
        assert_int_equal(fb.chip[0].regs[MPU_REG_GYRO_CONFIG], (3u - fs) << 3);
        assert_int_equal(fb.chip[0].regs[MPU_REG_CONFIG], 3);
        assert_int_equal(fb.chip[0].regs[MPU_REG_ACCEL_CONFIG2], 5);
        fake_bus_advance(&fb, 1000);
        assert_int_equal(mpu_read(&d, &bus, &s), 0);
        assert_int_equal(s.acc[0], (int)(8192 >> fs));              /* 0.5 g: 16384 counts/g at +-2 g */
        assert_int_equal(s.acc[2], -(int)(16384 >> fs));            /* -1 g */
        float a0 = (float)s.acc[0] * mpu_acc_lsb(&cfg);
        float w1 = (float)s.gyr[1] * mpu_gyr_lsb(&cfg);
        assert_true(absf(a0 - 0.5f * 9.80665f) < 1e-3f);
        assert_true(absf(w1 - 123.0f * 3.14159265f / 180.0f) < 2e-3f);
    }
}

static void test_sample_rate_divider(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_dev_t d;
    mpu_cfg_default(&cfg);
    cfg.rate_hz = 250;
    assert_int_equal(mpu_init(&d, &bus, 0, &cfg), 0);
    assert_int_equal(fb.chip[0].regs[MPU_REG_SMPLRT_DIV], 3);
    unsigned n0 = fb.chip[0].samples;
    while (fb.chip[0].samples == n0) {
        fake_bus_advance(&fb, 1); /* align to a sample */
    }
    n0 = fb.chip[0].samples;
    fake_bus_advance(&fb, 100000);
    assert_int_equal(fb.chip[0].samples - n0, 25); /* 250 Hz for 100 ms */
    /* rates the 1 kHz internal clock cannot divide to, and the 8 kHz DLPF settings, are refused */
    cfg.rate_hz = 333;
    assert_int_equal(mpu_cfg_check(&cfg), -1);
    cfg.rate_hz = 1000;
    cfg.gyro_dlpf = 0;
    assert_int_equal(mpu_cfg_check(&cfg), -1);
    assert_true(mpu_init(&d, &bus, 1, &cfg) & MPU_ST_MISSING);
}

static void test_burst_read_layout(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_dev_t d;
    mpu_sample_t s;
    mpu_cfg_default(&cfg);
    cfg.accel_fs = 0; /* 16384 / g */
    cfg.gyro_fs = 0;  /* 131.072 / (deg/s) */
    fake_chip_t *c = &fb.chip[0];
    c->acc_g[0] = 0.25f;
    c->acc_g[1] = -0.5f;
    c->acc_g[2] = 0.75f;
    c->gyr_dps[0] = 10.0f;
    c->gyr_dps[1] = -20.0f;
    c->gyr_dps[2] = 30.0f;
    c->temp_c = 36.0f;
    assert_int_equal(mpu_init(&d, &bus, 0, &cfg), 0);
    fake_bus_advance(&fb, 1000);
    unsigned x0 = c->xfers;
    assert_int_equal(mpu_read(&d, &bus, &s), 0);
    assert_int_equal(c->xfers - x0, 1); /* one SPI transaction per sample */
    assert_int_equal(s.acc[0], 4096);
    assert_int_equal(s.acc[1], -8192);
    assert_int_equal(s.acc[2], 12288);
    assert_int_equal(s.gyr[0], 1311);
    assert_int_equal(s.gyr[1], -2621);
    assert_int_equal(s.gyr[2], 3932);
    assert_true(absf(mpu_temp_c(s.temp) - 36.0f) < 0.01f);
    assert_int_equal(s.status, 0);
}

static void test_ak8963_fuse_rom_and_axes(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_dev_t d;
    mpu_sample_t s;
    mpu_cfg_default(&cfg);
    fake_chip_t *c = &fb.chip[0];
    c->asa[0] = 176; /* +18.75 % */
    c->asa[1] = 128; /* 0 */
    c->asa[2] = 64;  /* -25 % */
    c->mag_ut[0] = 20.0f;  /* accel axes */
    c->mag_ut[1] = -5.0f;
    c->mag_ut[2] = 40.0f;
    assert_int_equal(mpu_init(&d, &bus, 0, &cfg), 0);
    assert_true(c->fuse_reads_ok >= 3); /* the ASA bytes were read while the AK8963 was in fuse-ROM mode */
    assert_int_equal(d.asa[0], 176);
    assert_true(absf(d.mag_adj[0] - 1.1875f) < 1e-6f);
    assert_true(absf(d.mag_adj[2] - 0.75f) < 1e-6f);
    /* continuous 100 Hz, 16-bit */
    assert_int_equal(c->ak[AK_REG_CNTL1], AK_CNTL1_16BIT | AK_MODE_CONT_100HZ);
    int got = 0;
    for (int i = 0; i < 30 && !got; ++i) {
        c->acc_g[0] = 0.01f * (float)i; /* a moving chip: identical reads would be called stuck */
        fake_bus_advance(&fb, 1000);
        assert_int_equal(mpu_read(&d, &bus, &s), 0);
        got = s.mag_valid;
    }
    assert_true(got);
    const float want[3] = {20.0f, -5.0f, 40.0f};
    for (unsigned i = 0; i < 3; ++i) {
        /* one raw count is 0.15 uT * adj (<= 0.18 uT) */
        assert_true(absf((float)s.mag[i] * MPU_MAG_LSB_UT - want[i]) <= 0.2f);
    }
    /* the next sample has no new AK8963 data yet (100 Hz vs 1 kHz) */
    fake_bus_advance(&fb, 1000);
    assert_int_equal(mpu_read(&d, &bus, &s), 0);
    assert_int_equal(s.mag_valid, 0);
    /* a saturated magnetometer (HOFL) yields no mag sample and says why */
    c->mag_overflow = 1;
    int over = 0;
    for (int i = 0; i < 30 && !over; ++i) {
        c->acc_g[0] = -0.01f * (float)i;
        fake_bus_advance(&fb, 1000);
        assert_int_equal(mpu_read(&d, &bus, &s), 0);
        over = (s.status & MPU_ST_MAG_OVERFLOW) != 0;
        assert_int_equal(s.mag_valid, 0);
    }
    assert_true(over);
}

static void test_data_ready_and_stale(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 4);
    for (unsigned i = 0; i < 4; ++i) {
        arr.dev[i].drdy = 0;
    }
    assert_false(mpu_array_ready(&arr));
    fake_bus_advance(&fb, 1000);
    assert_true(mpu_array_ready(&arr));
    pn_raw_sample_t s;
    assert_int_equal(mpu_array_read(&arr, 1234, &s), 1);
    assert_false(mpu_array_ready(&arr)); /* reading consumes the data-ready flags */
    assert_int_equal(s.n_sensors, 4);
    assert_int_equal(s.t_us, 1234);
    for (unsigned i = 0; i < 4; ++i) {
        assert_int_equal(s.status[i], 0);
        assert_int_equal(s.acc[i][2], 2048); /* 1 g at +-16 g */
    }
    /* reading again without a new sample: INT_STATUS is clear -> stale, and read without data-ready */
    assert_int_equal(mpu_array_read(&arr, 1235, &s), 1);
    for (unsigned i = 0; i < 4; ++i) {
        assert_int_equal(s.status[i], PROTO_SENSOR_STATUS_STALE | PROTO_SENSOR_STATUS_NO_DRDY);
    }
    pn_sensor_info_t info;
    mpu_array_info(&arr, &info);
    assert_int_equal(info.n_sensors, 4);
    assert_int_equal(info.rate_hz, 1000);
    assert_true(absf(info.acc_lsb - 9.80665f * 16.0f / 32768.0f) < 1e-9f);
}

static void test_saturation(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    fb.chip[3].acc_g[0] = 20.0f; /* heel strike beyond +-16 g */
    fb.chip[2].gyr_dps[1] = -2100.0f; /* spin beyond +-2000 deg/s */
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 4);
    fake_bus_advance(&fb, 1000);
    pn_raw_sample_t s;
    mpu_array_read(&arr, 0, &s);
    assert_int_equal(s.status[3], PROTO_SENSOR_STATUS_ACCEL_SAT);
    assert_int_equal(s.acc[3][0], 32767);
    assert_int_equal(s.status[2], PROTO_SENSOR_STATUS_GYRO_SAT);
    assert_int_equal(s.gyr[2][1], -32768);
    assert_int_equal(s.status[0], 0);
}

static void test_missing_sensor_reported_not_hung(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    fb.chip[2].present = 0;     /* nothing on chip select 2 */
    fb.chip[1].mag_present = 0; /* sensor 1's AK8963 dead */
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 3);
    assert_int_equal(mpu_array_present(&arr), 3);
    assert_true(arr.dev[2].status & MPU_ST_MISSING);
    assert_int_equal(arr.dev[1].status, MPU_ST_MAG_MISSING);
    /* bounded: the whole four-sensor bring-up waits well under a second of (fake) time */
    assert_true(fb.total_delay_us < 1000000u);
    assert_true(mpu_array_ready(&arr) == 0);
    fake_bus_advance(&fb, 1000);
    assert_true(mpu_array_ready(&arr)); /* a missing sensor does not block data-ready */
    pn_raw_sample_t s;
    mpu_array_read(&arr, 0, &s);
    assert_int_equal(s.status[2], PROTO_SENSOR_STATUS_MISSING);
    assert_int_equal(s.acc[2][2], 0);
    assert_int_equal(s.status[1], 0);
    assert_int_equal(s.acc[1][2], 2048);
}

static void test_sensor_failing_at_run_time(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 4);
    fb.chip[1].present = 0; /* connector falls off */
    pn_raw_sample_t s;
    for (unsigned k = 0; k < MPU_FAIL_LIMIT + 2; ++k) {
        fake_bus_advance(&fb, 1000);
        assert_true(mpu_array_ready(&arr) || k < MPU_FAIL_LIMIT);
        mpu_array_read(&arr, k, &s);
        /* bus errors first, declared missing after MPU_FAIL_LIMIT consecutive failures */
        assert_true(s.status[1] & PROTO_SENSOR_STATUS_BUS_ERROR || s.status[1] == PROTO_SENSOR_STATUS_MISSING);
        assert_int_equal((s.status[1] & PROTO_SENSOR_STATUS_MISSING) != 0, k + 1 >= MPU_FAIL_LIMIT);
        assert_int_equal(s.status[0], 0);
        assert_int_equal(s.acc[0][2], 2048);
    }
    assert_true(arr.dev[1].status & MPU_ST_MISSING);
    assert_int_equal(arr.dev[1].bus_errors, MPU_FAIL_LIMIT);
    assert_int_equal(mpu_array_present(&arr), 3);
    /* once declared missing, it no longer holds up the array's data-ready */
    fake_bus_advance(&fb, 1000);
    assert_true(mpu_array_ready(&arr));
}

static void test_config_readback_failure(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_dev_t d;
    mpu_cfg_default(&cfg);
    fb.chip[0].stuck_reg = MPU_REG_GYRO_CONFIG; /* a damaged chip ignores the range setting */
    uint8_t st = mpu_init(&d, &bus, 0, &cfg);
    assert_true(st & MPU_ST_CONFIG_FAIL);
    assert_true(st & MPU_ST_MISSING);
    mpu_sample_t s;
    assert_int_equal(mpu_read(&d, &bus, &s), -1);
    assert_int_equal(s.status, MPU_ST_MISSING);
}


/* A moving input for all four chips (raw counts at +-16 g / +-2000 deg/s), different every sample like a real
 * noisy sensor. */
static void raw_input(unsigned k)
{
    for (unsigned i = 0; i < 4; ++i) {
        fake_chip_t *c = &fb.chip[i];
        c->raw_input = 1;
        c->raw_fs = 0x33u;
        for (unsigned a = 0; a < 3; ++a) {
            c->raw_acc[a] = (int16_t)(100 * (int)a + (int)(k % 7u) - 3 + (a == 2 ? 2048 : 0));
            c->raw_gyr[a] = (int16_t)((int)(k % 5u) - 2 - 10 * (int)a);
            c->raw_mag[a] = (int16_t)(300 + (int)(k % 3u) + 50 * (int)a);
        }
        c->raw_temp = 1335; /* 25 C */
    }
}

static unsigned poll_for(uint64_t us, pn_raw_sample_t *last, unsigned *k)
{
    unsigned got = 0;
    for (uint64_t t = 0; t < us; t += 100) {
        raw_input((*k)++);
        fake_bus_advance(&fb, 100);
        pn_raw_sample_t s;
        if (mpu_array_poll(&arr, fb.t_us, &s)) {
            got++;
            *last = s;
        }
    }
    return got;
}

static void test_raw_input_rescaled_to_the_configured_range(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_dev_t d;
    mpu_sample_t s;
    mpu_cfg_default(&cfg);
    cfg.accel_fs = 1; /* +-4 g: 4x the counts of the +-16 g input */
    cfg.gyro_fs = 2;  /* +-1000 deg/s: 2x */
    fake_chip_t *c = &fb.chip[0];
    c->raw_input = 1;
    c->raw_fs = 0x33u;
    c->raw_acc[0] = 1000;
    c->raw_acc[2] = -2048;
    c->raw_gyr[1] = -300;
    c->raw_temp = 4674; /* 35 C */
    c->raw_mag[0] = 1000; /* AK8963 x = accel y */
    c->raw_mag[2] = -400; /* AK8963 z = -accel z */
    assert_int_equal(mpu_init(&d, &bus, 0, &cfg), 0);
    int got = 0;
    for (int i = 0; i < 30 && !got; ++i) {
        c->raw_acc[1] = (int16_t)i;
        fake_bus_advance(&fb, 1000);
        assert_int_equal(mpu_read(&d, &bus, &s), 0);
        got = s.mag_valid;
    }
    assert_true(got);
    assert_int_equal(s.acc[0], 4000);
    assert_int_equal(s.acc[2], -8192);
    assert_int_equal(s.gyr[1], -600);
    assert_true(absf(mpu_temp_c(s.temp) - 35.0f) < 0.01f);
    assert_int_equal(s.mag[1], 1000); /* ASA 128: no adjustment */
    assert_int_equal(s.mag[2], 400);
}

static void test_poll_waits_for_data_ready_then_reads_late(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 4);
    pn_raw_sample_t s;
    unsigned k = 0;
    /* healthy: one sample per data-ready, i.e. 100 in 100 ms, none flagged */
    assert_int_equal(poll_for(100000, &s, &k), 100);
    for (unsigned i = 0; i < 4; ++i) {
        assert_int_equal(s.status[i], 0);
    }
    /* sensor 1's INT line dies (it still samples): late reads at 1.5 periods until the driver stops waiting for
     * it (MPU_DRDY_MISS_LIMIT), then one sample per period again; its data is fresh, only no_drdy says so */
    fb.chip[1].drdy_fault = FAKE_DRDY_INT_DEAD;
    unsigned n = poll_for(100000, &s, &k);
    assert_in_range(n, 100 - MPU_DRDY_MISS_LIMIT, 99); /* a sample lost per 2 late reads, at most */
    assert_int_equal(s.status[1], PROTO_SENSOR_STATUS_NO_DRDY);
    assert_int_equal(s.status[0], 0);
    assert_int_equal(arr.dev[1].late_reads, MPU_DRDY_MISS_LIMIT);
    /* the line comes back: waited for again, no flag */
    fb.chip[1].drdy_fault = FAKE_DRDY_OK;
    assert_int_equal(poll_for(10000, &s, &k), 10);
    assert_int_equal(s.status[1], 0);
    pn_sensor_info_t info;
    mpu_array_info(&arr, &info);
    assert_int_equal(info.state[1], 0);
    assert_int_equal(info.seen[1], PROTO_SENSOR_STATUS_NO_DRDY); /* latched */
    assert_int_equal(info.seen[0], 0);
    assert_int_equal(info.who_am_i[2], MPU_WHO_AM_I_9250);
}

static void test_stopped_chip_is_stale_then_stuck(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 4);
    pn_raw_sample_t s;
    unsigned k = 0;
    poll_for(10000, &s, &k);
    fb.chip[2].drdy_fault = FAKE_DRDY_STOPPED; /* its sample clock stops: no data-ready, no new data */
    int16_t frozen = s.acc[2][0];
    unsigned stale = 0, stuck = 0, n = 0;
    for (unsigned j = 0; j < 50; ++j) {
        if (poll_for(1000, &s, &k)) {
            n++;
            stale += (s.status[2] & PROTO_SENSOR_STATUS_STALE) != 0;
            stuck += (s.status[2] & PROTO_SENSOR_STATUS_STUCK) != 0;
            assert_true(s.status[2] & PROTO_SENSOR_STATUS_NO_DRDY);
            assert_int_equal(s.status[0], 0); /* the others go on, fresh */
        }
    }
    assert_true(n >= 45);           /* a stopped chip does not stop the array */
    assert_int_equal(stale, n);     /* every read of it: no new data */
    assert_true(stuck >= n - MPU_STUCK_LIMIT && stuck < n);
    /* frozen from the MPU_STUCK_LIMIT-th stale read in a row on */
    assert_int_equal(arr.dev[2].stuck_reads, arr.dev[2].stale - (MPU_STUCK_LIMIT - 1));
    assert_true(abs(s.acc[2][0] - frozen) <= 6); /* its registers hold an old sample */
    pn_sensor_info_t info;
    mpu_array_info(&arr, &info);
    assert_true(info.state[2] & PROTO_SENSOR_STATUS_STUCK);
}

static void test_frozen_data_registers_are_stuck(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 4);
    pn_raw_sample_t s;
    unsigned k = 0;
    poll_for(20000, &s, &k);
    for (unsigned i = 0; i < 4; ++i) {
        assert_int_equal(s.status[i], 0);
    }
    fb.chip[3].freeze_data = 1; /* a stuck register: INT and INT_STATUS go on, the values do not change */
    unsigned flagged = 0, n = 0, first = 0;
    for (unsigned j = 0; j < 30; ++j) {
        if (poll_for(1000, &s, &k)) {
            n++;
            assert_false(s.status[3] & (PROTO_SENSOR_STATUS_STALE | PROTO_SENSOR_STATUS_NO_DRDY));
            if (s.status[3] & PROTO_SENSOR_STATUS_STUCK) {
                if (!flagged) {
                    first = n;
                }
                flagged++;
            }
            assert_int_equal(s.status[0], 0);
        }
    }
    assert_int_equal(n, 30);
    /* every read since the freeze repeats the last read before it: the MPU_STUCK_LIMIT-th repeat is flagged */
    assert_int_equal(first, MPU_STUCK_LIMIT);
    assert_int_equal(flagged, n - MPU_STUCK_LIMIT + 1);
    fb.chip[3].freeze_data = 0; /* unstuck: the next changing read clears it */
    poll_for(2000, &s, &k);
    assert_int_equal(s.status[3], 0);
}

static void test_mag_overflow_latched_until_a_good_measurement(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 4);
    pn_raw_sample_t s;
    unsigned k = 0;
    poll_for(30000, &s, &k);
    fb.chip[0].mag_overflow = 1;
    unsigned over = 0, n = 0;
    for (unsigned j = 0; j < 40; ++j) {
        if (poll_for(1000, &s, &k)) {
            n++;
            over += (s.status[0] & PROTO_SENSOR_STATUS_MAG_OVERFLOW) != 0;
        }
    }
    /* flagged on every sample from the first overflowing measurement (<= 10 ms), not once per 100 Hz measurement */
    assert_true(over >= n - 11 && over < n);
    assert_true(arr.dev[0].mag_overflows >= 3);
    fb.chip[0].mag_overflow = 0;
    poll_for(15000, &s, &k);
    assert_int_equal(s.status[0] & PROTO_SENSOR_STATUS_MAG_OVERFLOW, 0);
    /* a field beyond the AK8963's range is an overflow too */
    fb.chip[1].raw_mag[0] = 32767;
    for (unsigned j = 0; j < 15; ++j) {
        fb.chip[1].raw_acc[0] = (int16_t)j;
        fake_bus_advance(&fb, 1000);
        fb.chip[1].raw_mag[0] = 32767;
        mpu_array_poll(&arr, fb.t_us, &s);
    }
    assert_true(s.status[1] & PROTO_SENSOR_STATUS_MAG_OVERFLOW);
}

static void test_who_am_i_failure_in_info(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    fb.chip[2].who_am_i = 0x00; /* a chip that answers the wrong identity */
    fb.chip[2].regs[MPU_REG_WHO_AM_I] = 0x00;
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 3);
    pn_sensor_info_t info;
    mpu_array_info(&arr, &info);
    assert_int_equal(info.who_am_i[2], 0x00);
    assert_int_equal(info.state[2], PROTO_SENSOR_STATUS_MISSING);
    assert_int_equal(info.seen[2], PROTO_SENSOR_STATUS_MISSING);
    assert_int_equal(info.who_am_i[1], MPU_WHO_AM_I_9250);
    pn_raw_sample_t s;
    unsigned k = 0;
    assert_int_equal(poll_for(10000, &s, &k), 10); /* the three others at the full rate */
    assert_int_equal(s.status[2], PROTO_SENSOR_STATUS_MISSING);
    assert_int_equal(s.status[1], 0);
}

static void test_event_stepping_costs_nothing_between_events(void **state)
{
    (void)state;
    mpu_cfg_t cfg;
    mpu_cfg_default(&cfg);
    assert_int_equal(mpu_array_init(&arr, &bus, &cfg, 4), 4);
    unsigned n0 = fb.chip[0].samples, m0 = fb.chip[0].mag_samples;
    fake_bus_advance(&fb, 10u * 1000000u); /* ten simulated seconds */
    assert_int_equal(fb.chip[0].samples - n0, 10000);
    assert_in_range(fb.chip[0].mag_samples - m0, 999, 1001);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test_setup(test_who_am_i, setup),
        cmocka_unit_test_setup(test_reset_and_wake_sequence, setup),
        cmocka_unit_test_setup(test_full_scale_and_dlpf, setup),
        cmocka_unit_test_setup(test_sample_rate_divider, setup),
        cmocka_unit_test_setup(test_burst_read_layout, setup),
        cmocka_unit_test_setup(test_ak8963_fuse_rom_and_axes, setup),
        cmocka_unit_test_setup(test_data_ready_and_stale, setup),
        cmocka_unit_test_setup(test_saturation, setup),
        cmocka_unit_test_setup(test_missing_sensor_reported_not_hung, setup),
        cmocka_unit_test_setup(test_sensor_failing_at_run_time, setup),
        cmocka_unit_test_setup(test_config_readback_failure, setup),
        cmocka_unit_test_setup(test_raw_input_rescaled_to_the_configured_range, setup),
        cmocka_unit_test_setup(test_poll_waits_for_data_ready_then_reads_late, setup),
        cmocka_unit_test_setup(test_stopped_chip_is_stale_then_stuck, setup),
        cmocka_unit_test_setup(test_frozen_data_registers_are_stuck, setup),
        cmocka_unit_test_setup(test_mag_overflow_latched_until_a_good_measurement, setup),
        cmocka_unit_test_setup(test_who_am_i_failure_in_info, setup),
        cmocka_unit_test_setup(test_event_stepping_costs_nothing_between_events, setup),
    };
    return cmocka_run_group_tests_name("mpu9250", tests, NULL, NULL);
}
