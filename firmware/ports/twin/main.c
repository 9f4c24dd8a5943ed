/* pyranav-twin - the firmware core compiled for the host, speaking the wire protocol over a pty or loopback TCP
 * serial endpoint and over CAN through a socketcand-protocol server. Single-threaded poll() loop.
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
#include <unistd.h>

typedef struct {
    struct pollfd pf[4 + TW_CAN_MAX_CLIENTS];
    int n, sig, ser, lis, can, cl[TW_CAN_MAX_CLIENTS];
} pollset_t;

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
        if (!t->can_on || t->can.cl[k].fd < 0) continue;
        ps->cl[k] = ps->n;
        ps->pf[ps->n++] = (struct pollfd){.fd = t->can.cl[k].fd,
                                          .events = (short)(POLLIN | (t->can.cl[k].tx.len ? POLLOUT : 0))};
    }
}

/* The TCP serial client is gone (or replaced): drop its output and tell the core a session ended. */
static void serial_client_gone(twin_t *t)
{
    if (t->ser.client_fd >= 0) close(t->ser.client_fd);
    t->ser.client_fd = -1;
    t->ser.tx.len = t->ser.tx.head = 0;
    app_on_serial_session(&t->app);
}

static void serial_accept(twin_t *t)
{
    int fd = accept4(t->ser.listen_fd, NULL, NULL, SOCK_CLOEXEC | SOCK_NONBLOCK);
    if (fd < 0) return;
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    if (t->ser.client_fd >= 0) close(t->ser.client_fd); /* newest client wins */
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
    if (!t->can_on) return;
    if (ps->pf[ps->can].revents & POLLIN) tw_can_accept(&t->can);
    for (int k = 0; k < TW_CAN_MAX_CLIENTS; k++) {
        if (ps->cl[k] < 0 || t->can.cl[k].fd < 0) continue;
        if (ps->pf[ps->cl[k]].revents & (POLLIN | POLLHUP | POLLERR)) {
            uint64_t before = t->can.rx_frames;
            tw_can_read(&t->can, k, twin_can_rx, t);
            if (t->can.rx_frames != before) t->last_rx_us = now;
        }
    }
}

/* Push queued output now (not only on POLLOUT): lowest latency for lockstep replay. */
static void flush_outputs(twin_t *t)
{
    int dfd = tw_serial_data_fd(&t->ser);
    if (dfd >= 0 && t->ser.tx.len && tw_fifo_flush(&t->ser.tx, dfd) < 0 && t->ser.kind == TW_SER_TCP)
        serial_client_gone(t);
    if (t->ser.kind == TW_SER_PTY && t->ser.tx.len == t->ser.tx.cap)
        t->ser.tx.len = t->ser.tx.head = 0; /* nobody reads the pty: drop instead of stalling the core */
    if (!t->can_on) return;
    for (int k = 0; k < TW_CAN_MAX_CLIENTS; k++)
        if (t->can.cl[k].fd >= 0 && t->can.cl[k].tx.len && tw_fifo_flush(&t->can.cl[k].tx, t->can.cl[k].fd) < 0)
            tw_can_read(&t->can, k, twin_can_rx, t); /* notices the broken peer and drops it */
}

static int loop(twin_t *t, int sfd, unsigned long idle_s)
{
    t->last_rx_us = twin_time_us(t);
    for (;;) {
        pollset_t ps;
        pollset_build(&ps, t, sfd);
        if (poll(ps.pf, (nfds_t)ps.n, 50) < 0) {
            if (errno == EINTR) continue;
            fprintf(stderr, "pyranav-twin: error: poll: %s\n", strerror(errno));
            return EXIT_RUNTIME;
        }
        uint64_t now = twin_time_us(t);
        if (ps.pf[ps.sig].revents & POLLIN) {
            struct signalfd_siginfo si;
            if (read(sfd, &si, sizeof si) > 0) return EXIT_OK; /* SIGTERM / SIGINT: clean exit */
        }
        if (ps.lis >= 0 && (ps.pf[ps.lis].revents & POLLIN)) serial_accept(t);
        if (ps.ser >= 0 && tw_serial_data_fd(&t->ser) == ps.pf[ps.ser].fd &&
            (ps.pf[ps.ser].revents & (POLLIN | POLLHUP | POLLERR)))
            serial_read(t, now);
        can_events(t, &ps, now);
        app_poll(&t->app);
        if (t->reset_requested) {
            t->reset_requested = 0;
            app_poll(&t->app); /* flush the ACK before re-initialising */
            app_init(&t->app, &t->port, &t->cfg);
        }
        flush_outputs(t);
        if (idle_s && now - t->last_rx_us > (uint64_t)idle_s * 1000000u) return EXIT_OK;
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
    if (rc >= 0) return rc;
    static twin_t t; /* big (app state + buffers): keep it off the stack */
    rc = twin_setup(&t, &o);
    if (rc >= 0) return rc;
    if (app_init(&t.app, &t.port, &t.cfg) < 0) {
        fprintf(stderr, "pyranav-twin: error: core init failed\n");
        return EXIT_INIT;
    }
    int sfd = signal_fd();
    if (sfd < 0) {
        fprintf(stderr, "pyranav-twin: error: signalfd: %s\n", strerror(errno));
        return EXIT_PORT;
    }
    if (o.ser_tcp) printf("SERIAL tcp 127.0.0.1:%u\n", (unsigned)t.ser.port);
    else printf("SERIAL pty %s\n", t.ser.pty_name);
    if (t.can_on) printf("CAN socketcand 127.0.0.1:%u %s\n", (unsigned)t.can.port, t.can.channel);
    printf("READY\n");
    fflush(stdout);
    rc = loop(&t, sfd, o.idle_s);
    twin_teardown(&t);
    close(sfd);
    return rc;
}
