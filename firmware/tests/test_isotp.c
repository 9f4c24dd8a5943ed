/* cmocka: the core's ISO 15765-2 transport (isotp.c) between two real endpoints wired back to back, and against
 * hand-made frames for what a correct peer never sends: segmentation and reassembly, the receiver's flow control
 * (block size, STmin pacing), FC WAIT / overflow, the N_As / N_Bs / N_Cr timeouts, a busy link, malformed frames.
 * Expected frames are written from the standard's frame layout (isotp.h), not from the implementation. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include <cmocka.h>

#include "isotp.h"

#define WIRE_MAX 64

/* One direction of the bus: frames an endpoint sent, not yet delivered. busy: refuse (0), fail: error (< 0). */
typedef struct {
    uint8_t data[WIRE_MAX][8];
    uint8_t dlc[WIRE_MAX];
    uint16_t id[WIRE_MAX];
    int n, busy, fail;
} wire_t;

static int wire_send(void *ctx, uint16_t id, uint8_t dlc, const uint8_t *data)
{
    wire_t *w = ctx;
    if (w->fail) {
        return -1;
    }
    if (w->busy || w->n >= WIRE_MAX) {
        return 0;
    }
    memcpy(w->data[w->n], data, dlc);
    w->dlc[w->n] = dlc;
    w->id[w->n] = id;
    w->n++;
    return 1;
}

static const isotp_cfg_t CFG_A = {0x13, 0x12, 0, 0, 0xCC, 2, 1000000u, 1000000u, 1000000u};
static const isotp_cfg_t CFG_B = {0x12, 0x13, 0, 0, 0xAA, 2, 1000000u, 1000000u, 1000000u};

typedef struct {
    isotp_t a, b;
    wire_t wa, wb; /* frames sent by a / by b */
    uint8_t got[ISOTP_MAX_MSG];
    int got_len;
} pair_t;

static void pair_init(pair_t *p, const isotp_cfg_t *cb)
{
    memset(p, 0, sizeof *p);
    isotp_init(&p->a, &CFG_A, wire_send, &p->wa);
    isotp_init(&p->b, cb ? cb : &CFG_B, wire_send, &p->wb);
}

/* Deliver everything in flight both ways (a's frames to b first) until the bus is quiet; b's messages land in got. */
static int pump(pair_t *p, uint64_t now)
{
    int frames = 0;
    while (p->wa.n || p->wb.n) {
        wire_t wa = p->wa, wb = p->wb;
        p->wa.n = p->wb.n = 0;
        for (int i = 0; i < wa.n; i++, frames++) {
            const uint8_t *m = NULL;
            int n = isotp_rx(&p->b, wa.data[i], wa.dlc[i], now, &m);
            if (n > 0) {
                memcpy(p->got, m, (size_t)n);
                p->got_len = n;
            }
        }
        for (int i = 0; i < wb.n; i++, frames++) {
            const uint8_t *m = NULL;
            assert_int_equal(isotp_rx(&p->a, wb.data[i], wb.dlc[i], now, &m), 0);
        }
    }
    return frames;
}

static void fill(uint8_t *m, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        m[i] = (uint8_t)(i * 7u + 1u);
    }
}

static void test_single_frame_padded(void **state)
{
    (void)state;
    pair_t p;
    pair_init(&p, NULL);
    const uint8_t msg[5] = {1, 2, 3, 4, 5};
    assert_int_equal(isotp_send(&p.a, msg, sizeof msg, 0), ISOTP_OK);
    assert_int_equal(p.wa.n, 1);
    const uint8_t want[8] = {0x05, 1, 2, 3, 4, 5, 0xCC, 0xCC};
    assert_memory_equal(p.wa.data[0], want, 8);
    assert_int_equal(p.wa.id[0], 0x12);
    pump(&p, 0);
    assert_int_equal(p.got_len, 5);
    assert_memory_equal(p.got, msg, 5);
    assert_int_equal(p.a.st.tx_msgs, 1);
    assert_int_equal(p.b.st.rx_msgs, 1);
}

static void test_multi_frame_with_blocks(void **state)
{
    (void)state;
    isotp_cfg_t cb = CFG_B;
    cb.block_size = 2;
    pair_t p;
    pair_init(&p, &cb);
    uint8_t msg[94];
    fill(msg, sizeof msg);
    assert_int_equal(isotp_send(&p.a, msg, sizeof msg, 0), ISOTP_OK);
    const uint8_t ff[8] = {0x10, 94, msg[0], msg[1], msg[2], msg[3], msg[4], msg[5]};
    assert_int_equal(p.wa.n, 1);
    assert_memory_equal(p.wa.data[0], ff, 8);
    /* 94 = 6 in the FF + 13 CFs (12 x 7 + 4); FCs: after the FF and after CFs 2, 4, ..., 12 */
    assert_int_equal(pump(&p, 0), 1 + 13 + 7);
    assert_int_equal(p.got_len, 94);
    assert_memory_equal(p.got, msg, 94);
    assert_int_equal(p.a.st.tx_msgs, 1);
    assert_int_equal(p.a.tx_state, 0);
}

static void test_stmin_paces_consecutive_frames(void **state)
{
    (void)state;
    isotp_cfg_t cb = CFG_B;
    cb.st_min = 5; /* 5 ms between CFs */
    pair_t p;
    pair_init(&p, &cb);
    uint8_t msg[20];
    fill(msg, sizeof msg);
    isotp_send(&p.a, msg, sizeof msg, 1000);
    const uint8_t *m = NULL;
    isotp_rx(&p.b, p.wa.data[0], 8, 1000, &m); /* FF -> b's FC */
    p.wa.n = 0;
    assert_int_equal(p.wb.n, 1);
    const uint8_t fc[3] = {0x30, 0, 5};
    assert_memory_equal(p.wb.data[0], fc, 3);
    isotp_rx(&p.a, p.wb.data[0], 8, 1000, &m); /* FC: the first CF goes at once */
    assert_int_equal(p.wa.n, 1);
    assert_int_equal(p.wa.data[0][0], 0x21);
    assert_int_equal(isotp_due_us(&p.a, 1000), 5000u);
    isotp_poll(&p.a, 5999);
    assert_int_equal(p.wa.n, 1);
    isotp_poll(&p.a, 6000);
    assert_int_equal(p.wa.n, 2);
    assert_int_equal(p.wa.data[1][0], 0x22);
    assert_int_equal(p.a.st.tx_msgs, 1); /* 6 + 7 + 7 = 20: done */
    assert_int_equal(isotp_stmin_us(0x7F), 127000u);
    assert_int_equal(isotp_stmin_us(0xF1), 100u);
    assert_int_equal(isotp_stmin_us(0xF9), 900u);
    assert_int_equal(isotp_stmin_us(0x80), 127000u); /* reserved: the longest gap */
    assert_int_equal(isotp_stmin_us(0xFA), 127000u);
}

static void test_wrong_sequence_number_drops_reception(void **state)
{
    (void)state;
    pair_t p;
    pair_init(&p, NULL);
    const uint8_t *m = NULL;
    const uint8_t ff[8] = {0x10, 20, 1, 2, 3, 4, 5, 6};
    const uint8_t cf2[8] = {0x22, 7, 8, 9, 10, 11, 12, 13};
    assert_int_equal(isotp_rx(&p.b, ff, 8, 0, &m), 0);
    assert_int_equal(isotp_rx(&p.b, cf2, 8, 0, &m), 0);
    assert_int_equal(p.b.st.rx_bad_sn, 1);
    assert_int_equal(p.b.rx_active, 0);
    const uint8_t sf[3] = {0x02, 0xAB, 0xCD};
    assert_int_equal(isotp_rx(&p.b, sf, 3, 0, &m), 2); /* unpadded SF accepted */
    assert_int_equal(m[0], 0xAB);
    assert_int_equal(m[1], 0xCD);
}

static void test_reception_times_out_and_new_ff_restarts(void **state)
{
    (void)state;
    pair_t p;
    pair_init(&p, NULL);
    const uint8_t *m = NULL;
    const uint8_t ff[8] = {0x10, 20, 1, 2, 3, 4, 5, 6};
    const uint8_t cf1[8] = {0x21, 7, 8, 9, 10, 11, 12, 13};
    isotp_rx(&p.b, ff, 8, 0, &m);
    isotp_rx(&p.b, ff, 8, 10, &m); /* a new FF during the reception: the old one dropped, the new one kept */
    assert_int_equal(p.b.st.rx_interrupted, 1);
    assert_int_equal(p.b.rx_active, 1);
    isotp_poll(&p.b, 10 + 1000000u);
    assert_int_equal(p.b.rx_active, 1); /* N_Cr not yet passed */
    isotp_poll(&p.b, 11 + 1000000u);
    assert_int_equal(p.b.st.rx_timeouts, 1);
    assert_int_equal(isotp_rx(&p.b, cf1, 8, 20 + 1000000u, &m), 0); /* late CF: nobody expects it */
    assert_int_equal(p.b.st.rx_ignored, 1);
    assert_int_equal(p.b.st.rx_msgs, 0);
}

static void test_too_long_is_refused_with_overflow(void **state)
{
    (void)state;
    pair_t p;
    pair_init(&p, NULL);
    const uint8_t *m = NULL;
    const uint8_t ff[8] = {0x1F, 0xA0, 1, 2, 3, 4, 5, 6}; /* 4000 bytes */
    isotp_rx(&p.b, ff, 8, 0, &m);
    assert_int_equal(p.b.st.rx_overflows, 1);
    assert_int_equal(p.wb.n, 1);
    assert_int_equal(p.wb.data[0][0], 0x32);
    assert_int_equal(p.b.rx_active, 0);
    /* the sender side: an overflow FC aborts the message, the next queued one goes */
    uint8_t big[40], small[3] = {9, 8, 7};
    fill(big, sizeof big);
    isotp_send(&p.a, big, sizeof big, 0);
    isotp_send(&p.a, small, sizeof small, 0);
    assert_int_equal(p.wa.n, 1);
    isotp_rx(&p.a, p.wb.data[0], 8, 0, &m);
    assert_int_equal(p.a.st.tx_aborted, 1);
    assert_int_equal(p.wa.n, 2);
    assert_int_equal(p.wa.data[1][0], 0x03);
    assert_int_equal(isotp_send(&p.a, big, 0, 0), ISOTP_E_SIZE);
    assert_int_equal(isotp_send(&p.a, big, ISOTP_MAX_MSG + 1u, 0), ISOTP_E_SIZE);
}

static void test_flow_control_wait_and_limit(void **state)
{
    (void)state;
    pair_t p;
    pair_init(&p, NULL); /* a: wft_max 2 */
    uint8_t msg[30];
    fill(msg, sizeof msg);
    isotp_send(&p.a, msg, sizeof msg, 0);
    const uint8_t wait[3] = {0x31, 0, 0};
    const uint8_t *m = NULL;
    isotp_rx(&p.a, wait, 3, 100, &m);
    isotp_rx(&p.a, wait, 3, 200, &m);
    isotp_poll(&p.a, 200 + 999999u); /* each WAIT restarts N_Bs */
    assert_int_equal(p.a.st.tx_timeouts + p.a.st.tx_aborted, 0);
    isotp_rx(&p.a, wait, 3, 300, &m); /* the third WAIT in a row: more than wft_max */
    assert_int_equal(p.a.st.tx_aborted, 1);
    assert_int_equal(p.a.q_count, 0);
    /* no FC at all: N_Bs */
    isotp_send(&p.a, msg, sizeof msg, 1000);
    isotp_poll(&p.a, 1000 + 1000000u);
    assert_int_equal(p.a.st.tx_timeouts, 0);
    isotp_poll(&p.a, 1001 + 1000000u);
    assert_int_equal(p.a.st.tx_timeouts, 1);
    assert_int_equal(p.a.q_count, 0);
    const uint8_t stray_fc[3] = {0x30, 0, 0};
    isotp_rx(&p.a, stray_fc, 3, 2000000u, &m); /* FC with nothing being sent */
    assert_int_equal(p.a.st.rx_ignored, 1);
}

static void test_busy_link_retries_then_gives_up(void **state)
{
    (void)state;
    pair_t p;
    pair_init(&p, NULL);
    const uint8_t msg[4] = {1, 2, 3, 4};
    p.wa.busy = 1;
    for (unsigned i = 0; i <= ISOTP_TXQ; i++) {
        assert_int_equal(isotp_send(&p.a, msg, sizeof msg, 0), ISOTP_OK);
    }
    assert_int_equal(isotp_send(&p.a, msg, sizeof msg, 0), ISOTP_E_FULL);
    assert_int_equal(p.a.st.tx_queue_full, 1);
    assert_int_equal(isotp_due_us(&p.a, 0), 0u); /* a frame to retry */
    p.wa.busy = 0;
    isotp_poll(&p.a, 10);
    assert_int_equal(p.wa.n, (int)ISOTP_TXQ + 1); /* SFs go back to back */
    assert_int_equal(p.a.st.tx_msgs, ISOTP_TXQ + 1u);
    assert_int_equal(isotp_due_us(&p.a, 10), UINT32_MAX);
    /* busy for longer than N_As: that message is dropped */
    p.wa.busy = 1;
    isotp_send(&p.a, msg, sizeof msg, 100);
    isotp_poll(&p.a, 100 + 1000001u);
    assert_int_equal(p.a.st.tx_timeouts, 1);
    assert_int_equal(p.a.q_count, 0);
    /* a send error drops the message at once */
    p.wa.busy = 0;
    p.wa.fail = 1;
    isotp_send(&p.a, msg, sizeof msg, 0);
    assert_int_equal(p.a.st.tx_aborted, 1);
    assert_int_equal(p.a.q_count, 0);
}

static void test_malformed_frames_ignored(void **state)
{
    (void)state;
    pair_t p;
    pair_init(&p, NULL);
    const uint8_t *m = NULL;
    const uint8_t sf0[8] = {0x00, 1, 2, 3, 4, 5, 6, 7};  /* SF_DL 0: the CAN FD escape */
    const uint8_t sf_long[4] = {0x05, 1, 2, 3};            /* says 5, carries 3 */
    const uint8_t ff_short[6] = {0x10, 20, 1, 2, 3, 4};    /* an FF must fill its frame */
    const uint8_t ff_small[8] = {0x10, 7, 1, 2, 3, 4, 5, 6}; /* 7 bytes fit an SF */
    const uint8_t bad_pci[8] = {0x40, 0, 0, 0, 0, 0, 0, 0};
    const uint8_t cf[8] = {0x21, 0, 0, 0, 0, 0, 0, 0};
    assert_int_equal(isotp_rx(&p.b, sf0, 8, 0, &m), 0);
    assert_int_equal(isotp_rx(&p.b, sf_long, 4, 0, &m), 0);
    assert_int_equal(isotp_rx(&p.b, ff_short, 6, 0, &m), 0);
    assert_int_equal(isotp_rx(&p.b, ff_small, 8, 0, &m), 0);
    assert_int_equal(isotp_rx(&p.b, bad_pci, 8, 0, &m), 0);
    assert_int_equal(isotp_rx(&p.b, cf, 8, 0, &m), 0);
    assert_int_equal(isotp_rx(&p.b, cf, 0, 0, &m), 0);
    assert_int_equal(isotp_rx(&p.b, cf, 9, 0, &m), 0);
    assert_int_equal(p.b.st.rx_ignored, 8);
    assert_int_equal(p.b.st.rx_msgs, 0);
    assert_int_equal(p.wb.n, 0); /* no FC for any of them */
    /* a CF too short for its share of the message ends the reception */
    const uint8_t ff[8] = {0x10, 20, 1, 2, 3, 4, 5, 6};
    const uint8_t cf_short[3] = {0x21, 7, 8};
    isotp_rx(&p.b, ff, 8, 0, &m);
    assert_int_equal(isotp_rx(&p.b, cf_short, 3, 0, &m), 0);
    assert_int_equal(p.b.rx_active, 0);
    /* reset drops transfers and the queue */
    uint8_t big[30];
    fill(big, sizeof big);
    isotp_send(&p.a, big, sizeof big, 0);
    isotp_reset(&p.a);
    assert_int_equal(p.a.q_count, 0);
    assert_int_equal(p.a.tx_state, 0);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_single_frame_padded),
        cmocka_unit_test(test_multi_frame_with_blocks),
        cmocka_unit_test(test_stmin_paces_consecutive_frames),
        cmocka_unit_test(test_wrong_sequence_number_drops_reception),
        cmocka_unit_test(test_reception_times_out_and_new_ff_restarts),
        cmocka_unit_test(test_too_long_is_refused_with_overflow),
        cmocka_unit_test(test_flow_control_wait_and_limit),
        cmocka_unit_test(test_busy_link_retries_then_gives_up),
        cmocka_unit_test(test_malformed_frames_ignored),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
