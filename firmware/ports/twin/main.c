/* pyranav-twin - the firmware core compiled for the host, speaking the wire protocol over a pty or loopback TCP
 * serial endpoint and over CAN through a socketcand-protocol server; with --sim a simulated unit with sensors
 * (twin_sim.c) fed by the bench's control channel. Single-threaded poll() loop.
 * Command line and exit codes: twin_opts.c and docs/firmware.md; port and endpoints: twin_port.c. */
#define _GNU_SOURCE
#include "twin.h"

#include <errno.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <string.h>
#include <sys/signalfd.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

typedef struct {
    struct pollfd pf[6 + TW_CAN_MAX_CLIENTS];
    int n, sig, ser, lis, can, cl[TW_CAN_MAX_CLIENTS], sim_lis, sim_cl;
} pollset_t;

/* The simulated unit's endpoint: its listener, and its client while there is room for more input. */
static void pollset_sim(pollset_t *ps, const twin_t *t)
{
    ps->sim_lis = ps->sim_cl = -1;
    if (!t->sim_on) {
        return;
    }
    ps->sim_lis = ps->n;
    ps->pf[ps->n++] = (struct pollfd){.fd = t->sim.listen_fd, .events = POLLIN};
    if (t->sim.client_fd >= 0) {
        ps->sim_cl = ps->n;
        ps->pf[ps->n++] = (struct pollfd){.fd = t->sim.client_fd, .events = tw_sim_want_input(&t->sim) ? POLLIN : 0};
    }
}

static void pollset_build(pollset_t *ps, const twin_t *t, int sfd)
{
    ps->n = 0;
    ps->ser = ps->lis = ps->can = -1;
    ps->sig = ps->n;
    ps->pf[ps->n++] = (struct pollfd){.fd = sfd, .events = POLLIN};
    int dfd = tw_serial_data_fd(&t->ser);
    if (dfd >= 0) {
        ps->ser = ps->n;
        ps->pf[ps->n++] = (struct pollfd){.fd = dfd, .events = (short)(POLLIN | (t->ser.tx.len ? POLLOUT : 0))};
    }
    if (t->ser.kind == TW_SER_TCP) {
        ps->lis = ps->n;
        ps->pf[ps->n++] = (struct pollfd){.fd = t->ser.listen_fd, .events = POLLIN};
    }
    if (t->can_on) {
        ps->can = ps->n;
        ps->pf[ps->n++] = (struct pollfd){.fd = t->can.listen_fd, .events = POLLIN};
    }
    for (int k = 0; k < TW_CAN_MAX_CLIENTS; k++) {
        ps->cl[k] = -1;
        if (!t->can_on || t->can.cl[k].fd < 0) {
            continue;
        }
        ps->cl[k] = ps->n;
        ps->pf[ps->n++] =
            (struct pollfd){.fd = t->can.cl[k].fd, .events = (short)(POLLIN | (t->can.cl[k].tx.len ? POLLOUT : 0))};
    }
    pollset_sim(ps, t);
}

/* The TCP serial client is gone (or replaced): drop its output and tell the core a session ended. */
static void serial_client_gone(twin_t *t)
{
    if (t->ser.client_fd >= 0) {
        close(t->ser.client_fd);
    }
    t->ser.client_fd = -1;
    t->ser.tx.len = t->ser.tx.head = 0;
    app_on_serial_session(&t->app);
}

static void serial_accept(twin_t *t)
{
    int fd = accept4(t->ser.listen_fd, NULL, NULL, SOCK_CLOEXEC | SOCK_NONBLOCK);
    if (fd < 0) {
        return;
    }
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    if (t->ser.client_fd >= 0) {
        close(t->ser.client_fd); /* newest client wins */
    }
    t->ser.client_fd = fd;
    t->ser.tx.len = t->ser.tx.head = 0; /* stale output was for the old client */
    app_on_serial_session(&t->app);     /* a half frame of the previous client must not eat the first command */
}

static void serial_read(twin_t *t, uint64_t now)
{
    static uint8_t rxbuf[65536];
    ssize_t n = read(tw_serial_data_fd(&t->ser), rxbuf, sizeof rxbuf);
    if (n > 0) {
        t->last_rx_us = now;
        app_on_serial_rx(&t->app, rxbuf, (size_t)n);
    } else if (t->ser.kind == TW_SER_TCP && (n == 0 || (errno != EAGAIN && errno != EINTR))) {
        serial_client_gone(t); /* client left; wait for the next one */
    }
}

static void can_events(twin_t *t, const pollset_t *ps, uint64_t now)
{
    if (!t->can_on) {
        return;
    }
    if (ps->pf[ps->can].revents & POLLIN) {
        tw_can_accept(&t->can);
    }
    for (int k = 0; k < TW_CAN_MAX_CLIENTS; k++) {
        if (ps->cl[k] < 0 || t->can.cl[k].fd < 0) {
            continue;
        }
        if (ps->pf[ps->cl[k]].revents & (POLLIN | POLLHUP | POLLERR)) {
            uint64_t before = t->can.rx_frames;
            tw_can_read(&t->can, k, twin_can_rx, t);
            if (t->can.rx_frames != before) {
                t->last_rx_us = now;
            }
        }
    }
}

/* Push queued output now (not only on POLLOUT): lowest latency for lockstep replay. */
static void flush_outputs(twin_t *t)
{
    int dfd = tw_serial_data_fd(&t->ser);
    if (dfd >= 0 && t->ser.tx.len && tw_fifo_flush(&t->ser.tx, dfd) < 0 && t->ser.kind == TW_SER_TCP) {
        serial_client_gone(t);
    }
    if (t->ser.kind == TW_SER_PTY && t->ser.tx.len == t->ser.tx.cap) {
        t->ser.tx.len = t->ser.tx.head = 0; /* nobody reads the pty: drop instead of stalling the core */
    }
    if (!t->can_on) {
        return;
    }
    for (int k = 0; k < TW_CAN_MAX_CLIENTS; k++) {
        if (t->can.cl[k].fd >= 0 && t->can.cl[k].tx.len && tw_fifo_flush(&t->can.cl[k].tx, t->can.cl[k].fd) < 0) {
            tw_can_read(&t->can, k, twin_can_rx, t); /* notices the broken peer and drops it */
        }
    }
}

/* ---- the simulated unit's hooks (twin_sim.c plays the control channel's messages through them) ---- */
#define SIM_TX_HIGH (64u * 1024u) /* lockstep: play on only while the host keeps the twin's output below this */

static int sim_may_run(void *user)
{
    const twin_t *t = user;
    if (t->ser.tx.len >= SIM_TX_HIGH) {
        return 0;
    }
    for (int k = 0; t->can_on && k < TW_CAN_MAX_CLIENTS; k++) {
        if (t->can.cl[k].fd >= 0 && t->can.cl[k].tx.len >= SIM_TX_HIGH) {
            return 0;
        }
    }
    return 1;
}

static void sim_after_tick(void *user)
{
    twin_t *t = user;
    app_poll(&t->app); /* live mode: the core reads the sensors through the driver */
    flush_outputs(t);
}

static void sim_power(void *user)
{
    twin_t *t = user;
    app_cfg_t cfg = t->cfg;
    cfg.reset_cause = PROTO_RESET_CAUSE_POWER_ON;
    app_init(&t->app, &t->port, &cfg);
}

static void sim_reply(void *user, const char *text, size_t n)
{
    twin_t *t = user;
    if (t->sim.client_fd >= 0 && send(t->sim.client_fd, text, n, MSG_NOSIGNAL) != (ssize_t)n) {
        fprintf(stderr, "pyranav-twin: sim: query reply not sent\n");
    }
}

/* poll() timeout: the unit's next due event in realtime mode (sub-millisecond), else a 50 ms heartbeat. */
static void sim_timeout(const twin_t *t, uint64_t wake, struct timespec *ts)
{
    uint64_t us = 50000u;
    uint64_t now = twin_wall_us();
    int live = t->app.mode == PROTO_MODE_LIVE || t->sim.q_len || t->sim.in_seg;
    if (wake == 0u) {
        us = 0u;
    } else if (wake != UINT64_MAX && live) {
        us = wake > now ? (wake - now < us ? wake - now : us) : 0u;
    }
    ts->tv_sec = (time_t)(us / 1000000u);
    ts->tv_nsec = (long)(us % 1000000u) * 1000L;
}

static void sim_events(twin_t *t, const pollset_t *ps)
{
    uint64_t wall = twin_wall_us();
    if (ps->sim_lis >= 0 && (ps->pf[ps->sim_lis].revents & POLLIN)) {
        tw_sim_accept(&t->sim, wall);
    }
    if (ps->sim_cl >= 0 && t->sim.client_fd == ps->pf[ps->sim_cl].fd &&
        (ps->pf[ps->sim_cl].revents & (POLLIN | POLLHUP | POLLERR))) {
        t->last_rx_us = wall;
        tw_sim_read(&t->sim, wall);
    }
}

static int loop(twin_t *t, int sfd, unsigned long idle_s)
{
    const tw_sim_hooks_t hooks = {t, sim_may_run, sim_after_tick, sim_power, sim_reply};
    uint64_t wake = UINT64_MAX;
    t->last_rx_us = twin_wall_us();
    for (;;) {
        pollset_t ps;
        pollset_build(&ps, t, sfd);
        struct timespec ts = {0, 50000000L};
        if (t->sim_on) {
            sim_timeout(t, wake, &ts);
        }
        if (ppoll(ps.pf, (nfds_t)ps.n, &ts, NULL) < 0) {
            if (errno == EINTR) {
                continue;
            }
            fprintf(stderr, "pyranav-twin: error: poll: %s\n", strerror(errno));
            return EXIT_RUNTIME;
        }
        uint64_t now = twin_wall_us();
        if (ps.pf[ps.sig].revents & POLLIN) {
            struct signalfd_siginfo si;
            if (read(sfd, &si, sizeof si) > 0) {
                return EXIT_OK; /* SIGTERM / SIGINT: clean exit */
            }
        }
        if (ps.lis >= 0 && (ps.pf[ps.lis].revents & POLLIN)) {
            serial_accept(t);
        }
        if (ps.ser >= 0 && tw_serial_data_fd(&t->ser) == ps.pf[ps.ser].fd &&
            (ps.pf[ps.ser].revents & (POLLIN | POLLHUP | POLLERR))) {
            serial_read(t, now);
        }
        can_events(t, &ps, now);
        if (t->sim_on) {
            sim_events(t, &ps);
            wake = tw_sim_step(&t->sim, twin_wall_us(), &hooks);
        }
        app_poll(&t->app);
        if (t->reset_requested) {
            t->reset_requested = 0;
            app_poll(&t->app); /* flush the ACK before re-initialising */
            flush_outputs(t);
            if (t->sim_on) {
                tw_sim_boot(&t->sim, twin_wall_us()); /* the board's boot brings the sensors up */
            }
            app_init(&t->app, &t->port, &t->cfg);
        }
        flush_outputs(t);
        if (idle_s && now - t->last_rx_us > (uint64_t)idle_s * 1000000u) {
            return EXIT_OK;
        }
    }
}

/* Signals arrive through a signalfd in the poll set: no handler, no global flag. */
static int signal_fd(void)
{
    sigset_t sigs;
    sigemptyset(&sigs);
    sigaddset(&sigs, SIGTERM);
    sigaddset(&sigs, SIGINT);
    sigprocmask(SIG_BLOCK, &sigs, NULL);
    signal(SIGPIPE, SIG_IGN);
    return signalfd(-1, &sigs, SFD_CLOEXEC | SFD_NONBLOCK);
}

int main(int argc, char **argv)
{
    twin_opts_t o;
    int rc = twin_parse_args(argc, argv, &o, stdout, stderr);
    if (rc >= 0) {
        return rc;
    }
    static twin_t t; /* big (app state + buffers): keep it off the stack */
    rc = twin_setup(&t, &o);
    if (rc >= 0) {
        return rc;
    }
    if (app_init(&t.app, &t.port, &t.cfg) < 0) {
        fprintf(stderr, "pyranav-twin: error: core init failed\n");
        return EXIT_INIT;
    }
    int sfd = signal_fd();
    if (sfd < 0) {
        fprintf(stderr, "pyranav-twin: error: signalfd: %s\n", strerror(errno));
        return EXIT_PORT;
    }
    if (o.ser_tcp) {
        printf("SERIAL tcp 127.0.0.1:%u\n", (unsigned)t.ser.port);
    } else {
        printf("SERIAL pty %s\n", t.ser.pty_name);
    }
    if (t.can_on) {
        printf("CAN socketcand 127.0.0.1:%u %s\n", (unsigned)t.can.port, t.can.channel);
    }
    if (t.sim_on) {
        printf("SIM tcp 127.0.0.1:%u\n", (unsigned)t.sim.port);
    }
    printf("READY\n");
    fflush(stdout);
    rc = loop(&t, sfd, o.idle_s);
    twin_teardown(&t);
    close(sfd);
    return rc;
}
