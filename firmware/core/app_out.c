/* app_out.c - serial ring and CAN queue of the core's outputs (see app_out.h). */
#include "app_out.h"

#include "proto_frame.h"

#include <string.h>

typedef char outq_isotp_fits[PROTO_ISOTP_MAX_MSG <= ISOTP_MAX_MSG ? 1 : -1]; /* every message fits one */

/* The ISO-TP layer's frames join the CAN queue behind what is already there (so replies keep their order with the
 * nav and credit frames queued before them); a full queue is "busy" and the layer retries (N_As). */
static int iso_frame(void *ctx, uint16_t id, uint8_t dlc, const uint8_t *data)
{
    outq_t *q = ctx;
    if (!q->port->can_send) {
        return -1;
    }
    if (q->can_len >= APP_CAN_TXQ) {
        return 0;
    }
    proto_can_frame_t *f = &q->can_q[(q->can_head + q->can_len++) % APP_CAN_TXQ];
    f->id = id;
    f->dlc = dlc;
    memcpy(f->data, data, dlc);
    return 1;
}

void outq_init(outq_t *q, const pn_port_t *port)
{
    q->port = port;
    q->tx_head = q->tx_len = 0;
    q->can_head = q->can_len = 0;
    q->dropped = 0;
    const isotp_cfg_t cfg = {PROTO_ISOTP_ID_REQUEST,      PROTO_ISOTP_ID_RESPONSE,     PROTO_ISOTP_BLOCK_SIZE,
                             PROTO_ISOTP_ST_MIN,          PROTO_ISOTP_PADDING,         PROTO_ISOTP_WFT_MAX,
                             PROTO_ISOTP_N_AS_MS * 1000u, PROTO_ISOTP_N_BS_MS * 1000u, PROTO_ISOTP_N_CR_MS * 1000u};
    isotp_init(&q->iso, &cfg, iso_frame, q);
}

static void flush_serial(outq_t *q)
{
    while (q->tx_len) {
        uint32_t chunk = q->tx_len;
        if (q->tx_head + chunk > APP_TX_CAP) {
            chunk = APP_TX_CAP - q->tx_head;
        }
        size_t w = q->port->serial_write(q->port->ctx, q->tx + q->tx_head, chunk);
        if (w > chunk) {
            w = chunk;
        }
        q->tx_head = (q->tx_head + (uint32_t)w) % APP_TX_CAP;
        q->tx_len -= (uint32_t)w;
        if (w < chunk) {
            break; /* port busy: retry on the next app_poll */
        }
    }
    if (q->tx_len == 0) {
        q->tx_head = 0;
    }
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
        if (rc == 0) {
            break;
        }
        if (rc < 0) {
            q->dropped++;
        }
        q->can_head = (q->can_head + 1u) % APP_CAN_TXQ;
        q->can_len--;
    }
}

void outq_flush(outq_t *q)
{
    flush_serial(q);
    flush_can(q);
    if (q->port->can_send) {
        isotp_poll(&q->iso, q->port->time_us(q->port->ctx)); /* consecutive frames now due */
        flush_can(q);
    }
}

uint32_t outq_due_us(const outq_t *q)
{
    if (!q->port->can_send) {
        return UINT32_MAX;
    }
    if (q->can_len) {
        return 0u;
    }
    return isotp_due_us(&q->iso, q->port->time_us(q->port->ctx));
}

/* One ISO-TP message [type][seq8][payload]. */
static int send_isotp(outq_t *q, uint8_t type, uint32_t seq, const uint8_t *payload, size_t len)
{
    if (!q->port->can_send) {
        return OUTQ_DROPPED;
    }
    uint8_t m[2u + PROTO_MAX_PAYLOAD];
    if (len > PROTO_MAX_PAYLOAD) {
        q->dropped++;
        return OUTQ_DROPPED;
    }
    m[0] = type;
    m[1] = (uint8_t)seq;
    memcpy(m + 2, payload, len);
    if (isotp_send(&q->iso, m, len + 2u, q->port->time_us(q->port->ctx)) != ISOTP_OK) {
        q->dropped++;
        return OUTQ_DROPPED;
    }
    flush_can(q);
    return OUTQ_OK;
}

/* A message with its own CAN frames (sample and nav groups; flow_credit) keeps them on the ISO-TP link. */
static int streams_as_frames(uint8_t type)
{
    if (type == PROTO_MSG_FLOW_CREDIT) {
        return 1;
    }
    for (size_t g = 0; g < PROTO_CAN_N_GROUPS; g++) {
        if (proto_can_groups[g].msg_type == type) {
            return 1;
        }
    }
    return 0;
}

static int send_can(outq_t *q, uint8_t type, uint32_t seq, uint32_t t_us, const uint8_t *payload, size_t len)
{
    if (!q->port->can_send) {
        return OUTQ_DROPPED;
    }
    proto_can_frame_t fr[PROTO_CAN_MAX_FRAMES_PER_MSG];
    int n = proto_can_encode(type, seq, t_us, payload, len, fr, PROTO_CAN_MAX_FRAMES_PER_MSG);
    if (n == -PROTO_ERR_UNKNOWN_TYPE) {
        return OUTQ_NO_MAPPING;
    }
    if (n < 0 || (uint32_t)n > APP_CAN_TXQ - q->can_len) {
        q->dropped++;
        return OUTQ_DROPPED;
    }
    for (int i = 0; i < n; i++) {
        q->can_q[(q->can_head + q->can_len++) % APP_CAN_TXQ] = fr[i];
    }
    flush_can(q);
    return OUTQ_OK;
}

int outq_send(outq_t *q, uint8_t link, uint8_t type, uint32_t seq, uint32_t t_us, const uint8_t *payload, size_t len)
{
    if (link == APP_LINK_ISOTP && !streams_as_frames(type)) {
        return send_isotp(q, type, seq, payload, len);
    }
    if (link == APP_LINK_CAN || link == APP_LINK_ISOTP) {
        return send_can(q, type, seq, t_us, payload, len);
    }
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
    if (n < 0) {
        return OUTQ_DROPPED;
    }
    return outq_send(q, link, m->type, seq, t_us, pl, (size_t)n);
}
