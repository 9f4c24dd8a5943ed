/* twin_port.c - the twin's pn_port_t (time, serial FIFO, CAN broadcast, storage file or RAM, link counters, the
 * simulated unit's sensors with --sim) and the set-up / tear-down of its endpoints. */
#define _GNU_SOURCE
#include "twin.h"

#include <stdlib.h>
#include <string.h>
#include <time.h>

#ifndef PN_VERSION
#define PN_VERSION "0.0.0"
#endif
#ifndef PN_GIT_HASH
#define PN_GIT_HASH "unknown"
#endif
#ifndef PN_BUILD_ID
#define PN_BUILD_ID "twin-unknown"
#endif

uint64_t twin_wall_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

/* With --sim the unit's clock (it follows the control channel in lockstep), else the wall clock. */
uint64_t twin_time_us(void *ctx)
{
    const twin_t *t = ctx;
    return t && t->sim_on ? tw_sim_now(&t->sim) : twin_wall_us();
}

static size_t twin_serial_write(void *ctx, const uint8_t *buf, size_t n)
{
    twin_t *t = ctx;
    return tw_fifo_put(&t->ser.tx, buf, n);
}

static int twin_can_send(void *ctx, uint32_t id, int ext, uint8_t dlc, const uint8_t *data)
{
    twin_t *t = ctx;
    return tw_can_broadcast(&t->can, -1, id, ext, dlc, data, twin_time_us(ctx));
}

static int ram_read(void *ctx, unsigned slot, uint32_t off, uint8_t *buf, size_t n)
{
    twin_t *t = ctx;
    if (slot > 1 || off > TWIN_SLOT_SIZE || n > TWIN_SLOT_SIZE - off) {
        return -1;
    }
    memcpy(buf, t->ram_storage + slot * TWIN_SLOT_SIZE + off, n);
    return 0;
}

static int ram_write(void *ctx, unsigned slot, uint32_t off, const uint8_t *buf, size_t n)
{
    twin_t *t = ctx;
    if (slot > 1 || off > TWIN_SLOT_SIZE || n > TWIN_SLOT_SIZE - off) {
        return -1;
    }
    memcpy(t->ram_storage + slot * TWIN_SLOT_SIZE + off, buf, n);
    return 0;
}

static int ram_erase(void *ctx, unsigned slot)
{
    twin_t *t = ctx;
    if (slot > 1) {
        return -1;
    }
    memset(t->ram_storage + slot * TWIN_SLOT_SIZE, 0xFF, TWIN_SLOT_SIZE);
    return 0;
}

static int file_read(void *ctx, unsigned slot, uint32_t off, uint8_t *buf, size_t n)
{
    return tw_storage_read(&((twin_t *)ctx)->st, slot, off, buf, n);
}

static int file_write(void *ctx, unsigned slot, uint32_t off, const uint8_t *buf, size_t n)
{
    return tw_storage_write(&((twin_t *)ctx)->st, slot, off, buf, n);
}

static int file_erase(void *ctx, unsigned slot) { return tw_storage_erase(&((twin_t *)ctx)->st, slot); }

static int twin_sensors_read(void *ctx, pn_raw_sample_t *out)
{
    twin_t *t = ctx;
    if (!t->sim_on) {
        return -1; /* without --sim the twin has no sensors: replay only */
    }
    return mpu_array_poll(&t->sim.arr, tw_sim_now(&t->sim), out); /* the driver, as on the board */
}

static int twin_sensor_info(void *ctx, pn_sensor_info_t *out)
{
    twin_t *t = ctx;
    if (!t->sim_on) {
        return -1;
    }
    mpu_array_info(&t->sim.arr, out);
    return 0;
}

static void twin_request_reset(void *ctx) { ((twin_t *)ctx)->reset_requested = 1; }

static void twin_link_stats(void *ctx, pn_link_stats_t *out)
{
    const twin_t *t = ctx;
    out->refused_clients = (uint32_t)t->can.refused;
    out->can_parse_errors = (uint32_t)t->can.parse_errors;
}

void twin_can_rx(void *user, uint32_t id, int ext, uint8_t dlc, const uint8_t *data)
{
    twin_t *t = user;
    app_on_can_rx(&t->app, id, ext, dlc, data);
}

static int setup_storage(twin_t *t, const twin_opts_t *o)
{
    char err[256];
    pn_port_t *p = &t->port;
    p->storage_slot_size = TWIN_SLOT_SIZE;
    if (o->storage) {
        if (tw_storage_open(&t->st, o->storage, TWIN_SLOT_SIZE, err, sizeof err) < 0) {
            fprintf(stderr, "pyranav-twin: error: storage: %s\n", err);
            return EXIT_PORT;
        }
        t->st_on = 1;
        p->storage_read = file_read;
        p->storage_write = file_write;
        p->storage_erase = file_erase;
        return -1;
    }
    t->ram_storage = malloc(2 * TWIN_SLOT_SIZE);
    if (!t->ram_storage) {
        return EXIT_PORT;
    }
    memset(t->ram_storage, 0xFF, 2 * TWIN_SLOT_SIZE);
    p->storage_read = ram_read;
    p->storage_write = ram_write;
    p->storage_erase = ram_erase;
    return -1;
}

int twin_setup(twin_t *t, const twin_opts_t *o)
{
    char err[256];
    t->can.listen_fd = -1;
    t->st.fd = -1;
    if ((o->ser_tcp ? tw_serial_open_tcp(&t->ser, (uint16_t)o->ser_port, TWIN_SERIAL_TX_CAP, err, sizeof err)
                    : tw_serial_open_pty(&t->ser, TWIN_SERIAL_TX_CAP, err, sizeof err)) < 0) {
        fprintf(stderr, "pyranav-twin: error: serial: %s\n", err);
        return EXIT_PORT;
    }
    if (o->can) {
        if (tw_can_open(&t->can, (uint16_t)o->can_port, "can0", err, sizeof err) < 0) {
            fprintf(stderr, "pyranav-twin: error: CAN: %s\n", err);
            return EXIT_PORT;
        }
        t->can_on = 1;
    }
    pn_port_t *p = &t->port;
    memset(p, 0, sizeof *p);
    p->ctx = t;
    p->time_us = twin_time_us;
    p->serial_write = twin_serial_write;
    p->can_send = t->can_on ? twin_can_send : NULL;
    int rc = setup_storage(t, o);
    if (rc >= 0) {
        return rc;
    }
    p->sensors_read = twin_sensors_read;
    if (o->sim) {
        tw_sim_init(&t->sim, (unsigned)o->n_sensors, twin_wall_us());
        if (tw_sim_listen(&t->sim, (uint16_t)o->sim_port, err, sizeof err) < 0) {
            fprintf(stderr, "pyranav-twin: error: sim: %s\n", err);
            return EXIT_PORT;
        }
        t->sim_on = 1;
        p->sensor_info = twin_sensor_info;
    }
    p->request_reset = twin_request_reset;
    p->link_stats = twin_link_stats;
    p->build.version = PN_VERSION;
    p->build.git_hash = PN_GIT_HASH;
    p->build.build_id = PN_BUILD_ID;
    p->build.target = "twin";
    app_cfg_default(&t->cfg);
    t->cfg.unit_id = (uint32_t)o->unit_id;
    t->cfg.n_sensors = (uint8_t)o->n_sensors;
    return -1;
}

void twin_teardown(twin_t *t)
{
    tw_serial_close(&t->ser);
    if (t->can_on) {
        tw_can_close(&t->can);
    }
    if (t->st_on) {
        tw_storage_close(&t->st);
    }
    if (t->sim_on) {
        tw_sim_close(&t->sim);
    }
    free(t->ram_storage);
    t->ram_storage = NULL;
}
