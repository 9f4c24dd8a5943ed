/* app_int.h - functions shared by the app modules (app.c, app_cmd.c, app_run.c); not part of the port interface. */
#ifndef PYRANAV_APP_INT_H
#define PYRANAV_APP_INT_H

#include "app.h"

void app_zero(void *p, size_t n);
uint64_t app_now(const app_t *a);
/* Microseconds from `then` to `now`, 0 if the port clock stepped back (the QEMU board's SysTick read can, by up
 * to one tick): a step back must not look like a long pause. */
uint64_t app_since(uint64_t now, uint64_t then);
/* Header t_us of outputs: replay time (sample clock) in replay mode, port time otherwise. */
uint32_t app_out_t32(const app_t *a);
int app_send(app_t *a, uint8_t link, const proto_msg_t *m, uint32_t seq);
/* The link of the stream outputs after input on `link`: samples over plain CAN frames keep an ISO-TP link (the
 * same bus: commands over ISO-TP, samples as frame groups), so its status and replies stay on ISO-TP. */
uint8_t app_stream_link(const app_t *a, uint8_t link);
void app_ack(app_t *a, uint8_t link, const proto_frame_t *cmd);
void app_nack(app_t *a, uint8_t link, const proto_frame_t *cmd, int code);
/* A data reply followed by the ACK; NACK not_supported when the reply has no mapping on this link (CAN). */
void app_reply(app_t *a, uint8_t link, const proto_frame_t *cmd, const proto_msg_t *m);
void app_fill_status(const app_t *a, proto_status_t *s);
void app_send_hello(app_t *a);

/* app_cmd.c: the handler table, one entry per host->device message ({msg_id, handler}); commands get their
 * payload unpacked (in != NULL), stream messages (samples, stream_config) the raw frame (in == NULL). */
typedef void (*app_cmd_fn)(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *in);
typedef struct {
    uint8_t type;
    uint8_t is_command;
    app_cmd_fn fn;
} app_handler_t;
const app_handler_t *app_handler(uint8_t type);   /* NULL: not a host->device message */
void app_upload_abandon(app_t *a);
/* abandon an upload idle for calib_upload_timeout_ms */
void app_upload_expire(app_t *a);
/* the sensors fitted on the unit */
unsigned app_unit_sensors(const app_t *a);

/* app_run.c: stream configuration, samples, the run */
void app_default_stream_config(app_t *a);
/* PROTO_OK, or the code a stream configuration is refused with: bad_config (bounds), duplicate_sensor,
 * unobservable (SPEC 1 Observability guard) */
int app_check_stream_config(const app_t *a, const proto_stream_config_t *s);
void app_new_run(app_t *a);
void app_on_stream_config(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *unused);
void app_on_imu(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *unused);
void app_on_mag(app_t *a, uint8_t link, const proto_frame_t *f, const proto_msg_t *unused);
void app_send_credit(app_t *a);
int app_live_step(app_t *a);

#endif
