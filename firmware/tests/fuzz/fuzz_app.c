/* libFuzzer harness over the serial frame parser, the CAN reassembler and the command/sample handlers of the app.
 *   byte 0 selects the path: 0 = raw serial bytes (COBS + CRC parser in front), 1 = decoded frames straight into
 *   app_handle_frame (skips the CRC so the command handler is reached with arbitrary fields), 2 = CAN frames
 *   (11-byte records: id u16, dlc u8, data[8]; ISO-TP on its request id included; bit 6: the N_Cr / N_Bs timeouts
 *   pass halfway through).
 * Every input starts from the state app_init() leaves on an empty-storage port, so a crash reproduces from its input
 * alone. That state is made once and copied back before each input (a struct copy instead of app_init's byte loops,
 * which under -fsanitize=fuzzer trace one compare per byte: ~75 % of the time with a fresh app_init per input).
 * Built with clang -fsanitize=fuzzer,address,undefined (mk/core.mk: fuzz-core-short / fuzz-core-long).
 * With -DFUZZ_SEED_MAIN it is instead a program that writes a seed corpus of valid frames into a directory. */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "app.h"
#include "ramport.h"

static ramport_t rp, rp0;
static pn_port_t port;
static app_t app, app0;
static int have_snapshot;

/* The app (and its port's RAM) exactly as app_init leaves them; port is static, so app0's pointer to it stays
 * valid in the copy. */
static void fresh(void)
{
    if (!have_snapshot) {
        ramport_init(&rp, &port);
        app_cfg_t cfg;
        app_cfg_default(&cfg);
        app_init(&app, &port, &cfg);
        rp0 = rp;
        app0 = app;
        have_snapshot = 1;
        return;
    }
    /* the port's RAM: storage, counters and the output app_init wrote (not the unused rest of the buffers) */
    memcpy(rp.mem, rp0.mem, sizeof rp.mem);
    rp.fail_write_after = rp0.fail_write_after;
    rp.writes = rp0.writes;
    rp.now_us = rp0.now_us;
    rp.out_len = rp0.out_len;
    memcpy(rp.out, rp0.out, rp0.out_len);
    rp.out_limit = rp0.out_limit;
    rp.n_can = rp0.n_can;
    memcpy(rp.can, rp0.can, rp0.n_can * sizeof rp.can[0]);
    rp.resets = rp0.resets;
    memcpy(&app, &app0, sizeof app);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size < 1) {
        return 0;
    }
    fresh();
    uint8_t sel = data[0];
    uint8_t mode = sel % 3u;
    data++;
    size--;
    if (mode == 0) {
        /* split in two pushes so frames straddle app_on_serial_rx calls; bit 7: a new serial session between
         * them (parser reset, upload abandoned), bit 6: a pause longer than link_resync_ms / the upload timeout */
        size_t half = size / 2;
        app_on_serial_rx(&app, data, half);
        app_poll(&app);
        if (sel & 0x80u) {
            app_on_serial_session(&app);
        }
        if (sel & 0x40u) {
            rp.now_us += 20000000u;
        }
        app_poll(&app);
        app_on_serial_rx(&app, data + half, size - half);
    } else if (mode == 1) {
        while (size >= 3) {
            proto_frame_t f;
            memset(&f, 0, sizeof f);
            f.type = data[0];
            f.seq = data[1];
            size_t want = data[2];
            data += 3;
            size -= 3;
            int pl = proto_payload_len(f.type);
            size_t n = pl >= 0 ? (size_t)pl : (want % (PROTO_MAX_PAYLOAD + 1u));
            if (n > size) {
                n = size;
            }
            memcpy(f.payload, data, n);
            f.payload_len = (uint16_t)(pl >= 0 ? (size_t)pl : n); /* known types get their full length */
            data += n;
            size -= n;
            app_handle_frame(&app, &f, (uint8_t)(f.seq & 1u));
            app_poll(&app);
        }
    } else {
        const uint8_t *half = data + (size / 22u) * 11u;
        while (size >= 11) {
            if (data == half && (sel & 0x40u)) {
                rp.now_us += 2000000u;
                app_poll(&app);
            }
            uint32_t id = (uint32_t)data[0] | ((uint32_t)(data[1] & 0x07u) << 8);
            uint8_t dlc = data[2] % 10u; /* 9 = invalid, must be rejected */
            app_on_can_rx(&app, id, 0, dlc, data + 3);
            data += 11;
            size -= 11;
        }
        app_poll(&app);
    }
    /* invariants: queues within bounds, mode valid */
    if (app.out.tx_len > APP_TX_CAP || app.out.can_len > APP_CAN_TXQ || app.mode > PROTO_MODE_REPLAY ||
        app.up.len > PROTO_CALIB_BLOB_LEN || app.out.iso.q_count > ISOTP_TXQ + 1u ||
        app.out.iso.rx_got > ISOTP_MAX_MSG || (app.out.iso.rx_active && app.out.iso.rx_got >= app.out.iso.rx_len)) {
        __builtin_trap();
    }
    return 0;
}

#ifdef FUZZ_SEED_MAIN
#include <stdio.h>

static void put(const char *dir, int idx, uint8_t sel, const uint8_t *b, size_t n)
{
    char path[512];
    snprintf(path, sizeof path, "%s/seed_%02d", dir, idx);
    FILE *f = fopen(path, "wb");
    if (!f) {
        return;
    }
    fputc(sel, f);
    fwrite(b, 1, n, f);
    fclose(f);
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        return 2;
    }
    uint8_t buf[4096];
    size_t n = 0;
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    const uint8_t cmds[] = {PROTO_MSG_PING, PROTO_MSG_GET_VERSION, PROTO_MSG_GET_STATUS, PROTO_MSG_GET_CONFIG};
    for (unsigned i = 0; i < sizeof cmds; i++) {
        m.type = cmds[i];
        n += proto_frame_encode_msg(&m, i, 0, buf + n, sizeof buf - n);
    }
    put(argv[1], 0, 0, buf, n);
    n = 0;
    m.type = PROTO_MSG_SET_MODE;
    m.u.set_mode.mode = PROTO_MODE_REPLAY;
    n += proto_frame_encode_msg(&m, 1, 0, buf + n, sizeof buf - n);
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_STREAM_CONFIG;
    m.u.stream_config.n_sensors = 4;
    m.u.stream_config.geometry = 1;
    m.u.stream_config.sample_rate = 1000.0f;
    for (int i = 0; i < 4; i++) {
        m.u.stream_config.accel_lsb[i] = m.u.stream_config.gyro_lsb[i] = 100.0f;
        m.u.stream_config.sensor_pos[i] = (uint8_t)i;
    }
    n += proto_frame_encode_msg(&m, 2, 0, buf + n, sizeof buf - n);
    for (uint32_t k = 0; k < 8; k++) {
        memset(&m, 0, sizeof m);
        m.type = PROTO_MSG_IMU_SAMPLE;
        for (int i = 0; i < 4; i++) {
            m.u.imu_sample.accel[i][2] = 981;
        }
        n += proto_frame_encode_msg(&m, k, 1000u * k, buf + n, sizeof buf - n);
    }
    put(argv[1], 1, 0, buf, n);
    n = 0;
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_CALIB_BEGIN;
    m.u.calib_begin.total_len = PROTO_CALIB_BLOB_LEN;
    m.u.calib_begin.slot = 2;
    n += proto_frame_encode_msg(&m, 1, 0, buf + n, sizeof buf - n);
    m.type = PROTO_MSG_CALIB_CHUNK;
    memset(&m.u, 0, sizeof m.u);
    m.u.calib_chunk.len = 48;
    n += proto_frame_encode_msg(&m, 2, 0, buf + n, sizeof buf - n);
    m.type = PROTO_MSG_SAVE;
    m.u.save.what = 3;
    n += proto_frame_encode_msg(&m, 3, 0, buf + n, sizeof buf - n);
    put(argv[1], 2, 0, buf, n);
    /* direct frames: set_mode replay, set_param, calib_read */
    const uint8_t direct[] = {PROTO_MSG_SET_MODE,
                              1,
                              1,
                              2,
                              PROTO_MSG_SET_PARAM,
                              2,
                              6,
                              11,
                              0,
                              5,
                              0,
                              0,
                              0,
                              PROTO_MSG_CALIB_READ,
                              3,
                              6,
                              2,
                              0,
                              0,
                              0,
                              0,
                              48};
    put(argv[1], 3, 1, direct, sizeof direct);
    const uint8_t can[] = {0x10, 0x00, 8, PROTO_MSG_PING, 1, 0, 0, 0, 0, 0, 0, 0x08, 0x01, 8, 1, 0, 0, 0, 0, 0, 0, 0};
    put(argv[1], 4, 2, can, sizeof can);
    /* ISO-TP: a stream_config as FF + CFs, then get_version (its reply is multi-frame) and the host's FC CTS */
    memset(&m, 0, sizeof m);
    m.type = PROTO_MSG_STREAM_CONFIG;
    m.u.stream_config.n_sensors = 4;
    m.u.stream_config.sample_rate = 1000.0f;
    uint8_t msg[2u + PROTO_MAX_PAYLOAD];
    msg[0] = PROTO_MSG_STREAM_CONFIG;
    msg[1] = 7;
    size_t ml = 2u + (size_t)proto_msg_pack(&m, msg + 2, sizeof msg - 2u);
    n = 0;
    for (size_t off = 0, sn = 0; off < ml; sn++) {
        uint8_t *r = buf + n;
        memset(r, 0xCC, 11);
        r[0] = (uint8_t)PROTO_ISOTP_ID_REQUEST;
        r[1] = (uint8_t)(PROTO_ISOTP_ID_REQUEST >> 8);
        r[2] = 8;
        size_t k = off == 0 ? 6u : 7u;
        if (k > ml - off) {
            k = ml - off;
        }
        if (off == 0) {
            r[3] = (uint8_t)(0x10u | (ml >> 8));
            r[4] = (uint8_t)ml;
            memcpy(r + 5, msg, k);
        } else {
            r[3] = (uint8_t)(0x20u | (sn & 0x0Fu));
            memcpy(r + 4, msg + off, k);
        }
        off += k;
        n += 11;
    }
    const uint8_t tail[] = {(uint8_t)PROTO_ISOTP_ID_REQUEST,
                            0,
                            8,
                            0x02,
                            PROTO_MSG_GET_VERSION,
                            8,
                            0xCC,
                            0xCC,
                            0xCC,
                            0xCC,
                            0xCC,
                            (uint8_t)PROTO_ISOTP_ID_REQUEST,
                            0,
                            8,
                            0x30,
                            0,
                            0,
                            0xCC,
                            0xCC,
                            0xCC,
                            0xCC,
                            0xCC,
                            0xCC};
    memcpy(buf + n, tail, sizeof tail);
    n += sizeof tail;
    put(argv[1], 5, 2, buf, n);
    return 0;
}
#endif
