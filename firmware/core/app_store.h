/* app_store.h - the unit's persistent record (all parameters + the calibration blob) in the A/B storage slots
 * (storage.h), with the boot choice between the two records and the reasons behind it.
 *
 * Record payload (format 1, little-endian): u16 n_params | u16 calib_len | n_params x (u16 id, u32 bits)
 * | calib blob (calib_len bytes, 0 or PROTO_CALIB_BLOB_LEN).
 *
 * Boot: the record with the newer generation is used unless it fails (bad header / CRC, malformed record, or a
 * calibration blob that fails validation: proto_calib_unpack); then the older one is used (a "fallback") if it
 * passes. slot_state[] and calib_error say what was found, for status. */
#ifndef PYRANAV_APP_STORE_H
#define PYRANAV_APP_STORE_H

#include "calib.h"
#include "params_gen.h"
#include "storage.h"

#define APP_STORE_MAX (4u + 6u * PARAMS_COUNT + PROTO_CALIB_BLOB_LEN)
#define APP_SLOT_NONE 0xFFu

typedef struct {
    const pn_port_t *port;
    store_t st;                 /* st.slot: the record in use (loaded at boot or saved since), -1 none */
    uint8_t slot_state[2];      /* PROTO_SLOT_STATE_* of A and B at the last boot load / save */
    uint8_t calib_error;        /* error code of a stored calibration rejected at boot (0 none) */
    uint8_t saved_slot;         /* slot the last successful save wrote, APP_SLOT_NONE */
    uint8_t buf[APP_STORE_MAX]; /* record I/O */
    uint8_t blob[PROTO_CALIB_BLOB_LEN]; /* a blob kept while buf is rebuilt */
} rstore_t;

/* Boot load into *p (parameters applied over its current values) and *c. Returns the slot loaded (0/1) or -1,
 * *fallback = 1 when it is the older record because the newer one failed. */
int rstore_boot(rstore_t *s, const pn_port_t *port, params_t *p, calib_t *c, int *fallback);

/* Save a record: parameters `p` (NULL = keep the stored ones, defaults if none) and calibration `c` (NULL = keep
 * the stored blob; c->valid == 0 = no calibration). backup = 0: the new record becomes the one in use (newest);
 * backup = 1: it is written as the backup (store_save_backup), the record in use stays. PROTO_OK or
 * PROTO_ERR_STORAGE_FAIL / PROTO_ERR_NOT_SUPPORTED; *slot = the slot written. */
int rstore_save(rstore_t *s, const params_t *p, const calib_t *c, int backup, int *slot);

/* The calibration blob stored in slot (0/1) into out (PROTO_CALIB_BLOB_LEN bytes): its length, 0 if none. */
uint32_t rstore_read_blob(rstore_t *s, unsigned slot, uint8_t *out);

#endif
