/* ramport.h - an in-memory port for the cmocka suites: storage in RAM (with fault injection), serial and CAN
 * output captured into buffers, a settable clock. Header-only so each suite stays one .c file. */
#ifndef PYRANAV_TEST_RAMPORT_H
#define PYRANAV_TEST_RAMPORT_H

#include <stdint.h>
#include <string.h>

#include "port.h"

#define RP_SLOT 4096u
#ifndef RP_OUT /* the on-target (QEMU) build overrides these to fit the emulated RAM */
#define RP_OUT 262144u
#endif
#ifndef RP_CAN_MAX
#define RP_CAN_MAX 4096u
#endif

typedef struct {
    uint32_t id;
    int ext;
    uint8_t dlc;
    uint8_t data[8];
} rp_can_frame_t;

typedef struct {
    uint8_t mem[2 * RP_SLOT];
    int fail_write_after; /* >= 0: the Nth storage_write from now on fails (simulated power loss), -1 never */
    int writes;
    uint64_t now_us;
    uint8_t out[RP_OUT];
    size_t out_len;
    size_t out_limit; /* serial_write accepts at most this many bytes per call (0 = unlimited) */
    rp_can_frame_t can[RP_CAN_MAX];
    size_t n_can;
    int resets;
} ramport_t;

static uint64_t rp_time(void *ctx) { return ((ramport_t *)ctx)->now_us; }

static size_t rp_write(void *ctx, const uint8_t *b, size_t n)
{
    ramport_t *r = ctx;
    if (r->out_limit && n > r->out_limit) {
        n = r->out_limit;
    }
    if (n > RP_OUT - r->out_len) {
        n = RP_OUT - r->out_len;
    }
    memcpy(r->out + r->out_len, b, n);
    r->out_len += n;
    return n;
}

static int rp_can_send(void *ctx, uint32_t id, int ext, uint8_t dlc, const uint8_t *data)
{
    ramport_t *r = ctx;
    if (r->n_can >= RP_CAN_MAX) {
        return 0;
    }
    rp_can_frame_t *f = &r->can[r->n_can++];
    f->id = id;
    f->ext = ext;
    f->dlc = dlc;
    memcpy(f->data, data, dlc);
    return 1;
}

static int rp_read(void *ctx, unsigned slot, uint32_t off, uint8_t *buf, size_t n)
{
    ramport_t *r = ctx;
    if (slot > 1 || off + n > RP_SLOT) {
        return -1;
    }
    memcpy(buf, r->mem + slot * RP_SLOT + off, n);
    return 0;
}

static int rp_swrite(void *ctx, unsigned slot, uint32_t off, const uint8_t *buf, size_t n)
{
    ramport_t *r = ctx;
    if (slot > 1 || off + n > RP_SLOT) {
        return -1;
    }
    if (r->fail_write_after >= 0 && r->writes++ >= r->fail_write_after) {
        return -1;
    }
    memcpy(r->mem + slot * RP_SLOT + off, buf, n);
    return 0;
}

static int rp_erase(void *ctx, unsigned slot)
{
    ramport_t *r = ctx;
    if (slot > 1) {
        return -1;
    }
    memset(r->mem + slot * RP_SLOT, 0xFF, RP_SLOT);
    return 0;
}

static void rp_reset(void *ctx) { ((ramport_t *)ctx)->resets++; }

static inline void ramport_init(ramport_t *r, pn_port_t *p)
{
    memset(r, 0, sizeof *r);
    memset(r->mem, 0xFF, sizeof r->mem);
    r->fail_write_after = -1;
    memset(p, 0, sizeof *p);
    p->ctx = r;
    p->time_us = rp_time;
    p->serial_write = rp_write;
    p->can_send = rp_can_send;
    p->storage_read = rp_read;
    p->storage_write = rp_swrite;
    p->storage_erase = rp_erase;
    p->storage_slot_size = RP_SLOT;
    p->request_reset = rp_reset;
    p->build.version = "0.1.0";
    p->build.git_hash = "abc1234";
    p->build.build_id = "test-build";
    p->build.target = "test";
}

#endif
