/* app_run.c - stream configuration (bounds and the observability guard), samples, the navigation run and its
 * outputs: decimated nav_solution with the stance bitmap, flow credit (see app.h). */
#include "app_int.h"

#include "pn_math.h"

void app_default_stream_config(app_t *a)
{
    proto_stream_config_t *s = &a->scfg;
    app_zero(s, sizeof *s);
    s->n_sensors = (uint8_t)app_unit_sensors(a);
    s->geometry = a->params.measurement_mode == 1u ? PROTO_GEOMETRY_PAPER : PROTO_GEOMETRY_TRIAD;
    s->sample_format = PROTO_SAMPLE_FORMAT_FULL;
    s->sample_rate = a->params.sample_rate;
    s->mag_rate = 100.0f;
    s->alpha = 0.0f; /* 0 = from geom_alpha_deg */
    for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
        s->accel_lsb[i] = 2048.0f / 9.80665f;         /* MPU9250 +-16 g */
        s->gyro_lsb[i] = 16.4f * 180.0f / PN_PI;      /* +-2000 deg/s */
        s->mag_lsb[i] = 1.0f / 0.15f;                 /* AK8963 16 bit */
        s->sensor_pos[i] = (uint8_t)i;
    }
}

static int stream_sensors(const proto_stream_config_t *s)
{
    int n = s->n_sensors;
    if (n < 1) {
        n = 1;
    }
    if (n > (int)PN_MAX_SENSORS) {
        n = (int)PN_MAX_SENSORS;
    }
    return n;
}

static int is_paper(const proto_stream_config_t *s)
{
    return s->sample_format == PROTO_SAMPLE_FORMAT_COMPACT || s->geometry == PROTO_GEOMETRY_PAPER;
}

/* The design matrix a stream configuration gives with the current calibration and parameters. */
static void design_of(const app_t *a, const proto_stream_config_t *s, fu_design_t *d)
{
    int n = stream_sensors(s);
    float C[PN_MAX_SENSORS][9], r[PN_MAX_SENSORS][3];
    calib_geometry_at(&a->calib, &a->params, n, s->sensor_pos, s->alpha, C, r);
    fu_design_build(d, n, is_paper(s) ? (int)FU_PAPER : (int)FU_TRIAD, (const float (*)[9])C, (const float (*)[3])r);
}

int app_check_stream_config(const app_t *a, const proto_stream_config_t *s)
{
    if (proto_check_stream_config(s) != 0) {
        return PROTO_ERR_BAD_CONFIG;
    }
    int n = stream_sensors(s);
    if (!fu_distinct(s->sensor_pos, n)) {
        return PROTO_ERR_DUPLICATE_SENSOR;
    }
    fu_design_t d;
    design_of(a, s, &d);
    /* gyro and accel: every sensor of the stream; magnetometer (when streamed): the sensors with a mag scale */
    if (!fu_observable(&d, fu_rows_of_sensors(&d, (1u << n) - 1u))) {
        return PROTO_ERR_UNOBSERVABLE;
    }
    unsigned mag = 0;
    for (int i = 0; i < n; i++) {
        if (s->mag_lsb[i] > 0.0f) {
            mag |= 1u << i;
        }
    }
    if (s->mag_rate > 0.0f && mag && !fu_observable(&d, fu_rows_of_sensors(&d, mag))) {
        return PROTO_ERR_UNOBSERVABLE;
    }
    return PROTO_OK;
}

static void start_run(app_t *a)
{
    const proto_stream_config_t *s = &a->scfg;
    int n = stream_sensors(s);
    a->params.measurement_mode = is_paper(s) ? 1u : 0u; /* the stream decides; get_param shows what is used */
    fu_design_t d;
    design_of(a, s, &d);
    float sig[3][PN_MAX_SENSORS];
    for (int i = 0; i < n; i++) {
        unsigned k = s->sensor_pos[i];
        sig[NAV_CH_GYRO][i] = calib_sigma(&a->calib, &a->params, k, CAL_GYRO);
        sig[NAV_CH_ACC][i] = calib_sigma(&a->calib, &a->params, k, CAL_ACC);
        sig[NAV_CH_MAG][i] = calib_sigma(&a->calib, &a->params, k, CAL_MAG);
    }
    for (int i = n; i < (int)PN_MAX_SENSORS; i++) {
        sig[0][i] = sig[1][i] = sig[2][i] = 1.0f;
    }
    float rate = (s->sample_rate > 0.0f && pn_isfinite(s->sample_rate)) ? s->sample_rate : a->params.sample_rate;
    nav_init(&a->nav, &a->params, &d, (const float (*)[PN_MAX_SENSORS])sig, rate);
    a->run_pending = 0;
    a->since_out = 0;
    a->stance_hist = 0;
    a->uncredited = 0;
}

void app_new_run(app_t *a)
{
    a->run_pending = 1;
    a->have_t = 0;
    a->have_seq = 0;
    a->have_mag = 0;
    a->uncredited = 0;
    a->live_seq = 0;
    a->drv_fault = 0;
}

void app_send_credit(app_t *a)
{
    proto_msg_t m;
    m.type = PROTO_MSG_FLOW_CREDIT;
    m.u.flow_credit.last_seq = a->last_seq;
    m.u.flow_credit.window = (uint16_t)a->params.flow_window;
    app_send(a, a->link, &m, a->last_seq);
    a->uncredited = 0;
}

static uint8_t fault_byte(uint32_t fault)
{
    uint8_t b = (uint8_t)((fault >> NAV_FB_STATUS) & 0x0Fu); /* sensor bits: stream status, FDI on any channel */
    for (int c = 0; c < 3; c++) {
        b = (uint8_t)(b | ((fault >> (4 * c)) & 0x0Fu));
    }
    for (int c = 0; c < 3; c++) {
        if (fault & (1u << (12 + c))) {
            b = (uint8_t)(b | (1u << (4 + c))); /* detected on channel c */
        }
    }
    return b;
}

static void emit_nav(app_t *a, uint32_t seq, const nav_output_t *o)
{
    proto_msg_t m;
    app_zero(&m, sizeof m);
    m.type = PROTO_MSG_NAV_SOLUTION;
    proto_nav_solution_t *n = &m.u.nav_solution;
    n->sample_seq = seq;
    for (int i = 0; i < 3; i++) {
        n->pos[i] = o->p[i];
        n->vel[i] = o->v[i];
    }
    for (int i = 0; i < 4; i++) {
        n->quat[i] = o->q[i];
    }
    for (int i = 0; i < 9; i++) {
        n->cov[i] = o->P_diag[i];
    }
    float par = 0.0f; /* the larger of the gyro and accel parity statistics (0 when neither is defined) */
    for (int c = 0; c < 2; c++) {
        if (pn_isfinite(o->fdi_T[c]) && o->fdi_T[c] > par) {
            par = o->fdi_T[c];
        }
    }
    n->parity = par;
    uint32_t cnt = a->since_out > 32u ? 32u : a->since_out;
    n->stance_count = (uint8_t)cnt;
    n->stance_bitmap = cnt >= 32u ? a->stance_hist : (a->stance_hist & ((1u << cnt) - 1u));
    n->stance = o->stance;
    n->fault_mask = (uint8_t)(fault_byte(o->fault) | a->drv_fault);
    a->drv_fault = 0;
    app_send(a, a->link, &m, seq);
}

/* After one processed sample (its output is a->last_out): stance history, decimated nav output, flow credit. */
static void after_sample(app_t *a, uint32_t seq, const nav_output_t *o)
{
    a->h.samples++;
    a->stance_hist = (a->stance_hist << 1) | (o->stance ? 1u : 0u);
    if (a->since_out < 0xFFFFu) {
        a->since_out++;
    }
    if ((a->streams & PROTO_STREAM_NAV) && a->since_out >= a->params.nav_output_divider) {
        emit_nav(a, seq, o);
        a->since_out = 0;
    }
    if (a->mode == PROTO_MODE_REPLAY) {
        a->uncredited++;
        if (a->uncredited >= a->params.flow_credit_every) {
            app_send_credit(a);
        }
    }
}

/* A sample its sensor's status makes unusable: no chip, a failed transfer, or data the driver calls frozen. */
static int sensor_bad(uint8_t st)
{
    return (st & (PROTO_SENSOR_STATUS_MISSING | PROTO_SENSOR_STATUS_BUS_ERROR | PROTO_SENSOR_STATUS_STUCK)) != 0;
}

/* Held magnetometer valid for the current sample time? */
static int mag_ok(const app_t *a)
{
    if (!a->have_mag || a->mag_t > a->t_now) {
        return 0;
    }
    float age = (float)(a->t_now - a->mag_t) * 1e-6f;
    return age <= a->params.mag_max_age_s;
}

static int mag_usable(const app_t *a, int mvalid, unsigned i)
{
    return mvalid && !sensor_bad(a->mag_status[i]) && !(a->mag_status[i] & PROTO_SENSOR_STATUS_MAG_OVERFLOW) &&
           a->scfg.mag_lsb[i] > 0.0f;
}

/* Driver-level faults reach FDI as unusable rows: the fusion's WLS and parity test take no part of a sensor whose
 * status says missing / bus error / stuck (its rows are NaN: fdi_channel_step drops them), nor its magnetometer
 * on an AK8963 overflow; the nav_solution fault_mask reports those sensors like the ones FDI excluded (bits 0-3),
 * latched until the next output, so a decimated output still shows a short fault. */
static void note_driver_faults(app_t *a, const uint8_t *status, int mvalid)
{
    for (unsigned i = 0; i < a->nav.cfg.design.n_sensors && i < PN_MAX_SENSORS; i++) {
        int bad = sensor_bad(status[i]) || (mvalid && (a->mag_status[i] & PROTO_SENSOR_STATUS_MAG_OVERFLOW));
        if (bad) {
            a->drv_fault = (uint8_t)(a->drv_fault | (1u << i));
        }
    }
}

/* Rows of full triads: calibrated per sensor (its array position's record), then the design's rows. */
static void rows_full(app_t *a, nav_input_t *in, const int16_t acc[][3], const int16_t gyr[][3], const uint8_t *status,
                      int mvalid)
{
    const fu_design_t *d = &a->nav.cfg.design;
    float sa[PN_MAX_SENSORS][3], sg[PN_MAX_SENSORS][3], sm[PN_MAX_SENSORS][3];
    for (unsigned i = 0; i < d->n_sensors; i++) {
        unsigned k = a->scfg.sensor_pos[i];
        if (sensor_bad(status[i])) {
            v3_set(sa[i], NAN, NAN, NAN);
            v3_set(sg[i], NAN, NAN, NAN);
        } else {
            calib_apply(&a->calib, k, CAL_ACC, acc[i], a->scfg.accel_lsb[i], sa[i]);
            calib_apply(&a->calib, k, CAL_GYRO, gyr[i], a->scfg.gyro_lsb[i], sg[i]);
        }
        if (mag_usable(a, mvalid, i)) {
            calib_apply(&a->calib, k, CAL_MAG, a->mag_raw[i], a->scfg.mag_lsb[i], sm[i]);
        } else {
            v3_set(sm[i], NAN, NAN, NAN);
        }
    }
    fu_rows_from_triads(d, (const float (*)[3])sa, in->z[NAV_CH_ACC]);
    fu_rows_from_triads(d, (const float (*)[3])sg, in->z[NAV_CH_GYRO]);
    fu_rows_from_triads(d, (const float (*)[3])sm, in->z[NAV_CH_MAG]);
}

/* Rows of compact samples: the paper design has one row per sensor, its z axis. */
static void rows_compact(app_t *a, nav_input_t *in, const int16_t *acc_z, const int16_t *gyr_z, const uint8_t *status,
                         int mvalid)
{
    const fu_design_t *d = &a->nav.cfg.design;
    for (unsigned j = 0; j < d->m; j++) {
        unsigned i = d->sensor[j], k = a->scfg.sensor_pos[i];
        int bad = sensor_bad(status[i]);
        in->z[NAV_CH_ACC][j] = bad ? NAN : calib_apply_z(&a->calib, k, CAL_ACC, acc_z[i], a->scfg.accel_lsb[i]);
        in->z[NAV_CH_GYRO][j] = bad ? NAN : calib_apply_z(&a->calib, k, CAL_GYRO, gyr_z[i], a->scfg.gyro_lsb[i]);
        in->z[NAV_CH_MAG][j] =
            mag_usable(a, mvalid, i) ? calib_apply_z(&a->calib, k, CAL_MAG, a->mag_raw[i][2], a->scfg.mag_lsb[i]) : NAN;
    }
}

static void run_sample(app_t *a, uint32_t seq, const int16_t acc[][3], const int16_t gyr[][3], const int16_t *acc_z,
                       const int16_t *gyr_z, const uint8_t *status)
{
    if (a->run_pending) {
        start_run(a);
    }
    nav_input_t in;
    in.t_us = a->t_now;
    int mvalid = mag_ok(a);
    note_driver_faults(a, status, mvalid);
    for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {   /* SPEC 3 status: the sample's and its held mag sample's */
        in.st[i] = i < a->nav.cfg.design.n_sensors ? status[i] : 0u;
        in.mst[i] = (i < a->nav.cfg.design.n_sensors && mvalid) ? a->mag_status[i] : 0u;
    }
    if (acc) {
        rows_full(a, &in, acc, gyr, status, mvalid);
    } else {
        rows_compact(a, &in, acc_z, gyr_z, status, mvalid);
    }
    uint64_t t0 = app_now(a);
    nav_step(&a->nav, &in, &a->last_out); /* in place: no copy of the output per sample */
    a->busy_us += app_now(a) - t0;
    after_sample(a, seq, &a->last_out);
}

/* Sample time and sequence bookkeeping for a received sample frame. */
static void sample_clock(app_t *a, const proto_frame_t *f)
{
    if (!a->have_t) {
        a->t_now = f->t_us;
    } else {
        a->t_now += (uint32_t)(f->t_us - a->t_last32); /* u32 wire clock unwrapped */
    }
    a->t_last32 = f->t_us;
    a->have_t = 1;
    if (a->have_seq && f->seq != a->last_seq + 1u) {
        a->h.seq_gaps++;
    }
    a->last_seq = f->seq;
    a->have_seq = 1;
}

void app_on_imu(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *unused)
{
    (void)unused;
    a->link = app_stream_link(a, link);
    if (a->mode != PROTO_MODE_REPLAY) {
        a->h.ignored_samples++;
        return;
    }
    sample_clock(a, f);
    if (f->type == PROTO_MSG_IMU_SAMPLE) {
        proto_imu_sample_t s;
        proto_unpack_imu_sample(f->payload, f->payload_len, &s);
        if (a->run_pending && a->scfg.sample_format == PROTO_SAMPLE_FORMAT_COMPACT) {
            a->scfg.sample_format = PROTO_SAMPLE_FORMAT_FULL; /* the samples say what they are */
        }
        run_sample(a, f->seq, (const int16_t (*)[3])s.accel, (const int16_t (*)[3])s.gyro, NULL, NULL, s.status);
    } else {
        proto_imu_compact_t s;
        proto_unpack_imu_compact(f->payload, f->payload_len, &s);
        if (a->run_pending) {
            a->scfg.sample_format = PROTO_SAMPLE_FORMAT_COMPACT;
        } else if (a->nav.cfg.design.mode != FU_PAPER) { /* a triad run cannot take face-normal-only samples */
            a->h.frame_errors++;
            return;
        }
        run_sample(a, f->seq, NULL, NULL, s.accel, s.gyro, s.status);
    }
}

void app_on_mag(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *unused)
{
    (void)link;
    (void)unused;
    if (a->mode != PROTO_MODE_REPLAY) {
        a->h.ignored_samples++;
        return;
    }
    proto_mag_sample_t s;
    proto_unpack_mag_sample(f->payload, f->payload_len, &s);
    for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
        for (int k = 0; k < 3; k++) {
            a->mag_raw[i][k] = s.mag[i][k];
        }
        a->mag_status[i] = s.status[i];
    }
    /* mag time on the unwrapped sample clock (signed distance from the last IMU time) */
    if (a->have_t) {
        int32_t dtm = (int32_t)(f->t_us - a->t_last32);
        a->mag_t = (dtm < 0 && (uint64_t)(-(int64_t)dtm) > a->t_now) ? 0u : (uint64_t)((int64_t)a->t_now + dtm);
    } else {
        a->mag_t = f->t_us;
    }
    a->have_mag = 1;
}

/* stream_config is a stream element: no reply when accepted; a refused one is NACKed and the old one kept. */
void app_on_stream_config(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *unused)
{
    (void)unused;
    proto_stream_config_t s;
    if (proto_unpack_stream_config(f->payload, f->payload_len, &s) != PROTO_OK) {
        app_nack(a, link, f, PROTO_ERR_BAD_LENGTH);
        return;
    }
    int rc = app_check_stream_config(a, &s);
    if (rc != PROTO_OK) {
        app_nack(a, link, f, rc);
        return;
    }
    a->scfg = s;
    app_new_run(a);
}

/* ------------------------------------------------------------------------------------------ live mode */
static void live_outputs(app_t *a, uint32_t seq, const pn_raw_sample_t *r, const uint8_t *st)
{
    if (a->streams & PROTO_STREAM_IMU) {
        proto_msg_t m;
        m.type = PROTO_MSG_IMU_SAMPLE;
        for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
            for (int k = 0; k < 3; k++) {
                m.u.imu_sample.accel[i][k] = r->acc[i][k];
                m.u.imu_sample.gyro[i][k] = r->gyr[i][k];
            }
            m.u.imu_sample.status[i] = st[i];
        }
        outq_send_msg(&a->out, a->link, &m, seq, (uint32_t)r->t_us);
    }
    if (r->mag_valid && (a->streams & PROTO_STREAM_MAG)) {
        proto_msg_t m;
        m.type = PROTO_MSG_MAG_SAMPLE;
        for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
            for (int k = 0; k < 3; k++) {
                m.u.mag_sample.mag[i][k] = r->mag[i][k];
            }
            m.u.mag_sample.status[i] = a->mag_status[i];
        }
        outq_send_msg(&a->out, a->link, &m, seq, (uint32_t)r->t_us);
    }
}

int app_live_step(app_t *a)
{
    int done = 0;
    for (int budget = 0; budget < 16; budget++) { /* bounded work per poll */
        pn_raw_sample_t r;
        int rc = a->port->sensors_read(a->port->ctx, &r);
        if (rc != 1) {
            break;
        }
        a->t_now = r.t_us;
        a->t_last32 = (uint32_t)r.t_us;
        a->have_t = 1;
        uint32_t seq = a->live_seq++;
        a->last_seq = seq;
        if (r.mag_valid) {
            for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
                for (int k = 0; k < 3; k++) {
                    a->mag_raw[i][k] = r.mag[i][k];
                }
                a->mag_status[i] = i < r.n_sensors ? r.status[i] : PROTO_SENSOR_STATUS_MISSING;
            }
            a->mag_t = r.t_us;
            a->have_mag = 1;
        }
        uint8_t st[PN_MAX_SENSORS];
        for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
            st[i] = i < r.n_sensors ? r.status[i] : PROTO_SENSOR_STATUS_MISSING;
        }
        live_outputs(a, seq, &r, st);
        run_sample(a, seq, (const int16_t (*)[3])r.acc, (const int16_t (*)[3])r.gyr, NULL, NULL, st);
        done++;
    }
    return done;
}
