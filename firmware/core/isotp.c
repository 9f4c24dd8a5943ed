/* isotp.c - ISO 15765-2 transport (see isotp.h). */
#include "isotp.h"

#include <string.h>

enum { ISOTP_TX_IDLE = 0, ISOTP_TX_WAIT_FC, ISOTP_TX_SEND_CF };

#define PCI_SF    0x0u
#define PCI_FF    0x1u
#define PCI_CF    0x2u
#define PCI_FC    0x3u
#define FF_DL_MAX 4095u

void isotp_init(isotp_t *t, const isotp_cfg_t *cfg, isotp_send_fn send, void *ctx)
{
    memset(t, 0, sizeof *t);
    t->cfg = *cfg;
    t->send = send;
    t->ctx = ctx;
}

static void tx_idle(isotp_t *t)
{
    t->tx_state = ISOTP_TX_IDLE;
    t->tx_frame_waiting = 0;
}

void isotp_reset(isotp_t *t)
{
    t->rx_active = 0;
    t->fc_pending = 0;
    tx_idle(t);
    t->q_head = t->q_count = 0;
}

uint32_t isotp_stmin_us(uint8_t st_min)
{
    if (st_min <= 0x7Fu) {
        return (uint32_t)st_min * 1000u;
    }
    if (st_min >= 0xF1u && st_min <= 0xF9u) {
        return (uint32_t)(st_min - 0xF0u) * 100u;
    }
    return 127000u; /* reserved: the longest gap */
}

/* A frame of up to 8 bytes: head bytes then payload, padded to CAN_DL 8. 1 sent, 0 busy, < 0 error. */
static int put_frame(isotp_t *t, const uint8_t *head, size_t nh, const uint8_t *pl, size_t np)
{
    uint8_t d[8];
    memset(d, t->cfg.padding, sizeof d);
    memcpy(d, head, nh);
    if (np) {
        memcpy(d + nh, pl, np);
    }
    return t->send(t->ctx, t->cfg.tx_id, 8u, d);
}

/* ------------------------------------------------------------------------------------------ reception */
static int send_fc(isotp_t *t, uint8_t status)
{
    const uint8_t fc[3] = {(uint8_t)((PCI_FC << 4) | status), t->cfg.block_size, t->cfg.st_min};
    int rc = put_frame(t, fc, sizeof fc, NULL, 0);
    t->fc_pending = rc == 0 ? (uint8_t)(status + 1u) : 0u; /* busy: isotp_poll retries */
    return rc;
}

/* A new reception (SF or FF) while one is open: the standard keeps the new one. */
static void rx_restart(isotp_t *t)
{
    if (t->rx_active) {
        t->st.rx_interrupted++;
    }
    t->rx_active = 0;
}

static int rx_single(isotp_t *t, const uint8_t *d, uint8_t dlc, const uint8_t **msg)
{
    unsigned n = d[0] & 0x0Fu;
    if (n == 0u || n > 7u || n + 1u > dlc) { /* SF_DL 0 is the CAN FD escape: not on classic CAN */
        t->st.rx_ignored++;
        return 0;
    }
    rx_restart(t);
    memcpy(t->rx_buf, d + 1, n);
    t->st.rx_msgs++;
    *msg = t->rx_buf;
    return (int)n;
}

static int rx_first(isotp_t *t, const uint8_t *d, uint8_t dlc, uint64_t now)
{
    unsigned len = ((unsigned)(d[0] & 0x0Fu) << 8) | d[1];
    if (dlc != 8u || (len != 0u && len < 8u)) { /* an FF fills its frame; shorter messages are SFs */
        t->st.rx_ignored++;
        return 0;
    }
    rx_restart(t);
    if (len == 0u || len > ISOTP_MAX_MSG) { /* 0: the > 4095-byte escape; either way more than we hold */
        t->st.rx_overflows++;
        send_fc(t, ISOTP_FC_OVFLW);
        return 0;
    }
    memcpy(t->rx_buf, d + 2, 6u);
    t->rx_len = (uint16_t)len;
    t->rx_got = 6u;
    t->rx_sn = 1u;
    t->rx_bs_left = t->cfg.block_size;
    t->rx_active = 1;
    t->rx_deadline = now + t->cfg.n_cr_us;
    send_fc(t, ISOTP_FC_CTS);
    return 0;
}

static int rx_consecutive(isotp_t *t, const uint8_t *d, uint8_t dlc, uint64_t now, const uint8_t **msg)
{
    if (!t->rx_active) {
        t->st.rx_ignored++;
        return 0;
    }
    if ((d[0] & 0x0Fu) != t->rx_sn) {
        t->st.rx_bad_sn++;
        t->rx_active = 0;
        return 0;
    }
    unsigned want = t->rx_len - t->rx_got;
    if (want > 7u) {
        want = 7u;
    }
    if (dlc < want + 1u) { /* a CF too short for its share of the message */
        t->st.rx_ignored++;
        t->rx_active = 0;
        return 0;
    }
    memcpy(t->rx_buf + t->rx_got, d + 1, want);
    t->rx_got = (uint16_t)(t->rx_got + want);
    t->rx_sn = (uint8_t)((t->rx_sn + 1u) & 0x0Fu);
    if (t->rx_got >= t->rx_len) {
        t->rx_active = 0;
        t->st.rx_msgs++;
        *msg = t->rx_buf;
        return (int)t->rx_len;
    }
    t->rx_deadline = now + t->cfg.n_cr_us;
    if (t->cfg.block_size && --t->rx_bs_left == 0u) {
        t->rx_bs_left = t->cfg.block_size;
        send_fc(t, ISOTP_FC_CTS);
    }
    return 0;
}

/* ------------------------------------------------------------------------------------------ transmission */
static void tx_done(isotp_t *t, int ok)
{
    if (ok) {
        t->st.tx_msgs++;
    }
    tx_idle(t);
    t->q_head = (uint8_t)((t->q_head + 1u) % (ISOTP_TXQ + 1u));
    t->q_count--;
}

static void rx_flow_control(isotp_t *t, const uint8_t *d, uint8_t dlc, uint64_t now)
{
    if (t->tx_state != ISOTP_TX_WAIT_FC || dlc < 3u) {
        t->st.rx_ignored++;
        return;
    }
    unsigned fs = d[0] & 0x0Fu;
    if (fs == ISOTP_FC_CTS) {
        t->tx_bs = d[1];
        t->tx_bs_left = d[1];
        t->tx_stmin_us = isotp_stmin_us(d[2]);
        t->tx_wft = 0;
        t->tx_state = ISOTP_TX_SEND_CF;
        t->tx_next = now; /* STmin separates CFs; the first one may go at once */
    } else if (fs == ISOTP_FC_WAIT && t->tx_wft < t->cfg.wft_max) {
        t->tx_wft++;
        t->tx_deadline = now + t->cfg.n_bs_us;
    } else { /* overflow, too many waits, or a reserved flow status */
        t->st.tx_aborted++;
        tx_done(t, 0);
    }
}

int isotp_rx(isotp_t *t, const uint8_t *data, uint8_t dlc, uint64_t now_us, const uint8_t **msg)
{
    if (dlc < 1u || dlc > 8u) {
        t->st.rx_ignored++;
        return 0;
    }
    switch (data[0] >> 4) {
    case PCI_SF: return rx_single(t, data, dlc, msg);
    case PCI_FF: return dlc >= 2u ? rx_first(t, data, dlc, now_us) : (t->st.rx_ignored++, 0);
    case PCI_CF: return rx_consecutive(t, data, dlc, now_us, msg);
    case PCI_FC:
        rx_flow_control(t, data, dlc, now_us);
        isotp_poll(t, now_us); /* CTS: the first CFs go out now */
        return 0;
    default: t->st.rx_ignored++; return 0;
    }
}

/* Start q[q_head]: an SF, or the FF. Returns 1 when the frame went out, 0 when the link was busy, -1 when the
 * message was dropped (send error). */
static int tx_start(isotp_t *t, uint64_t now)
{
    const uint8_t *m = t->q[t->q_head];
    unsigned len = t->q_len[t->q_head];
    int rc;
    if (len <= 7u) {
        const uint8_t pci = (uint8_t)((PCI_SF << 4) | len);
        rc = put_frame(t, &pci, 1, m, len);
        if (rc > 0) {
            tx_done(t, 1);
        }
    } else {
        const uint8_t pci[2] = {(uint8_t)((PCI_FF << 4) | (len >> 8)), (uint8_t)len};
        rc = put_frame(t, pci, 2, m, 6u);
        if (rc > 0) {
            t->tx_frame_waiting = 0;
            t->tx_off = 6u;
            t->tx_sn = 1u;
            t->tx_wft = 0;
            t->tx_state = ISOTP_TX_WAIT_FC;
            t->tx_deadline = now + t->cfg.n_bs_us;
        }
    }
    if (rc < 0) {
        t->st.tx_aborted++;
        tx_done(t, 0);
        return -1;
    }
    return rc > 0;
}

/* Send the CFs that are due. Returns 0 when the link was busy (retry), 1 otherwise. */
static int tx_cfs(isotp_t *t, uint64_t now)
{
    const uint8_t *m = t->q[t->q_head];
    unsigned len = t->q_len[t->q_head];
    while (t->tx_state == ISOTP_TX_SEND_CF && now >= t->tx_next) {
        unsigned n = len - t->tx_off;
        if (n > 7u) {
            n = 7u;
        }
        const uint8_t pci = (uint8_t)((PCI_CF << 4) | t->tx_sn);
        int rc = put_frame(t, &pci, 1, m + t->tx_off, n);
        if (rc == 0) {
            return 0;
        }
        if (rc < 0) {
            t->st.tx_aborted++;
            tx_done(t, 0);
            return 1;
        }
        t->tx_frame_waiting = 0;
        t->tx_off = (uint16_t)(t->tx_off + n);
        t->tx_sn = (uint8_t)((t->tx_sn + 1u) & 0x0Fu);
        if (t->tx_off >= len) {
            tx_done(t, 1);
        } else if (t->tx_bs && --t->tx_bs_left == 0u) {
            t->tx_state = ISOTP_TX_WAIT_FC;
            t->tx_deadline = now + t->cfg.n_bs_us;
        } else {
            t->tx_next = now + t->tx_stmin_us;
        }
    }
    return 1;
}

/* A frame the link refused: N_As runs from the first refusal. Returns 1 when the message was dropped. */
static int tx_busy(isotp_t *t, uint64_t now)
{
    if (!t->tx_frame_waiting) {
        t->tx_frame_waiting = 1;
        t->tx_as_deadline = now + t->cfg.n_as_us;
    } else if (now > t->tx_as_deadline) {
        t->st.tx_timeouts++;
        tx_done(t, 0);
        return 1;
    }
    return 0;
}

void isotp_poll(isotp_t *t, uint64_t now_us)
{
    if (t->fc_pending) {
        send_fc(t, (uint8_t)(t->fc_pending - 1u));
    }
    if (t->rx_active && now_us > t->rx_deadline) {
        t->st.rx_timeouts++;
        t->rx_active = 0;
    }
    for (;;) { /* SFs go back to back; a multi-frame message holds the line until it is done */
        if (t->tx_state == ISOTP_TX_WAIT_FC) {
            if (now_us > t->tx_deadline) {
                t->st.tx_timeouts++;
                tx_done(t, 0);
                continue;
            }
            return;
        }
        if (t->tx_state == ISOTP_TX_SEND_CF) {
            if (!tx_cfs(t, now_us) && !tx_busy(t, now_us)) {
                return;
            }
            if (t->tx_state != ISOTP_TX_IDLE) {
                return; /* waiting for STmin or an FC */
            }
            continue;
        }
        if (t->q_count == 0u) {
            return;
        }
        if (tx_start(t, now_us) == 0 && !tx_busy(t, now_us)) {
            return;
        }
    }
}

int isotp_send(isotp_t *t, const uint8_t *msg, size_t len, uint64_t now_us)
{
    if (len == 0u || len > ISOTP_MAX_MSG || len > FF_DL_MAX) {
        return ISOTP_E_SIZE;
    }
    if (t->q_count > ISOTP_TXQ) {
        t->st.tx_queue_full++;
        return ISOTP_E_FULL;
    }
    unsigned slot = (t->q_head + t->q_count) % (ISOTP_TXQ + 1u);
    memcpy(t->q[slot], msg, len);
    t->q_len[slot] = (uint16_t)len;
    t->q_count++;
    isotp_poll(t, now_us);
    return ISOTP_OK;
}

uint32_t isotp_due_us(const isotp_t *t, uint64_t now_us)
{
    if (t->fc_pending || t->tx_frame_waiting) {
        return 0u;
    }
    if (t->tx_state == ISOTP_TX_SEND_CF) {
        return t->tx_next > now_us ? (uint32_t)(t->tx_next - now_us) : 0u;
    }
    if (t->tx_state == ISOTP_TX_IDLE && t->q_count) {
        return 0u;
    }
    return UINT32_MAX;
}
