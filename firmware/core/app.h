/* app.h - the application layer of the core: modes (idle / live / replay), command handling with ACK/NACK,
 * parameters, health and link counters, calibration upload, persistence in A/B storage slots, output queues.
 * Entry points (app_init, app_on_serial_rx, app_on_serial_session, app_on_can_rx, app_poll) are declared in port.h.
 *
 * Modules: app.c (init, entry points, frame dispatch through one {msg_id, handler} table, status), app_cmd.c (one
 * cmd_* handler per command), app_run.c (stream_config, samples, the navigation run and its outputs), app_out.c
 * (output queues), app_store.c (the persistent record and the boot choice of A/B slot).
 *
 * Links: every frame is handled the same way whether it came over serial, CAN frames or ISO-TP. Replies go back on
 * the link the command came from; the streamed outputs (nav_solution, flow_credit, status) go on the link of the most
 * recent sample or command (samples over CAN frames keep an ISO-TP link: app_stream_link). Over ISO-TP (isotp.h,
 * app_out.h) every message has a way, so a board with only CAN is complete; over the single-frame tunnel, messages
 * without a frame mapping (version, status, stream_config, calib_data) cannot be answered: such commands are NACKed
 * with not_supported there.
 *
 * Link state: a partial serial frame older than link_resync_ms when the next byte arrives is dropped (its sender
 * is gone), and app_on_serial_session() (a TCP client came or went) drops it at once; an open calibration upload
 * is abandoned after calib_upload_timeout_ms without a chunk, at a new serial session, or at a new calib_begin.
 * Each is counted (status resyncs, uploads_abandoned).
 *
 * Determinism (replay): output header seq = the seq of what the frame refers to (nav_solution: the sample seq;
 * ack/nack: the command seq; flow_credit: last consumed seq), header t_us = the time of the last sample, so the same
 * input gives the same nav bytes. flow_credit frames are sent every flow_credit_every samples and, in addition,
 * when app_poll() finds that no input arrived since the previous app_poll() (the end of a stream is credited
 * without knowing it is the end); those extra credits depend on input pacing, nothing else does. */
#ifndef PYRANAV_APP_H
#define PYRANAV_APP_H

#include "app_out.h"
#include "app_store.h"
#include "calib.h"
#include "nav.h"
#include "params_gen.h"
#include "port.h"
#include "proto_can.h"
#include "proto_frame.h"
#include "proto_gen.h"

/* calib_read / calib_begin slot values */
#define APP_CALIB_SLOT_A 0u
#define APP_CALIB_SLOT_B 1u
#define APP_CALIB_ACTIVE 2u   /* calib_read: the calibration in use (RAM); calib_begin: automatic slot */
#define APP_CALIB_AUTO   2u
#define APP_CALIB_NONE   APP_SLOT_NONE /* status.calib_slot when no stored calibration is active */

typedef struct app_cfg {
    uint32_t unit_id;      /* the unit's id: an uploaded calibration must carry it (status.unit_id) */
    uint8_t reset_cause;   /* PROTO_RESET_CAUSE_*, reported in hello */
    uint8_t n_sensors;     /* sensors fitted; an uploaded calibration must have as many (0 = PN_MAX_SENSORS) */
} app_cfg_t;

typedef struct {
    uint32_t frames_ok, crc_errors, frame_errors, seq_gaps, overruns;
    uint32_t samples, ignored_samples, storage_errors;
    uint32_t uploads_abandoned, resyncs, sessions;
} app_health_t;

typedef struct {                /* a calibration upload in progress */
    uint8_t buf[PROTO_CALIB_BLOB_LEN];
    uint32_t total, len, crc;
    uint8_t open;               /* a calib_begin is open */
    uint8_t slot;               /* requested slot: APP_CALIB_SLOT_A/B or APP_CALIB_AUTO */
    uint64_t last_us;           /* port time of the last calib_begin / calib_chunk */
} app_upload_t;

typedef struct app {
    const pn_port_t *port;
    app_cfg_t cfg;
    uint32_t build_id;          /* CRC-32 of port->build.build_id */
    params_t params;
    calib_t calib;              /* active calibration */
    uint8_t calib_slot;         /* storage slot of the active calibration, APP_CALIB_NONE */
    uint8_t calib_origin;       /* PROTO_CALIB_ORIGIN_* */
    calib_t staged;             /* validated upload not activated (calib_end activate = 0): the next save stores it */
    uint8_t have_staged;
    uint8_t req_slot;           /* slot the last upload asked the next save(calib) to write (APP_CALIB_AUTO) */
    rstore_t store;
    app_upload_t up;
    /* input */
    proto_parser_t parser;
    proto_can_asm_t can_asm;
    uint64_t rx_last_us;        /* port time of the last serial byte */
    uint8_t rx_since_poll;
    uint8_t link;               /* APP_LINK_* of the stream outputs */
    outq_t out;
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
    uint8_t drv_fault;          /* sensors whose status made them unusable since the last nav output (bit i) */
    /* health and timing */
    app_health_t h;
    uint64_t boot_us, last_status_us, busy_us, load_window_us;
    float cpu_load;
    nav_output_t last_out;
} app_t;

void app_cfg_default(app_cfg_t *cfg);

/* Process one decoded frame as if it had arrived on `link` (used by the rx paths; exposed for tests/fuzzing). */
void app_handle_frame(app_t *app, const proto_frame_t *f, uint8_t link);

#endif
