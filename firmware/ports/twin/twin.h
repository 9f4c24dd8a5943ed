/* twin.h - the host twin process: its options (twin_opts.c), its pn_port_t and endpoints (twin_port.c), the
 * simulated unit with sensors (twin_sim.c, with --sim) and the poll loop (main.c). */
#ifndef PYRANAV_TWIN_H
#define PYRANAV_TWIN_H

#include "app.h"
#include "twin_io.h"
#include "twin_sim.h"

#include <stdio.h>

enum {
    EXIT_OK = 0,       /* clean shutdown (SIGTERM/SIGINT, --exit-after-idle) */
    EXIT_USAGE = 2,    /* bad command line */
    EXIT_PORT = 3,     /* a serial/CAN/storage endpoint could not be created */
    EXIT_INIT = 4,     /* the core refused to initialise */
    EXIT_RUNTIME = 5,  /* an unrecoverable I/O error while running */
};

#define TWIN_SLOT_SIZE     4096u
#define TWIN_SERIAL_TX_CAP (16u << 20)

typedef struct {
    int ser_tcp;                /* 0 = pty */
    unsigned long ser_port, can_port;
    int can;                    /* --can given */
    int sim;                    /* --sim given: the simulated unit's sensors and control channel */
    unsigned long sim_port;
    const char *storage;        /* NULL = RAM */
    unsigned long unit_id, n_sensors, idle_s;
} twin_opts_t;

/* Parse argv. Returns -1 to go on, else the exit code (EXIT_OK after --help, EXIT_USAGE with a message). */
int twin_parse_args(int argc, char **argv, twin_opts_t *o, FILE *out, FILE *err);

typedef struct {
    tw_serial_t ser;
    tw_can_t can;
    int can_on;
    tw_storage_t st;
    int st_on;
    uint8_t *ram_storage; /* used without --storage: works like storage but forgets on exit */
    int reset_requested;
    uint64_t last_rx_us;
    pn_port_t port;
    app_cfg_t cfg;
    app_t app;
    int sim_on;
    int power_requested;        /* the control channel power-cycled the unit: re-initialise the core */
    tw_sim_t sim;               /* with --sim: the sensors, their control channel and the unit's clock */
} twin_t;

/* Open the endpoints and storage, fill t->port and t->cfg. Returns -1 on success, else the exit code. */
int twin_setup(twin_t *t, const twin_opts_t *o);
void twin_teardown(twin_t *t);
uint64_t twin_time_us(void *ctx);  /* the port's clock: the unit's (--sim) or the wall clock */
uint64_t twin_wall_us(void);
void twin_can_rx(void *user, uint32_t id, int ext, uint8_t dlc, const uint8_t *data);

#endif
