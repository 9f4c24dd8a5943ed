/* app_out.h - the core's output queues: a serial byte ring that takes whole frames only, a CAN frame queue, and the
 * ISO-TP connection (isotp.h) whose frames go through that CAN queue. All are drained through the port
 * (serial_write / can_send may accept less; the rest is retried by outq_flush, which app_poll calls every turn).
 * A frame or message that does not fit is dropped whole and counted.
 *
 * Links: APP_LINK_SERIAL (COBS frames); APP_LINK_CAN (single CAN frames only: the sample and nav groups and the
 * tunnel; a message without such a mapping is OUTQ_NO_MAPPING); APP_LINK_ISOTP (the CAN bus with ISO-TP: every
 * message is one ISO-TP message [type][seq8][payload], in order, except the streams, which keep their frames: the
 * sample and nav groups and flow_credit, the lockstep pacing, in the REPLY tunnel). */
#ifndef PYRANAV_APP_OUT_H
#define PYRANAV_APP_OUT_H

#include "isotp.h"
#include "port.h"
#include "proto_can.h"
#include "proto_gen.h"

#ifndef APP_TX_CAP
#define APP_TX_CAP 4096u      /* serial output ring (whole frames only) */
#endif
#ifndef APP_CAN_TXQ
#define APP_CAN_TXQ 64u       /* CAN output queue (frames) */
#endif

#define APP_LINK_SERIAL 0u
#define APP_LINK_CAN    1u
#define APP_LINK_ISOTP  2u

#define OUTQ_OK         0
#define OUTQ_NO_MAPPING (-1)  /* the message has no CAN mapping */
#define OUTQ_DROPPED    (-2)     /* queue full / no such link: counted in `dropped` */

typedef struct {
    const pn_port_t *port;
    uint8_t tx[APP_TX_CAP];
    uint32_t tx_head, tx_len;
    proto_can_frame_t can_q[APP_CAN_TXQ];
    uint32_t can_head, can_len;
    uint32_t dropped;           /* frames dropped (queue full, CAN send error) */
    isotp_t iso;                /* the ISO-TP connection (PROTO_ISOTP_ID_REQUEST in, _RESPONSE out) */
} outq_t;

void outq_init(outq_t *q, const pn_port_t *port);
/* Push queued bytes / frames to the port as far as it takes them. */
void outq_flush(outq_t *q);
/* Queue one frame on a link (APP_LINK_*), whole or not at all; OUTQ_OK, OUTQ_NO_MAPPING or OUTQ_DROPPED. */
int outq_send(outq_t *q, uint8_t link, uint8_t type, uint32_t seq, uint32_t t_us, const uint8_t *payload, size_t len);
/* Pack and queue a message struct. */
int outq_send_msg(outq_t *q, uint8_t link, const proto_msg_t *m, uint32_t seq, uint32_t t_us);
/* Microseconds until outq_flush has timed work (ISO-TP consecutive frames due after STmin, frames to retry);
 * UINT32_MAX when nothing is timed. */
uint32_t outq_due_us(const outq_t *q);

#endif
