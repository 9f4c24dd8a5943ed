/* app.c - init, the entry points of port.h, frame dispatch through the handler table, replies, status
 * (see app.h; commands in app_cmd.c, samples and runs in app_run.c). */
#include "app_int.h"

#include <string.h>

static size_t str_len(const char *s)
{
    size_t n = 0;
    while (s && s[n]) {
        n++;
    }
    return n;
}

void app_zero(void *p, size_t n) { memset(p, 0, n); }

void app_cfg_default(app_cfg_t *cfg)
{
    cfg->unit_id = 0;
    cfg->reset_cause = PROTO_RESET_CAUSE_POWER_ON;
    cfg->n_sensors = PN_MAX_SENSORS;
}

uint64_t app_now(const app_t *a) { return a->port->time_us(a->port->ctx); }

uint64_t app_since(uint64_t now, uint64_t then) { return now > then ? now - then : 0u; }

uint32_t app_out_t32(const app_t *a)
{
    if (a->mode == PROTO_MODE_REPLAY) {
        return a->have_t ? a->t_last32 : 0u;
    }
    return (uint32_t)app_now(a);
}

int app_send(app_t *a, uint8_t link, const proto_msg_t *m, uint32_t seq)
{
    return outq_send_msg(&a->out, link, m, seq, app_out_t32(a));
}

uint8_t app_stream_link(const app_t *a, uint8_t link)
{
    return link == APP_LINK_CAN && a->link == APP_LINK_ISOTP ? APP_LINK_ISOTP : link;
}

void app_ack(app_t *a, uint8_t link, const proto_frame_t *cmd)
{
    proto_msg_t m;
    m.type = PROTO_MSG_ACK;
    m.u.ack.cmd_type = cmd->type;
    m.u.ack.cmd_seq = cmd->seq;
    app_send(a, link, &m, cmd->seq);
}

void app_nack(app_t *a, uint8_t link, const proto_frame_t *cmd, int code)
{
    proto_msg_t m;
    m.type = PROTO_MSG_NACK;
    m.u.nack.cmd_type = cmd->type;
    m.u.nack.cmd_seq = cmd->seq;
    m.u.nack.code = (uint8_t)code;
    app_send(a, link, &m, cmd->seq);
}

void app_reply(app_t *a, uint8_t link, const proto_frame_t *cmd, const proto_msg_t *m)
{
    if (app_send(a, link, m, cmd->seq) == OUTQ_NO_MAPPING) {
        app_nack(a, link, cmd, PROTO_ERR_NOT_SUPPORTED);
    } else {
        app_ack(a, link, cmd);
    }
}

void app_send_hello(app_t *a)
{
    proto_msg_t m;
    m.type = PROTO_MSG_HELLO;
    m.u.hello.proto_version = (uint16_t)PROTO_VERSION;
    m.u.hello.reset_cause = a->cfg.reset_cause;
    m.u.hello.mode = a->mode;
    m.u.hello.build_id = a->build_id;
    outq_send_msg(&a->out, APP_LINK_SERIAL, &m, 0, 0);
    if (a->port->can_send) {
        outq_send_msg(&a->out, APP_LINK_CAN, &m, 0, 0);
    }
}

void app_fill_status(const app_t *a, proto_status_t *s)
{
    app_zero(s, sizeof *s);
    s->frames_ok = a->h.frames_ok;
    s->crc_errors = a->h.crc_errors;
    s->frame_errors = a->h.frame_errors;
    s->seq_gaps = a->h.seq_gaps;
    s->overruns = a->h.overruns;
    s->dropped = a->out.dropped;
    s->cpu_load = a->cpu_load;
    s->uptime_ms = (uint32_t)((app_now(a) - a->boot_us) / 1000u);
    s->last_seq = a->last_seq;
    s->calib_id = a->calib.valid ? a->calib.blob.calib_id : 0u;
    s->mode = a->mode;
    s->calib_slot = a->calib_slot;
    s->streaming = a->streams;
    s->n_sensors = (uint8_t)app_unit_sensors(a);
    s->unit_id = a->cfg.unit_id;
    s->uploads_abandoned = a->h.uploads_abandoned;
    s->resyncs = a->h.resyncs;
    s->sessions = a->h.sessions;
    if (a->port->link_stats) {
        pn_link_stats_t ls = {0, 0};
        a->port->link_stats(a->port->ctx, &ls);
        s->refused_clients = ls.refused_clients;
        s->can_parse_errors = ls.can_parse_errors;
    }
    s->calib_origin = a->calib_origin;
    s->saved_slot = a->store.saved_slot;
    s->slot_state[0] = a->store.slot_state[0];
    s->slot_state[1] = a->store.slot_state[1];
    s->calib_error = a->store.calib_error;
    pn_sensor_info_t si;
    app_zero(&si, sizeof si);
    if (a->port->sensor_info && a->port->sensor_info(a->port->ctx, &si) >= 0) { /* the driver's per-sensor health */
        for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
            s->sensor_state[i] = si.state[i];
            s->sensor_seen[i] = si.seen[i];
            s->sensor_who_am_i[i] = si.who_am_i[i];
        }
    }
}

void app_handle_frame(app_t *a, const proto_frame_t *f, uint8_t link)
{
    a->h.frames_ok++;
    const app_handler_t *h = app_handler(f->type);
    if (!h) { /* a device->host message sent to the device */
        a->h.frame_errors++;
        return;
    }
    if (!h->is_command) {
        h->fn(a, link, f, NULL);
        return;
    }
    proto_msg_t in;
    if (proto_msg_unpack(f->type, f->payload, f->payload_len, &in) != PROTO_OK) {
        app_nack(a, link, f, PROTO_ERR_BAD_LENGTH);
        return;
    }
    app_upload_expire(a); /* a stale upload must not make calib_read / save answer busy */
    h->fn(a, link, f, &in);
}

/* ------------------------------------------------------------------------------------------ entry points */
static void boot_load(app_t *a)
{
    int fallback = 0;
    int slot = rstore_boot(&a->store, a->port, &a->params, &a->calib, &fallback);
    a->calib_slot = APP_CALIB_NONE;
    a->calib_origin = PROTO_CALIB_ORIGIN_NONE;
    if (slot >= 0 && a->calib.valid) {
        a->calib_slot = (uint8_t)slot;
        a->calib_origin = fallback ? PROTO_CALIB_ORIGIN_FALLBACK : PROTO_CALIB_ORIGIN_STORED;
    }
}

int app_init(app_t *a, const pn_port_t *port, const app_cfg_t *cfg)
{
    if (!a || !port || !port->time_us || !port->serial_write) {
        return -1;
    }
    app_zero(a, sizeof *a);
    a->port = port;
    a->cfg = *cfg;
    const char *bid = port->build.build_id ? port->build.build_id : "";
    a->build_id = proto_crc32((const uint8_t *)bid, str_len(bid));
    params_defaults(&a->params);
    calib_clear(&a->calib);
    calib_clear(&a->staged);
    a->req_slot = APP_CALIB_AUTO;
    proto_parser_init(&a->parser);
    proto_can_asm_init(&a->can_asm);
    outq_init(&a->out, port);
    boot_load(a);
    a->mode = PROTO_MODE_IDLE;
    a->streams = PROTO_STREAM_NAV;
    a->link = APP_LINK_SERIAL;
    app_default_stream_config(a);
    app_new_run(a);
    a->boot_us = app_now(a);
    a->rx_last_us = a->boot_us;
    a->last_status_us = a->boot_us;
    a->load_window_us = a->boot_us;
    app_send_hello(a);
    return 0;
}

/* A partial frame in the parser: bytes since the last delimiter. */
static int parser_partial(const proto_parser_t *p) { return p->len != 0 || p->overflow != 0; }

static void parser_drop(app_t *a)
{
    if (!parser_partial(&a->parser)) {
        return;
    }
    proto_parser_init(&a->parser);
    a->h.resyncs++;
}

void app_on_serial_session(app_t *a)
{
    a->h.sessions++;
    parser_drop(a);
    app_upload_abandon(a);
}

void app_on_serial_rx(app_t *a, const uint8_t *buf, size_t n)
{
    proto_frame_t f;
    uint64_t now = app_now(a);
    /* the sender of a partial frame that went quiet this long is gone: its bytes would corrupt the next frame */
    if (n && a->params.link_resync_ms && app_since(now, a->rx_last_us) > (uint64_t)a->params.link_resync_ms * 1000u) {
        parser_drop(a);
    }
    if (n) {
        a->rx_last_us = now;
    }
    a->rx_since_poll = 1;
    for (size_t i = 0; i < n;) {
        size_t used;
        int rc = proto_parser_feed_buf(&a->parser, buf + i, n - i, &used, &f); /* up to the next delimiter */
        i += used;
        if (rc == 1) {
            app_handle_frame(a, &f, APP_LINK_SERIAL);
        } else if (rc == -PROTO_ERR_BAD_CRC) {
            a->h.crc_errors++;
        } else if (rc == -PROTO_ERR_OVERSIZE) {
            a->h.overruns++;
        } else if (rc < 0) {
            a->h.frame_errors++;
        }
    }
    outq_flush(&a->out);
}

/* A complete ISO-TP message [type][seq8][payload] as a frame of the ISO-TP link: its length must be its type's. */
static void isotp_message(app_t *a, const uint8_t *m, int n)
{
    int plen = n >= 2 ? proto_payload_len(m[0]) : -1;
    if (plen < 0 || plen != n - 2) {
        a->h.frame_errors++;
        return;
    }
    proto_frame_t f;
    f.type = m[0];
    f.seq = m[1];
    f.t_us = 0;
    f.payload_len = (uint16_t)plen;
    memcpy(f.payload, m + 2, (size_t)plen);
    app_handle_frame(a, &f, APP_LINK_ISOTP);
}

void app_on_can_rx(app_t *a, uint32_t id, int extended, uint8_t dlc, const uint8_t *data)
{
    a->rx_since_poll = 1;
    if (extended || id > 0x7FFu || dlc > 8u) {
        a->h.frame_errors++;
        return;
    }
    if (id == PROTO_ISOTP_ID_REQUEST) { /* ISO-TP frames (and the host's flow control for our responses) */
        const uint8_t *m = NULL;
        int n = isotp_rx(&a->out.iso, data, dlc, app_now(a), &m);
        if (n > 0) {
            isotp_message(a, m, n);
        }
        outq_flush(&a->out);
        return;
    }
    proto_can_frame_t cf;
    cf.id = (uint16_t)id;
    cf.dlc = dlc;
    for (unsigned i = 0; i < 8u; i++) {
        cf.data[i] = i < dlc ? data[i] : 0u;
    }
    proto_frame_t f;
    int rc = proto_can_asm_feed(&a->can_asm, &cf, &f);
    if (rc == 1) {
        app_handle_frame(a, &f, APP_LINK_CAN);
    } else if (rc < 0) {
        a->h.frame_errors++;
    }
    outq_flush(&a->out);
}

static void periodic_status(app_t *a, uint64_t now)
{
    if (!(a->streams & PROTO_STREAM_STATUS)) {
        return;
    }
    uint64_t t = a->mode == PROTO_MODE_REPLAY ? a->t_now : now;
    if (t - a->last_status_us < (uint64_t)a->params.status_period_ms * 1000u) {
        return;
    }
    proto_msg_t m;
    m.type = PROTO_MSG_STATUS;
    app_fill_status(a, &m.u.status);
    app_send(a, a->link, &m, a->last_seq);
    a->last_status_us = t;
}

int app_poll(app_t *a)
{
    int done = 0;
    if (a->mode == PROTO_MODE_LIVE && a->port->sensors_read) {
        done = app_live_step(a);
    }
    /* quiet input: credit what was consumed (the end of a replayed stream is not a multiple of the credit step) */
    if (a->mode == PROTO_MODE_REPLAY && !a->rx_since_poll && a->uncredited) {
        app_send_credit(a);
    }
    a->rx_since_poll = 0;
    app_upload_expire(a);
    uint64_t now = app_now(a);
    uint64_t elapsed = now - a->load_window_us;
    if (elapsed >= 1000000u) { /* CPU load over ~1 s windows of port time */
        a->cpu_load = 100.0f * (float)a->busy_us / (float)elapsed;
        a->busy_us = 0;
        a->load_window_us = now;
    }
    periodic_status(a, now);
    outq_flush(&a->out);
    return done;
}
