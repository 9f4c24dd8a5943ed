/* cmocka suite of the protocol codecs: every golden vector of protocols/golden/vectors.json (through the
 * generated proto_vectors.h) in both directions, malformed input, and exhaustive corruption of good frames.
 * Built plain and with ASan+UBSan by firmware/mk/protocol.mk. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

#include <cmocka.h>

#include "params_gen.h"
#include "proto_can.h"
#include "proto_frame.h"
#include "proto_gen.h"
#include "proto_vectors.h"

static void test_crc(void **state)
{
    (void)state;
    for (size_t i = 0; i < PV_N_CRC; i++) {
        assert_int_equal(proto_crc16(pv_crc[i].data, pv_crc[i].len), pv_crc[i].crc16);
        assert_int_equal(proto_crc32(pv_crc[i].data, pv_crc[i].len), pv_crc[i].crc32);
        /* incremental == one shot */
        size_t h = pv_crc[i].len / 2u;
        assert_int_equal(proto_crc16_update(proto_crc16(pv_crc[i].data, h), pv_crc[i].data + h, pv_crc[i].len - h),
                         pv_crc[i].crc16);
        assert_int_equal(proto_crc32_update(proto_crc32(pv_crc[i].data, h), pv_crc[i].data + h, pv_crc[i].len - h),
                         pv_crc[i].crc32);
    }
}

static void test_cobs(void **state)
{
    (void)state;
    uint8_t enc[300], dec[300];
    for (size_t i = 0; i < PV_N_COBS; i++) {
        const pv_cobs_t *v = &pv_cobs[i];
        size_t n = proto_cobs_encode(v->data, v->len, enc, sizeof enc);
        assert_int_equal(n, v->enc_len);
        assert_memory_equal(enc, v->enc, n);
        /* one byte too little room must fail cleanly, not overflow */
        assert_int_equal(proto_cobs_encode(v->data, v->len, enc, v->enc_len - 1u), 0);
        size_t dn = 9999;
        assert_int_equal(proto_cobs_decode(v->enc, v->enc_len, dec, sizeof dec, &dn), PROTO_OK);
        assert_int_equal(dn, v->len);
        if (v->len) {
            assert_memory_equal(dec, v->data, v->len);
        }
    }
}

static void test_serial_vectors(void **state)
{
    (void)state;
    static proto_parser_t p;
    static proto_frame_t f;
    uint8_t out[PROTO_MAX_ENCODED_FRAME + 1];
    uint8_t payload[PROTO_MAX_PAYLOAD];
    proto_parser_init(&p);
    for (size_t i = 0; i < PV_N_SERIAL; i++) {
        const pv_serial_t *v = &pv_serial[i];
        /* decode: the frame completes exactly at its delimiter */
        for (size_t k = 0; k < v->frame_len; k++) {
            int rc = proto_parser_feed(&p, v->frame[k], &f);
            if (k + 1u < v->frame_len) {
                assert_int_equal(rc, 0);
            } else {
                assert_int_equal(rc, 1);
            }
        }
        assert_int_equal(f.type, v->type);
        assert_int_equal(f.seq, v->seq);
        assert_int_equal(f.t_us, v->t_us);
        assert_int_equal(f.payload_len, v->payload_len);
        if (v->payload_len) {
            assert_memory_equal(f.payload, v->payload, v->payload_len);
        }
        /* decoded values: unpacked struct equals the vector's values */
        proto_msg_t m;
        memset(&m, 0, sizeof m);
        assert_int_equal(proto_msg_unpack(f.type, f.payload, f.payload_len, &m), PROTO_OK);
        if (memcmp(&m, &v->msg, sizeof m) != 0) {
            fail_msg("vector %zu (%s): decoded values differ", i, v->desc);
        }
        /* encode: values -> payload -> frame bytes */
        int n = proto_msg_pack(&v->msg, payload, sizeof payload);
        assert_int_equal(n, v->payload_len);
        if (n) {
            assert_memory_equal(payload, v->payload, (size_t)n);
        }
        size_t fl = proto_frame_encode_msg(&v->msg, v->seq, v->t_us, out, sizeof out);
        assert_int_equal(fl, v->frame_len);
        assert_memory_equal(out, v->frame, fl);
        assert_string_equal(proto_msg_name(v->type) != NULL ? "named" : "", "named");
    }
    assert_int_equal(p.n_ok, PV_N_SERIAL);
}

static void test_malformed(void **state)
{
    (void)state;
    static proto_parser_t p;
    static proto_frame_t f;
    for (size_t i = 0; i < PV_N_MALFORMED; i++) {
        const pv_malformed_t *v = &pv_malformed[i];
        proto_parser_init(&p);
        size_t got = 0;
        for (size_t k = 0; k < v->len; k++) {
            int rc = proto_parser_feed(&p, v->stream[k], &f);
            if (rc == 0) {
                continue;
            }
            if (got >= v->n) {
                fail_msg("%s: more outcomes than expected (rc %d)", v->desc, rc);
            }
            if (rc != v->expect[got].rc) {
                fail_msg("%s: outcome %zu rc %d, expected %d", v->desc, got, rc, v->expect[got].rc);
            }
            if (rc == 1) {
                assert_int_equal(f.type, v->expect[got].type);
                assert_int_equal(f.seq, v->expect[got].seq);
            }
            got++;
        }
        if (got != v->n) {
            fail_msg("%s: %zu outcomes, expected %u", v->desc, got, v->n);
        }
    }
}

/* Every prefix of every good frame, terminated early, is rejected with an error (never accepted, never a crash),
 * and every single-bit flip is rejected (CRC-16 catches all single-bit errors). */
static void test_corruption_exhaustive(void **state)
{
    (void)state;
    static proto_parser_t p;
    static proto_frame_t f;
    uint8_t buf[PROTO_MAX_ENCODED_FRAME + 1];
    for (size_t i = 0; i < PV_N_SERIAL; i++) {
        const pv_serial_t *v = &pv_serial[i];
        for (size_t cut = 1; cut + 1u < v->frame_len; cut++) {
            proto_parser_init(&p);
            int rc = 0;
            for (size_t k = 0; k < cut; k++) {
                assert_int_equal(proto_parser_feed(&p, v->frame[k], &f), 0);
            }
            rc = proto_parser_feed(&p, 0, &f);
            assert_true(rc < 0);
        }
        for (size_t bit = 0; bit < 8u * (v->frame_len - 1u); bit++) {
            memcpy(buf, v->frame, v->frame_len);
            buf[bit / 8u] ^= (uint8_t)(1u << (bit % 8u));
            proto_parser_init(&p);
            int last = 0, oks = 0;
            for (size_t k = 0; k < v->frame_len; k++) {
                int rc = proto_parser_feed(&p, buf[k], &f);
                if (rc != 0) {
                    last = rc;
                }
                if (rc == 1) {
                    oks++;
                }
            }
            /* a flip to 0x00 splits the frame: both halves must be rejected */
            if (oks != 0) {
                fail_msg("%s: bit %zu flipped still accepted", v->desc, bit);
            }
            assert_true(last < 0);
        }
    }
}

/* Deterministic pseudo-random garbage: the parser must never crash (ASan/UBSan) and its counters add up. */
static void test_random_garbage(void **state)
{
    (void)state;
    static proto_parser_t p;
    static proto_frame_t f;
    proto_parser_init(&p);
    uint32_t x = 12345u, results = 0;
    for (size_t i = 0; i < 200000u; i++) {
        x = x * 1664525u + 1013904223u;
        uint8_t b = (uint8_t)(x >> 24);
        /* delimiters now and then: often in the first half, rarely in the second (runs longer than a frame) */
        if ((x & (i < 100000u ? 0x3Fu : 0x3FFu)) == 0) {
            b = 0;
        }
        if (proto_parser_feed(&p, b, &f) != 0) {
            results++;
        }
    }
    uint32_t errs = 0;
    for (size_t c = 0; c < PROTO_ERR_COUNT; c++) {
        errs += p.n_err[c];
    }
    assert_int_equal(errs + p.n_ok, results);
    assert_true(errs > 1000u);
    assert_true(p.n_err[PROTO_ERR_OVERSIZE] > 0u);
}

static void test_can_vectors(void **state)
{
    (void)state;
    static proto_can_asm_t a;
    static proto_frame_t f;
    proto_can_frame_t fr[PROTO_CAN_MAX_FRAMES_PER_MSG];
    proto_can_asm_init(&a);
    for (size_t i = 0; i < PV_N_CAN; i++) {
        const pv_can_t *v = &pv_can[i];
        int n =
            proto_can_encode(v->type, v->seq, v->t_us, v->payload, v->payload_len, fr, PROTO_CAN_MAX_FRAMES_PER_MSG);
        if (n != v->n_frames) {
            fail_msg("%s: %d frames, expected %u", v->desc, n, v->n_frames);
        }
        for (int k = 0; k < n; k++) {
            assert_int_equal(fr[k].id, v->frames[k].id);
            assert_int_equal(fr[k].dlc, v->frames[k].dlc);
            assert_memory_equal(fr[k].data, v->frames[k].data, v->frames[k].dlc);
        }
        for (int k = 0; k < n; k++) {
            proto_can_frame_t in;
            memset(&in, 0, sizeof in);
            in.id = v->frames[k].id;
            in.dlc = v->frames[k].dlc;
            memcpy(in.data, v->frames[k].data, in.dlc);
            int rc = proto_can_asm_feed(&a, &in, &f);
            if (k + 1 < n) {
                assert_int_equal(rc, 0);
            } else {
                assert_int_equal(rc, 1);
            }
        }
        assert_int_equal(f.type, v->type);
        assert_int_equal(f.seq, v->dec_seq);
        assert_int_equal(f.t_us, v->dec_t_us);
        assert_int_equal(f.payload_len, v->payload_len);
        if (v->payload_len) {
            assert_memory_equal(f.payload, v->dec_payload, v->payload_len);
        }
        /* too small an output array fails cleanly */
        if (n > 1) {
            assert_int_equal(proto_can_encode(v->type, v->seq, v->t_us, v->payload, v->payload_len, fr, (size_t)n - 1u),
                             -PROTO_ERR_OVERSIZE);
        }
    }
    /* a serial-only message has no CAN mapping */
    uint8_t pl[PROTO_LEN_STATUS] = {0};
    assert_int_equal(proto_can_encode(PROTO_MSG_STATUS, 0, 0, pl, sizeof pl, fr, 16), -PROTO_ERR_UNKNOWN_TYPE);
    assert_int_equal(proto_can_encode(PROTO_MSG_IMU_SAMPLE, 0, 0, pl, sizeof pl, fr, 16), -PROTO_ERR_BAD_LENGTH);
}

static void test_can_malformed(void **state)
{
    (void)state;
    static proto_can_asm_t a;
    static proto_frame_t f;
    for (size_t i = 0; i < PV_N_CAN_BAD; i++) {
        const pv_can_bad_t *v = &pv_can_bad[i];
        proto_can_asm_init(&a);
        for (size_t k = 0; k < v->n; k++) {
            proto_can_frame_t in;
            memset(&in, 0, sizeof in);
            in.id = v->frames[k].id;
            in.dlc = v->frames[k].dlc;
            memcpy(in.data, v->frames[k].data, in.dlc);
            int rc = proto_can_asm_feed(&a, &in, &f);
            if (rc != v->expect[k]) {
                fail_msg("%s: frame %zu rc %d, expected %d", v->desc, k, rc, v->expect[k]);
            }
        }
    }
    /* random frames: never a crash, every outcome in range */
    proto_can_asm_init(&a);
    uint32_t x = 777u;
    for (size_t i = 0; i < 100000u; i++) {
        proto_can_frame_t in;
        x = x * 1664525u + 1013904223u;
        in.id = (uint16_t)((x >> 8) % 0x240u);
        in.dlc = (uint8_t)((x >> 20) % 10u);        /* includes invalid 9 */
        for (size_t k = 0; k < 8; k++) {
            x = x * 1664525u + 1013904223u;
            in.data[k] = (uint8_t)(x >> 24);
        }
        int rc = proto_can_asm_feed(&a, &in, &f);
        assert_true(rc >= -(int)PROTO_ERR_COUNT && rc <= 1);
        if (rc == 1) {
            assert_true(f.payload_len <= PROTO_MAX_PAYLOAD);
        }
    }
}

static void test_calib_blob(void **state)
{
    (void)state;
    static proto_calib_blob_t b;
    static uint8_t out[PROTO_CALIB_BLOB_LEN];
    for (size_t i = 0; i < PV_N_CALIB; i++) {
        const pv_calib_t *v = &pv_calib[i];
        memset(&b, 0, sizeof b);
        int rc = proto_calib_unpack(v->blob, v->len, &b);
        if (rc != v->expect) {
            fail_msg("calib %s: rc %d, expected %d", v->desc, rc, v->expect);
        }
        if (rc == PROTO_OK) {
            assert_int_equal(proto_calib_pack(&b, out), PROTO_CALIB_BLOB_LEN);
            assert_memory_equal(out, v->blob, PROTO_CALIB_BLOB_LEN);
            assert_int_equal(b.crc32, proto_crc32(v->blob, PROTO_CALIB_BLOB_LEN - 4u));
        }
    }
}

/* stream_config bounds: the generated check names the same field as protocols.bounds (vectors.json) */
static void test_stream_config_bounds(void **state)
{
    (void)state;
    for (size_t i = 0; i < PV_N_BOUNDS; i++) {
        const pv_bounds_t *v = &pv_bounds[i];
        proto_stream_config_t c;
        assert_int_equal(proto_unpack_stream_config(v->payload, v->len, &c), PROTO_OK);
        int got = proto_check_stream_config(&c);
        if (got != v->expect) {
            fail_msg("stream_config bounds %s: field %d, expected %d", v->desc, got, v->expect);
        }
    }
}

static void test_params(void **state)
{
    (void)state;
    params_t p, q;
    params_defaults(&p);
    for (size_t i = 0; i < PV_N_PARAMS; i++) {
        const pv_param_t *v = &pv_params[i];
        q = p;
        int rc = params_set(&p, v->id, v->bits);
        if (rc != v->expect) {
            fail_msg("param %u bits 0x%08lX: rc %d, expected %d", v->id, (unsigned long)v->bits, rc, v->expect);
        }
        if (rc == PROTO_OK) {
            uint32_t bits = 0;
            assert_int_equal(params_get(&p, v->id, &bits), PROTO_OK);
            assert_int_equal(bits, v->bits);
        } else {
            assert_memory_equal(&p, &q, sizeof p);   /* rejected: unchanged */
        }
    }
    uint32_t bits;
    assert_int_equal(params_get(&p, 0xFFFFu, &bits), PROTO_ERR_BAD_PARAM_ID);
    assert_null(params_find(0xFFFFu));
}

/* proto_parser_feed_buf on chunks of any size gives exactly the per-byte parser's outcomes, frames and counters
 * (garbage with delimiters, oversize runs and the good frames of the vectors mixed in). */
static void test_feed_buf_matches_bytes(void **state)
{
    (void)state;
    static proto_parser_t pb, pc;
    static proto_frame_t fb, fc;
    static uint8_t stream[60000];
    size_t n = 0;
    uint32_t x = 777u;
    while (n + 2u * PROTO_MAX_ENCODED_FRAME + 2u < sizeof stream) {
        x = x * 1664525u + 1013904223u;
        if ((x >> 28) < 6u) { /* a good frame */
            const pv_serial_t *v = &pv_serial[(x >> 8) % PV_N_SERIAL];
            memcpy(stream + n, v->frame, v->frame_len);
            n += v->frame_len;
        } else if ((x >> 24) == 0x9Fu) { /* now and then a run longer than any frame: oversize */
            memset(stream + n, 0x5A, PROTO_MAX_ENCODED_FRAME + 1u);
            n += PROTO_MAX_ENCODED_FRAME + 1u;
        } else {
            uint8_t b = (uint8_t)(x >> 16);
            if ((x & 0x1Fu) == 0u) {
                b = 0;
            }
            stream[n++] = b;
        }
    }
    proto_parser_init(&pb);
    proto_parser_init(&pc);
    size_t k = 0, oks = 0;
    for (size_t i = 0; i < n;) {
        x = x * 1664525u + 1013904223u;
        size_t chunk = 1u + (x >> 20) % 300u;
        if (chunk > n - i) {
            chunk = n - i;
        }
        size_t end = i + chunk;
        while (i < end) {
            size_t used = 0;
            int rc = proto_parser_feed_buf(&pc, stream + i, end - i, &used, &fc);
            assert_true(used >= 1u && used <= end - i);
            int want = 0;
            for (size_t j = 0; j < used; j++, k++) {
                want = proto_parser_feed(&pb, stream[k], &fb);
                if (j + 1u < used) {
                    assert_int_equal(want, 0);
                }
            }
            assert_int_equal(rc, want);
            if (rc == 1) {
                oks++;
                assert_int_equal(fc.type, fb.type);
                assert_int_equal(fc.seq, fb.seq);
                assert_int_equal(fc.payload_len, fb.payload_len);
                assert_memory_equal(fc.payload, fb.payload, fb.payload_len);
            }
            i += used;
        }
    }
    assert_int_equal(k, n);
    assert_true(oks > 100u);
    assert_int_equal(pc.n_ok, pb.n_ok);
    assert_int_equal(pc.len, pb.len);
    assert_memory_equal(pc.n_err, pb.n_err, sizeof pb.n_err);
    assert_true(pb.n_err[PROTO_ERR_OVERSIZE] > 0u);
}

/* The table CRC (four bytes a turn) equals the bitwise CRC-16/CCITT-FALSE on every length 0..70 and start value. */
static void test_crc16_matches_bitwise(void **state)
{
    (void)state;
    uint8_t data[70];
    uint32_t x = 12345u;
    for (size_t i = 0; i < sizeof data; i++) {
        x = x * 1664525u + 1013904223u;
        data[i] = (uint8_t)(x >> 24);
    }
    for (size_t len = 0; len <= sizeof data; len++) {
        uint16_t want = (uint16_t)(0xFFFFu - len * 977u);
        uint16_t start = want;
        for (size_t i = 0; i < len; i++) {
            want = (uint16_t)(want ^ (data[i] << 8));
            for (int b = 0; b < 8; b++) {
                want = (uint16_t)((want & 0x8000u) ? ((unsigned)want << 1) ^ 0x1021u : (unsigned)want << 1);
            }
        }
        assert_int_equal(proto_crc16_update(start, data, len), want);
    }
}

/* The parser's verdict on each delimited run equals proto_cobs_decode + proto_frame_check on those bytes (the
 * parser decodes with the zero test left out, as a run it collected holds no zero): good frames, frames with a
 * byte changed, truncated frames and random non-zero runs, fed whole and byte by byte. */
static void test_parser_decode_matches_cobs_decode(void **state)
{
    (void)state;
    static proto_parser_t p;
    static proto_frame_t f, g;
    static uint8_t run[400], body[PROTO_MAX_RAW_FRAME + 8];
    uint32_t x = 4242u;
    int verdicts[8] = {0};
    proto_parser_init(&p);
    for (int t = 0; t < 20000; t++) {
        x = x * 1664525u + 1013904223u;
        size_t n;
        if ((x >> 30) < 2u) { /* a vector frame (without its delimiter), maybe changed or cut */
            const pv_serial_t *v = &pv_serial[(x >> 8) % PV_N_SERIAL];
            n = v->frame_len - 1u;
            memcpy(run, v->frame, n);
            if ((x >> 29) & 1u) {
                run[(x >> 4) % n] = (uint8_t)(1u + (x >> 12) % 255u);
            }
            if (((x >> 2) & 3u) == 0u) {
                n = (x >> 16) % (n + 1u);
            }
        } else { /* random non-zero bytes */
            n = (x >> 8) % sizeof run;
            for (size_t i = 0; i < n; i++) {
                x = x * 1664525u + 1013904223u;
                run[i] = (uint8_t)(1u + (x >> 24) % 255u);
            }
        }
        size_t blen = 0;
        int want;
        if (n == 0) {
            want = 0;
        } else if (n > sizeof p.buf) {
            want = -PROTO_ERR_OVERSIZE;
        } else {
            want = proto_cobs_decode(run, n, body, sizeof p.body, &blen);
            if (want == PROTO_OK) {
                want = proto_frame_check(body, blen, &g);
            }
            want = want == PROTO_OK ? 1 : -want;
        }
        int got = 0;
        if (t & 1) {
            for (size_t i = 0; i < n; i++) {
                assert_int_equal(proto_parser_feed(&p, run[i], &f), 0);
            }
            got = proto_parser_feed(&p, 0, &f);
        } else {
            run[n] = 0;
            size_t used = 0;
            got = proto_parser_feed_buf(&p, run, n + 1u, &used, &f);
            assert_int_equal(used, n + 1u);
        }
        assert_int_equal(got, want);
        if (got == 1) {
            assert_int_equal(f.type, g.type);
            assert_int_equal(f.payload_len, g.payload_len);
            assert_memory_equal(f.payload, g.payload, g.payload_len);
        }
        verdicts[got < 0 ? -got : got]++;
    }
    assert_true(verdicts[1] > 1000 && verdicts[PROTO_ERR_BAD_CRC] > 1000 && verdicts[PROTO_ERR_COBS] > 100 &&
                verdicts[PROTO_ERR_OVERSIZE] > 100);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_crc),
        cmocka_unit_test(test_cobs),
        cmocka_unit_test(test_serial_vectors),
        cmocka_unit_test(test_malformed),
        cmocka_unit_test(test_corruption_exhaustive),
        cmocka_unit_test(test_random_garbage),
        cmocka_unit_test(test_feed_buf_matches_bytes),
        cmocka_unit_test(test_crc16_matches_bitwise),
        cmocka_unit_test(test_parser_decode_matches_cobs_decode),
        cmocka_unit_test(test_can_vectors),
        cmocka_unit_test(test_can_malformed),
        cmocka_unit_test(test_calib_blob),
        cmocka_unit_test(test_params),
        cmocka_unit_test(test_stream_config_bounds),
    };
    printf("protocol golden vectors: %u serial, %u malformed streams, %u CAN, %u CAN malformed, %u calib, "
           "%u params, %u stream_config bounds\n",
           PV_N_SERIAL, PV_N_MALFORMED, PV_N_CAN, PV_N_CAN_BAD, PV_N_CALIB, PV_N_PARAMS, PV_N_BOUNDS);
    return cmocka_run_group_tests_name("protocol", tests, NULL, NULL);
}
