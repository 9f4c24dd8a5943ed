/* app_cmd.c - one handler per host->device message and the {msg_id, handler} table (see app.h, app_int.h). */
#include "app_int.h"

static void copy_str(char *dst, size_t n, const char *src)
{
    size_t i = 0;
    for (; src && src[i] && i < n; i++) {
        dst[i] = src[i];
    }
    for (; i < n; i++) {
        dst[i] = '\0';
    }
}

unsigned app_unit_sensors(const app_t *a)
{
    return a->cfg.n_sensors >= 1u && a->cfg.n_sensors <= PN_MAX_SENSORS ? a->cfg.n_sensors : PN_MAX_SENSORS;
}

/* A parameter or calibration change takes effect now if the run has not processed a sample yet. */
static void maybe_restart_run(app_t *a)
{
    if (a->mode != PROTO_MODE_IDLE && (a->run_pending || a->nav.st.k == 0)) {
        a->run_pending = 1;
    }
}

/* ------------------------------------------------------------------------------------------ plain commands */
static void cmd_ping(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    (void)in;
    app_ack(a, link, f);
}

static void cmd_get_version(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    (void)in;
    proto_msg_t m;
    app_zero(&m, sizeof m);
    m.type = PROTO_MSG_VERSION;
    m.u.version.proto_version = (uint16_t)PROTO_VERSION;
    m.u.version.build_id = a->build_id;
    copy_str(m.u.version.version, sizeof m.u.version.version, a->port->build.version);
    copy_str(m.u.version.git_hash, sizeof m.u.version.git_hash, a->port->build.git_hash);
    copy_str(m.u.version.board, sizeof m.u.version.board, a->port->build.target);
    app_reply(a, link, f, &m);
}

static void cmd_reset(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    (void)in;
    app_ack(a, link, f);
    outq_flush(&a->out);
    if (a->port->request_reset) {
        a->port->request_reset(a->port->ctx);
        return;
    }
    app_cfg_t cfg = a->cfg;
    cfg.reset_cause = PROTO_RESET_CAUSE_SOFTWARE;
    app_init(a, a->port, &cfg);
}

/* Live mode: the stream configuration comes from the port's sensors. PROTO_OK or the NACK code. */
static int live_config(app_t *a)
{
    pn_sensor_info_t info;
    app_zero(&info, sizeof info);
    if (!a->port->sensors_read || !a->port->sensor_info || a->port->sensor_info(a->port->ctx, &info) < 0 ||
        info.n_sensors < 1 || info.n_sensors > PN_MAX_SENSORS) {
        return PROTO_ERR_NOT_SUPPORTED;
    }
    proto_stream_config_t keep = a->scfg;
    app_default_stream_config(a);
    a->scfg.n_sensors = info.n_sensors;
    a->scfg.sample_rate = info.rate_hz ? (float)info.rate_hz : a->params.sample_rate;
    for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
        a->scfg.accel_lsb[i] = 1.0f / info.acc_lsb;
        a->scfg.gyro_lsb[i] = 1.0f / info.gyr_lsb;
        a->scfg.mag_lsb[i] = info.mag_lsb > 0.0f ? 1.0f / info.mag_lsb : 0.0f;
    }
    int rc = app_check_stream_config(a, &a->scfg);
    if (rc != PROTO_OK) {
        a->scfg = keep;
    }
    return rc;
}

static void cmd_set_mode(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    uint8_t mode = in->u.set_mode.mode;
    if (mode > PROTO_MODE_REPLAY) {
        app_nack(a, link, f, PROTO_ERR_BAD_MODE);
        return;
    }
    if (mode == PROTO_MODE_LIVE) {
        int rc = live_config(a);
        if (rc != PROTO_OK) {
            app_nack(a, link, f, rc);
            return;
        }
    }
    a->mode = mode;
    a->link = link;
    if (mode != PROTO_MODE_IDLE) {
        app_new_run(a);
    }
    app_ack(a, link, f);
}

static void cmd_stream_start(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    if (in->u.stream_start.streams & ~0x0Fu) {
        app_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
        return;
    }
    a->streams = in->u.stream_start.streams;
    a->link = link;
    a->last_status_us = a->mode == PROTO_MODE_REPLAY ? a->t_now : app_now(a);
    app_ack(a, link, f);
}

static void cmd_stream_stop(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    (void)in;
    a->streams = 0;
    app_ack(a, link, f);
}

static void cmd_set_param(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    int rc = params_set(&a->params, in->u.set_param.param_id, in->u.set_param.value);
    if (rc != PROTO_OK) {
        app_nack(a, link, f, rc);
        return;
    }
    maybe_restart_run(a); /* else at the next run */
    app_ack(a, link, f);
}

static void cmd_get_param(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    uint32_t bits;
    int rc = params_get(&a->params, in->u.get_param.param_id, &bits);
    if (rc != PROTO_OK) {
        app_nack(a, link, f, rc);
        return;
    }
    proto_msg_t m;
    app_zero(&m, sizeof m);
    m.type = PROTO_MSG_PARAM_VALUE;
    m.u.param_value.param_id = in->u.get_param.param_id;
    m.u.param_value.value = bits;
    app_reply(a, link, f, &m);
}

static void cmd_get_status(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    (void)in;
    proto_msg_t m;
    m.type = PROTO_MSG_STATUS;
    app_fill_status(a, &m.u.status);
    app_reply(a, link, f, &m);
}

static void cmd_get_config(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    (void)in;
    proto_msg_t m;
    m.type = PROTO_MSG_STREAM_CONFIG;
    m.u.stream_config = a->scfg;
    app_reply(a, link, f, &m);
}

/* ------------------------------------------------------------------------------------------ calibration */
void app_upload_abandon(app_t *a)
{
    if (!a->up.open) {
        return;
    }
    a->up.open = 0;
    app_zero(a->up.buf, sizeof a->up.buf);
    a->h.uploads_abandoned++;
}

void app_upload_expire(app_t *a)
{
    if (a->up.open && app_since(app_now(a), a->up.last_us) > (uint64_t)a->params.calib_upload_timeout_ms * 1000u) {
        app_upload_abandon(a);
    }
}

static void cmd_calib_begin(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    const proto_calib_begin_t *c = &in->u.calib_begin;
    if (c->total_len > PROTO_CALIB_BLOB_LEN) {
        app_nack(a, link, f, PROTO_ERR_CALIB_TOO_LARGE);
        return;
    }
    if (c->slot > APP_CALIB_AUTO || c->total_len == 0) {
        app_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
        return;
    }
    if (c->slot != APP_CALIB_AUTO && (int)c->slot == a->store.st.slot) { /* A/B never overwrites the record in use */
        app_nack(a, link, f, PROTO_ERR_CALIB_SLOT_IN_USE);
        return;
    }
    app_upload_abandon(a); /* an unfinished previous upload */
    a->up.open = 1;
    a->up.total = c->total_len;
    a->up.len = 0;
    a->up.crc = c->crc32;
    a->up.slot = c->slot;
    a->up.last_us = app_now(a);
    app_zero(a->up.buf, sizeof a->up.buf);
    app_ack(a, link, f);
}

static void cmd_calib_chunk(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    const proto_calib_chunk_t *c = &in->u.calib_chunk;
    if (!a->up.open || c->offset != a->up.len) {
        app_nack(a, link, f, PROTO_ERR_CALIB_SEQUENCE);
        return;
    }
    if (c->len > PROTO_CALIB_CHUNK_MAX) {
        app_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
        return;
    }
    if (c->offset + c->len > a->up.total) {
        app_nack(a, link, f, PROTO_ERR_CALIB_TOO_LARGE);
        return;
    }
    for (unsigned i = 0; i < c->len; i++) {
        a->up.buf[c->offset + i] = c->data[i];
    }
    a->up.len += c->len;
    a->up.last_us = app_now(a);
    app_ack(a, link, f);
}

/* The finished upload as a calibration: PROTO_OK or the refusal code (transfer, blob, unit checks). */
static int upload_result(app_t *a, int force_unit, calib_t *out)
{
    a->up.open = 0;
    if (proto_crc32(a->up.buf, a->up.len) != a->up.crc) {
        return PROTO_ERR_CALIB_TRANSFER_CRC;
    }
    calib_clear(out);
    int rc = calib_load_blob(out, a->up.buf, a->up.len);
    app_zero(a->up.buf, sizeof a->up.buf);
    if (rc != PROTO_OK) {
        return rc;
    }
    if (out->blob.n_sensors != app_unit_sensors(a)) {
        return PROTO_ERR_CALIB_SENSOR_COUNT;
    }
    if (!force_unit && out->blob.unit_id != a->cfg.unit_id) {
        return PROTO_ERR_CALIB_WRONG_UNIT;
    }
    return PROTO_OK;
}

static void cmd_calib_end(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    if (!a->up.open || a->up.len != a->up.total) {
        app_nack(a, link, f, PROTO_ERR_CALIB_SEQUENCE);
        return;
    }
    calib_t tmp;
    int rc = upload_result(a, in->u.calib_end.force_unit != 0, &tmp);
    if (rc != PROTO_OK) {
        app_nack(a, link, f, rc);
        return;
    }
    a->req_slot = a->up.slot;
    if (in->u.calib_end.activate) {
        a->calib = tmp;
        a->calib_slot = APP_CALIB_NONE; /* active but not (yet) saved */
        a->calib_origin = PROTO_CALIB_ORIGIN_UPLOADED;
        a->have_staged = 0;
        maybe_restart_run(a);
    } else {
        a->staged = tmp; /* the next save(calib) stores it as the backup record */
        a->have_staged = 1;
    }
    app_ack(a, link, f);
}

static void cmd_calib_read(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    const proto_calib_read_t *c = &in->u.calib_read;
    if (c->slot > APP_CALIB_ACTIVE || c->len > PROTO_CALIB_CHUNK_MAX) {
        app_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
        return;
    }
    if (a->up.open) { /* the staging buffer holds the upload */
        app_nack(a, link, f, PROTO_ERR_BUSY);
        return;
    }
    uint8_t *blob = a->up.buf;
    uint32_t total = 0;
    if (c->slot == APP_CALIB_ACTIVE) {
        if (a->calib.valid) {
            total = (uint32_t)proto_calib_pack(&a->calib.blob, blob);
        }
    } else {
        total = rstore_read_blob(&a->store, c->slot, blob);
    }
    if (c->offset > total) {
        app_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
        return;
    }
    proto_msg_t m;
    app_zero(&m, sizeof m);
    m.type = PROTO_MSG_CALIB_DATA;
    m.u.calib_data.slot = c->slot;
    m.u.calib_data.offset = c->offset;
    m.u.calib_data.total_len = total;
    uint32_t n = total - c->offset;
    if (n > c->len) {
        n = c->len;
    }
    m.u.calib_data.len = (uint8_t)n;
    for (uint32_t i = 0; i < n; i++) {
        m.u.calib_data.data[i] = blob[c->offset + i];
    }
    app_zero(blob, PROTO_CALIB_BLOB_LEN);
    app_reply(a, link, f, &m);
}

/* save(what): the record always holds params + calibration; the part not being saved is kept from the record in
 * use (defaults / none when nothing is stored). A staged upload is written as the backup record. */
static int do_save(app_t *a, uint8_t what)
{
    if (!a->port->storage_write) {
        return PROTO_ERR_NOT_SUPPORTED;
    }
    if (a->up.open) {
        return PROTO_ERR_BUSY; /* an upload owns the staging buffer */
    }
    int calib = (what & PROTO_SAVE_CALIB) != 0;
    const params_t *p = (what & PROTO_SAVE_PARAMS) ? &a->params : NULL;
    int target = a->store.st.slot == 0 ? 1 : 0;
    if (calib && a->req_slot != APP_CALIB_AUTO && a->req_slot != target) {
        return PROTO_ERR_CALIB_SLOT_IN_USE;
    }
    int backup = calib && a->have_staged;
    int slot = -1;
    int rc = rstore_save(&a->store, p, calib ? (backup ? &a->staged : &a->calib) : NULL, backup, &slot);
    if (rc != PROTO_OK) {
        a->h.storage_errors++;
        return rc;
    }
    if (calib) {
        a->req_slot = APP_CALIB_AUTO;
    }
    if (backup) {
        a->have_staged = 0;
        calib_clear(&a->staged);
    } else if (calib ? a->calib.valid : a->calib_slot != APP_CALIB_NONE) {
        a->calib_slot = (uint8_t)slot; /* the new record in use carries the active calibration */
        a->calib_origin = PROTO_CALIB_ORIGIN_STORED;
    } else if (calib) {
        a->calib_slot = APP_CALIB_NONE;
    }
    return PROTO_OK;
}

static void cmd_save(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in)
{
    uint8_t w = in->u.save.what;
    if (w == 0 || (w & ~(PROTO_SAVE_PARAMS | PROTO_SAVE_CALIB))) {
        app_nack(a, link, f, PROTO_ERR_BAD_ARGUMENT);
        return;
    }
    int rc = do_save(a, w);
    if (rc != PROTO_OK) {
        app_nack(a, link, f, rc);
    } else {
        app_ack(a, link, f);
    }
}

/* ------------------------------------------------------------------------------------------ the table */
static const app_handler_t handlers[] = {
    /* stream messages first: the per-sample lookup ends at the first entry */
    {PROTO_MSG_IMU_SAMPLE, 0, app_on_imu},
    {PROTO_MSG_IMU_COMPACT, 0, app_on_imu},
    {PROTO_MSG_MAG_SAMPLE, 0, app_on_mag},
    {PROTO_MSG_STREAM_CONFIG, 0, app_on_stream_config},
    {PROTO_MSG_PING, 1, cmd_ping},
    {PROTO_MSG_GET_VERSION, 1, cmd_get_version},
    {PROTO_MSG_RESET, 1, cmd_reset},
    {PROTO_MSG_SET_MODE, 1, cmd_set_mode},
    {PROTO_MSG_STREAM_START, 1, cmd_stream_start},
    {PROTO_MSG_STREAM_STOP, 1, cmd_stream_stop},
    {PROTO_MSG_SET_PARAM, 1, cmd_set_param},
    {PROTO_MSG_GET_PARAM, 1, cmd_get_param},
    {PROTO_MSG_CALIB_BEGIN, 1, cmd_calib_begin},
    {PROTO_MSG_CALIB_CHUNK, 1, cmd_calib_chunk},
    {PROTO_MSG_CALIB_END, 1, cmd_calib_end},
    {PROTO_MSG_CALIB_READ, 1, cmd_calib_read},
    {PROTO_MSG_SAVE, 1, cmd_save},
    {PROTO_MSG_GET_STATUS, 1, cmd_get_status},
    {PROTO_MSG_GET_CONFIG, 1, cmd_get_config},
};

const app_handler_t *app_handler(uint8_t type)
{
    for (size_t i = 0; i < sizeof handlers / sizeof handlers[0]; i++) {
        if (handlers[i].type == type) {
            return &handlers[i];
        }
    }
    return NULL;
}
