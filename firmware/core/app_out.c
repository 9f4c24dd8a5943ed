/* app_out.c - serial ring and CAN queue of the core's outputs (see app_out.h). */
#include "app_out.h"

#include "proto_frame.h"

#include <string.h>

void outq_init(outq_t *q, const pn_port_t *port)
{
    q->port = port;
    q->tx_head = q->tx_len = 0;
    q->can_head = q->can_len = 0;
    q->dropped = 0;
}

static void flush_serial(outq_t *q)
{
    while (q->tx_len) {
        uint32_t chunk = q->tx_len;
        if (q->tx_head + chunk > APP_TX_CAP) chunk = APP_TX_CAP - q->tx_head;
        size_t w = q->port->serial_write(q->port->ctx, q->tx + q->tx_head, chunk);
        if (w > chunk) w = chunk;
        q->tx_head = (q->tx_head + (uint32_t)w) % APP_TX_CAP;
        q->tx_len -= (uint32_t)w;
        if (w < chunk) break; /* port busy: retry on the next app_poll */
    }
    if (q->tx_len == 0) q->tx_head = 0;
}

static void flush_can(outq_t *q)
{
    if (!q->port->can_send) {
        q->can_len = 0;
        return;
    }
    while (q->can_len) {
        const proto_can_frame_t *f = &q->can_q[q->can_head];
        int rc = q->port->can_send(q->port->ctx, f->id, 0, f->dlc, f->data);
        if (rc == 0) break;
        if (rc < 0) q->dropped++;
        q->can_head = (q->can_head + 1u) % APP_CAN_TXQ;
        q->can_len--;
    }
}

void outq_flush(outq_t *q)
{
    flush_serial(q);
    flush_can(q);
}

static int send_can(outq_t *q, uint8_t type, uint32_t seq, uint32_t t_us, const uint8_t *payload, size_t len)
{
    if (!q->port->can_send) return OUTQ_DROPPED;
    proto_can_frame_t fr[PROTO_CAN_MAX_FRAMES_PER_MSG];
    int n = proto_can_encode(type, seq, t_us, payload, len, fr, PROTO_CAN_MAX_FRAMES_PER_MSG);
    if (n == -PROTO_ERR_UNKNOWN_TYPE) return OUTQ_NO_MAPPING;
    if (n < 0 || (uint32_t)n > APP_CAN_TXQ - q->can_len) {
        q->dropped++;
        return OUTQ_DROPPED;
    }
    for (int i = 0; i < n; i++) q->can_q[(q->can_head + q->can_len++) % APP_CAN_TXQ] = fr[i];
    flush_can(q);
    return OUTQ_OK;
}

int outq_send(outq_t *q, uint8_t link, uint8_t type, uint32_t seq, uint32_t t_us, const uint8_t *payload,
              size_t len)
{
    if (link == APP_LINK_CAN) return send_can(q, type, seq, t_us, payload, len);
    uint8_t buf[PROTO_MAX_ENCODED_FRAME + 1];
    size_t n = proto_frame_encode(type, seq, t_us, payload, len, buf, sizeof buf);
    if (n == 0 || n > APP_TX_CAP - q->tx_len) {
        flush_serial(q); /* make room if the port can take bytes now */
        if (n == 0 || n > APP_TX_CAP - q->tx_len) {
            q->dropped++;
            return OUTQ_DROPPED;
        }
    }
    /* into the ring in at most two pieces (tail end, then wrapped to the start) */
    uint32_t at = (q->tx_head + q->tx_len) % APP_TX_CAP;
    size_t first = n < APP_TX_CAP - at ? n : APP_TX_CAP - at;
    memcpy(q->tx + at, buf, first);
    memcpy(q->tx, buf + first, n - first);
    q->tx_len += (uint32_t)n;
    flush_serial(q);
    return OUTQ_OK;
}

int outq_send_msg(outq_t *q, uint8_t link, const proto_msg_t *m, uint32_t seq, uint32_t t_us)
{
    uint8_t pl[PROTO_MAX_PAYLOAD];
    int n = proto_msg_pack(m, pl, sizeof pl);
    if (n < 0) return OUTQ_DROPPED;
    return outq_send(q, link, m->type, seq, t_us, pl, (size_t)n);
}
