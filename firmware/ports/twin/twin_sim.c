/* twin_sim.c - the twin's simulated unit: register fakes behind the real MPU-9250 driver, fed over the control
 * channel, and the unit's clock (see twin_sim.h). */
#define _GNU_SOURCE
#include "twin_sim.h"
#include "twin_io.h"

#include <errno.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

static void sim_drdy(fake_bus_t *fb, unsigned cs)
{
    tw_sim_t *s = fb->user;
    if (cs < s->arr.n) {
        mpu_on_drdy(&s->arr.dev[cs]); /* the INT line of chip cs (the board: EXTI) */
    }
}

void tw_sim_set_clock(tw_sim_t *s, int lockstep, uint64_t wall_us)
{
    s->lockstep = lockstep != 0;
    s->u0 = s->fb.t_us;
    s->wall0 = wall_us;
}

void tw_sim_boot(tw_sim_t *s, uint64_t wall_us)
{
    mpu_cfg_default(&s->cfg);
    mpu_bus_t bus = fake_bus_port(&s->fb);
    (void)mpu_array_init(&s->arr, &bus, &s->cfg, s->n_chips); /* the driver's bring-up: ~0.5 s of unit time */
    s->in_seg = 0;
    s->last_end = s->fb.t_us;
    tw_sim_set_clock(s, s->lockstep, wall_us);
}

void tw_sim_init(tw_sim_t *s, unsigned n_chips, uint64_t wall_us)
{
    memset(s, 0, sizeof *s);
    s->listen_fd = s->client_fd = -1;
    s->n_chips = n_chips >= 1u && n_chips <= PN_MAX_SENSORS ? n_chips : PN_MAX_SENSORS;
    fake_bus_init(&s->fb);
    for (unsigned i = s->n_chips; i < 4u; i++) {
        s->fb.chip[i].present = 0;
    }
    s->fb.on_int = sim_drdy;
    s->fb.user = s;
    tw_sim_boot(s, wall_us);
}

uint64_t tw_sim_now(const tw_sim_t *s) { return s->fb.t_us; }

uint64_t tw_sim_wall_at(const tw_sim_t *s, uint64_t u) { return u > s->u0 ? s->wall0 + (u - s->u0) : s->wall0; }

static uint64_t target_at(const tw_sim_t *s, uint64_t wall_us)
{
    return wall_us > s->wall0 ? s->u0 + (wall_us - s->wall0) : s->u0;
}

/* Payload length a message type must have (-1: unknown type; SAMPLE: from its chip count p[3]). */
static int expected_len(uint8_t type, const uint8_t *p)
{
    switch (type) {
    case TW_SIM_CLOCK: return 1;
    case TW_SIM_CHIP: return 7;
    case TW_SIM_POWER: return 0;
    case TW_SIM_FAULT: return 3;
    case TW_SIM_QUERY: return 1;
    case TW_SIM_SAMPLE: return p[3] <= PN_MAX_SENSORS ? 4 + 21 * (int)p[3] : -1;
    default: return -1;
    }
}

int tw_sim_feed(tw_sim_t *s, const uint8_t *buf, size_t n)
{
    if (n > sizeof s->rx - s->rx_len) {
        return -1; /* the caller reads only when tw_sim_want_input */
    }
    memcpy(s->rx + s->rx_len, buf, n);
    s->rx_len += n;
    size_t off = 0;
    while (s->rx_len - off >= 3u && s->q_len < TW_SIM_QUEUE) {
        const uint8_t *h = s->rx + off;
        size_t len = (size_t)h[1] | ((size_t)h[2] << 8);
        if (h[0] == TW_SIM_SAMPLE && len <= TW_SIM_MSG_MAX && s->rx_len - off < 7u) {
            break; /* its n not here yet */
        }
        int want = len <= TW_SIM_MSG_MAX ? expected_len(h[0], h + 3) : -1;
        if (want < 0 || (size_t)want != len) { /* an unknown type or a wrong length: not our bench */
            s->bad++;
            s->rx_len = 0;
            return -1;
        }
        if (s->rx_len - off < 3u + len) {
            break;
        }
        tw_sim_msg_t *m = &s->q[(s->q_head + s->q_len) % TW_SIM_QUEUE];
        m->type = h[0];
        m->len = (uint8_t)len;
        memcpy(m->p, h + 3, len);
        s->q_len++;
        off += 3u + len;
    }
    memmove(s->rx, s->rx + off, s->rx_len - off);
    s->rx_len -= off;
    return 0;
}

int tw_sim_want_input(const tw_sim_t *s) { return s->q_len < TW_SIM_QUEUE && s->rx_len < sizeof s->rx / 2u; }

static int16_t le16s(const uint8_t *p) { return (int16_t)(uint16_t)((uint16_t)p[0] | ((uint16_t)p[1] << 8)); }

static void apply_sample(tw_sim_t *s, const tw_sim_msg_t *m)
{
    unsigned dt = (unsigned)m->p[0] | ((unsigned)m->p[1] << 8);
    for (unsigned i = 0; i < m->p[3]; i++) {
        const uint8_t *c = m->p + 4 + 21 * i;
        fake_chip_t *ch = &s->fb.chip[i];
        ch->raw_input = 1;
        ch->raw_fs = m->p[2];
        for (unsigned k = 0; k < 3; k++) {
            ch->raw_acc[k] = le16s(c + 1 + 2 * k);
            ch->raw_gyr[k] = le16s(c + 9 + 2 * k);
            if (c[0] & 1u) {
                ch->raw_mag[k] = le16s(c + 15 + 2 * k);
            }
        }
        ch->raw_temp = le16s(c + 7);
    }
    if (s->applied && s->fb.t_us > s->last_end) { /* realtime: the unit ran on the last input, no data came */
        s->late++;
        s->late_us += s->fb.t_us - s->last_end;
    }
    s->in_seg = 1;
    s->seg_end = s->fb.t_us + dt;
}

static void apply_fault(tw_sim_t *s, const uint8_t *p)
{
    if (p[0] >= 4u) {
        return;
    }
    fake_chip_t *c = &s->fb.chip[p[0]];
    switch (p[1]) {
    case TW_FAULT_WHO_AM_I:
        c->who_am_i = p[2];
        c->regs[MPU_REG_WHO_AM_I] = p[2]; /* read only at bring-up: the next POWER or reset command */
        break;
    case TW_FAULT_DRDY: c->drdy_fault = p[2] <= FAKE_DRDY_STOPPED ? p[2] : FAKE_DRDY_STOPPED; break;
    case TW_FAULT_FREEZE: c->freeze_data = p[2] != 0u; break;
    case TW_FAULT_HOFL: c->mag_overflow = p[2] != 0u; break;
    case TW_FAULT_ABSENT: c->present = p[2] == 0u; break;
    default: s->bad++; break;
    }
}

static void apply_chip(tw_sim_t *s, const uint8_t *p)
{
    if (p[0] >= 4u) {
        return;
    }
    fake_chip_t *c = &s->fb.chip[p[0]];
    c->present = p[1] != 0u;
    c->who_am_i = p[2];
    c->regs[MPU_REG_WHO_AM_I] = p[2];
    c->mag_present = p[3] != 0u;
    memcpy(c->asa, p + 4, 3u);
}

static void query(tw_sim_t *s, uint8_t what, const tw_sim_hooks_t *h)
{
    char t[512];
    int n;
    if (!h->reply) {
        return;
    }
    if (what == 0u) {
        n = snprintf(t, sizeof t,
                     "STATS t_us=%llu applied=%llu late=%llu late_us=%llu queued=%u lockstep=%d "
                     "powers=%llu bad=%llu present=%u\n",
                     (unsigned long long)s->fb.t_us, (unsigned long long)s->applied, (unsigned long long)s->late,
                     (unsigned long long)s->late_us, s->q_len, s->lockstep, (unsigned long long)s->powers,
                     (unsigned long long)s->bad, mpu_array_present(&s->arr));
        h->reply(h->user, t, (size_t)n);
        for (unsigned i = 0; i < 4u; i++) {
            const fake_chip_t *c = &s->fb.chip[i];
            const mpu_dev_t *d = &s->arr.dev[i];
            n = snprintf(t, sizeof t,
                         "CHIP %u samples=%u int_pulses=%u burst_reads=%u reg_writes=%u xfers=%u "
                         "mag_samples=%u fuse_reads_ok=%u early_access=%u fast_writes=%u drv_status=%u drv_reads=%u "
                         "drv_stale=%u drv_stuck=%u drv_late=%u drv_mag_overflows=%u who_am_i=%u\n",
                         i, c->samples, c->int_pulses, c->burst_reads, c->reg_writes, c->xfers, c->mag_samples,
                         c->fuse_reads_ok, c->early_access, c->fast_writes, (unsigned)d->status, (unsigned)d->reads,
                         (unsigned)d->stale, (unsigned)d->stuck_reads, (unsigned)d->late_reads,
                         (unsigned)d->mag_overflows, (unsigned)d->who_am_i);
            h->reply(h->user, t, (size_t)n);
        }
    } else if (what <= 4u) {
        const fake_chip_t *c = &s->fb.chip[what - 1u];
        n = snprintf(t, sizeof t, "LOG %u writes=%u\n", what - 1u, c->n_log);
        h->reply(h->user, t, (size_t)n);
        for (unsigned k = 0; k < c->n_log; k++) { /* register writes of the bring-up: reg val t_us */
            n = snprintf(t, sizeof t, "W %02x %02x %llu\n", c->log[k].reg, c->log[k].val,
                         (unsigned long long)c->log[k].t_us);
            h->reply(h->user, t, (size_t)n);
        }
    }
    h->reply(h->user, "END\n", 4u);
    s->queries++;
}

/* One control message from the head of the queue. */
static void apply(tw_sim_t *s, const tw_sim_msg_t *m, uint64_t wall_us, const tw_sim_hooks_t *h)
{
    switch (m->type) {
    case TW_SIM_SAMPLE: apply_sample(s, m); break;
    case TW_SIM_CLOCK: tw_sim_set_clock(s, m->p[0] != 0u, wall_us); break;
    case TW_SIM_CHIP: apply_chip(s, m->p); break;
    case TW_SIM_FAULT: apply_fault(s, m->p); break;
    case TW_SIM_QUERY: query(s, m->p[0], h); break;
    case TW_SIM_POWER:
        for (unsigned i = 0; i < 4u; i++) {
            fake_chip_power_on(&s->fb, i);
        }
        tw_sim_boot(s, wall_us);
        s->powers++;
        if (h->power) {
            h->power(h->user);
        }
        break;
    default: break;
    }
}

static void tick(tw_sim_t *s, uint64_t us, const tw_sim_hooks_t *h)
{
    fake_bus_advance(&s->fb, us);
    if (h->after_tick) {
        h->after_tick(h->user);
    }
}

uint64_t tw_sim_step(tw_sim_t *s, uint64_t wall_us, const tw_sim_hooks_t *h)
{
    const uint64_t period = 1000000u / (s->cfg.rate_hz ? s->cfg.rate_hz : 1000u);
    for (unsigned guard = 0; guard < 4096u; guard++) { /* bounded work per call: the twin's I/O goes on */
        uint64_t tgt = s->lockstep ? UINT64_MAX : target_at(s, wall_us);
        if (s->in_seg) {
            uint64_t limit = s->seg_end < tgt ? s->seg_end : tgt;
            if (s->fb.t_us < limit) {
                tick(s, limit - s->fb.t_us < period ? limit - s->fb.t_us : period, h);
            } else if (s->fb.t_us >= s->seg_end) {
                s->in_seg = 0;
                s->last_end = s->seg_end;
                s->applied++;
            } else {
                return tw_sim_wall_at(s, s->fb.t_us + 1u);
            }
            continue;
        }
        if (s->q_len) {
            const tw_sim_msg_t *m = &s->q[s->q_head];
            if (s->lockstep && m->type == TW_SIM_SAMPLE && h->may_run && !h->may_run(h->user)) {
                return UINT64_MAX;
            }
            s->q_head = (s->q_head + 1u) % TW_SIM_QUEUE;
            s->q_len--;
            apply(s, m, wall_us, h);
            continue;
        }
        if (s->lockstep) {
            return UINT64_MAX; /* the unit's clock waits for the next sample */
        }
        if (s->fb.t_us < tgt) { /* realtime without data: the chips sample on, with the last input */
            tick(s, tgt - s->fb.t_us < period ? tgt - s->fb.t_us : period, h);
            continue;
        }
        return tw_sim_wall_at(s, s->fb.t_us + period);
    }
    return 0; /* more to do: call again at once */
}

int tw_sim_listen(tw_sim_t *s, uint16_t port, char *err, size_t errlen)
{
    int fd = tw_listen_tcp(port, &s->port, err, errlen);
    if (fd < 0) {
        return -1;
    }
    s->listen_fd = fd;
    return 0;
}

static void drop_client(tw_sim_t *s, uint64_t wall_us)
{
    if (s->client_fd >= 0) {
        close(s->client_fd);
    }
    s->client_fd = -1;
    s->rx_len = 0;
    tw_sim_set_clock(s, 0, wall_us); /* nobody paces the unit any more: it lives in real time */
}

void tw_sim_accept(tw_sim_t *s, uint64_t wall_us)
{
    int fd = accept4(s->listen_fd, NULL, NULL, SOCK_CLOEXEC | SOCK_NONBLOCK);
    if (fd < 0) {
        return;
    }
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    if (s->client_fd >= 0) {
        drop_client(s, wall_us); /* the newest bench wins */
    }
    s->client_fd = fd;
    s->clients++;
}

void tw_sim_read(tw_sim_t *s, uint64_t wall_us)
{
    uint8_t buf[TW_SIM_RX / 2];
    size_t room = sizeof s->rx - s->rx_len;
    ssize_t n = read(s->client_fd, buf, room < sizeof buf ? room : sizeof buf);
    if (n == 0 || (n < 0 && errno != EAGAIN && errno != EINTR)) {
        drop_client(s, wall_us);
        return;
    }
    if (n > 0 && tw_sim_feed(s, buf, (size_t)n) < 0) {
        fprintf(stderr, "pyranav-twin: sim: malformed control message: client dropped\n");
        drop_client(s, wall_us);
    }
}

void tw_sim_close(tw_sim_t *s)
{
    if (s->client_fd >= 0) {
        close(s->client_fd);
    }
    if (s->listen_fd >= 0) {
        close(s->listen_fd);
    }
    s->client_fd = s->listen_fd = -1;
}
