/* cmocka: the twin port's own pieces - socketcand element parsing (what python-can sends), the byte FIFO, and the
 * storage file (slots created erased, bounds checked). Host only (twin_io.c is POSIX). */
#define _GNU_SOURCE
#include <setjmp.h>
#include <signal.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <cmocka.h>

#include "twin_io.h"

static void test_parse_send(void **state)
{
    (void)state;
    uint32_t id;
    int ext;
    uint8_t dlc, d[8];
    /* python-can: "< send 108 8 1 0 0 0 e8 3 0 0 >" (lowercase unpadded bytes) */
    assert_int_equal(tw_can_parse_send("send 108 8 1 0 0 0 e8 3 0 0", &id, &ext, &dlc, d), 0);
    assert_int_equal(id, 0x108);
    assert_int_equal(ext, 0);
    assert_int_equal(dlc, 8);
    assert_int_equal(d[4], 0xE8);
    assert_int_equal(tw_can_parse_send("send 1ABCDEF0 2 ff 10", &id, &ext, &dlc, d), 0);
    assert_int_equal(ext, 1);
    assert_int_equal(id, 0x1ABCDEF0u);
    assert_int_equal(tw_can_parse_send("send 010 0", &id, &ext, &dlc, d), 0);
    assert_int_equal(dlc, 0);
    /* malformed: too many bytes, dlc 9, id out of range, non-hex, missing bytes */
    assert_int_equal(tw_can_parse_send("send 010 1 1 2", &id, &ext, &dlc, d), -1);
    assert_int_equal(tw_can_parse_send("send 010 9 0 0 0 0 0 0 0 0 0", &id, &ext, &dlc, d), -1);
    assert_int_equal(tw_can_parse_send("send 800 0", &id, &ext, &dlc, d), -1);
    assert_int_equal(tw_can_parse_send("send 3FFFFFFFF 0", &id, &ext, &dlc, d), -1);
    assert_int_equal(tw_can_parse_send("send 01g 0", &id, &ext, &dlc, d), -1);
    assert_int_equal(tw_can_parse_send("send 010 2 1", &id, &ext, &dlc, d), -1);
    assert_int_equal(tw_can_parse_send("frame 010 0", &id, &ext, &dlc, d), -1);
}

static void test_fifo(void **state)
{
    (void)state;
    tw_fifo_t f;
    assert_int_equal(tw_fifo_init(&f, 8), 0);
    const uint8_t a[5] = {1, 2, 3, 4, 5};
    assert_int_equal(tw_fifo_put(&f, a, 5), 5);
    assert_int_equal(tw_fifo_put(&f, a, 5), 0); /* all or nothing */
    int p[2];
    assert_int_equal(pipe(p), 0);
    assert_int_equal(tw_fifo_flush(&f, p[1]), 0);
    assert_int_equal(f.len, 0);
    uint8_t b[8];
    assert_int_equal(read(p[0], b, sizeof b), 5);
    assert_memory_equal(a, b, 5);
    close(p[0]);
    assert_int_equal(tw_fifo_put(&f, a, 3), 3);
    assert_int_equal(tw_fifo_flush(&f, p[1]), -1); /* reader gone: hard error (SIGPIPE ignored below) */
    close(p[1]);
    tw_fifo_free(&f);
}

static void test_storage_file(void **state)
{
    (void)state;
    char path[] = "/tmp/pn_twin_store_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    close(fd);
    tw_storage_t st;
    char err[128];
    assert_int_equal(tw_storage_open(&st, path, 256, err, sizeof err), 0);
    uint8_t b[256];
    assert_int_equal(tw_storage_read(&st, 1, 0, b, 256), 0);
    for (int i = 0; i < 256; i++) {
        assert_int_equal(b[i], 0xFF); /* created erased */
    }
    const uint8_t w[4] = {9, 8, 7, 6};
    assert_int_equal(tw_storage_write(&st, 1, 252, w, 4), 0);
    assert_int_equal(tw_storage_write(&st, 1, 253, w, 4), -1); /* past the slot end */
    assert_int_equal(tw_storage_read(&st, 2, 0, b, 1), -1);    /* no slot C */
    tw_storage_close(&st);
    assert_int_equal(tw_storage_open(&st, path, 256, err, sizeof err), 0); /* reopened: content kept */
    assert_int_equal(tw_storage_read(&st, 1, 252, b, 4), 0);
    assert_memory_equal(b, w, 4);
    assert_int_equal(tw_storage_erase(&st, 1), 0);
    assert_int_equal(tw_storage_read(&st, 1, 252, b, 4), 0);
    assert_int_equal(b[0], 0xFF);
    tw_storage_close(&st);
    unlink(path);
    assert_int_equal(tw_storage_open(&st, "/nonexistent/dir/x", 256, err, sizeof err), -1);
    assert_non_null(strstr(err, "/nonexistent/dir/x"));
}

int main(void)
{
    signal(SIGPIPE, SIG_IGN); /* as the twin does: a gone reader is an error return, not a signal */
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_parse_send),
        cmocka_unit_test(test_fifo),
        cmocka_unit_test(test_storage_file),
    };
    return cmocka_run_group_tests_name("twin_io", tests, NULL, NULL);
}
