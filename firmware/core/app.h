/* app.h - the application layer of the core: modes (idle / live / replay), command handling with ACK/NACK,
 * parameter store, health counters, calibration upload and persistence in A/B storage slots, output queues.
 * Entry points (app_init, app_on_serial_rx, app_on_can_rx, app_poll) are declared in port.h.
 *
 * Links: every frame is handled the same way whether it came over serial or CAN. Replies go back on the link the
 * command came from; the streamed outputs (nav_solution, flow_credit, status) go on the link of the most recent
 * sample or command. Messages without a CAN mapping (version, status, stream_config, calib_data) cannot be
 * answered over CAN: such commands are NACKed with not_supported there.
 *
 * Determinism (replay): output header seq = the seq of what the frame refers to (nav_solution: the sample seq;
 * ack/nack: the command seq; flow_credit: last consumed seq), header t_us = the time of the last sample, so the same
 * input gives the same nav bytes. flow_credit frames are sent every flow_credit_every samples and, in addition,
 * when app_poll() finds that no input arrived since the previous app_poll() (the end of a stream is credited
 * without knowing it is the end); those extra credits depend on input pacing, nothing else does. */
#ifndef PYRANAV_APP_H
#define PYRANAV_APP_H

#include "calib.h"
#include "nav.h"
#include "params_gen.h"
#include "port.h"
#include "proto_can.h"
#include "proto_frame.h"
#include "proto_gen.h"
#include "storage.h"

#ifndef APP_TX_CAP
#define APP_TX_CAP 4096u      /* serial output ring (whole frames only) */
#endif
#ifndef APP_CAN_TXQ
#define APP_CAN_TXQ 64u       /* CAN output queue (frames) */
#endif

#define APP_LINK_SERIAL 0u
#define APP_LINK_CAN 1u

/* Storage record payload (format 1, little-endian): u16 n_params | u16 calib_len | n_params x (u16 id, u32 bits)
 * | calib blob (calib_len bytes, 0 or PROTO_CALIB_BLOB_LEN). */
#define APP_STORE_MAX (4u + 6u * PARAMS_COUNT + PROTO_CALIB_BLOB_LEN)

/* calib_read slot values */
#define APP_CALIB_SLOT_A 0u
#define APP_CALIB_SLOT_B 1u
#define APP_CALIB_ACTIVE 2u   /* the calibration in use (RAM) */
#define APP_CALIB_NONE 0xFFu  /* status.calib_slot when no stored calibration is active */

typedef struct app_cfg {
    uint8_t unit_id;
    uint8_t reset_cause;   /* PROTO_RESET_CAUSE_*, reported in hello */
} app_cfg_t;

typedef struct {
    uint32_t frames_ok, crc_errors, frame_errors, seq_gaps, overruns, dropped;
    uint32_t samples, ignored_samples, storage_errors;
} app_health_t;

typedef struct app {
    const pn_port_t *port;
    app_cfg_t cfg;
    uint32_t build_id;          /* CRC-32 of port->build.build_id */
    params_t params;
    calib_t calib;              /* active calibration */
    store_t store;
    uint8_t calib_slot;         /* storage slot the active calibration was loaded from/saved to, APP_CALIB_NONE */
    /* calibration upload staging */
    uint8_t up_buf[PROTO_CALIB_BLOB_LEN];
    uint32_t up_total, up_len, up_crc;
    uint8_t up_active;          /* a calib_begin is open */
    uint8_t scratch[APP_STORE_MAX]; /* storage record I/O (boot load, save, calib_read) */
    /* input */
    proto_parser_t parser;
    proto_can_asm_t can_asm;
    uint8_t rx_since_poll;
    uint8_t link;               /* APP_LINK_* of the stream outputs */
    /* output */
    uint8_t tx[APP_TX_CAP];
    uint32_t tx_head, tx_len;
    proto_can_frame_t can_q[APP_CAN_TXQ];
    uint32_t can_head, can_len;
    /* mode and streams */
    uint8_t mode;
    uint8_t streams;
    proto_stream_config_t scfg;
    /* the run */
    uint8_t run_pending;        /* (re)configure the navigation at the next sample */
    nav_t nav;
    uint8_t have_t;
    uint32_t t_last32;
    uint64_t t_now;             /* unwrapped sample time (us) */
    uint8_t have_seq;
    uint32_t last_seq;
    uint32_t uncredited;        /* samples consumed since the last flow_credit */
    uint32_t since_out;         /* samples since the last nav output */
    uint32_t stance_hist;       /* bit i = stance i samples ago */
    /* held magnetometer sample (raw), applied to IMU samples at or after its time */
    int16_t mag_raw[PN_MAX_SENSORS][3];
    uint8_t mag_status[PN_MAX_SENSORS];
    uint8_t have_mag;
    uint64_t mag_t;
    uint32_t live_seq;
    /* health and timing */
    app_health_t h;
    uint64_t boot_us, last_status_us, busy_us, load_window_us;
    float cpu_load;
    nav_output_t last_out;
} app_t;

void app_cfg_default(app_cfg_t *cfg);

/* Process one decoded frame as if it had arrived on `link` (used by the rx paths; exposed for tests/fuzzing). */
void app_handle_frame(app_t *app, const proto_frame_t *f, uint8_t link);

/* Serialise current params (+ calibration) into a storage payload; returns its length. Exposed for tests. */
size_t app_store_payload(const app_t *app, uint8_t *out, size_t cap, int with_calib, const uint8_t *calib_blob);

#endif
