/* twin_io.c - POSIX I/O for the twin port: FIFOs, pty/TCP serial, socketcand server, storage file. */
#define _GNU_SOURCE
#include "twin_io.h"

#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <termios.h>
#include <unistd.h>

/* ---------------------------------------------------------------- FIFO */
int tw_fifo_init(tw_fifo_t *f, size_t cap)
{
    f->buf = malloc(cap); /* the port may allocate; the core never does */
    f->cap = f->buf ? cap : 0;
    f->head = f->len = 0;
    return f->buf ? 0 : -1;
}

void tw_fifo_free(tw_fifo_t *f)
{
    free(f->buf);
    f->buf = NULL;
    f->cap = f->head = f->len = 0;
}

size_t tw_fifo_put(tw_fifo_t *f, const uint8_t *p, size_t n)
{
    if (n > f->cap - f->len) {
        return 0;
    }
    if (f->head + f->len + n > f->cap) { /* compact so the data stays linear for write() */
        memmove(f->buf, f->buf + f->head, f->len);
        f->head = 0;
    }
    memcpy(f->buf + f->head + f->len, p, n);
    f->len += n;
    return n;
}

int tw_fifo_flush(tw_fifo_t *f, int fd)
{
    while (f->len > 0) {
        ssize_t w = write(fd, f->buf + f->head, f->len);
        if (w > 0) {
            f->head += (size_t)w;
            f->len -= (size_t)w;
            continue;
        }
        if (w < 0 && errno == EINTR) {
            continue;
        }
        if (w < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
            return 0;
        }
        return -1;
    }
    f->head = 0;
    return 0;
}

static int set_nonblock(int fd)
{
    int fl = fcntl(fd, F_GETFL, 0);
    return (fl < 0 || fcntl(fd, F_SETFL, fl | O_NONBLOCK) < 0) ? -1 : 0;
}

int tw_listen_tcp(uint16_t port, uint16_t *bound, char *err, size_t errlen)
{
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0) {
        snprintf(err, errlen, "socket: %s", strerror(errno));
        return -1;
    }
    int one = 1;
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    struct sockaddr_in a;
    memset(&a, 0, sizeof a);
    a.sin_family = AF_INET;
    a.sin_port = htons(port);
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK); /* loopback only: the bench is on this machine */
    if (bind(fd, (struct sockaddr *)&a, sizeof a) < 0 || listen(fd, 4) < 0) {
        snprintf(err, errlen, "cannot listen on 127.0.0.1:%u: %s", (unsigned)port, strerror(errno));
        close(fd);
        return -1;
    }
    socklen_t al = sizeof a;
    getsockname(fd, (struct sockaddr *)&a, &al);
    *bound = ntohs(a.sin_port);
    set_nonblock(fd);
    return fd;
}

/* ---------------------------------------------------------------- serial */
int tw_serial_open_pty(tw_serial_t *s, size_t txcap, char *err, size_t errlen)
{
    memset(s, 0, sizeof *s);
    s->kind = TW_SER_PTY;
    s->listen_fd = s->client_fd = s->slave_fd = -1;
    s->master_fd = posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
    if (s->master_fd < 0 || grantpt(s->master_fd) < 0 || unlockpt(s->master_fd) < 0) {
        snprintf(err, errlen, "cannot create pty: %s", strerror(errno));
        return -1;
    }
    const char *name = ptsname(s->master_fd);
    if (!name) {
        snprintf(err, errlen, "ptsname: %s", strerror(errno));
        return -1;
    }
    snprintf(s->pty_name, sizeof s->pty_name, "%s", name);
    s->slave_fd = open(name, O_RDWR | O_NOCTTY | O_CLOEXEC);
    if (s->slave_fd < 0) {
        snprintf(err, errlen, "cannot open %s: %s", name, strerror(errno));
        return -1;
    }
    /* Raw 8-bit line: no echo, no CR/LF mapping, no signals - binary COBS frames pass untouched. */
    struct termios t;
    if (tcgetattr(s->slave_fd, &t) < 0) {
        snprintf(err, errlen, "tcgetattr %s: %s", name, strerror(errno));
        return -1;
    }
    cfmakeraw(&t);
    t.c_cc[VMIN] = 1;
    t.c_cc[VTIME] = 0;
    if (tcsetattr(s->slave_fd, TCSANOW, &t) < 0) {
        snprintf(err, errlen, "tcsetattr %s: %s", name, strerror(errno));
        return -1;
    }
    set_nonblock(s->master_fd);
    if (tw_fifo_init(&s->tx, txcap) < 0) {
        snprintf(err, errlen, "out of memory");
        return -1;
    }
    return 0;
}

int tw_serial_open_tcp(tw_serial_t *s, uint16_t port, size_t txcap, char *err, size_t errlen)
{
    memset(s, 0, sizeof *s);
    s->kind = TW_SER_TCP;
    s->master_fd = s->slave_fd = s->client_fd = -1;
    s->listen_fd = tw_listen_tcp(port, &s->port, err, errlen);
    if (s->listen_fd < 0) {
        return -1;
    }
    if (tw_fifo_init(&s->tx, txcap) < 0) {
        snprintf(err, errlen, "out of memory");
        return -1;
    }
    return 0;
}

void tw_serial_close(tw_serial_t *s)
{
    int *fds[] = {&s->master_fd, &s->slave_fd, &s->listen_fd, &s->client_fd};
    for (size_t i = 0; i < sizeof fds / sizeof fds[0]; i++) {
        if (*fds[i] >= 0) {
            close(*fds[i]);
            *fds[i] = -1;
        }
    }
    tw_fifo_free(&s->tx);
}

int tw_serial_data_fd(const tw_serial_t *s) { return s->kind == TW_SER_PTY ? s->master_fd : s->client_fd; }

/* ---------------------------------------------------------------- socketcand */
int tw_can_open(tw_can_t *c, uint16_t port, const char *channel, char *err, size_t errlen)
{
    memset(c, 0, sizeof *c);
    for (int i = 0; i < TW_CAN_MAX_CLIENTS; i++) {
        c->cl[i].fd = -1;
    }
    snprintf(c->channel, sizeof c->channel, "%s", channel);
    c->listen_fd = tw_listen_tcp(port, &c->port, err, errlen);
    return c->listen_fd < 0 ? -1 : 0;
}

static void can_drop_client(tw_can_t *c, int i)
{
    if (c->cl[i].fd >= 0) {
        close(c->cl[i].fd);
    }
    c->cl[i].fd = -1;
    tw_fifo_free(&c->cl[i].tx);
}

void tw_can_close(tw_can_t *c)
{
    for (int i = 0; i < TW_CAN_MAX_CLIENTS; i++) {
        can_drop_client(c, i);
    }
    if (c->listen_fd >= 0) {
        close(c->listen_fd);
    }
    c->listen_fd = -1;
}

static void can_send_text(tw_can_client_t *cl, const char *s)
{
    tw_fifo_put(&cl->tx, (const uint8_t *)s, strlen(s));
    tw_fifo_flush(&cl->tx, cl->fd);
}

void tw_can_accept(tw_can_t *c)
{
    for (;;) {
        int fd = accept4(c->listen_fd, NULL, NULL, SOCK_CLOEXEC | SOCK_NONBLOCK);
        if (fd < 0) {
            return;
        }
        int slot = -1;
        for (int i = 0; i < TW_CAN_MAX_CLIENTS; i++) {
            if (c->cl[i].fd < 0) {
                slot = i;
                break;
            }
        }
        if (slot < 0) {
            close(fd); /* bus full */
            c->refused++;
            continue;
        }
        int one = 1;
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        tw_can_client_t *cl = &c->cl[slot];
        memset(cl, 0, sizeof *cl);
        cl->fd = fd;
        cl->state = TW_CAN_HELLO;
        if (tw_fifo_init(&cl->tx, 4u << 20) < 0) {
            close(fd);
            cl->fd = -1;
            continue;
        }
        /* python-can reads "< hi >" with one recv() and compares it whole: send it alone. */
        can_send_text(cl, "< hi >");
    }
}

static int hexval(int ch)
{
    if (ch >= '0' && ch <= '9') {
        return ch - '0';
    }
    if (ch >= 'a' && ch <= 'f') {
        return ch - 'a' + 10;
    }
    if (ch >= 'A' && ch <= 'F') {
        return ch - 'A' + 10;
    }
    return -1;
}

/* Parse a hex token at *p (stops at space/end); returns -1 if empty/invalid. */
static int parse_hex(const char **p, uint32_t *out, int *ndigits, int maxdigits)
{
    const char *s = *p;
    uint32_t v = 0;
    int n = 0;
    while (*s && *s != ' ') {
        int h = hexval((unsigned char)*s);
        if (h < 0 || n >= maxdigits) {
            return -1;
        }
        v = (v << 4) | (uint32_t)h;
        n++;
        s++;
    }
    if (n == 0) {
        return -1;
    }
    *out = v;
    if (ndigits) {
        *ndigits = n;
    }
    while (*s == ' ') {
        s++;
    }
    *p = s;
    return 0;
}

int tw_can_parse_send(const char *body, uint32_t *id, int *ext, uint8_t *dlc, uint8_t data[8])
{
    const char *p = body;
    if (strncmp(p, "send ", 5) != 0) {
        return -1;
    }
    p += 5;
    while (*p == ' ') {
        p++;
    }
    uint32_t v;
    int nd;
    if (parse_hex(&p, &v, &nd, 8) < 0) {
        return -1;
    }
    *ext = nd > 3; /* socketcand: 3 digits standard, 8 extended */
    if ((*ext && v > 0x1FFFFFFFu) || (!*ext && v > 0x7FFu)) {
        return -1;
    }
    *id = v;
    uint32_t len;
    if (parse_hex(&p, &len, NULL, 1) < 0 || len > 8) {
        return -1;
    }
    *dlc = (uint8_t)len;
    for (uint32_t i = 0; i < len; i++) {
        uint32_t b;
        if (parse_hex(&p, &b, NULL, 2) < 0) {
            return -1;
        }
        data[i] = (uint8_t)b;
    }
    return *p == '\0' ? 0 : -1;
}

static void can_element(tw_can_t *c, int i, const char *body, tw_can_rx_fn rx, void *user)
{
    tw_can_client_t *cl = &c->cl[i];
    char expect_open[64];
    snprintf(expect_open, sizeof expect_open, "open %s", c->channel);
    if (cl->state == TW_CAN_HELLO) {
        if (strcmp(body, expect_open) == 0) {
            cl->state = TW_CAN_OPEN;
            can_send_text(cl, "< ok >");
        } else {
            can_send_text(cl, "< error could not open bus >");
            c->refused++;
        }
        return;
    }
    if (strcmp(body, "rawmode") == 0) {
        cl->state = TW_CAN_RAW;
        can_send_text(cl, "< ok >");
        return;
    }
    if (strcmp(body, "echo") == 0) {
        can_send_text(cl, "< echo >");
        return;
    }
    uint32_t id;
    int ext;
    uint8_t dlc, data[8];
    if (cl->state == TW_CAN_RAW && tw_can_parse_send(body, &id, &ext, &dlc, data) == 0) {
        c->rx_frames++;
        tw_can_broadcast(c, i, id, ext, dlc, data, 0); /* other bus members see it too */
        rx(user, id, ext, dlc, data);
        return;
    }
    c->parse_errors++;
}

int tw_can_read(tw_can_t *c, int i, tw_can_rx_fn rx, void *user)
{
    tw_can_client_t *cl = &c->cl[i];
    char buf[4096];
    ssize_t n = read(cl->fd, buf, sizeof buf);
    if (n == 0 || (n < 0 && errno != EAGAIN && errno != EINTR && errno != EWOULDBLOCK)) {
        can_drop_client(c, i);
        return -1;
    }
    for (ssize_t k = 0; k < n; k++) {
        char ch = buf[k];
        if (ch == '<') { /* start of an element; a stray '<' restarts it */
            cl->in_elem = 1;
            cl->line_len = 0;
            continue;
        }
        if (!cl->in_elem) {
            continue;
        }
        if (ch == '>') {
            cl->in_elem = 0;
            /* trim spaces around the body */
            size_t a = 0, b = cl->line_len;
            while (a < b && cl->line[a] == ' ') {
                a++;
            }
            while (b > a && cl->line[b - 1] == ' ') {
                b--;
            }
            cl->line[b] = '\0';
            can_element(c, i, cl->line + a, rx, user);
            if (cl->fd < 0) {
                return -1;
            }
            continue;
        }
        if (cl->line_len + 1 >= TW_CAN_LINE_MAX) { /* oversize element: drop it */
            cl->in_elem = 0;
            c->parse_errors++;
            continue;
        }
        cl->line[cl->line_len++] = ch;
    }
    return 0;
}

int tw_can_broadcast(tw_can_t *c, int except, uint32_t id, int ext, uint8_t dlc, const uint8_t *data, uint64_t t_us)
{
    char line[96];
    char hex[17];
    if (dlc > 8) {
        dlc = 8;
    }
    for (uint8_t k = 0; k < dlc; k++) {
        snprintf(hex + 2 * k, 3, "%02X", data[k]);
    }
    hex[2 * dlc] = '\0';
    /* Data bytes contiguous, and the space before " >" kept even for dlc 0 (python-can splits on spaces). */
    if (ext) {
        snprintf(line, sizeof line, "< frame %08X %lu.%06lu %s >", (unsigned)(id & 0x1FFFFFFFu),
                 (unsigned long)(t_us / 1000000u), (unsigned long)(t_us % 1000000u), hex);
    } else {
        snprintf(line, sizeof line, "< frame %03X %lu.%06lu %s >", (unsigned)(id & 0x7FFu),
                 (unsigned long)(t_us / 1000000u), (unsigned long)(t_us % 1000000u), hex);
    }
    int any = 0, full = 0;
    size_t len = strlen(line);
    for (int i = 0; i < TW_CAN_MAX_CLIENTS; i++) {
        tw_can_client_t *cl = &c->cl[i];
        if (i == except || cl->fd < 0 || cl->state != TW_CAN_RAW) {
            continue;
        }
        if (tw_fifo_put(&cl->tx, (const uint8_t *)line, len) == len) {
            any = 1;
        } else {
            full = 1;
            c->dropped++;
        }
    }
    if (any) {
        c->tx_frames++;
    }
    return full ? 0 : 1;
}

/* ---------------------------------------------------------------- storage */
int tw_storage_open(tw_storage_t *st, const char *path, uint32_t slot_size, char *err, size_t errlen)
{
    st->slot_size = slot_size;
    st->fd = open(path, O_RDWR | O_CREAT | O_CLOEXEC, 0644);
    if (st->fd < 0) {
        snprintf(err, errlen, "cannot open storage file %s: %s", path, strerror(errno));
        return -1;
    }
    struct stat sb;
    if (fstat(st->fd, &sb) < 0) {
        snprintf(err, errlen, "stat %s: %s", path, strerror(errno));
        return -1;
    }
    off_t want = (off_t)2 * slot_size;
    if (sb.st_size < want) { /* new or short file: extend with erased (0xFF) bytes like fresh flash */
        uint8_t ff[256];
        memset(ff, 0xFF, sizeof ff);
        for (off_t o = sb.st_size; o < want;) {
            size_t n = (size_t)(want - o) < sizeof ff ? (size_t)(want - o) : sizeof ff;
            if (pwrite(st->fd, ff, n, o) != (ssize_t)n) {
                snprintf(err, errlen, "cannot initialise storage file %s: %s", path, strerror(errno));
                return -1;
            }
            o += (off_t)n;
        }
    }
    return 0;
}

void tw_storage_close(tw_storage_t *st)
{
    if (st->fd >= 0) {
        close(st->fd);
    }
    st->fd = -1;
}

static int slot_range(const tw_storage_t *st, unsigned slot, uint32_t off, size_t n)
{
    return slot < 2 && off <= st->slot_size && n <= (size_t)(st->slot_size - off);
}

int tw_storage_read(void *ctx, unsigned slot, uint32_t off, uint8_t *buf, size_t n)
{
    tw_storage_t *st = ctx;
    if (!slot_range(st, slot, off, n)) {
        return -1;
    }
    ssize_t r = pread(st->fd, buf, n, (off_t)slot * st->slot_size + off);
    return r == (ssize_t)n ? 0 : -1;
}

int tw_storage_write(void *ctx, unsigned slot, uint32_t off, const uint8_t *buf, size_t n)
{
    tw_storage_t *st = ctx;
    if (!slot_range(st, slot, off, n)) {
        return -1;
    }
    ssize_t w = pwrite(st->fd, buf, n, (off_t)slot * st->slot_size + off);
    if (w != (ssize_t)n) {
        return -1;
    }
    return fdatasync(st->fd) == 0 ? 0 : -1;
}

int tw_storage_erase(void *ctx, unsigned slot)
{
    tw_storage_t *st = ctx;
    if (slot >= 2) {
        return -1;
    }
    uint8_t ff[256];
    memset(ff, 0xFF, sizeof ff);
    for (uint32_t o = 0; o < st->slot_size; o += (uint32_t)sizeof ff) {
        size_t n = st->slot_size - o < sizeof ff ? st->slot_size - o : sizeof ff;
        if (pwrite(st->fd, ff, n, (off_t)slot * st->slot_size + o) != (ssize_t)n) {
            return -1;
        }
    }
    return fdatasync(st->fd) == 0 ? 0 : -1;
}
