/* cmocka: A/B storage records - newest valid slot wins, corrupt or half-written slots are skipped. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include "ramport.h"
#include "proto_frame.h"
#include "storage.h"

static ramport_t rp;
static pn_port_t port;

static int setup(void **state)
{
    (void)state;
    ramport_init(&rp, &port);
    return 0;
}

static void fill(uint8_t *p, size_t n, uint8_t seed)
{
    for (size_t i = 0; i < n; i++) {
        p[i] = (uint8_t)(seed + 7u * i);
    }
}

static void test_crc32_check_value(void **state)
{
    (void)state;
    const uint8_t s[] = "123456789";
    /* the record CRC is the protocol's CRC-32 (zlib): check value, and a header CRC computed by hand */
    assert_int_equal(proto_crc32(s, 9), 0xCBF43926u);
    uint8_t a[10];
    for (int i = 0; i < 10; i++) {
        a[i] = (uint8_t)i;
    }
    store_t st;
    uint8_t got[10];
    size_t len;
    store_load(&port, &st, got, sizeof got, &len);
    assert_int_equal(store_save(&port, &st, a, 10), STORE_OK);
    uint32_t hc = (uint32_t)rp.mem[20] | ((uint32_t)rp.mem[21] << 8) | ((uint32_t)rp.mem[22] << 16) |
                  ((uint32_t)rp.mem[23] << 24);
    assert_int_equal(hc, proto_crc32(rp.mem, 20));
    assert_int_equal(rp.mem[0], 'P');
    assert_int_equal(rp.mem[3], 'T');
}

static void test_empty_storage(void **state)
{
    (void)state;
    store_t st;
    uint8_t buf[64];
    size_t len = 99;
    assert_int_equal(store_load(&port, &st, buf, sizeof buf, &len), STORE_EMPTY);
    assert_int_equal(st.slot, -1);
    assert_int_equal(st.state[0], STORE_EMPTY);
    assert_int_equal(st.state[1], STORE_EMPTY);
}

static void test_save_load_alternates(void **state)
{
    (void)state;
    store_t st;
    uint8_t a[300], b[300], got[300];
    size_t len;
    fill(a, sizeof a, 1);
    fill(b, sizeof b, 2);
    store_load(&port, &st, got, sizeof got, &len);
    assert_int_equal(store_save(&port, &st, a, 100), STORE_OK);
    assert_int_equal(st.slot, 0);
    assert_int_equal(st.gen, 1);
    assert_int_equal(store_save(&port, &st, b, 300), STORE_OK);
    assert_int_equal(st.slot, 1);
    assert_int_equal(st.gen, 2);
    store_t st2;
    assert_int_equal(store_load(&port, &st2, got, sizeof got, &len), STORE_OK);
    assert_int_equal(st2.slot, 1);
    assert_int_equal(st2.gen, 2);
    assert_int_equal(len, 300);
    assert_memory_equal(got, b, 300);
    /* third save overwrites the OLDER slot (A), B stays intact */
    assert_int_equal(store_save(&port, &st2, a, 50), STORE_OK);
    assert_int_equal(st2.slot, 0);
    assert_int_equal(st2.gen, 3);
    uint32_t gen;
    assert_int_equal(store_read_slot(&port, 1, got, sizeof got, &len, &gen), STORE_OK);
    assert_int_equal(gen, 2);
    assert_memory_equal(got, b, 300);
}

static void test_corrupt_newest_falls_back(void **state)
{
    (void)state;
    store_t st;
    uint8_t a[200], b[200], got[200];
    size_t len;
    fill(a, sizeof a, 3);
    fill(b, sizeof b, 4);
    store_load(&port, &st, got, sizeof got, &len);
    store_save(&port, &st, a, sizeof a); /* slot A gen 1 */
    store_save(&port, &st, b, sizeof b); /* slot B gen 2 */
    rp.mem[RP_SLOT + STORE_HDR_LEN + 17] ^= 0x10u; /* one bit flip in B's payload */
    assert_int_equal(store_load(&port, &st, got, sizeof got, &len), STORE_OK);
    assert_int_equal(st.slot, 0);
    assert_int_equal(st.state[1], STORE_BAD_CRC);
    assert_memory_equal(got, a, sizeof a);
    /* header corruption is detected too */
    rp.mem[RP_SLOT + 9] ^= 1u; /* B generation byte: header CRC now wrong */
    assert_int_equal(store_load(&port, &st, got, sizeof got, &len), STORE_OK);
    assert_int_equal(st.state[1], STORE_BAD_HDR);
    assert_int_equal(st.slot, 0);
}

static void test_half_written_slot_keeps_previous(void **state)
{
    (void)state;
    store_t st;
    uint8_t a[200], b[200], got[200];
    size_t len;
    fill(a, sizeof a, 5);
    fill(b, sizeof b, 6);
    store_load(&port, &st, got, sizeof got, &len);
    assert_int_equal(store_save(&port, &st, a, sizeof a), STORE_OK);
    /* power lost after the payload write, before the header (the commit) */
    rp.writes = 0;
    rp.fail_write_after = 1;
    assert_int_equal(store_save(&port, &st, b, sizeof b), STORE_IO);
    rp.fail_write_after = -1;
    store_t st2;
    assert_int_equal(store_load(&port, &st2, got, sizeof got, &len), STORE_OK);
    assert_int_equal(st2.slot, 0);
    assert_int_equal(st2.gen, 1);
    assert_int_equal(st2.state[1], STORE_EMPTY); /* erased, payload written, header still 0xFF */
    assert_memory_equal(got, a, sizeof a);
    /* the next save after the failure still goes to the non-newest slot and wins */
    assert_int_equal(store_save(&port, &st2, b, sizeof b), STORE_OK);
    assert_int_equal(store_load(&port, &st2, got, sizeof got, &len), STORE_OK);
    assert_int_equal(st2.slot, 1);
    assert_int_equal(st2.gen, 2);
    assert_memory_equal(got, b, sizeof b);
}

static void test_generation_wraps(void **state)
{
    (void)state;
    store_t st = {.slot = 1, .gen = 0xFFFFFFFFu, .state = {STORE_EMPTY, STORE_OK}};
    uint8_t a[8] = {1, 2, 3, 4, 5, 6, 7, 8}, got[8];
    size_t len;
    /* fake an old record at gen 0xFFFFFFFF in B by saving from A's perspective first */
    store_t pre = {.slot = 0, .gen = 0xFFFFFFFEu, .state = {STORE_OK, STORE_EMPTY}};
    assert_int_equal(store_save(&port, &pre, a, 8), STORE_OK); /* -> B, gen 0xFFFFFFFF */
    assert_int_equal(pre.slot, 1);
    st = pre;
    a[0] = 42;
    assert_int_equal(store_save(&port, &st, a, 8), STORE_OK); /* -> A, gen 0 (wrapped) */
    assert_int_equal(st.gen, 0);
    assert_int_equal(store_load(&port, &st, got, sizeof got, &len), STORE_OK);
    assert_int_equal(st.slot, 0); /* 0 is newer than 0xFFFFFFFF in serial-number arithmetic */
    assert_int_equal(got[0], 42);
}

static void test_backup_save_keeps_the_newest(void **state)
{
    (void)state;
    store_t st;
    uint8_t a[32], b[32], c[32], got[32];
    size_t len;
    fill(a, 32, 1);
    fill(b, 32, 2);
    fill(c, 32, 3);
    int slot = -1;
    store_load(&port, &st, got, sizeof got, &len);
    /* nothing stored: a backup is the only record, generation 1, and in use */
    assert_int_equal(store_save_backup(&port, &st, a, 32, &slot), STORE_OK);
    assert_int_equal(slot, 0);
    assert_int_equal(st.slot, 0);
    assert_int_equal(store_save(&port, &st, b, 32), STORE_OK); /* B, generation 2: newest */
    assert_int_equal(st.slot, 1);
    assert_int_equal(store_save_backup(&port, &st, c, 32, &slot), STORE_OK); /* over A, generation 1 */
    assert_int_equal(slot, 0);
    assert_int_equal(st.slot, 1);
    store_t st2;
    assert_int_equal(store_load(&port, &st2, got, sizeof got, &len), STORE_OK);
    assert_int_equal(st2.slot, 1); /* the newest is still B */
    assert_memory_equal(got, b, 32);
    uint32_t gen;
    assert_int_equal(store_read_slot(&port, 0, got, sizeof got, &len, &gen), STORE_OK);
    assert_memory_equal(got, c, 32);
    assert_int_equal(gen, st2.gen - 1u);
    /* power loss in the backup's header write: B untouched */
    rp.writes = 0;
    rp.fail_write_after = 1;
    assert_int_equal(store_save_backup(&port, &st2, a, 32, &slot), STORE_IO);
    rp.fail_write_after = -1;
    assert_int_equal(store_load(&port, &st, got, sizeof got, &len), STORE_OK);
    assert_int_equal(st.slot, 1);
    assert_memory_equal(got, b, 32);
}

static void test_too_big_and_no_port(void **state)
{
    (void)state;
    store_t st = {.slot = -1};
    static uint8_t big[RP_SLOT];
    uint8_t small[16];
    size_t len;
    assert_int_equal(store_save(&port, &st, big, RP_SLOT - STORE_HDR_LEN + 1), STORE_TOO_BIG);
    assert_int_equal(store_save(&port, &st, big, 100), STORE_OK);
    uint32_t gen;
    assert_int_equal(store_read_slot(&port, 0, small, sizeof small, &len, &gen), STORE_TOO_BIG);
    pn_port_t none = port;
    none.storage_write = NULL;
    assert_int_equal(store_load(&none, &st, small, sizeof small, &len), STORE_NO_PORT);
    assert_int_equal(store_save(&none, &st, small, 4), STORE_NO_PORT);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test_setup(test_crc32_check_value, setup),
        cmocka_unit_test_setup(test_empty_storage, setup),
        cmocka_unit_test_setup(test_save_load_alternates, setup),
        cmocka_unit_test_setup(test_corrupt_newest_falls_back, setup),
        cmocka_unit_test_setup(test_half_written_slot_keeps_previous, setup),
        cmocka_unit_test_setup(test_generation_wraps, setup),
        cmocka_unit_test_setup(test_too_big_and_no_port, setup),
        cmocka_unit_test_setup(test_backup_save_keeps_the_newest, setup),
    };
    return cmocka_run_group_tests_name("storage", tests, NULL, NULL);
}
