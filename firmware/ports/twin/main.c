/* pyranav-twin - the firmware core compiled for the host, speaking the wire protocol over a pty or loopback TCP
 * serial endpoint and over CAN through a socketcand-protocol server. Single-threaded poll() loop.
 * Command line and exit codes: see usage() and docs/firmware.md. */
#define _GNU_SOURCE
#include "app.h"
#include "twin_io.h"

#include <errno.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/signalfd.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#ifndef PN_VERSION
#define PN_VERSION "0.0.0"
#endif
#ifndef PN_GIT_HASH
#define PN_GIT_HASH "unknown"
#endif
#ifndef PN_BUILD_ID
#define PN_BUILD_ID "twin-unknown"
#endif

enum {
    EXIT_OK = 0,       /* clean shutdown (SIGTERM/SIGINT, --exit-after-idle) */
    EXIT_USAGE = 2,    /* bad command line */
    EXIT_PORT = 3,     /* a serial/CAN/storage endpoint could not be created */
    EXIT_INIT = 4,     /* the core refused to initialise */
    EXIT_RUNTIME = 5,  /* an unrecoverable I/O error while running */
};

#define SLOT_SIZE 4096u
#define SERIAL_TX_CAP (16u << 20)

typedef struct {
    tw_serial_t ser;
    tw_can_t can;
    int can_on;
    tw_storage_t st;
    int st_on;
    uint8_t *ram_storage; /* used without --storage: works like storage but forgets on exit */
    int reset_requested;
    uint64_t last_rx_us;
    app_t app;
} twin_t;

static uint64_t twin_time_us(void *ctx)
{
    (void)ctx;
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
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
    if (slot > 1 || off > SLOT_SIZE || n > SLOT_SIZE - off) return -1;
    memcpy(buf, t->ram_storage + slot * SLOT_SIZE + off, n);
    return 0;
}

static int ram_write(void *ctx, unsigned slot, uint32_t off, const uint8_t *buf, size_t n)
{
    twin_t *t = ctx;
    if (slot > 1 || off > SLOT_SIZE || n > SLOT_SIZE - off) return -1;
    memcpy(t->ram_storage + slot * SLOT_SIZE + off, buf, n);
    return 0;
}

static int ram_erase(void *ctx, unsigned slot)
{
    twin_t *t = ctx;
    if (slot > 1) return -1;
    memset(t->ram_storage + slot * SLOT_SIZE, 0xFF, SLOT_SIZE);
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

static int file_erase(void *ctx, unsigned slot)
{
    return tw_storage_erase(&((twin_t *)ctx)->st, slot);
}

static int twin_sensors_read(void *ctx, pn_raw_sample_t *out)
{
    (void)ctx;
    (void)out;
    return -1; /* the twin has no sensors: replay only */
}

static void twin_request_reset(void *ctx)
{
    ((twin_t *)ctx)->reset_requested = 1;
}

static void can_rx_cb(void *user, uint32_t id, int ext, uint8_t dlc, const uint8_t *data)
{
    twin_t *t = user;
    app_on_can_rx(&t->app, id, ext, dlc, data);
}

static void usage(FILE *f)
{
    fprintf(f,
            "usage: pyranav-twin [--serial pty|tcp:PORT] [--can tcp:PORT] [--storage FILE] [--unit-id N]\n"
            "                    [--exit-after-idle S] [--help]\n"
            "\n"
            "The pyranav firmware core running on this host (the 'twin'). It speaks the pyranav wire protocol\n"
            "(COBS + CRC frames, see protocols/) on a serial endpoint and, with --can, CAN frames through a\n"
            "socketcand-protocol server (python-can: interface='socketcand', host='127.0.0.1', port=P, channel='can0').\n"
            "\n"
            "options:\n"
            "  --serial pty       create a pseudo-terminal in raw mode (default)\n"
            "  --serial tcp:PORT  listen on 127.0.0.1:PORT for one serial client (PORT 0 = ephemeral);\n"
            "                     a new connection replaces the previous one\n"
            "  --can tcp:PORT     socketcand server on 127.0.0.1:PORT, bus name can0 (PORT 0 = ephemeral)\n"
            "  --storage FILE     persistent calibration storage: two %u-byte slots (A, B) in FILE, created\n"
            "                     filled with 0xFF if missing; without it storage lives in RAM and is lost on exit\n"
            "  --unit-id N        unit id reported by the board (0..255, default 0)\n"
            "  --exit-after-idle S  exit (code 0) after S seconds without received bytes or frames (0 = never)\n"
            "  --help             this text\n"
            "\n"
            "On start it prints, one per line and flushed:\n"
            "  SERIAL pty /dev/pts/N   or   SERIAL tcp 127.0.0.1:PORT\n"
            "  CAN socketcand 127.0.0.1:PORT can0      (only with --can)\n"
            "  READY\n"
            "SIGTERM or SIGINT: clean shutdown, exit 0.\n"
            "exit codes: 0 clean shutdown, 2 bad command line, 3 cannot create an endpoint or open storage,\n"
            "            4 core init failed, 5 I/O error while running\n",
            SLOT_SIZE);
}

static int parse_uint(const char *s, unsigned long max, unsigned long *out)
{
    char *end;
    errno = 0;
    if (!s || !*s || *s == '-') return -1;
    unsigned long v = strtoul(s, &end, 10);
    if (errno || *end || v > max) return -1;
    *out = v;
    return 0;
}

int main(int argc, char **argv)
{
    const char *serial = "pty", *can = NULL, *storage = NULL;
    unsigned long unit_id = 0, idle_s = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--help") || !strcmp(a, "-h")) {
            usage(stdout);
            return EXIT_OK;
        }
        int takes = !strcmp(a, "--serial") || !strcmp(a, "--can") || !strcmp(a, "--storage") ||
                    !strcmp(a, "--unit-id") || !strcmp(a, "--exit-after-idle");
        if (!takes) {
            fprintf(stderr, "pyranav-twin: error: unknown option '%s' (see --help)\n", a);
            return EXIT_USAGE;
        }
        if (!v) {
            fprintf(stderr, "pyranav-twin: error: option %s needs a value (see --help)\n", a);
            return EXIT_USAGE;
        }
        i++;
        if (!strcmp(a, "--serial")) serial = v;
        else if (!strcmp(a, "--can")) can = v;
        else if (!strcmp(a, "--storage")) storage = v;
        else if (!strcmp(a, "--unit-id")) {
            if (parse_uint(v, 255, &unit_id) < 0) {
                fprintf(stderr, "pyranav-twin: error: --unit-id '%s': expected an integer 0..255\n", v);
                return EXIT_USAGE;
            }
        } else if (parse_uint(v, 86400u * 365u, &idle_s) < 0) {
            fprintf(stderr, "pyranav-twin: error: --exit-after-idle '%s': expected seconds >= 0\n", v);
            return EXIT_USAGE;
        }
    }
    unsigned long ser_port = 0, can_port = 0;
    int ser_tcp = 0;
    if (!strncmp(serial, "tcp:", 4)) {
        if (parse_uint(serial + 4, 65535, &ser_port) < 0) {
            fprintf(stderr, "pyranav-twin: error: --serial '%s': expected tcp:PORT with PORT 0..65535\n", serial);
            return EXIT_USAGE;
        }
        ser_tcp = 1;
    } else if (strcmp(serial, "pty") != 0) {
        fprintf(stderr, "pyranav-twin: error: --serial '%s': expected 'pty' or 'tcp:PORT'\n", serial);
        return EXIT_USAGE;
    }
    if (can && (strncmp(can, "tcp:", 4) || parse_uint(can + 4, 65535, &can_port) < 0)) {
        fprintf(stderr, "pyranav-twin: error: --can '%s': expected tcp:PORT with PORT 0..65535\n", can);
        return EXIT_USAGE;
    }

    static twin_t t; /* big (app state + buffers): keep it off the stack */
    char err[256];
    t.can.listen_fd = -1;
    t.st.fd = -1;
    if ((ser_tcp ? tw_serial_open_tcp(&t.ser, (uint16_t)ser_port, SERIAL_TX_CAP, err, sizeof err)
                 : tw_serial_open_pty(&t.ser, SERIAL_TX_CAP, err, sizeof err)) < 0) {
        fprintf(stderr, "pyranav-twin: error: serial: %s\n", err);
        return EXIT_PORT;
    }
    if (can) {
        if (tw_can_open(&t.can, (uint16_t)can_port, "can0", err, sizeof err) < 0) {
            fprintf(stderr, "pyranav-twin: error: CAN: %s\n", err);
            return EXIT_PORT;
        }
        t.can_on = 1;
    }
    pn_port_t port;
    memset(&port, 0, sizeof port);
    port.ctx = &t;
    port.time_us = twin_time_us;
    port.serial_write = twin_serial_write;
    port.can_send = t.can_on ? twin_can_send : NULL;
    port.storage_slot_size = SLOT_SIZE;
    if (storage) {
        if (tw_storage_open(&t.st, storage, SLOT_SIZE, err, sizeof err) < 0) {
            fprintf(stderr, "pyranav-twin: error: storage: %s\n", err);
            return EXIT_PORT;
        }
        t.st_on = 1;
        port.storage_read = file_read;
        port.storage_write = file_write;
        port.storage_erase = file_erase;
    } else {
        t.ram_storage = malloc(2 * SLOT_SIZE);
        if (!t.ram_storage) return EXIT_PORT;
        memset(t.ram_storage, 0xFF, 2 * SLOT_SIZE);
        port.storage_read = ram_read;
        port.storage_write = ram_write;
        port.storage_erase = ram_erase;
    }
    port.sensors_read = twin_sensors_read;
    port.request_reset = twin_request_reset;
    port.build.version = PN_VERSION;
    port.build.git_hash = PN_GIT_HASH;
    port.build.build_id = PN_BUILD_ID;
    port.build.target = "twin";

    app_cfg_t cfg;
    app_cfg_default(&cfg);
    cfg.unit_id = (uint8_t)unit_id;
    if (app_init(&t.app, &port, &cfg) < 0) {
        fprintf(stderr, "pyranav-twin: error: core init failed\n");
        return EXIT_INIT;
    }

    /* Signals arrive through a signalfd in the poll set: no handler, no global flag. */
    sigset_t sigs;
    sigemptyset(&sigs);
    sigaddset(&sigs, SIGTERM);
    sigaddset(&sigs, SIGINT);
    sigprocmask(SIG_BLOCK, &sigs, NULL);
    signal(SIGPIPE, SIG_IGN);
    int sfd = signalfd(-1, &sigs, SFD_CLOEXEC | SFD_NONBLOCK);
    if (sfd < 0) {
        fprintf(stderr, "pyranav-twin: error: signalfd: %s\n", strerror(errno));
        return EXIT_PORT;
    }

    if (ser_tcp) printf("SERIAL tcp 127.0.0.1:%u\n", (unsigned)t.ser.port);
    else printf("SERIAL pty %s\n", t.ser.pty_name);
    if (t.can_on) printf("CAN socketcand 127.0.0.1:%u %s\n", (unsigned)t.can.port, t.can.channel);
    printf("READY\n");
    fflush(stdout);

    int rc = EXIT_OK;
    static uint8_t rxbuf[65536];
    t.last_rx_us = twin_time_us(&t);
    for (;;) {
        struct pollfd pf[4 + TW_CAN_MAX_CLIENTS];
        int np = 0, i_sig, i_ser = -1, i_lis = -1, i_can = -1, i_cl[TW_CAN_MAX_CLIENTS];
        i_sig = np;
        pf[np++] = (struct pollfd){.fd = sfd, .events = POLLIN};
        int dfd = tw_serial_data_fd(&t.ser);
        if (dfd >= 0) {
            i_ser = np;
            pf[np++] = (struct pollfd){.fd = dfd, .events = (short)(POLLIN | (t.ser.tx.len ? POLLOUT : 0))};
        }
        if (t.ser.kind == TW_SER_TCP) {
            i_lis = np;
            pf[np++] = (struct pollfd){.fd = t.ser.listen_fd, .events = POLLIN};
        }
        if (t.can_on) {
            i_can = np;
            pf[np++] = (struct pollfd){.fd = t.can.listen_fd, .events = POLLIN};
        }
        for (int k = 0; k < TW_CAN_MAX_CLIENTS; k++) {
            i_cl[k] = -1;
            if (!t.can_on || t.can.cl[k].fd < 0) continue;
            i_cl[k] = np;
            pf[np++] = (struct pollfd){.fd = t.can.cl[k].fd,
                                       .events = (short)(POLLIN | (t.can.cl[k].tx.len ? POLLOUT : 0))};
        }
        int timeout_ms = 50;
        int pr = poll(pf, (nfds_t)np, timeout_ms);
        if (pr < 0) {
            if (errno == EINTR) continue;
            fprintf(stderr, "pyranav-twin: error: poll: %s\n", strerror(errno));
            rc = EXIT_RUNTIME;
            break;
        }
        uint64_t now = twin_time_us(&t);
        if (pf[i_sig].revents & POLLIN) {
            struct signalfd_siginfo si;
            if (read(sfd, &si, sizeof si) > 0) break; /* SIGTERM / SIGINT: clean exit */
        }
        if (i_lis >= 0 && (pf[i_lis].revents & POLLIN)) {
            int fd = accept4(t.ser.listen_fd, NULL, NULL, SOCK_CLOEXEC | SOCK_NONBLOCK);
            if (fd >= 0) {
                int one = 1;
                setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
                if (t.ser.client_fd >= 0) close(t.ser.client_fd); /* newest client wins */
                t.ser.client_fd = fd;
                t.ser.tx.len = t.ser.tx.head = 0; /* stale output was for the old client */
            }
        }
        if (i_ser >= 0 && (pf[i_ser].revents & (POLLIN | POLLHUP | POLLERR))) {
            ssize_t n = read(dfd, rxbuf, sizeof rxbuf);
            if (n > 0) {
                t.last_rx_us = now;
                app_on_serial_rx(&t.app, rxbuf, (size_t)n);
            } else if (t.ser.kind == TW_SER_TCP && (n == 0 || (errno != EAGAIN && errno != EINTR))) {
                close(t.ser.client_fd); /* client left; wait for the next one */
                t.ser.client_fd = -1;
                t.ser.tx.len = t.ser.tx.head = 0;
            }
        }
        if (t.can_on) {
            if (pf[i_can].revents & POLLIN) tw_can_accept(&t.can);
            for (int k = 0; k < TW_CAN_MAX_CLIENTS; k++) {
                if (i_cl[k] < 0 || t.can.cl[k].fd < 0) continue;
                if (pf[i_cl[k]].revents & (POLLIN | POLLHUP | POLLERR)) {
                    uint64_t before = t.can.rx_frames;
                    tw_can_read(&t.can, k, can_rx_cb, &t);
                    if (t.can.rx_frames != before) t.last_rx_us = now;
                }
            }
        }
        app_poll(&t.app);
        if (t.reset_requested) {
            t.reset_requested = 0;
            app_poll(&t.app); /* flush the ACK before re-initialising */
            app_init(&t.app, &port, &cfg);
        }
        /* Push queued output now (not only on POLLOUT): lowest latency for lockstep replay. */
        dfd = tw_serial_data_fd(&t.ser);
        if (dfd >= 0 && t.ser.tx.len && tw_fifo_flush(&t.ser.tx, dfd) < 0 && t.ser.kind == TW_SER_TCP) {
            close(t.ser.client_fd);
            t.ser.client_fd = -1;
            t.ser.tx.len = t.ser.tx.head = 0;
        }
        if (t.ser.kind == TW_SER_PTY && t.ser.tx.len == t.ser.tx.cap) {
            t.ser.tx.len = t.ser.tx.head = 0; /* nobody reads the pty: drop instead of stalling the core */
        }
        if (t.can_on)
            for (int k = 0; k < TW_CAN_MAX_CLIENTS; k++)
                if (t.can.cl[k].fd >= 0 && t.can.cl[k].tx.len && tw_fifo_flush(&t.can.cl[k].tx, t.can.cl[k].fd) < 0)
                    tw_can_read(&t.can, k, can_rx_cb, &t); /* notices the broken peer and drops it */
        if (idle_s && now - t.last_rx_us > (uint64_t)idle_s * 1000000u) break;
    }

    tw_serial_close(&t.ser);
    if (t.can_on) tw_can_close(&t.can);
    if (t.st_on) tw_storage_close(&t.st);
    free(t.ram_storage);
    close(sfd);
    return rc;
}
