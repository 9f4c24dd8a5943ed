/* app.c - modes, commands, parameter/calibration store, sample handling and outputs (see app.h). */
#include "app.h"
#include "pn_bytes.h"

#include "pn_math.h"

/* ------------------------------------------------------------------------------------------ small helpers */
static void copy_str(char *dst, size_t n, const char *src)
{
    size_t i = 0;
    for (; src && src[i] && i < n; i++) dst[i] = src[i];
    for (; i < n; i++) dst[i] = '\0';
}
static size_t str_len(const char *s)
{
    size_t n = 0;
    while (s && s[n]) n++;
    return n;
}
static void zero(void *p, size_t n)
{
    uint8_t *b = p;
    for (size_t i = 0; i < n; i++) b[i] = 0;
}

void app_cfg_default(app_cfg_t *cfg)
{
    cfg->unit_id = 0;
    cfg->reset_cause = PROTO_RESET_CAUSE_POWER_ON;
}

static uint64_t port_now(const app_t *a) { return a->port->time_us(a->port->ctx); }

/* Header t_us of outputs: replay time (sample clock) in replay mode, port time otherwise. */
static uint32_t out_t32(const app_t *a)
{
    if (a->mode == PROTO_MODE_REPLAY) return a->have_t ? a->t_last32 : 0u;
    return (uint32_t)port_now(a);
}

/* ------------------------------------------------------------------------------------------ output */
static void flush_serial(app_t *a)
{
    while (a->tx_len) {
        uint32_t chunk = a->tx_len;
        if (a->tx_head + chunk > APP_TX_CAP) chunk = APP_TX_CAP - a->tx_head;
        size_t w = a->port->serial_write(a->port->ctx, a->tx + a->tx_head, chunk);
        if (w > chunk) w = chunk;
        a->tx_head = (a->tx_head + (uint32_t)w) % APP_TX_CAP;
        a->tx_len -= (uint32_t)w;
        if (w < chunk) break; /* port busy: retry on the next app_poll */
    }
    if (a->tx_len == 0) a->tx_head = 0;
}

static void flush_can(app_t *a)
{
    if (!a->port->can_send) {
        a->can_len = 0;
        return;
    }
    while (a->can_len) {
        const proto_can_frame_t *f = &a->can_q[a->can_head];
        int rc = a->port->can_send(a->port->ctx, f->id, 0, f->dlc, f->data);
        if (rc == 0) break;
        if (rc < 0) a->h.dropped++;
        a->can_head = (a->can_head + 1u) % APP_CAN_TXQ;
        a->can_len--;
    }
}

static void flush_all(app_t *a)
{
    flush_serial(a);
    flush_can(a);
}

/* Queue one message on a link: whole frame or nothing (counted as dropped). Returns 0 ok, -1 no CAN mapping,
 * -2 dropped (queue full / no such link). */
static int send_raw(app_t *a, uint8_t link, uint8_t type, uint32_t seq, uint32_t t_us, const uint8_t *payload,
                    size_t len)
{
    if (link == APP_LINK_CAN) {
        if (!a->port->can_send) return -2;
        proto_can_frame_t fr[PROTO_CAN_MAX_FRAMES_PER_MSG];
        int n = proto_can_encode(type, seq, t_us, payload, len, fr, PROTO_CAN_MAX_FRAMES_PER_MSG);
        if (n == -PROTO_ERR_UNKNOWN_TYPE) return -1;
        if (n < 0 || (uint32_t)n > APP_CAN_TXQ - a->can_len) {
            a->h.dropped++;
            return -2;
        }
        for (int i = 0; i < n; i++) a->can_q[(a->can_head + a->can_len++) % APP_CAN_TXQ] = fr[i];
        flush_can(a);
        return 0;
    }
    uint8_t buf[PROTO_MAX_ENCODED_FRAME + 1];
    size_t n = proto_frame_encode(type, seq, t_us, payload, len, buf, sizeof buf);
    if (n == 0 || n > APP_TX_CAP - a->tx_len) {
        flush_serial(a); /* make room if the port can take bytes now */
        if (n == 0 || n > APP_TX_CAP - a->tx_len) {
            a->h.dropped++;
            return -2;
        }
    }
    for (size_t i = 0; i < n; i++) a->tx[(a->tx_head + a->tx_len + i) % APP_TX_CAP] = buf[i];
    a->tx_len += (uint32_t)n;
    flush_serial(a);
    return 0;
}

static int send_msg(app_t *a, uint8_t link, const proto_msg_t *m, uint32_t seq, uint32_t t_us)
{
    uint8_t pl[PROTO_MAX_PAYLOAD];
    int n = proto_msg_pack(m, pl, sizeof pl);
    if (n < 0) return -2;
    return send_raw(a, link, m->type, seq, t_us, pl, (size_t)n);
}

static void send_ack(app_t *a, uint8_t link, const proto_frame_t *cmd)
{
    proto_msg_t m;
    m.type = PROTO_MSG_ACK;
    m.u.ack.cmd_type = cmd->type;
    m.u.ack.cmd_seq = cmd->seq;
    send_msg(a, link, &m, cmd->seq, out_t32(a));
}

static void send_nack(app_t *a, uint8_t link, const proto_frame_t *cmd, int code)
{
    proto_msg_t m;
    m.type = PROTO_MSG_NACK;
    m.u.nack.cmd_type = cmd->type;
    m.u.nack.cmd_seq = cmd->seq;
    m.u.nack.code = (uint8_t)code;
    send_msg(a, link, &m, cmd->seq, out_t32(a));
}

/* A data reply followed by the ACK; NACK not_supported when the reply has no mapping on this link (CAN). */
static void reply_data(app_t *a, uint8_t link, const proto_frame_t *cmd, const proto_msg_t *m)
{
    int rc = send_msg(a, link, m, cmd->seq, out_t32(a));
    if (rc == -1) send_nack(a, link, cmd, PROTO_ERR_NOT_SUPPORTED);
    else send_ack(a, link, cmd);
}

static void send_hello(app_t *a)
{
    proto_msg_t m;
    m.type = PROTO_MSG_HELLO;
    m.u.hello.proto_version = (uint16_t)PROTO_VERSION;
    m.u.hello.reset_cause = a->cfg.reset_cause;
    m.u.hello.mode = a->mode;
    m.u.hello.build_id = a->build_id;
    send_msg(a, APP_LINK_SERIAL, &m, 0, 0);
    if (a->port->can_send) send_msg(a, APP_LINK_CAN, &m, 0, 0);
}

/* ------------------------------------------------------------------------------------------ storage */
static size_t put_params(const params_t *p, uint8_t *out)
{
    for (unsigned i = 0; i < PARAMS_COUNT; i++) {
        uint32_t bits = 0;
        params_get(p, params_table[i].id, &bits);
        put_u16(out + 6u * i, params_table[i].id);
        put_u32(out + 6u * i + 2u, bits);
    }
    return 6u * PARAMS_COUNT;
}

size_t app_store_payload(const app_t *app, uint8_t *out, size_t cap, int with_calib, const uint8_t *calib_blob)
{
    (void)app;
    size_t need = 4u + 6u * PARAMS_COUNT + (with_calib ? PROTO_CALIB_BLOB_LEN : 0u);
    if (cap < need) return 0;
    put_u16(out, (uint16_t)PARAMS_COUNT);
    put_u16(out + 2, (uint16_t)(with_calib ? PROTO_CALIB_BLOB_LEN : 0u));
    put_params(&app->params, out + 4);
    if (with_calib)
        for (unsigned i = 0; i < PROTO_CALIB_BLOB_LEN; i++) out[4u + 6u * PARAMS_COUNT + i] = calib_blob[i];
    return need;
}

/* Parse a stored payload: params applied onto *p (bad entries counted), calibration blob pointer or NULL.
 * Returns 0 ok, -1 malformed. */
static int parse_store(const uint8_t *pl, size_t len, params_t *p, const uint8_t **blob, uint32_t *bad)
{
    *blob = NULL;
    if (len < 4) return -1;
    uint16_t np = get_u16(pl), cl = get_u16(pl + 2);
    if (4u + 6u * (size_t)np + cl != len || (cl != 0 && cl != PROTO_CALIB_BLOB_LEN)) return -1;
    for (unsigned i = 0; i < np; i++) {
        const uint8_t *e = pl + 4u + 6u * i;
        if (params_set(p, get_u16(e), get_u32(e + 2)) != PROTO_OK) (*bad)++;
    }
    if (cl) *blob = pl + 4u + 6u * (size_t)np;
    return 0;
}

static void boot_load(app_t *a)
{
    const size_t cap = APP_STORE_MAX;
    uint8_t *buf = a->scratch;
    size_t len = 0;
    a->calib_slot = APP_CALIB_NONE;
    if (store_load(a->port, &a->store, buf, cap, &len) != STORE_OK) return;
    params_t p = a->params;
    const uint8_t *blob;
    if (parse_store(buf, len, &p, &blob, &a->h.storage_errors) < 0) {
        a->h.storage_errors++;
        return;
    }
    a->params = p;
    if (blob && calib_load_blob(&a->calib, blob, PROTO_CALIB_BLOB_LEN) == PROTO_OK)
        a->calib_slot = (uint8_t)a->store.slot;
    for (size_t i = 0; i < cap; i++) buf[i] = 0;
}

/* save(what): the record always holds params + calibration; the part not being saved is kept from the stored
 * record (or defaults / none when nothing is stored). */
static int do_save(app_t *a, uint8_t what)
{
    if (!a->port->storage_write) return PROTO_ERR_NOT_SUPPORTED;
    if (a->up_active) return PROTO_ERR_BUSY; /* an upload owns the staging buffer */
    uint8_t *cur = a->up_buf; /* free while no upload is open */
    uint8_t *scratch = a->scratch;
    size_t len = 0;
    store_t st;
    params_t stored = a->params;
    params_defaults(&stored);
    const uint8_t *stored_blob = NULL;
    if (store_load(a->port, &st, scratch, APP_STORE_MAX, &len) == STORE_OK) {
        uint32_t bad = 0;
        if (parse_store(scratch, len, &stored, &stored_blob, &bad) < 0) stored_blob = NULL;
    }
    a->store = st;
    /* calibration part into cur (up_buf) */
    int with_calib = 0;
    if (what & PROTO_SAVE_CALIB) {
        if (a->calib.valid) {
            proto_calib_pack(&a->calib.blob, cur);
            with_calib = 1;
        }
    } else if (stored_blob) {
        for (unsigned i = 0; i < PROTO_CALIB_BLOB_LEN; i++) cur[i] = stored_blob[i];
        with_calib = 1;
    }
    params_t save_p = (what & PROTO_SAVE_PARAMS) ? a->params : stored;
    /* build the payload in the scratch (after the stored copy is no longer needed) */
    put_u16(scratch, (uint16_t)PARAMS_COUNT);
    put_u16(scratch + 2, (uint16_t)(with_calib ? PROTO_CALIB_BLOB_LEN : 0u));
    put_params(&save_p, scratch + 4);
    size_t n = 4u + 6u * PARAMS_COUNT;
    if (with_calib) {
        for (unsigned i = 0; i < PROTO_CALIB_BLOB_LEN; i++) scratch[n + i] = cur[i];
        n += PROTO_CALIB_BLOB_LEN;
    }
    store_rc_t rc = store_save(a->port, &a->store, scratch, n);
    for (size_t i = 0; i < n; i++) scratch[i] = 0;
    zero(cur, PROTO_CALIB_BLOB_LEN);
    if (rc != STORE_OK) {
        a->h.storage_errors++;
        return PROTO_ERR_STORAGE_FAIL;
    }
    if ((what & PROTO_SAVE_CALIB) && a->calib.valid) a->calib_slot = (uint8_t)a->store.slot;
    else if (what & PROTO_SAVE_CALIB) a->calib_slot = APP_CALIB_NONE;
    return PROTO_OK;
}

/* ------------------------------------------------------------------------------------------ runs */
static void default_stream_config(app_t *a)
{
    proto_stream_config_t *s = &a->scfg;
    zero(s, sizeof *s);
    s->n_sensors = 4;
    s->geometry = a->params.measurement_mode == 1u ? PROTO_GEOMETRY_PAPER : PROTO_GEOMETRY_TRIAD;
    s->sample_format = PROTO_SAMPLE_FORMAT_FULL;
    s->sample_rate = a->params.sample_rate;
    s->mag_rate = 100.0f;
    s->alpha = 0.0f; /* 0 = from geom_alpha_deg */
    for (int i = 0; i < 4; i++) {
        s->accel_lsb[i] = 2048.0f / 9.80665f;         /* MPU9250 +-16 g */
        s->gyro_lsb[i] = 16.4f * 180.0f / PN_PI;      /* +-2000 deg/s */
        s->mag_lsb[i] = 1.0f / 0.15f;                 /* AK8963 16 bit */
    }
}

static void start_run(app_t *a)
{
    const proto_stream_config_t *s = &a->scfg;
    int n = s->n_sensors;
    if (n < 1) n = 1;
    if (n > (int)PN_MAX_SENSORS) n = (int)PN_MAX_SENSORS;
    int paper = s->sample_format == PROTO_SAMPLE_FORMAT_COMPACT || s->geometry == PROTO_GEOMETRY_PAPER;
    a->params.measurement_mode = paper ? 1u : 0u; /* the stream decides; get_param shows what is used */
    float C[PN_MAX_SENSORS][9], r[PN_MAX_SENSORS][3];
    calib_geometry(&a->calib, &a->params, n, s->alpha, C, r);
    fu_design_t d;
    fu_design_build(&d, n, paper ? (int)FU_PAPER : (int)FU_TRIAD, (const float(*)[9])C, (const float(*)[3])r);
    float sig[3][PN_MAX_SENSORS];
    for (int i = 0; i < n; i++) {
        sig[NAV_CH_GYRO][i] = calib_sigma(&a->calib, &a->params, (unsigned)i, CAL_GYRO);
        sig[NAV_CH_ACC][i] = calib_sigma(&a->calib, &a->params, (unsigned)i, CAL_ACC);
        sig[NAV_CH_MAG][i] = calib_sigma(&a->calib, &a->params, (unsigned)i, CAL_MAG);
    }
    for (int i = n; i < (int)PN_MAX_SENSORS; i++) sig[0][i] = sig[1][i] = sig[2][i] = 1.0f;
    float rate = (s->sample_rate > 0.0f && pn_isfinite(s->sample_rate)) ? s->sample_rate : a->params.sample_rate;
    nav_init(&a->nav, &a->params, &d, (const float(*)[PN_MAX_SENSORS])sig, rate);
    a->run_pending = 0;
    a->since_out = 0;
    a->stance_hist = 0;
    a->uncredited = 0;
}

static void new_run(app_t *a)
{
    a->run_pending = 1;
    a->have_t = 0;
    a->have_seq = 0;
    a->have_mag = 0;
    a->uncredited = 0;
    a->live_seq = 0;
}

static void send_credit(app_t *a)
{
    proto_msg_t m;
    m.type = PROTO_MSG_FLOW_CREDIT;
    m.u.flow_credit.last_seq = a->last_seq;
    m.u.flow_credit.window = (uint16_t)a->params.flow_window;
    send_msg(a, a->link, &m, a->last_seq, out_t32(a));
    a->uncredited = 0;
}

static uint8_t fault_byte(uint16_t fault)
{
    uint8_t b = 0;
    for (int c = 0; c < 3; c++) b = (uint8_t)(b | ((fault >> (4 * c)) & 0x0Fu)); /* sensor bits, any channel */
    for (int c = 0; c < 3; c++)
        if (fault & (1u << (12 + c))) b = (uint8_t)(b | (1u << (4 + c))); /* detected on channel c */
    return b;
}

static void emit_nav(app_t *a, uint32_t seq, const nav_output_t *o)
{
    proto_msg_t m;
    zero(&m, sizeof m);
    m.type = PROTO_MSG_NAV_SOLUTION;
    proto_nav_solution_t *n = &m.u.nav_solution;
    n->sample_seq = seq;
    for (int i = 0; i < 3; i++) {
        n->pos[i] = o->p[i];
        n->vel[i] = o->v[i];
    }
    for (int i = 0; i < 4; i++) n->quat[i] = o->q[i];
    for (int i = 0; i < 9; i++) n->cov[i] = o->P_diag[i];
    float par = 0.0f; /* the larger of the gyro and accel parity statistics (0 when neither is defined) */
    for (int c = 0; c < 2; c++)
        if (pn_isfinite(o->fdi_T[c]) && o->fdi_T[c] > par) par = o->fdi_T[c];
    n->parity = par;
    uint32_t cnt = a->since_out > 32u ? 32u : a->since_out;
    n->stance_count = (uint8_t)cnt;
    n->stance_bitmap = cnt >= 32u ? a->stance_hist : (a->stance_hist & ((1u << cnt) - 1u));
    n->stance = o->stance;
    n->fault_mask = fault_byte(o->fault);
    send_msg(a, a->link, &m, seq, out_t32(a));
}

/* After one processed sample: stance history, decimated nav output, flow credit. */
static void after_sample(app_t *a, uint32_t seq, const nav_output_t *o)
{
    a->h.samples++;
    a->stance_hist = (a->stance_hist << 1) | (o->stance ? 1u : 0u);
    if (a->since_out < 0xFFFFu) a->since_out++;
    a->last_out = *o;
    if ((a->streams & PROTO_STREAM_NAV) && a->since_out >= a->params.nav_output_divider) {
        emit_nav(a, seq, o);
        a->since_out = 0;
    }
    if (a->mode == PROTO_MODE_REPLAY) {
        a->uncredited++;
        if (a->uncredited >= a->params.flow_credit_every) send_credit(a);
    }
}

static int sensor_bad(uint8_t st) { return (st & (PROTO_SENSOR_STATUS_MISSING | PROTO_SENSOR_STATUS_BUS_ERROR)) != 0; }

/* Held magnetometer valid for the current sample time? */
static int mag_ok(const app_t *a)
{
    if (!a->have_mag || a->mag_t > a->t_now) return 0;
    float age = (float)(a->t_now - a->mag_t) * 1e-6f;
    return age <= a->params.mag_max_age_s;
}

static void run_sample(app_t *a, uint32_t seq, const int16_t acc[][3], const int16_t gyr[][3], const int16_t *acc_z,
                       const int16_t *gyr_z, const uint8_t *status)
{
    if (a->run_pending) start_run(a);
    nav_t *nv = &a->nav;
    const fu_design_t *d = &nv->design;
    unsigned n = d->n_sensors;
    nav_input_t in;
    in.t_us = a->t_now;
    int mvalid = mag_ok(a);
    if (acc) {
        float sa[PN_MAX_SENSORS][3], sg[PN_MAX_SENSORS][3], sm[PN_MAX_SENSORS][3];
        for (unsigned i = 0; i < n; i++) {
            if (sensor_bad(status[i])) {
                v3_set(sa[i], NAN, NAN, NAN);
                v3_set(sg[i], NAN, NAN, NAN);
            } else {
                calib_apply(&a->calib, i, CAL_ACC, acc[i], a->scfg.accel_lsb[i], sa[i]);
                calib_apply(&a->calib, i, CAL_GYRO, gyr[i], a->scfg.gyro_lsb[i], sg[i]);
            }
            if (mvalid && !sensor_bad(a->mag_status[i]) && a->scfg.mag_lsb[i] > 0.0f)
                calib_apply(&a->calib, i, CAL_MAG, a->mag_raw[i], a->scfg.mag_lsb[i], sm[i]);
            else
                v3_set(sm[i], NAN, NAN, NAN);
        }
        fu_rows_from_triads(d, (const float(*)[3])sa, in.z[NAV_CH_ACC]);
        fu_rows_from_triads(d, (const float(*)[3])sg, in.z[NAV_CH_GYRO]);
        fu_rows_from_triads(d, (const float(*)[3])sm, in.z[NAV_CH_MAG]);
    } else { /* compact: the paper design has one row per sensor, its z axis */
        for (unsigned j = 0; j < d->m; j++) {
            unsigned i = d->sensor[j];
            int bad = sensor_bad(status[i]);
            in.z[NAV_CH_ACC][j] = bad ? NAN : calib_apply_z(&a->calib, i, CAL_ACC, acc_z[i], a->scfg.accel_lsb[i]);
            in.z[NAV_CH_GYRO][j] = bad ? NAN : calib_apply_z(&a->calib, i, CAL_GYRO, gyr_z[i], a->scfg.gyro_lsb[i]);
            in.z[NAV_CH_MAG][j] = (mvalid && !sensor_bad(a->mag_status[i]) && a->scfg.mag_lsb[i] > 0.0f)
                                      ? calib_apply_z(&a->calib, i, CAL_MAG, a->mag_raw[i][2], a->scfg.mag_lsb[i])
                                      : NAN;
        }
    }
    uint64_t t0 = port_now(a);
    nav_output_t o;
    nav_step(nv, &in, &o);
    a->busy_us += port_now(a) - t0;
    after_sample(a, seq, &o);
}

/* Sample time and sequence bookkeeping for a received sample frame. */
static void sample_clock(app_t *a, const proto_frame_t *f)
{
    if (!a->have_t) a->t_now = f->t_us;
    else a->t_now += (uint32_t)(f->t_us - a->t_last32); /* u32 wire clock unwrapped */
    a->t_last32 = f->t_us;
    a->have_t = 1;
    if (a->have_seq && f->seq != a->last_seq + 1u) a->h.seq_gaps++;
    a->last_seq = f->seq;
    a->have_seq = 1;
}

static void on_imu(app_t *a, const proto_frame_t *f)
{
    if (a->mode != PROTO_MODE_REPLAY) {
        a->h.ignored_samples++;
        return;
    }
    sample_clock(a, f);
    if (f->type == PROTO_MSG_IMU_SAMPLE) {
        proto_imu_sample_t s;
        proto_unpack_imu_sample(f->payload, f->payload_len, &s);
        if (a->run_pending && a->scfg.sample_format == PROTO_SAMPLE_FORMAT_COMPACT)
            a->scfg.sample_format = PROTO_SAMPLE_FORMAT_FULL; /* the samples say what they are */
        run_sample(a, f->seq, (const int16_t(*)[3])s.accel, (const int16_t(*)[3])s.gyro, NULL, NULL, s.status);
    } else {
        proto_imu_compact_t s;
        proto_unpack_imu_compact(f->payload, f->payload_len, &s);
        if (a->run_pending) a->scfg.sample_format = PROTO_SAMPLE_FORMAT_COMPACT;
        else if (a->nav.design.mode != FU_PAPER) { /* a triad run cannot take face-normal-only samples */
            a->h.frame_errors++;
            return;
        }
        run_sample(a, f->seq, NULL, NULL, s.accel, s.gyro, s.status);
    }
}

static void on_mag(app_t *a, const proto_frame_t *f)
{
    if (a->mode != PROTO_MODE_REPLAY) {
        a->h.ignored_samples++;
        return;
    }
    proto_mag_sample_t s;
    proto_unpack_mag_sample(f->payload, f->payload_len, &s);
    for (int i = 0; i < 4; i++) {
        for (int k = 0; k < 3; k++) a->mag_raw[i][k] = s.mag[i][k];
        a->mag_status[i] = s.status[i];
    }
    /* mag time on the unwrapped sample clock (signed distance from the last IMU time) */
    if (a->have_t) {
        int32_t dtm = (int32_t)(f->t_us - a->t_last32);
        a->mag_t = (dtm < 0 && (uint64_t)(-(int64_t)dtm) > a->t_now) ? 0u : (uint64_t)((int64_t)a->t_now + dtm);
    } else
        a->mag_t = f->t_us;
    a->have_mag = 1;
}

static void on_stream_config(app_t *a, const proto_frame_t *f)
{
    proto_stream_config_t s;
    proto_unpack_stream_config(f->payload, f->payload_len, &s);
    int ok = s.n_sensors >= 1 && s.n_sensors <= 4 && s.geometry <= PROTO_GEOMETRY_TRIAD &&
             s.sample_format <= PROTO_SAMPLE_FORMAT_COMPACT && s.sample_rate >= 1.0f && s.sample_rate <= 100000.0f &&
             pn_isfinite(s.alpha) && s.alpha >= 0.0f && s.alpha < 1.6f;
    for (int i = 0; i < s.n_sensors && ok && i < 4; i++)
        ok = pn_isfinite(s.accel_lsb[i]) && s.accel_lsb[i] > 0.0f && pn_isfinite(s.gyro_lsb[i]) &&
             s.gyro_lsb[i] > 0.0f && pn_isfinite(s.mag_lsb[i]) && s.mag_lsb[i] >= 0.0f;
    if (!ok) { /* not a command (no reply): counted and ignored */
        a->h.frame_errors++;
        return;
    }
    a->scfg = s;
    new_run(a);
}

/* ------------------------------------------------------------------------------------------ commands */
static void cmd_calib_read(app_t *a, uint8_t link, const proto_frame_t *f, const proto_calib_read_t *c)
{
    if (c->slot > APP_CALIB_ACTIVE || c->len > PROTO_CALIB_CHUNK_MAX) {
        send_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
        return;
    }
    if (a->up_active) {
        send_nack(a, link, f, PROTO_ERR_BUSY);
        return;
    }
    uint8_t *blob = a->up_buf; /* staging buffer is free (no upload open) */
    uint32_t total = 0;
    if (c->slot == APP_CALIB_ACTIVE) {
        if (a->calib.valid) total = (uint32_t)proto_calib_pack(&a->calib.blob, blob);
    } else {
        size_t len = 0;
        uint32_t gen;
        uint32_t bad = 0;
        params_t p;
        params_defaults(&p);
        const uint8_t *sb = NULL;
        if (store_read_slot(a->port, c->slot, a->scratch, APP_STORE_MAX, &len, &gen) == STORE_OK &&
            parse_store(a->scratch, len, &p, &sb, &bad) == 0 && sb) {
            for (unsigned i = 0; i < PROTO_CALIB_BLOB_LEN; i++) blob[i] = sb[i];
            total = PROTO_CALIB_BLOB_LEN;
        }
        zero(a->scratch, APP_STORE_MAX);
    }
    if (c->offset > total) {
        send_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
        return;
    }
    proto_msg_t m;
    zero(&m, sizeof m);
    m.type = PROTO_MSG_CALIB_DATA;
    m.u.calib_data.slot = c->slot;
    m.u.calib_data.offset = c->offset;
    m.u.calib_data.total_len = total;
    uint32_t n = total - c->offset;
    if (n > c->len) n = c->len;
    m.u.calib_data.len = (uint8_t)n;
    for (uint32_t i = 0; i < n; i++) m.u.calib_data.data[i] = blob[c->offset + i];
    zero(blob, PROTO_CALIB_BLOB_LEN);
    reply_data(a, link, f, &m);
}

static void fill_status(const app_t *a, proto_status_t *s)
{
    zero(s, sizeof *s);
    s->frames_ok = a->h.frames_ok;
    s->crc_errors = a->h.crc_errors;
    s->frame_errors = a->h.frame_errors;
    s->seq_gaps = a->h.seq_gaps;
    s->overruns = a->h.overruns;
    s->dropped = a->h.dropped;
    s->cpu_load = a->cpu_load;
    s->uptime_ms = (uint32_t)((port_now(a) - a->boot_us) / 1000u);
    s->last_seq = a->last_seq;
    s->calib_id = a->calib.valid ? a->calib.blob.calib_id : 0u;
    s->mode = a->mode;
    s->calib_slot = a->calib_slot;
    s->streaming = a->streams;
}

static int is_command(uint8_t t) { return t >= PROTO_MSG_PING && t <= PROTO_MSG_GET_CONFIG; }

static void handle_command(app_t *a, const proto_frame_t *f, uint8_t link)
{
    proto_msg_t in;
    if (proto_msg_unpack(f->type, f->payload, f->payload_len, &in) != PROTO_OK) {
        send_nack(a, link, f, PROTO_ERR_BAD_LENGTH);
        return;
    }
    proto_msg_t m;
    zero(&m, sizeof m);
    switch (f->type) {
    case PROTO_MSG_PING:
        send_ack(a, link, f);
        break;
    case PROTO_MSG_GET_VERSION: {
        m.type = PROTO_MSG_VERSION;
        m.u.version.proto_version = (uint16_t)PROTO_VERSION;
        m.u.version.build_id = a->build_id;
        copy_str(m.u.version.version, sizeof m.u.version.version, a->port->build.version);
        copy_str(m.u.version.git_hash, sizeof m.u.version.git_hash, a->port->build.git_hash);
        copy_str(m.u.version.board, sizeof m.u.version.board, a->port->build.target);
        reply_data(a, link, f, &m);
        break;
    }
    case PROTO_MSG_RESET:
        send_ack(a, link, f);
        flush_all(a);
        if (a->port->request_reset) a->port->request_reset(a->port->ctx);
        else {
            app_cfg_t cfg = a->cfg;
            cfg.reset_cause = PROTO_RESET_CAUSE_SOFTWARE;
            app_init(a, a->port, &cfg);
        }
        break;
    case PROTO_MSG_SET_MODE: {
        uint8_t mode = in.u.set_mode.mode;
        if (mode > PROTO_MODE_REPLAY) {
            send_nack(a, link, f, PROTO_ERR_BAD_MODE);
            break;
        }
        if (mode == PROTO_MODE_LIVE) {
            pn_sensor_info_t info;
            if (!a->port->sensors_read || !a->port->sensor_info || a->port->sensor_info(a->port->ctx, &info) < 0 ||
                info.n_sensors < 1 || info.n_sensors > 4) {
                send_nack(a, link, f, PROTO_ERR_NOT_SUPPORTED);
                break;
            }
            default_stream_config(a);
            a->scfg.n_sensors = info.n_sensors;
            a->scfg.sample_rate = info.rate_hz ? (float)info.rate_hz : a->params.sample_rate;
            for (int i = 0; i < 4; i++) {
                a->scfg.accel_lsb[i] = 1.0f / info.acc_lsb;
                a->scfg.gyro_lsb[i] = 1.0f / info.gyr_lsb;
                a->scfg.mag_lsb[i] = info.mag_lsb > 0.0f ? 1.0f / info.mag_lsb : 0.0f;
            }
        }
        a->mode = mode;
        a->link = link;
        if (mode != PROTO_MODE_IDLE) new_run(a);
        send_ack(a, link, f);
        break;
    }
    case PROTO_MSG_STREAM_START:
        if (in.u.stream_start.streams & ~0x0Fu) {
            send_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
            break;
        }
        a->streams = in.u.stream_start.streams;
        a->link = link;
        a->last_status_us = a->mode == PROTO_MODE_REPLAY ? a->t_now : port_now(a);
        send_ack(a, link, f);
        break;
    case PROTO_MSG_STREAM_STOP:
        a->streams = 0;
        send_ack(a, link, f);
        break;
    case PROTO_MSG_SET_PARAM: {
        int rc = params_set(&a->params, in.u.set_param.param_id, in.u.set_param.value);
        if (rc != PROTO_OK) {
            send_nack(a, link, f, rc);
            break;
        }
        /* takes effect now if the run has not processed a sample yet, else at the next run */
        if (a->mode != PROTO_MODE_IDLE && (a->run_pending || a->nav.k == 0)) a->run_pending = 1;
        send_ack(a, link, f);
        break;
    }
    case PROTO_MSG_GET_PARAM: {
        uint32_t bits;
        int rc = params_get(&a->params, in.u.get_param.param_id, &bits);
        if (rc != PROTO_OK) {
            send_nack(a, link, f, rc);
            break;
        }
        m.type = PROTO_MSG_PARAM_VALUE;
        m.u.param_value.param_id = in.u.get_param.param_id;
        m.u.param_value.value = bits;
        reply_data(a, link, f, &m);
        break;
    }
    case PROTO_MSG_CALIB_BEGIN: {
        const proto_calib_begin_t *c = &in.u.calib_begin;
        if (c->total_len > PROTO_CALIB_BLOB_LEN) {
            send_nack(a, link, f, PROTO_ERR_CALIB_TOO_LARGE);
            break;
        }
        if (c->slot > APP_CALIB_SLOT_B || c->total_len == 0) {
            send_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
            break;
        }
        a->up_active = 1;
        a->up_total = c->total_len;
        a->up_len = 0;
        a->up_crc = c->crc32;
        zero(a->up_buf, sizeof a->up_buf);
        send_ack(a, link, f);
        break;
    }
    case PROTO_MSG_CALIB_CHUNK: {
        const proto_calib_chunk_t *c = &in.u.calib_chunk;
        if (!a->up_active || c->offset != a->up_len) {
            send_nack(a, link, f, PROTO_ERR_CALIB_SEQUENCE);
            break;
        }
        if (c->len > PROTO_CALIB_CHUNK_MAX) {
            send_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
            break;
        }
        if (c->offset + c->len > a->up_total) {
            send_nack(a, link, f, PROTO_ERR_CALIB_TOO_LARGE);
            break;
        }
        for (unsigned i = 0; i < c->len; i++) a->up_buf[c->offset + i] = c->data[i];
        a->up_len += c->len;
        send_ack(a, link, f);
        break;
    }
    case PROTO_MSG_CALIB_END: {
        if (!a->up_active || a->up_len != a->up_total) {
            send_nack(a, link, f, PROTO_ERR_CALIB_SEQUENCE);
            break;
        }
        a->up_active = 0;
        if (proto_crc32(a->up_buf, a->up_len) != a->up_crc) {
            send_nack(a, link, f, PROTO_ERR_CALIB_TRANSFER_CRC);
            break;
        }
        calib_t tmp;
        calib_clear(&tmp);
        int rc = calib_load_blob(&tmp, a->up_buf, a->up_len);
        zero(a->up_buf, sizeof a->up_buf);
        if (rc != PROTO_OK) {
            send_nack(a, link, f, rc);
            break;
        }
        if (in.u.calib_end.activate) {
            a->calib = tmp;
            a->calib_slot = APP_CALIB_NONE; /* active but not (yet) saved */
            if (a->mode != PROTO_MODE_IDLE && (a->run_pending || a->nav.k == 0)) a->run_pending = 1;
        }
        send_ack(a, link, f);
        break;
    }
    case PROTO_MSG_CALIB_READ:
        cmd_calib_read(a, link, f, &in.u.calib_read);
        break;
    case PROTO_MSG_SAVE: {
        uint8_t w = in.u.save.what;
        if (w == 0 || (w & ~(PROTO_SAVE_PARAMS | PROTO_SAVE_CALIB))) {
            send_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
            break;
        }
        int rc = do_save(a, w);
        if (rc != PROTO_OK) send_nack(a, link, f, rc);
        else send_ack(a, link, f);
        break;
    }
    case PROTO_MSG_GET_STATUS:
        m.type = PROTO_MSG_STATUS;
        fill_status(a, &m.u.status);
        reply_data(a, link, f, &m);
        break;
    case PROTO_MSG_GET_CONFIG:
        m.type = PROTO_MSG_STREAM_CONFIG;
        m.u.stream_config = a->scfg;
        reply_data(a, link, f, &m);
        break;
    default:
        send_nack(a, link, f, PROTO_ERR_NOT_SUPPORTED);
        break;
    }
}

void app_handle_frame(app_t *a, const proto_frame_t *f, uint8_t link)
{
    a->h.frames_ok++;
    switch (f->type) {
    case PROTO_MSG_IMU_SAMPLE:
    case PROTO_MSG_IMU_COMPACT:
        a->link = link;
        on_imu(a, f);
        return;
    case PROTO_MSG_MAG_SAMPLE:
        on_mag(a, f);
        return;
    case PROTO_MSG_STREAM_CONFIG:
        on_stream_config(a, f);
        return;
    default:
        break;
    }
    if (is_command(f->type)) handle_command(a, f, link);
    else a->h.frame_errors++; /* a device->host message sent to the device */
}

/* ------------------------------------------------------------------------------------------ entry points */
int app_init(app_t *a, const pn_port_t *port, const app_cfg_t *cfg)
{
    if (!a || !port || !port->time_us || !port->serial_write) return -1;
    zero(a, sizeof *a);
    a->port = port;
    a->cfg = *cfg;
    const char *bid = port->build.build_id ? port->build.build_id : "";
    a->build_id = proto_crc32((const uint8_t *)bid, str_len(bid));
    params_defaults(&a->params);
    calib_clear(&a->calib);
    proto_parser_init(&a->parser);
    proto_can_asm_init(&a->can_asm);
    boot_load(a);
    a->mode = PROTO_MODE_IDLE;
    a->streams = PROTO_STREAM_NAV;
    a->link = APP_LINK_SERIAL;
    default_stream_config(a);
    new_run(a);
    a->boot_us = port_now(a);
    a->last_status_us = a->boot_us;
    a->load_window_us = a->boot_us;
    send_hello(a);
    return 0;
}

void app_on_serial_rx(app_t *a, const uint8_t *buf, size_t n)
{
    proto_frame_t f;
    a->rx_since_poll = 1;
    for (size_t i = 0; i < n;) {
        size_t used;
        int rc = proto_parser_feed_buf(&a->parser, buf + i, n - i, &used, &f); /* up to the next delimiter */
        i += used;
        if (rc == 1) app_handle_frame(a, &f, APP_LINK_SERIAL);
        else if (rc == -PROTO_ERR_BAD_CRC) a->h.crc_errors++;
        else if (rc == -PROTO_ERR_OVERSIZE) a->h.overruns++;
        else if (rc < 0) a->h.frame_errors++;
    }
    flush_all(a);
}

void app_on_can_rx(app_t *a, uint32_t id, int extended, uint8_t dlc, const uint8_t *data)
{
    a->rx_since_poll = 1;
    if (extended || id > 0x7FFu || dlc > 8u) {
        a->h.frame_errors++;
        return;
    }
    proto_can_frame_t cf;
    cf.id = (uint16_t)id;
    cf.dlc = dlc;
    for (unsigned i = 0; i < 8u; i++) cf.data[i] = i < dlc ? data[i] : 0u;
    proto_frame_t f;
    int rc = proto_can_asm_feed(&a->can_asm, &cf, &f);
    if (rc == 1) app_handle_frame(a, &f, APP_LINK_CAN);
    else if (rc < 0) a->h.frame_errors++;
    flush_all(a);
}

static int live_step(app_t *a)
{
    int done = 0;
    for (int budget = 0; budget < 16; budget++) { /* bounded work per poll */
        pn_raw_sample_t r;
        int rc = a->port->sensors_read(a->port->ctx, &r);
        if (rc != 1) break;
        a->t_now = r.t_us;
        a->t_last32 = (uint32_t)r.t_us;
        a->have_t = 1;
        uint32_t seq = a->live_seq++;
        a->last_seq = seq;
        if (r.mag_valid) {
            for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
                for (int k = 0; k < 3; k++) a->mag_raw[i][k] = r.mag[i][k];
                a->mag_status[i] = i < r.n_sensors ? r.status[i] : PROTO_SENSOR_STATUS_MISSING;
            }
            a->mag_t = r.t_us;
            a->have_mag = 1;
        }
        uint8_t st[PN_MAX_SENSORS];
        for (unsigned i = 0; i < PN_MAX_SENSORS; i++) st[i] = i < r.n_sensors ? r.status[i] : PROTO_SENSOR_STATUS_MISSING;
        if (a->streams & PROTO_STREAM_IMU) {
            proto_msg_t m;
            m.type = PROTO_MSG_IMU_SAMPLE;
            for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
                for (int k = 0; k < 3; k++) {
                    m.u.imu_sample.accel[i][k] = r.acc[i][k];
                    m.u.imu_sample.gyro[i][k] = r.gyr[i][k];
                }
                m.u.imu_sample.status[i] = st[i];
            }
            send_msg(a, a->link, &m, seq, (uint32_t)r.t_us);
        }
        if (r.mag_valid && (a->streams & PROTO_STREAM_MAG)) {
            proto_msg_t m;
            m.type = PROTO_MSG_MAG_SAMPLE;
            for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
                for (int k = 0; k < 3; k++) m.u.mag_sample.mag[i][k] = r.mag[i][k];
                m.u.mag_sample.status[i] = a->mag_status[i];
            }
            send_msg(a, a->link, &m, seq, (uint32_t)r.t_us);
        }
        run_sample(a, seq, (const int16_t(*)[3])r.acc, (const int16_t(*)[3])r.gyr, NULL, NULL, st);
        done++;
    }
    return done;
}

int app_poll(app_t *a)
{
    int done = 0;
    if (a->mode == PROTO_MODE_LIVE && a->port->sensors_read) done = live_step(a);
    /* quiet input: credit what was consumed (the end of a replayed stream is not a multiple of the credit step) */
    if (a->mode == PROTO_MODE_REPLAY && !a->rx_since_poll && a->uncredited) send_credit(a);
    a->rx_since_poll = 0;
    uint64_t now = port_now(a);
    uint64_t elapsed = now - a->load_window_us;
    if (elapsed >= 1000000u) { /* CPU load over ~1 s windows of port time */
        a->cpu_load = 100.0f * (float)a->busy_us / (float)elapsed;
        a->busy_us = 0;
        a->load_window_us = now;
    }
    if (a->streams & PROTO_STREAM_STATUS) {
        uint64_t t = a->mode == PROTO_MODE_REPLAY ? a->t_now : now;
        if (t - a->last_status_us >= (uint64_t)a->params.status_period_ms * 1000u) {
            proto_msg_t m;
            m.type = PROTO_MSG_STATUS;
            fill_status(a, &m.u.status);
            send_msg(a, a->link, &m, a->last_seq, out_t32(a));
            a->last_status_us = t;
        }
    }
    flush_all(a);
    return done;
}
