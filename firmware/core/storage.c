/* storage.c - A/B slot records with generation counter and CRC-32 (see storage.h). */
#include "storage.h"
#include "pn_bytes.h"

#include "proto_frame.h" /* proto_crc32: the one CRC-32 (zlib) of the core */

static int has_storage(const pn_port_t *port)
{
    return port && port->storage_read && port->storage_write && port->storage_erase &&
           port->storage_slot_size > STORE_HDR_LEN;
}

store_rc_t store_read_slot(const pn_port_t *port, unsigned slot, uint8_t *payload, size_t cap, size_t *len,
                           uint32_t *gen)
{
    if (!has_storage(port)) {
        return STORE_NO_PORT;
    }
    uint8_t h[STORE_HDR_LEN];
    if (port->storage_read(port->ctx, slot, 0, h, sizeof h) < 0) {
        return STORE_IO;
    }
    int erased = 1;
    for (unsigned i = 0; i < sizeof h; i++) {
        erased &= (h[i] == 0xFFu);
    }
    if (erased) {
        return STORE_EMPTY;
    }
    if (get_u32(h) != STORE_MAGIC || get_u16(h + 4) != STORE_FORMAT || get_u16(h + 6) != STORE_HDR_LEN ||
        get_u32(h + 20) != proto_crc32(h, 20)) {
        return STORE_BAD_HDR;
    }
    *gen = get_u32(h + 8); /* the header is valid: its generation is known even if the payload fails */
    uint32_t n = get_u32(h + 12);
    if (n > cap || n > port->storage_slot_size - STORE_HDR_LEN) {
        return STORE_TOO_BIG;
    }
    if (n && port->storage_read(port->ctx, slot, STORE_HDR_LEN, payload, n) < 0) {
        return STORE_IO;
    }
    if (proto_crc32(payload, n) != get_u32(h + 16)) {
        return STORE_BAD_CRC;
    }
    *len = n;
    return STORE_OK;
}

store_rc_t store_load(const pn_port_t *port, store_t *st, uint8_t *payload, size_t cap, size_t *len)
{
    st->slot = -1;
    st->gen = 0;
    if (!has_storage(port)) {
        st->state[0] = st->state[1] = STORE_NO_PORT;
        return STORE_NO_PORT;
    }
    uint32_t g[2] = {0, 0};
    size_t l[2] = {0, 0};
    /* Read each slot into the caller's buffer; re-read the winner at the end (no second buffer needed). */
    for (unsigned s = 0; s < 2; s++) {
        st->state[s] = store_read_slot(port, s, payload, cap, &l[s], &g[s]);
    }
    int best = -1;
    if (st->state[0] == STORE_OK) {
        best = 0;
    }
    if (st->state[1] == STORE_OK && (best < 0 || (int32_t)(g[1] - g[0]) > 0)) {
        best = 1;
    }
    if (best < 0) {
        return STORE_EMPTY;
    }
    if (store_read_slot(port, (unsigned)best, payload, cap, len, &g[best]) != STORE_OK) {
        return STORE_IO;
    }
    st->slot = best;
    st->gen = g[best];
    return STORE_OK;
}

/* Erase the slot that is not st->slot, write payload, header last (the commit) with generation gen. */
static store_rc_t write_other(const pn_port_t *port, const store_t *st, const uint8_t *payload, size_t len,
                              uint32_t gen, unsigned *target)
{
    if (!has_storage(port)) {
        return STORE_NO_PORT;
    }
    if (len > port->storage_slot_size - STORE_HDR_LEN) {
        return STORE_TOO_BIG;
    }
    *target = (st->slot == 0) ? 1u : 0u; /* never overwrite the record in use */
    uint8_t h[STORE_HDR_LEN];
    put_u32(h, STORE_MAGIC);
    put_u16(h + 4, STORE_FORMAT);
    put_u16(h + 6, STORE_HDR_LEN);
    put_u32(h + 8, gen);
    put_u32(h + 12, (uint32_t)len);
    put_u32(h + 16, proto_crc32(payload, len));
    put_u32(h + 20, proto_crc32(h, 20));
    if (port->storage_erase(port->ctx, *target) < 0) {
        return STORE_IO;
    }
    if (len && port->storage_write(port->ctx, *target, STORE_HDR_LEN, payload, len) < 0) {
        return STORE_IO;
    }
    if (port->storage_write(port->ctx, *target, 0, h, sizeof h) < 0) {
        return STORE_IO; /* header last = commit */
    }
    return STORE_OK;
}

store_rc_t store_save(const pn_port_t *port, store_t *st, const uint8_t *payload, size_t len)
{
    unsigned target = 0;
    uint32_t gen = st->slot < 0 ? 1u : st->gen + 1u;
    store_rc_t rc = write_other(port, st, payload, len, gen, &target);
    if (rc != STORE_OK) {
        return rc;
    }
    st->state[target] = STORE_OK;
    st->slot = (int)target;
    st->gen = gen;
    return STORE_OK;
}

store_rc_t store_save_backup(const pn_port_t *port, store_t *st, const uint8_t *payload, size_t len, int *slot)
{
    unsigned target = 0;
    int first = st->slot < 0;
    store_rc_t rc = write_other(port, st, payload, len, first ? 1u : st->gen - 1u, &target);
    if (rc != STORE_OK) {
        return rc;
    }
    st->state[target] = STORE_OK;
    *slot = (int)target;
    if (first) { /* nothing else stored: this record is the newest (and the one a reboot loads) */
        st->slot = (int)target;
        st->gen = 1u;
    }
    return STORE_OK;
}
