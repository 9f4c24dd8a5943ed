/* cmocka: the application layer through an in-memory port - commands and their ACK/NACK codes, modes, parameters,
 * calibration upload and the A/B store through the app, replay (clock from the samples, determinism, flow credit,
 * decimated nav output with stance bitmap), CAN tunnel, partial serial writes. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include <cmocka.h>

#include "app.h"
#include "app_int.h" /* the handler table */
#include "ramport.h"

static ramport_t rp;
static pn_port_t port;
static app_t app;
static size_t out_pos; /* how much of rp.out has been parsed */
static proto_parser_t outp;

#define MAXF 4096
static proto_frame_t got[MAXF];
static int n_got;

static int setup(void **state)
{
    (void)state;
    ramport_init(&rp, &port);
    app_cfg_t cfg;
    app_cfg_default(&cfg);
    cfg.unit_id = 3;
    assert_int_equal(app_init(&app, &port, &cfg), 0);
    out_pos = 0;
    n_got = 0;
    proto_parser_init(&outp);
    return 0;
}

/* Parse everything the app wrote since the last call into got[] (replacing its contents). */
static void collect(void)
{
    n_got = 0;
    for (; out_pos < rp.out_len; out_pos++) {
        proto_frame_t f;
        int rc = proto_parser_feed(&outp, rp.out[out_pos], &f);
        assert_true(rc >= 0); /* the app never emits a malformed frame */
        if (rc == 1 && n_got < MAXF) {
            got[n_got++] = f;
        }
    }
}

static void send(const proto_msg_t *m, uint32_t seq, uint32_t t_us)
{
    uint8_t buf[PROTO_MAX_ENCODED_FRAME + 1];
    size_t n = proto_frame_encode_msg(m, seq, t_us, buf, sizeof buf);
    assert_true(n > 0);
    app_on_serial_rx(&app, buf, n);
}

static void cmd0(uint8_t type, uint32_t seq)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = type;
    send(&m, seq, 0);
}

/* The reply (ack or nack) to command type/seq among got[]: returns the nack code, 0 for ack; fails if none. */
static int reply_code(uint8_t type, uint32_t seq)
{
    for (int i = 0; i < n_got; i++) {
        proto_msg_t m;
        if (proto_msg_unpack(got[i].type, got[i].payload, got[i].payload_len, &m) != PROTO_OK) {
            continue;
        }
        if (m.type == PROTO_MSG_ACK && m.u.ack.cmd_type == type && m.u.ack.cmd_seq == seq) {
            return 0;
        }
        if (m.type == PROTO_MSG_NACK && m.u.nack.cmd_type == type && m.u.nack.cmd_seq == seq) {
            return m.u.nack.code;
        }
    }
    fail_msg("no reply to command 0x%02x seq %u", type, seq);
    return -1;
}

static int find(uint8_t type, proto_msg_t *out)
{
    for (int i = 0; i < n_got; i++) {
        if (got[i].type == type) {
            proto_msg_unpack(got[i].type, got[i].payload, got[i].payload_len, out);
            return i;
        }
    }
    return -1;
}

static void test_boot_hello_and_ping(void **state)
{
    (void)state;
    collect();
    proto_msg_t m;
    assert_true(find(PROTO_MSG_HELLO, &m) >= 0);
    assert_int_equal(m.u.hello.proto_version, PROTO_VERSION);
    assert_int_equal(m.u.hello.mode, PROTO_MODE_IDLE);
    assert_int_equal(m.u.hello.build_id, proto_crc32((const uint8_t *)"test-build", 10));
    assert_int_equal(rp.n_can, 0); /* hello (8-byte payload) does not fit the 6-byte CAN tunnel */
    cmd0(PROTO_MSG_PING, 41);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_PING, 41), 0);
    assert_int_equal(got[0].seq, 41); /* reply header seq = command seq */
}

static void test_version_status_config(void **state)
{
    (void)state;
    collect();
    cmd0(PROTO_MSG_GET_VERSION, 1);
    collect();
    proto_msg_t m;
    assert_true(find(PROTO_MSG_VERSION, &m) >= 0);
    assert_string_equal(m.u.version.version, "0.1.0");
    assert_string_equal(m.u.version.git_hash, "abc1234");
    assert_string_equal(m.u.version.board, "test");
    assert_int_equal(reply_code(PROTO_MSG_GET_VERSION, 1), 0);
    cmd0(PROTO_MSG_GET_STATUS, 2);
    collect();
    assert_true(find(PROTO_MSG_STATUS, &m) >= 0);
    assert_int_equal(m.u.status.frames_ok, 2);
    assert_int_equal(m.u.status.mode, PROTO_MODE_IDLE);
    assert_int_equal(m.u.status.calib_slot, APP_CALIB_NONE);
    cmd0(PROTO_MSG_GET_CONFIG, 3);
    collect();
    assert_true(find(PROTO_MSG_STREAM_CONFIG, &m) >= 0);
    assert_int_equal(m.u.stream_config.n_sensors, 4);
}

static void test_nack_codes(void **state)
{
    (void)state;
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_SET_MODE;
    m.u.set_mode.mode = 7;
    send(&m, 10, 0);
    m.u.set_mode.mode = PROTO_MODE_LIVE; /* ramport has no sensors */
    send(&m, 11, 0);
    m.type = PROTO_MSG_SET_PARAM;
    m.u.set_param.param_id = 999;
    m.u.set_param.value = 0;
    send(&m, 12, 0);
    m.u.set_param.param_id = PARAM_DETECTOR_WINDOW;
    m.u.set_param.value = 500; /* max 32 */
    send(&m, 13, 0);
    m.type = PROTO_MSG_STREAM_START;
    m.u.stream_start.streams = 0x80;
    send(&m, 14, 0);
    m.type = PROTO_MSG_CALIB_CHUNK;
    m.u.calib_chunk.offset = 0;
    m.u.calib_chunk.len = 4;
    send(&m, 15, 0);
    m.type = PROTO_MSG_CALIB_BEGIN;
    m.u.calib_begin.total_len = PROTO_CALIB_BLOB_LEN + 1;
    send(&m, 16, 0);
    m.type = PROTO_MSG_SAVE;
    m.u.save.what = 0;
    send(&m, 17, 0);
    m.type = PROTO_MSG_CALIB_READ;
    m.u.calib_read.slot = 9;
    send(&m, 18, 0);
    /* a device->host message sent to the device is counted, not answered */
    m.type = PROTO_MSG_ACK;
    send(&m, 19, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SET_MODE, 10), PROTO_ERR_BAD_MODE);
    assert_int_equal(reply_code(PROTO_MSG_SET_MODE, 11), PROTO_ERR_NOT_SUPPORTED);
    assert_int_equal(reply_code(PROTO_MSG_SET_PARAM, 12), PROTO_ERR_BAD_PARAM_ID);
    assert_int_equal(reply_code(PROTO_MSG_SET_PARAM, 13), PROTO_ERR_PARAM_OUT_OF_BOUNDS);
    assert_int_equal(reply_code(PROTO_MSG_STREAM_START, 14), PROTO_ERR_BAD_ARGUMENT);
    assert_int_equal(reply_code(PROTO_MSG_CALIB_CHUNK, 15), PROTO_ERR_CALIB_SEQUENCE);
    assert_int_equal(reply_code(PROTO_MSG_CALIB_BEGIN, 16), PROTO_ERR_CALIB_TOO_LARGE);
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 17), PROTO_ERR_BAD_ARGUMENT);
    assert_int_equal(reply_code(PROTO_MSG_CALIB_READ, 18), PROTO_ERR_BAD_ARGUMENT);
    assert_int_equal(app.h.frame_errors, 1);
    assert_int_equal(app.mode, PROTO_MODE_IDLE);
}

static void test_param_roundtrip_and_bounds(void **state)
{
    (void)state;
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_SET_PARAM;
    m.u.set_param.param_id = PARAM_DETECTOR_GAMMA;
    float g = 12345.5f;
    memcpy(&m.u.set_param.value, &g, 4);
    send(&m, 1, 0);
    m.type = PROTO_MSG_GET_PARAM;
    m.u.get_param.param_id = PARAM_DETECTOR_GAMMA;
    send(&m, 2, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SET_PARAM, 1), 0);
    assert_int_equal(reply_code(PROTO_MSG_GET_PARAM, 2), 0);
    proto_msg_t r;
    assert_true(find(PROTO_MSG_PARAM_VALUE, &r) >= 0);
    float back;
    memcpy(&back, &r.u.param_value.value, 4);
    assert_true(back == 12345.5f);
    assert_true(app.params.detector_gamma == 12345.5f);
}

/* A valid calibration blob for unit `unit` with n sensors, accel bias x = bias and its content id; optionally
 * sensor 1's gyro matrix scaled by gscale (0 = singular). */
static proto_calib_blob_t blob_struct(uint32_t unit, int n, float bias, float gscale)
{
    proto_calib_blob_t b;
    memset(&b, 0, sizeof b);
    b.magic = PROTO_CALIB_MAGIC;
    b.schema_version = PROTO_CALIB_SCHEMA_VERSION;
    b.n_sensors = (uint8_t)n;
    b.unit_id = unit;
    for (int s = 0; s < n; s++) {
        proto_calib_sensor_t *c = &b.sensor[s];
        for (int i = 0; i < 3; i++) {
            c->accel_matrix[4 * i] = c->gyro_matrix[4 * i] = c->mag_soft_iron[4 * i] = 1.0f;
        }
        c->accel_bias[0] = bias;
        c->q_sb[0] = 1.0f;
        c->noise[0] = 0.01f;
        c->noise[1] = 0.001f;
        c->noise[2] = 0.5f;
    }
    for (int i = 6; i < 9; i++) {
        b.sensor[1].gyro_matrix[i] *= gscale; /* its z row */
    }
    return b;
}

static size_t pack_with_id(proto_calib_blob_t *b, uint8_t *out)
{
    proto_calib_pack(b, out);
    b->calib_id = proto_calib_content_id(out);
    return proto_calib_pack(b, out);
}

/* Build a valid calibration blob of unit 3 (the test unit) with accel bias x; returns its length, *id its id. */
static size_t make_blob_id(uint8_t *out, float bias, uint32_t *id)
{
    proto_calib_blob_t b = blob_struct(3, 4, bias, 1.0f);
    size_t n = pack_with_id(&b, out);
    if (id) {
        *id = b.calib_id;
    }
    return n;
}

static size_t make_blob(uint8_t *out, float bias) { return make_blob_id(out, bias, NULL); }

static void upload_ex(const uint8_t *blob, size_t len, uint32_t crc, uint32_t seq0, int activate, int force,
                      uint8_t slot)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_CALIB_BEGIN;
    m.u.calib_begin.total_len = (uint32_t)len;
    m.u.calib_begin.crc32 = crc;
    m.u.calib_begin.slot = slot;
    send(&m, seq0, 0);
    for (size_t off = 0; off < len; off += PROTO_CALIB_CHUNK_MAX) {
        memset(&m, 0, sizeof m);
        m.type = PROTO_MSG_CALIB_CHUNK;
        m.u.calib_chunk.offset = (uint32_t)off;
        size_t n = len - off < PROTO_CALIB_CHUNK_MAX ? len - off : PROTO_CALIB_CHUNK_MAX;
        m.u.calib_chunk.len = (uint8_t)n;
        memcpy(m.u.calib_chunk.data, blob + off, n);
        send(&m, seq0 + 1, 0);
    }
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_CALIB_END;
    m.u.calib_end.activate = (uint8_t)activate;
    m.u.calib_end.force_unit = (uint8_t)force;
    send(&m, seq0 + 2, 0);
}

static void upload(const uint8_t *blob, size_t len, uint32_t crc, uint32_t seq0, int activate)
{
    upload_ex(blob, len, crc, seq0, activate, 0, APP_CALIB_AUTO);
}

static void test_calib_upload_save_reboot(void **state)
{
    (void)state;
    uint8_t blob[PROTO_CALIB_BLOB_LEN];
    uint32_t id77, id88;
    size_t n = make_blob_id(blob, 0.25f, &id77);
    upload(blob, n, proto_crc32(blob, n) ^ 1u, 100, 1); /* wrong transfer CRC */
    collect();
    assert_int_equal(reply_code(PROTO_MSG_CALIB_END, 102), PROTO_ERR_CALIB_TRANSFER_CRC);
    assert_int_equal(app.calib.valid, 0);
    upload(blob, n, proto_crc32(blob, n), 200, 1);
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_SAVE;
    m.u.save.what = PROTO_SAVE_CALIB | PROTO_SAVE_PARAMS;
    send(&m, 300, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_CALIB_END, 202), 0);
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 300), 0);
    assert_int_equal(app.calib.blob.calib_id, id77);
    assert_int_equal(app.calib_slot, 0);
    /* second calibration, saved: goes to slot B */
    n = make_blob_id(blob, 0.5f, &id88);
    upload(blob, n, proto_crc32(blob, n), 400, 1);
    send(&m, 500, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 500), 0);
    assert_int_equal(app.calib_slot, 1);
    /* reboot: newest (B, id 88) */
    app_cfg_t cfg;
    app_cfg_default(&cfg);
    app_init(&app, &port, &cfg);
    assert_int_equal(app.calib.valid, 1);
    assert_int_equal(app.calib.blob.calib_id, id88);
    assert_true(app.calib.blob.sensor[2].accel_bias[0] == 0.5f);
    /* corrupt B's payload (the calib part), reboot: A (id 77) */
    rp.mem[RP_SLOT + STORE_HDR_LEN + 4 + 6 * PARAMS_COUNT + 40] ^= 0x55u;
    app_init(&app, &port, &cfg);
    assert_int_equal(app.calib.blob.calib_id, id77);
    assert_int_equal(app.calib_slot, 0);
    assert_int_equal(app.store.st.state[1], STORE_BAD_CRC);
    assert_int_equal(app.store.slot_state[1], PROTO_SLOT_STATE_BAD_CRC);
    /* a power loss while saving (header never written) keeps A */
    cfg.unit_id = 3;
    app_init(&app, &port, &cfg);
    n = make_blob(blob, 0.75f);
    out_pos = rp.out_len;
    upload(blob, n, proto_crc32(blob, n), 600, 1);
    rp.writes = 0;
    rp.fail_write_after = 1; /* payload written, header write fails */
    send(&m, 700, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 700), PROTO_ERR_STORAGE_FAIL);
    rp.fail_write_after = -1;
    app_init(&app, &port, &cfg);
    assert_int_equal(app.calib.blob.calib_id, id77);
}

static void test_calib_read_and_params_persist(void **state)
{
    (void)state;
    uint8_t blob[PROTO_CALIB_BLOB_LEN];
    size_t n = make_blob(blob, 0.1f);
    upload(blob, n, proto_crc32(blob, n), 1, 1);
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_SET_PARAM;
    m.u.set_param.param_id = PARAM_DETECTOR_WINDOW;
    m.u.set_param.value = 7;
    send(&m, 10, 0);
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_SAVE;
    m.u.save.what = PROTO_SAVE_PARAMS; /* params only: nothing stored before, so no calibration is stored */
    send(&m, 11, 0);
    m.type = PROTO_MSG_CALIB_READ;
    m.u.calib_read.slot = APP_CALIB_ACTIVE;
    m.u.calib_read.offset = 48;
    m.u.calib_read.len = 48;
    send(&m, 12, 0);
    m.u.calib_read.slot = APP_CALIB_SLOT_A;
    m.u.calib_read.offset = 0;
    send(&m, 13, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 11), 0);
    int seen = 0;
    for (int i = 0; i < n_got; i++) {
        proto_msg_t r;
        if (got[i].type != PROTO_MSG_CALIB_DATA) {
            continue;
        }
        proto_msg_unpack(got[i].type, got[i].payload, got[i].payload_len, &r);
        if (got[i].seq == 12) {
            assert_int_equal(r.u.calib_data.total_len, PROTO_CALIB_BLOB_LEN);
            assert_int_equal(r.u.calib_data.len, 48);
            assert_memory_equal(r.u.calib_data.data, blob + 48, 48);
            seen |= 1;
        } else {
            assert_int_equal(r.u.calib_data.total_len, 0); /* slot A holds params only */
            seen |= 2;
        }
    }
    assert_int_equal(seen, 3);
    app_cfg_t cfg;
    app_cfg_default(&cfg);
    app_init(&app, &port, &cfg);
    assert_int_equal(app.params.detector_window, 7);
    assert_int_equal(app.calib.valid, 0);
}

/* ---- replay ---- */
static void stream_config(uint32_t seq, float rate)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_STREAM_CONFIG;
    proto_stream_config_t *s = &m.u.stream_config;
    s->n_sensors = 4;
    s->geometry = PROTO_GEOMETRY_TRIAD;
    s->sample_rate = rate;
    s->alpha = 0.6154797f;
    s->mag_rate = 100.0f;
    for (int i = 0; i < 4; i++) {
        s->accel_lsb[i] = 2048.0f / 9.80665f;
        s->gyro_lsb[i] = 939.65f;
        s->mag_lsb[i] = 1.0f / 0.15f;
        s->sensor_pos[i] = (uint8_t)i;
    }
    send(&m, seq, 0);
}

/* A still array: each sensor sees gravity along the body z through its mounting rotation, small gyro noise. */
static void still_sample(uint32_t seq, uint32_t t_us, int wiggle)
{
    float C[4][9], r[4][3];
    const float deg = PN_PI / 180.0f;
    fu_pyramid(C, r, 4, 35.26439f * deg, 45.0f * deg, 0.012f, 0.0f);
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_IMU_SAMPLE;
    for (int i = 0; i < 4; i++) {
        const float g_b[3] = {0.0f, 0.0f, 9.81f};
        float s[3];
        m3t_mul_v(s, C[i], g_b); /* sensor axes */
        for (int k = 0; k < 3; k++) {
            m.u.imu_sample.accel[i][k] = (int16_t)(s[k] * 2048.0f / 9.80665f + (float)((seq * 7u + (unsigned)k) % 3u));
            m.u.imu_sample.gyro[i][k] = (int16_t)(wiggle ? 400 * (k == 2) : (int)((seq + (unsigned)i) % 3u) - 1);
        }
    }
    send(&m, seq, t_us);
}

static void start_replay(void)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_SET_MODE;
    m.u.set_mode.mode = PROTO_MODE_REPLAY;
    send(&m, 900, 0);
    stream_config(901, 1000.0f);
}

static void test_samples_ignored_when_idle(void **state)
{
    (void)state;
    collect();
    still_sample(0, 0, 0);
    collect();
    assert_int_equal(app.h.ignored_samples, 1);
    assert_int_equal(n_got, 0);
}

static void test_bad_stream_config_rejected(void **state)
{
    (void)state;
    /* found by the fuzzer: an absurd sample rate must not reach the navigation (sample counts overflowed); the
     * bounds are params.yaml's sample_rate [1, 2000] Hz */
    start_replay();
    collect();
    uint32_t before = app.h.frame_errors;
    stream_config(902, 7.9e25f);
    stream_config(903, 0.0f);
    stream_config(904, NAN);
    stream_config(905, 1e5f);
    stream_config(906, 2000.0f); /* the maximum itself is accepted (no reply) */
    collect();
    for (uint32_t s = 902; s <= 905; s++) {
        assert_int_equal(reply_code(PROTO_MSG_STREAM_CONFIG, s), PROTO_ERR_BAD_CONFIG);
    }
    for (int i = 0; i < n_got; i++) {
        assert_false(got[i].seq == 906); /* accepted: no reply */
    }
    assert_int_equal(app.h.frame_errors, before);
    assert_true(app.scfg.sample_rate == 2000.0f); /* the last valid configuration */
    still_sample(0, 0, 0);
    assert_int_equal(app.nav.st.k, 1);
}

static void test_replay_clock_credit_and_nav(void **state)
{
    (void)state;
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_SET_PARAM;
    m.u.set_param.param_id = PARAM_NAV_OUTPUT_DIVIDER;
    m.u.set_param.value = 10;
    send(&m, 1, 0);
    m.u.set_param.param_id = PARAM_FLOW_CREDIT_EVERY;
    m.u.set_param.value = 25;
    send(&m, 2, 0);
    start_replay();
    collect();
    /* 1.5 s still at 1 kHz, timestamps from 4294000000 so the u32 wire clock wraps mid-stream */
    uint32_t t0 = 4294000000u;
    for (uint32_t k = 0; k < 1500; k++) {
        still_sample(k, t0 + 1000u * k, 0);
    }
    collect();
    int n_nav = 0, n_credit = 0;
    uint32_t last_credit = 0;
    for (int i = 0; i < n_got; i++) {
        proto_msg_t r;
        proto_msg_unpack(got[i].type, got[i].payload, got[i].payload_len, &r);
        if (r.type == PROTO_MSG_NAV_SOLUTION) {
            n_nav++;
            assert_int_equal(r.u.nav_solution.sample_seq, 10u * (uint32_t)n_nav - 1u);
            assert_int_equal(got[i].seq, r.u.nav_solution.sample_seq);
            assert_int_equal(got[i].t_us, t0 + 1000u * r.u.nav_solution.sample_seq); /* replay time, wrapped */
            assert_int_equal(r.u.nav_solution.stance_count, 10);
            assert_int_equal(r.u.nav_solution.stance_bitmap, 0x3FFu); /* still: stance on all 10 samples */
            assert_int_equal(r.u.nav_solution.stance, 1);
            /* standing still: position and velocity stay at zero to float precision */
            for (int k = 0; k < 3; k++) {
                assert_true(fabsf(r.u.nav_solution.pos[k]) < 1e-3f);
                assert_true(fabsf(r.u.nav_solution.vel[k]) < 1e-3f);
            }
        } else if (r.type == PROTO_MSG_FLOW_CREDIT) {
            n_credit++;
            last_credit = r.u.flow_credit.last_seq;
            assert_int_equal(r.u.flow_credit.window, app.params.flow_window);
        }
    }
    assert_int_equal(n_nav, 150);
    assert_int_equal(n_credit, 60);
    assert_int_equal(last_credit, 1499);
    assert_int_equal(app.h.seq_gaps, 0);
    assert_int_equal(app.nav.st.k, 1500);
    assert_true(app.t_now == (uint64_t)t0 + 1499000u); /* unwrapped */
    /* a gap in seq is counted; an idle poll credits the rest */
    still_sample(1502, t0 + 1502000u, 0);
    app_poll(&app); /* input arrived since the last poll: no extra credit yet */
    collect();
    assert_int_equal(app.h.seq_gaps, 1);
    assert_int_equal(find(PROTO_MSG_FLOW_CREDIT, &m), -1);
    app_poll(&app);
    collect();
    assert_true(find(PROTO_MSG_FLOW_CREDIT, &m) >= 0);
    assert_int_equal(m.u.flow_credit.last_seq, 1502);
}

static void run_stream(uint8_t *out, size_t *len)
{
    setup(NULL);
    start_replay();
    size_t from = rp.out_len;
    for (uint32_t k = 0; k < 1200; k++) {
        still_sample(k, 1000u * k, k > 900 && k < 1000);
    }
    *len = rp.out_len - from;
    memcpy(out, rp.out + from, *len);
}

static uint8_t run_a[RP_OUT], run_b[RP_OUT];

static void test_replay_output_is_deterministic(void **state)
{
    (void)state;
    size_t la, lb;
    run_stream(run_a, &la);
    rp.now_us = 123456789u; /* a different port clock must not change the replay output */
    run_stream(run_b, &lb);
    assert_true(la > 1000u);
    assert_int_equal(la, lb);
    assert_memory_equal(run_a, run_b, la);
}

static void test_partial_serial_writes(void **state)
{
    (void)state;
    rp.out_limit = 3; /* the port accepts 3 bytes per call: the app keeps the rest queued */
    for (uint32_t s = 1; s <= 20; s++) {
        cmd0(PROTO_MSG_PING, s);
    }
    for (int i = 0; i < 200; i++) {
        app_poll(&app);
    }
    collect();
    for (uint32_t s = 1; s <= 20; s++) {
        assert_int_equal(reply_code(PROTO_MSG_PING, s), 0);
    }
    assert_int_equal(app.out.dropped, 0);
}

static void test_can_tunnel_commands(void **state)
{
    (void)state;
    rp.n_can = 0;
    /* ping over the CAN tunnel: [type][seq8][payload...] on id CMD */
    uint8_t d[8] = {PROTO_MSG_PING, 9, 0, 0, 0, 0, 0, 0};
    app_on_can_rx(&app, PROTO_CAN_ID_CMD, 0, 8, d);
    assert_int_equal(rp.n_can, 1);
    assert_int_equal(rp.can[0].id, PROTO_CAN_ID_REPLY);
    proto_can_asm_t as;
    proto_can_asm_init(&as);
    proto_can_frame_t cf = {.id = (uint16_t)rp.can[0].id, .dlc = rp.can[0].dlc};
    memcpy(cf.data, rp.can[0].data, 8);
    proto_frame_t f;
    assert_int_equal(proto_can_asm_feed(&as, &cf, &f), 1);
    assert_int_equal(f.type, PROTO_MSG_ACK);
    /* get_status has no CAN mapping for its reply: NACK not_supported on CAN */
    d[0] = PROTO_MSG_GET_STATUS;
    d[1] = 10;
    app_on_can_rx(&app, PROTO_CAN_ID_CMD, 0, 8, d);
    cf.id = (uint16_t)rp.can[1].id;
    cf.dlc = rp.can[1].dlc;
    memcpy(cf.data, rp.can[1].data, 8);
    assert_int_equal(proto_can_asm_feed(&as, &cf, &f), 1);
    assert_int_equal(f.type, PROTO_MSG_NACK);
    proto_msg_t m;
    proto_msg_unpack(f.type, f.payload, f.payload_len, &m);
    assert_int_equal(m.u.nack.code, PROTO_ERR_NOT_SUPPORTED);
    /* extended ids and unknown ids are counted as frame errors */
    uint32_t before = app.h.frame_errors;
    app_on_can_rx(&app, 0x1234567u, 1, 8, d);
    app_on_can_rx(&app, 0x7FFu, 0, 8, d);
    assert_int_equal(app.h.frame_errors, before + 2);
}

static void test_reset_command(void **state)
{
    (void)state;
    cmd0(PROTO_MSG_RESET, 5);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_RESET, 5), 0);
    assert_int_equal(rp.resets, 1);
    /* without request_reset the core re-initialises itself and says hello with cause software */
    port.request_reset = NULL;
    cmd0(PROTO_MSG_RESET, 6);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_RESET, 6), 0);
    proto_msg_t m;
    assert_true(find(PROTO_MSG_HELLO, &m) >= 0);
    assert_int_equal(m.u.hello.reset_cause, PROTO_RESET_CAUSE_SOFTWARE);
}


/* ---- live mode with a fake sensor port: four still sensors at 1 kHz, magnetometer every 10th sample ---- */
static uint32_t live_n;

static int fake_info(void *ctx, pn_sensor_info_t *o)
{
    (void)ctx;
    o->acc_lsb = 9.80665f / 2048.0f;
    o->gyr_lsb = 1.0f / 939.65f;
    o->mag_lsb = 0.15f;
    o->rate_hz = 1000;
    o->n_sensors = 4;
    return 0;
}

static int fake_read(void *ctx, pn_raw_sample_t *r)
{
    ramport_t *rr = ctx;
    if (live_n >= 40) {
        return 0; /* 40 samples available per test */
    }
    float C[4][9], lv[4][3];
    fu_pyramid(C, lv, 4, 35.26439f * PN_PI / 180.0f, 0.25f * PN_PI, 0.012f, 0.0f);
    memset(r, 0, sizeof *r);
    r->t_us = rr->now_us + 1000u * live_n;
    r->n_sensors = 4;
    r->mag_valid = (live_n % 10u) == 0;
    for (int i = 0; i < 4; i++) {
        const float g_b[3] = {0.0f, 0.0f, 9.81f};
        float sv[3];
        m3t_mul_v(sv, C[i], g_b);
        for (int k = 0; k < 3; k++) {
            r->acc[i][k] = (int16_t)(sv[k] * 2048.0f / 9.80665f);
            r->mag[i][k] = (int16_t)(100 * (k + 1));
        }
    }
    live_n++;
    return 1;
}

static void test_live_mode(void **state)
{
    (void)state;
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_SET_MODE;
    m.u.set_mode.mode = PROTO_MODE_LIVE;
    send(&m, 1, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SET_MODE, 1), PROTO_ERR_NOT_SUPPORTED); /* no sensors on this port */
    port.sensors_read = fake_read;
    port.sensor_info = fake_info;
    live_n = 0;
    send(&m, 2, 0);
    m.type = PROTO_MSG_STREAM_START;
    m.u.stream_start.streams = PROTO_STREAM_IMU | PROTO_STREAM_MAG | PROTO_STREAM_NAV;
    send(&m, 3, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SET_MODE, 2), 0);
    assert_int_equal(reply_code(PROTO_MSG_STREAM_START, 3), 0);
    assert_int_equal(app.mode, PROTO_MODE_LIVE);
    int total = 0;
    for (int i = 0; i < 5; i++) {
        total += app_poll(&app);
    }
    assert_int_equal(total, 40); /* bounded work per poll (16), all 40 samples taken */
    collect();
    int n_imu = 0, n_mag = 0, n_nav = 0;
    for (int i = 0; i < n_got; i++) {
        if (got[i].type == PROTO_MSG_IMU_SAMPLE) {
            assert_int_equal(got[i].seq, (uint32_t)n_imu);
            n_imu++;
        }
        n_mag += got[i].type == PROTO_MSG_MAG_SAMPLE;
        n_nav += got[i].type == PROTO_MSG_NAV_SOLUTION;
    }
    assert_int_equal(n_imu, 40);
    assert_int_equal(n_mag, 4);
    assert_int_equal(n_nav, 40);
    assert_int_equal(app.nav.st.k, 40);
    assert_int_equal(app.scfg.sample_rate, 1000);
    assert_int_equal(app.last_out.stance, 1);
}


/* ---- calibration refusals, --no-activate, slot fallback (issue 10 item 3) ---- */
static int end_code(uint32_t seq0)
{
    collect();
    return reply_code(PROTO_MSG_CALIB_END, seq0 + 2);
}

static void test_calib_refusals(void **state)
{
    (void)state;
    uint8_t blob[PROTO_CALIB_BLOB_LEN];
    proto_calib_blob_t b = blob_struct(3, 4, 0.1f, 0.0f); /* all-zero gyro matrix of sensor 1 */
    size_t n = pack_with_id(&b, blob);
    upload(blob, n, proto_crc32(blob, n), 10, 1);
    assert_int_equal(end_code(10), PROTO_ERR_CALIB_SINGULAR);
    b = blob_struct(3, 4, 0.1f, 1e-3f); /* near-singular: kF ~ 2450 */
    n = pack_with_id(&b, blob);
    upload(blob, n, proto_crc32(blob, n), 20, 1);
    assert_int_equal(end_code(20), PROTO_ERR_CALIB_SINGULAR);
    b = blob_struct(3, 3, 0.1f, 1.0f); /* 3 sensors on a 4-sensor unit */
    n = pack_with_id(&b, blob);
    upload(blob, n, proto_crc32(blob, n), 30, 1);
    assert_int_equal(end_code(30), PROTO_ERR_CALIB_SENSOR_COUNT);
    b = blob_struct(4, 4, 0.1f, 1.0f); /* another unit's calibration */
    n = pack_with_id(&b, blob);
    upload(blob, n, proto_crc32(blob, n), 40, 1);
    assert_int_equal(end_code(40), PROTO_ERR_CALIB_WRONG_UNIT);
    b = blob_struct(3, 4, 0.1f, 1.0f); /* calib_id not the CRC-32 of the content */
    b.calib_id = 77;
    n = proto_calib_pack(&b, blob);
    upload(blob, n, proto_crc32(blob, n), 50, 1);
    assert_int_equal(end_code(50), PROTO_ERR_CALIB_BAD_ID);
    b = blob_struct(3, 4, 0.1f, 1.0f);
    b.sensor[2].accel_bias[1] = NAN; /* non-finite */
    n = pack_with_id(&b, blob);
    upload(blob, n, proto_crc32(blob, n), 60, 1);
    assert_int_equal(end_code(60), PROTO_ERR_CALIB_BAD_VALUE);
    assert_int_equal(app.calib.valid, 0); /* nothing refused became active */
    /* the other unit's blob with force_unit = 1 is accepted */
    b = blob_struct(4, 4, 0.1f, 1.0f);
    n = pack_with_id(&b, blob);
    upload_ex(blob, n, proto_crc32(blob, n), 70, 1, 1, APP_CALIB_AUTO);
    assert_int_equal(end_code(70), 0);
    assert_int_equal(app.calib.blob.unit_id, 4);
    assert_int_equal(app.calib_origin, PROTO_CALIB_ORIGIN_UPLOADED);
}

static void save_calib(uint32_t seq)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_SAVE;
    m.u.save.what = PROTO_SAVE_CALIB;
    send(&m, seq, 0);
}

static void get_status(uint32_t seq, proto_status_t *st)
{
    cmd0(PROTO_MSG_GET_STATUS, seq);
    collect();
    proto_msg_t m;
    assert_true(find(PROTO_MSG_STATUS, &m) >= 0);
    assert_int_equal(reply_code(PROTO_MSG_GET_STATUS, seq), 0);
    *st = m.u.status;
}

static uint32_t read_slot_total(uint8_t slot, uint32_t seq, uint8_t *first48)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_CALIB_READ;
    m.u.calib_read.slot = slot;
    m.u.calib_read.len = 48;
    send(&m, seq, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_CALIB_READ, seq), 0);
    proto_msg_t r;
    assert_true(find(PROTO_MSG_CALIB_DATA, &r) >= 0);
    if (first48) {
        memcpy(first48, r.u.calib_data.data, 48);
    }
    return r.u.calib_data.total_len;
}

static void test_no_activate_stores_backup(void **state)
{
    (void)state;
    uint8_t a_blob[PROTO_CALIB_BLOB_LEN], b_blob[PROTO_CALIB_BLOB_LEN], got48[48];
    uint32_t id_a, id_b;
    size_t n = make_blob_id(a_blob, 0.25f, &id_a);
    upload(a_blob, n, proto_crc32(a_blob, n), 100, 1);
    save_calib(103);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 103), 0);
    assert_int_equal(app.calib_slot, 0);
    /* a second one, not activated: stored in the other slot, the active one stays A everywhere */
    n = make_blob_id(b_blob, 0.5f, &id_b);
    upload(b_blob, n, proto_crc32(b_blob, n), 200, 0);
    save_calib(203);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_CALIB_END, 202), 0);
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 203), 0);
    proto_status_t st;
    get_status(204, &st);
    assert_int_equal(st.calib_id, id_a);
    assert_int_equal(st.calib_slot, 0);
    assert_int_equal(st.saved_slot, 1); /* the slot reported is the slot written */
    assert_int_equal(st.calib_origin, PROTO_CALIB_ORIGIN_STORED);
    assert_int_equal(read_slot_total(1, 205, got48), PROTO_CALIB_BLOB_LEN);
    assert_memory_equal(got48, b_blob, 48);
    read_slot_total(0, 206, got48);
    assert_memory_equal(got48, a_blob, 48); /* the backup did not overwrite the record in use */
    /* reboot: A is still the newest record */
    app_cfg_t cfg;
    app_cfg_default(&cfg);
    app_init(&app, &port, &cfg);
    assert_int_equal(app.calib.blob.calib_id, id_a);
    assert_int_equal(app.calib_slot, 0);
    assert_int_equal(app.calib_origin, PROTO_CALIB_ORIGIN_STORED);
    /* an explicit request for the slot in use is refused at calib_begin */
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_CALIB_BEGIN;
    m.u.calib_begin.total_len = PROTO_CALIB_BLOB_LEN;
    m.u.calib_begin.slot = 0;
    send(&m, 300, 0);
    m.u.calib_begin.slot = 1;
    send(&m, 301, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_CALIB_BEGIN, 300), PROTO_ERR_CALIB_SLOT_IN_USE);
    assert_int_equal(reply_code(PROTO_MSG_CALIB_BEGIN, 301), 0);
}

/* A record with valid header and payload CRCs whose calibration blob fails validation (singular gyro matrix). */
static void store_bad_calib_record(void)
{
    static uint8_t pl[4 + PROTO_CALIB_BLOB_LEN];
    proto_calib_blob_t b = blob_struct(3, 4, 0.9f, 0.0f);
    memset(pl, 0, sizeof pl);
    pl[2] = (uint8_t)(PROTO_CALIB_BLOB_LEN & 0xFFu);
    pl[3] = (uint8_t)(PROTO_CALIB_BLOB_LEN >> 8);
    pack_with_id(&b, pl + 4);
    store_t st;
    static uint8_t tmp[APP_STORE_MAX];
    size_t len;
    assert_int_equal(store_load(&port, &st, tmp, sizeof tmp, &len), STORE_OK);
    assert_int_equal(store_save(&port, &st, pl, sizeof pl), STORE_OK); /* the newest generation */
}

static void test_boot_falls_back_to_older_valid_slot(void **state)
{
    (void)state;
    uint8_t blob[PROTO_CALIB_BLOB_LEN];
    uint32_t id_a;
    size_t n = make_blob_id(blob, 0.25f, &id_a);
    upload(blob, n, proto_crc32(blob, n), 1, 1);
    save_calib(4);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 4), 0);
    store_bad_calib_record(); /* slot B, newer */
    app_cfg_t cfg;
    app_cfg_default(&cfg);
    cfg.unit_id = 3;
    app_init(&app, &port, &cfg);
    assert_int_equal(app.calib.valid, 1);
    assert_int_equal(app.calib.blob.calib_id, id_a);
    proto_status_t st;
    get_status(10, &st);
    assert_int_equal(st.calib_slot, 0);
    assert_int_equal(st.calib_id, id_a);
    assert_int_equal(st.calib_origin, PROTO_CALIB_ORIGIN_FALLBACK);
    assert_int_equal(st.slot_state[0], PROTO_SLOT_STATE_VALID);
    assert_int_equal(st.slot_state[1], PROTO_SLOT_STATE_BAD_CALIB);
    assert_int_equal(st.calib_error, PROTO_ERR_CALIB_SINGULAR);
    /* the next save replaces the bad record and keeps A: the newest is valid again */
    upload(blob, n, proto_crc32(blob, n), 20, 1);
    save_calib(23);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 23), 0);
    assert_int_equal(app.calib_slot, 1);
    app_init(&app, &port, &cfg);
    assert_int_equal(app.calib_origin, PROTO_CALIB_ORIGIN_STORED);
    assert_int_equal(app.calib_slot, 1);
    assert_int_equal(app.store.slot_state[0], PROTO_SLOT_STATE_VALID);
}

/* ---- link state (issue 11 item 1) ---- */
static size_t ping_frame(uint8_t *buf, uint32_t seq)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_PING;
    return proto_frame_encode_msg(&m, seq, 0, buf, PROTO_MAX_ENCODED_FRAME + 1);
}

static void test_half_frame_then_new_session(void **state)
{
    (void)state;
    uint8_t buf[PROTO_MAX_ENCODED_FRAME + 1];
    size_t n = ping_frame(buf, 5);
    app_on_serial_rx(&app, buf, n / 2); /* a client sends half a frame and vanishes */
    app_on_serial_session(&app);        /* the next client connects */
    n = ping_frame(buf, 6);
    app_on_serial_rx(&app, buf, n);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_PING, 6), 0);
    assert_int_equal(app.h.crc_errors + app.h.frame_errors, 0);
    assert_int_equal(app.h.resyncs, 1);
    assert_int_equal(app.h.sessions, 1);
}

static void test_half_frame_then_resync_timeout(void **state)
{
    (void)state;
    uint8_t buf[PROTO_MAX_ENCODED_FRAME + 1];
    size_t n = ping_frame(buf, 5);
    /* within link_resync_ms the bytes belong together: a half frame + a whole one is one bad frame */
    app_on_serial_rx(&app, buf, n / 2);
    rp.now_us += 100000u;
    n = ping_frame(buf, 6);
    app_on_serial_rx(&app, buf, n);
    collect();
    assert_int_equal(app.h.crc_errors + app.h.frame_errors, 1);
    /* after a pause longer than link_resync_ms (pty / UART: no session events) the partial frame is dropped */
    n = ping_frame(buf, 7);
    app_on_serial_rx(&app, buf, n / 2);
    rp.now_us += (uint64_t)app.params.link_resync_ms * 1000u + 1u;
    n = ping_frame(buf, 8);
    app_on_serial_rx(&app, buf, n);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_PING, 8), 0);
    assert_int_equal(app.h.crc_errors + app.h.frame_errors, 1);
    assert_int_equal(app.h.resyncs, 1);
}

static void test_clock_stepping_back_is_no_pause(void **state)
{
    (void)state;
    /* a port clock read that steps back (the QEMU board's SysTick can, by up to a tick) is not a long pause */
    uint8_t buf[PROTO_MAX_ENCODED_FRAME + 1];
    rp.now_us = 5000000u;
    size_t n = ping_frame(buf, 5);
    app_on_serial_rx(&app, buf, n / 2);
    rp.now_us -= 900u;
    app_on_serial_rx(&app, buf + n / 2, n - n / 2);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_PING, 5), 0);
    assert_int_equal(app.h.resyncs, 0);
}

static void begin_and_chunk(uint32_t seq)
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_CALIB_BEGIN;
    m.u.calib_begin.total_len = PROTO_CALIB_BLOB_LEN;
    m.u.calib_begin.slot = APP_CALIB_AUTO;
    send(&m, seq, 0);
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_CALIB_CHUNK;
    m.u.calib_chunk.len = 48;
    send(&m, seq + 1, 0);
}

static void test_abandoned_upload(void **state)
{
    (void)state;
    begin_and_chunk(1);
    cmd0(PROTO_MSG_CALIB_READ, 3);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_CALIB_READ, 3), PROTO_ERR_BUSY); /* while it is being uploaded */
    /* the client vanished: after calib_upload_timeout_ms the upload is abandoned, calib_read and save work */
    rp.now_us += (uint64_t)app.params.calib_upload_timeout_ms * 1000u + 1u;
    cmd0(PROTO_MSG_CALIB_READ, 4);
    save_calib(5);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_CALIB_READ, 4), 0);
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 5), 0);
    assert_int_equal(app.h.uploads_abandoned, 1);
    /* a new session abandons at once; so does a new calib_begin */
    begin_and_chunk(10);
    app_on_serial_session(&app);
    save_calib(12);
    begin_and_chunk(20);
    begin_and_chunk(30);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_SAVE, 12), 0);
    assert_int_equal(reply_code(PROTO_MSG_CALIB_BEGIN, 30), 0);
    proto_status_t st;
    get_status(40, &st);
    assert_int_equal(st.uploads_abandoned, 3);
    /* a chunk after the abandonment is out of sequence */
    app_on_serial_session(&app);
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_CALIB_CHUNK;
    m.u.calib_chunk.offset = 48;
    m.u.calib_chunk.len = 48;
    send(&m, 41, 0);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_CALIB_CHUNK, 41), PROTO_ERR_CALIB_SEQUENCE);
}

static void fake_link_stats(void *ctx, pn_link_stats_t *o)
{
    (void)ctx;
    o->refused_clients = 3;
    o->can_parse_errors = 17;
}

static void test_status_link_counters(void **state)
{
    (void)state;
    port.link_stats = fake_link_stats;
    proto_status_t st;
    get_status(1, &st);
    assert_int_equal(st.refused_clients, 3);
    assert_int_equal(st.can_parse_errors, 17);
    assert_int_equal(st.unit_id, 3);
    assert_int_equal(st.n_sensors, 4);
    assert_int_equal(st.calib_origin, PROTO_CALIB_ORIGIN_NONE);
    assert_int_equal(st.saved_slot, APP_SLOT_NONE);
    assert_int_equal(st.slot_state[0], PROTO_SLOT_STATE_EMPTY);
    port.link_stats = NULL;
}

/* ---- stream_config: bounds from the yaml, duplicate positions, observability guard (issue 10 item 4) ---- */
static void config_with(uint32_t seq, void (*edit)(proto_stream_config_t *))
{
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_STREAM_CONFIG;
    proto_stream_config_t *s = &m.u.stream_config;
    s->n_sensors = 4;
    s->geometry = PROTO_GEOMETRY_TRIAD;
    s->sample_rate = 1000.0f;
    s->mag_rate = 100.0f;
    for (int i = 0; i < 4; i++) {
        s->accel_lsb[i] = 208.8f;
        s->gyro_lsb[i] = 939.65f;
        s->mag_lsb[i] = 6.67f;
        s->sensor_pos[i] = (uint8_t)i;
    }
    edit(s);
    send(&m, seq, 0);
}

static void e_nan_mag_rate(proto_stream_config_t *s) { s->mag_rate = NAN; }
static void e_tiny_lsb(proto_stream_config_t *s) { s->accel_lsb[2] = 1e-30f; }
static void e_dup(proto_stream_config_t *s) { s->sensor_pos[3] = 1; }
static void e_paper2(proto_stream_config_t *s)
{
    s->geometry = PROTO_GEOMETRY_PAPER;
    s->n_sensors = 2;
}
static void e_paper3(proto_stream_config_t *s)
{
    s->geometry = PROTO_GEOMETRY_PAPER;
    s->n_sensors = 3;
    s->sensor_pos[0] = 3; /* faces 3, 1, 2: any three faces observe the three axes */
}
static void e_paper_mag2(proto_stream_config_t *s)
{
    s->geometry = PROTO_GEOMETRY_PAPER;
    s->mag_lsb[0] = s->mag_lsb[1] = 0.0f; /* magnetometer on two sensors only: its channel sees two axes */
}
static void e_triad1(proto_stream_config_t *s)
{
    s->n_sensors = 1;
    s->sensor_pos[0] = 2;
}
static void e_steep(proto_stream_config_t *s)
{
    s->geometry = PROTO_GEOMETRY_PAPER;
    s->alpha = 1.4835f; /* 85 deg: normals close together, det(N) / (tr N / 3)^3 = 3.9e-4, still observable */
}
static void e_flat(proto_stream_config_t *s)
{
    s->geometry = PROTO_GEOMETRY_PAPER;
    s->alpha = 1.5533f; /* 89 deg (inside the bounds of alpha): det(N) / (tr N / 3)^3 = 6.2e-7 < FU_RANK_TOL */
}

static void test_stream_config_nacks(void **state)
{
    (void)state;
    start_replay();
    collect();
    config_with(1, e_nan_mag_rate);
    config_with(2, e_tiny_lsb);
    config_with(3, e_dup);
    config_with(4, e_paper2);
    config_with(5, e_paper_mag2);
    config_with(9, e_flat);
    collect();
    assert_int_equal(reply_code(PROTO_MSG_STREAM_CONFIG, 9), PROTO_ERR_UNOBSERVABLE);
    assert_int_equal(reply_code(PROTO_MSG_STREAM_CONFIG, 1), PROTO_ERR_BAD_CONFIG);
    assert_int_equal(reply_code(PROTO_MSG_STREAM_CONFIG, 2), PROTO_ERR_BAD_CONFIG);
    assert_int_equal(reply_code(PROTO_MSG_STREAM_CONFIG, 3), PROTO_ERR_DUPLICATE_SENSOR);
    assert_int_equal(reply_code(PROTO_MSG_STREAM_CONFIG, 4), PROTO_ERR_UNOBSERVABLE);
    assert_int_equal(reply_code(PROTO_MSG_STREAM_CONFIG, 5), PROTO_ERR_UNOBSERVABLE);
    assert_int_equal(app.scfg.n_sensors, 4); /* the last accepted configuration stays */
    assert_int_equal(app.scfg.geometry, PROTO_GEOMETRY_TRIAD);
    config_with(6, e_paper3);
    config_with(7, e_triad1);
    config_with(8, e_steep);
    collect();
    assert_int_equal(n_got, 0); /* accepted: no reply */
    assert_int_equal(app.scfg.geometry, PROTO_GEOMETRY_PAPER);
}

/* ---- the dispatch table: every command has a handler, device->host messages none ---- */
static void test_dispatch_table(void **state)
{
    (void)state;
    int n_cmd = 0;
    for (unsigned t = 0; t < 256u; t++) {
        const app_handler_t *h = app_handler((uint8_t)t);
        int is_cmd = t >= PROTO_MSG_PING && t <= PROTO_MSG_GET_CONFIG;
        int is_stream = t == PROTO_MSG_IMU_SAMPLE || t == PROTO_MSG_IMU_COMPACT || t == PROTO_MSG_MAG_SAMPLE ||
                        t == PROTO_MSG_STREAM_CONFIG;
        if (is_cmd || is_stream) {
            assert_non_null(h);
            assert_int_equal(h->type, t);
            assert_int_equal(h->is_command, is_cmd);
            n_cmd += is_cmd;
        } else {
            assert_null(h);
        }
    }
    assert_int_equal(n_cmd, PROTO_MSG_GET_CONFIG - PROTO_MSG_PING + 1);
}

static void test_init_rejects_incomplete_port(void **state)
{
    (void)state;
    pn_port_t bad = port;
    bad.serial_write = NULL;
    app_cfg_t cfg;
    app_cfg_default(&cfg);
    assert_int_equal(app_init(&app, &bad, &cfg), -1);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test_setup(test_boot_hello_and_ping, setup),
        cmocka_unit_test_setup(test_version_status_config, setup),
        cmocka_unit_test_setup(test_nack_codes, setup),
        cmocka_unit_test_setup(test_param_roundtrip_and_bounds, setup),
        cmocka_unit_test_setup(test_calib_upload_save_reboot, setup),
        cmocka_unit_test_setup(test_calib_read_and_params_persist, setup),
        cmocka_unit_test_setup(test_samples_ignored_when_idle, setup),
        cmocka_unit_test_setup(test_bad_stream_config_rejected, setup),
        cmocka_unit_test_setup(test_replay_clock_credit_and_nav, setup),
        cmocka_unit_test_setup(test_replay_output_is_deterministic, setup),
        cmocka_unit_test_setup(test_partial_serial_writes, setup),
        cmocka_unit_test_setup(test_can_tunnel_commands, setup),
        cmocka_unit_test_setup(test_reset_command, setup),
        cmocka_unit_test_setup(test_live_mode, setup),
        cmocka_unit_test_setup(test_init_rejects_incomplete_port, setup),
        cmocka_unit_test_setup(test_calib_refusals, setup),
        cmocka_unit_test_setup(test_no_activate_stores_backup, setup),
        cmocka_unit_test_setup(test_boot_falls_back_to_older_valid_slot, setup),
        cmocka_unit_test_setup(test_half_frame_then_new_session, setup),
        cmocka_unit_test_setup(test_half_frame_then_resync_timeout, setup),
        cmocka_unit_test_setup(test_abandoned_upload, setup),
        cmocka_unit_test_setup(test_clock_stepping_back_is_no_pause, setup),
        cmocka_unit_test_setup(test_status_link_counters, setup),
        cmocka_unit_test_setup(test_stream_config_nacks, setup),
        cmocka_unit_test_setup(test_dispatch_table, setup),
    };
    return cmocka_run_group_tests_name("app", tests, NULL, NULL);
}
