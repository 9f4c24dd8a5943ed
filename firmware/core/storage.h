/* storage.h - persistent records in two storage slots (A/B) through the port's storage functions.
 *
 * Slot layout: header (24 bytes, little-endian) then payload.
 *   magic u32 'PNST' | format u16 (=STORE_FORMAT) | hdr_len u16 (=24) | gen u32 | len u32 | payload_crc u32 |
 *   hdr_crc u32 (CRC-32/zlib, proto_crc32, over the 20 bytes before it)
 * A save goes to the slot that is NOT the newest valid one, in this order: erase, payload, header. A reset or power
 * loss at any point leaves that slot without a valid header/CRC, so the load picks the other (older, valid) slot.
 * Load: both slots are checked; the valid one with the larger generation (serial-number arithmetic) wins. */
#ifndef PYRANAV_STORAGE_H
#define PYRANAV_STORAGE_H

#include <stddef.h>
#include <stdint.h>

#include "port.h"

#define STORE_MAGIC   0x54534E50u /* "PNST" little-endian */
#define STORE_FORMAT  1u
#define STORE_HDR_LEN 24u

typedef enum {
    STORE_OK = 0,
    STORE_EMPTY = -1,     /* erased slot (no header) */
    STORE_BAD_HDR = -2,   /* header magic/format/CRC wrong: half-written or corrupt */
    STORE_BAD_CRC = -3,   /* payload CRC wrong */
    STORE_TOO_BIG = -4,   /* payload longer than the caller's buffer or the slot */
    STORE_IO = -5,        /* the port reported an error */
    STORE_NO_PORT = -6,   /* port has no storage */
} store_rc_t;

typedef struct {
    int slot;        /* slot of the newest valid record, -1 = none */
    uint32_t gen;    /* its generation */
    store_rc_t state[2]; /* last check result per slot (for health/diagnostics) */
} store_t;

/* Validate one slot; on success copies the payload (len <= cap) and returns STORE_OK. *gen is set whenever the
 * header is valid (also with STORE_BAD_CRC / STORE_TOO_BIG: a record that was written but is damaged). */
store_rc_t store_read_slot(const pn_port_t *port, unsigned slot, uint8_t *payload, size_t cap, size_t *len,
                           uint32_t *gen);
/* Load the newest valid record into payload; fills st. Returns STORE_OK or STORE_EMPTY (nothing valid). */
store_rc_t store_load(const pn_port_t *port, store_t *st, uint8_t *payload, size_t cap, size_t *len);
/* Save payload as a new generation into the slot that is not st->slot; updates st on success (st->slot = the
 * slot written). st->slot is the record in use: the newest valid one, or the older one a boot fell back to. */
store_rc_t store_save(const pn_port_t *port, store_t *st, const uint8_t *payload, size_t len);
/* Save payload into the slot that is not st->slot as a BACKUP: generation st->gen - 1, so the record in use stays
 * the newest (a reboot keeps loading it; the backup is what a failure of that record falls back to). *slot = the
 * slot written. With nothing stored (st->slot < 0) the record is written as generation 1 and becomes st->slot. */
store_rc_t store_save_backup(const pn_port_t *port, store_t *st, const uint8_t *payload, size_t len, int *slot);

#endif
