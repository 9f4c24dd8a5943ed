/* app_store.c - the parameter + calibration record in the A/B slots (see app_store.h). */
#include "app_store.h"

#include "pn_bytes.h"

static void zero(uint8_t *p, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        p[i] = 0;
    }
}

static uint8_t state_of(store_rc_t rc)
{
    switch (rc) {
    case STORE_OK: return PROTO_SLOT_STATE_VALID;
    case STORE_EMPTY: return PROTO_SLOT_STATE_EMPTY;
    case STORE_BAD_HDR: return PROTO_SLOT_STATE_BAD_HEADER;
    case STORE_BAD_CRC: return PROTO_SLOT_STATE_BAD_CRC;
    case STORE_TOO_BIG: return PROTO_SLOT_STATE_BAD_RECORD;
    case STORE_NO_PORT: return PROTO_SLOT_STATE_NO_STORAGE;
    default: return PROTO_SLOT_STATE_IO_ERROR;
    }
}

static size_t build_record(uint8_t *out, const params_t *p, const uint8_t *blob)
{
    put_u16(out, (uint16_t)PARAMS_COUNT);
    put_u16(out + 2, (uint16_t)(blob ? PROTO_CALIB_BLOB_LEN : 0u));
    for (unsigned i = 0; i < PARAMS_COUNT; i++) {
        uint32_t bits = 0;
        params_get(p, params_table[i].id, &bits);
        put_u16(out + 4u + 6u * i, params_table[i].id);
        put_u32(out + 4u + 6u * i + 2u, bits);
    }
    size_t n = 4u + 6u * PARAMS_COUNT;
    if (blob) {
        for (unsigned i = 0; i < PROTO_CALIB_BLOB_LEN; i++) {
            out[n + i] = blob[i];
        }
    }
    return n + (blob ? PROTO_CALIB_BLOB_LEN : 0u);
}

/* Parse a record: params applied onto *p (entries the table refuses are skipped), blob pointer or NULL.
 * Returns 0, -1 malformed. */
static int parse_record(const uint8_t *pl, size_t len, params_t *p, const uint8_t **blob)
{
    *blob = NULL;
    if (len < 4) {
        return -1;
    }
    uint16_t np = get_u16(pl), cl = get_u16(pl + 2);
    if (4u + 6u * (size_t)np + cl != len || (cl != 0 && cl != PROTO_CALIB_BLOB_LEN)) {
        return -1;
    }
    for (unsigned i = 0; i < np; i++) {
        const uint8_t *e = pl + 4u + 6u * i;
        (void)params_set(p, get_u16(e), get_u32(e + 2)); /* an unknown/out-of-bounds entry keeps the default */
    }
    if (cl) {
        *blob = pl + 4u + 6u * (size_t)np;
    }
    return 0;
}

/* Try the record in `slot`: 0 adopted into *p / *c, else -1 with slot_state / calib_error set. */
static int try_slot(rstore_t *s, unsigned slot, params_t *p, calib_t *c)
{
    size_t len = 0;
    uint32_t gen = 0;
    store_rc_t rc = store_read_slot(s->port, slot, s->buf, APP_STORE_MAX, &len, &gen);
    if (rc != STORE_OK) {
        s->slot_state[slot] = state_of(rc);
        return -1;
    }
    params_t q = *p;
    const uint8_t *blob;
    if (parse_record(s->buf, len, &q, &blob) < 0) {
        s->slot_state[slot] = PROTO_SLOT_STATE_BAD_RECORD;
        return -1;
    }
    calib_t k;
    calib_clear(&k);
    if (blob) {
        int crc = calib_load_blob(&k, blob, PROTO_CALIB_BLOB_LEN);
        if (crc != PROTO_OK) {
            s->slot_state[slot] = PROTO_SLOT_STATE_BAD_CALIB;
            if (!s->calib_error) {
                s->calib_error = (uint8_t)crc;
            }
            return -1;
        }
    }
    *p = q;
    *c = k;
    s->st.slot = (int)slot;
    s->st.gen = gen;
    return 0;
}

static int header_valid(store_rc_t rc) { return rc == STORE_OK || rc == STORE_BAD_CRC || rc == STORE_TOO_BIG; }

int rstore_boot(rstore_t *s, const pn_port_t *port, params_t *p, calib_t *c, int *fallback)
{
    s->port = port;
    s->calib_error = 0;
    s->saved_slot = APP_SLOT_NONE;
    s->st.slot = -1;
    s->st.gen = 0;
    *fallback = 0;
    /* both slots: header, payload CRC, generation */
    uint32_t g[2] = {0, 0};
    int newest = -1;
    for (unsigned k = 0; k < 2; k++) {
        size_t len = 0;
        s->st.state[k] = store_read_slot(port, k, s->buf, APP_STORE_MAX, &len, &g[k]);
        s->slot_state[k] = state_of(s->st.state[k]);
        if (header_valid(s->st.state[k]) && (newest < 0 || (int32_t)(g[k] - g[newest]) > 0)) {
            newest = (int)k;
        }
    }
    int loaded = -1;
    if (newest >= 0) {
        int other = 1 - newest;
        if (s->st.state[newest] == STORE_OK && try_slot(s, (unsigned)newest, p, c) == 0) {
            loaded = newest;
        } else if (s->st.state[other] == STORE_OK && try_slot(s, (unsigned)other, p, c) == 0) {
            loaded = other;
        }
        *fallback = loaded == other; /* the newest record was written but failed */
        if (loaded < 0) { /* nothing usable: a save must still be newer than every stored generation */
            s->st.slot = newest;
            s->st.gen = g[newest];
        }
    }
    zero(s->buf, APP_STORE_MAX);
    return loaded;
}

int rstore_save(rstore_t *s, const params_t *p, const calib_t *c, int backup, int *slot)
{
    if (!s->port || !s->port->storage_write) {
        return PROTO_ERR_NOT_SUPPORTED;
    }
    /* what is stored now (the record in use): the parts this save keeps */
    params_t stored;
    params_defaults(&stored);
    const uint8_t *stored_blob = NULL;
    size_t len = 0;
    uint32_t gen = 0;
    if (s->st.slot >= 0 &&
        store_read_slot(s->port, (unsigned)s->st.slot, s->buf, APP_STORE_MAX, &len, &gen) == STORE_OK &&
        parse_record(s->buf, len, &stored, &stored_blob) < 0) {
        stored_blob = NULL;
    }
    const uint8_t *blob = NULL;
    if (c) {
        if (c->valid) {
            proto_calib_pack(&c->blob, s->blob);
            blob = s->blob;
        }
    } else if (stored_blob) {
        for (unsigned i = 0; i < PROTO_CALIB_BLOB_LEN; i++) {
            s->blob[i] = stored_blob[i];
        }
        blob = s->blob;
    }
    size_t n = build_record(s->buf, p ? p : &stored, blob);
    int written = -1;
    store_rc_t rc =
        backup ? store_save_backup(s->port, &s->st, s->buf, n, &written) : store_save(s->port, &s->st, s->buf, n);
    if (!backup && rc == STORE_OK) {
        written = s->st.slot;
    }
    zero(s->buf, APP_STORE_MAX);
    zero(s->blob, PROTO_CALIB_BLOB_LEN);
    if (rc != STORE_OK) {
        return PROTO_ERR_STORAGE_FAIL;
    }
    s->slot_state[written] = PROTO_SLOT_STATE_VALID;
    s->saved_slot = (uint8_t)written;
    *slot = written;
    return PROTO_OK;
}

uint32_t rstore_read_blob(rstore_t *s, unsigned slot, uint8_t *out)
{
    size_t len = 0;
    uint32_t gen;
    params_t p;
    params_defaults(&p);
    const uint8_t *blob = NULL;
    uint32_t total = 0;
    if (store_read_slot(s->port, slot, s->buf, APP_STORE_MAX, &len, &gen) == STORE_OK &&
        parse_record(s->buf, len, &p, &blob) == 0 && blob) {
        for (unsigned i = 0; i < PROTO_CALIB_BLOB_LEN; i++) {
            out[i] = blob[i];
        }
        total = PROTO_CALIB_BLOB_LEN;
    }
    zero(s->buf, APP_STORE_MAX);
    return total;
}
