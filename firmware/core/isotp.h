/* isotp.h - ISO 15765-2 (ISO-TP) transport over classic CAN: normal addressing, 11-bit ids, one connection
 * (frames in on rx_id, out on tx_id), full duplex (one message received and one sent at a time, plus a short queue
 * of messages waiting to be sent). No malloc, no globals: all state in isotp_t; time is passed in (microseconds)
 * and frames leave through the send callback given to isotp_init.
 *
 *   isotp_init(&t, &cfg, send, ctx);
 *   rx:   n = isotp_rx(&t, data, dlc, now, &msg);    if (n > 0) handle(msg, n);   (frames with id == cfg.rx_id)
 *   tx:   isotp_send(&t, msg, len, now);             (queued; sent as SF, or FF + CFs paced by the receiver's FC)
 *   poll: isotp_poll(&t, now);                       (STmin pacing, timeouts, frames the link was too busy for)
 *
 * Frames (CAN_DL 8, padded with cfg.padding; received frames may be shorter when the sender does not pad):
 *   SF [0x0L][L data]          L = 1..7
 *   FF [0x1H][LL][6 data]      message length HLL = 8..4095 (0 = the 32-bit escape: refused as too long)
 *   CF [0x2N][7 data]          N = sequence number, 1 for the first CF after the FF, then mod 16
 *   FC [0x3S][BS][STmin]       S: 0 continue (CTS), 1 wait, 2 overflow; BS CFs until the next FC (0 = none);
 *                              STmin 0x00-0x7F ms, 0xF1-0xF9 100-900 us (other values read as 0x7F, as the standard
 *                              says a sender shall)
 * Timeouts (ISO 15765-2 names): N_As a frame waiting for the link longer than this aborts the message being sent,
 * N_Bs no FC within this after an FF or a block aborts it, N_Cr no CF within this aborts a reception. Errors are
 * counted in isotp_stats_t; an aborted message is dropped whole (a command lost, never a truncated one). */
#ifndef PYRANAV_ISOTP_H
#define PYRANAV_ISOTP_H

#include <stddef.h>
#include <stdint.h>

#ifndef ISOTP_MAX_MSG
#define ISOTP_MAX_MSG 136u /* longest message either way (the protocol needs 2 + its largest payload) */
#endif
#ifndef ISOTP_TXQ
#define ISOTP_TXQ 4u       /* messages waiting behind the one being sent */
#endif

#define ISOTP_OK     0
#define ISOTP_E_SIZE (-1)  /* empty or longer than ISOTP_MAX_MSG */
#define ISOTP_E_FULL (-2)  /* send queue full */

#define ISOTP_FC_CTS   0u
#define ISOTP_FC_WAIT  1u
#define ISOTP_FC_OVFLW 2u

/* Send one CAN frame (11-bit id, dlc <= 8): 1 sent/queued, 0 busy (retried by isotp_poll), < 0 error (the message
 * being sent is dropped). */
typedef int (*isotp_send_fn)(void *ctx, uint16_t id, uint8_t dlc, const uint8_t *data);

typedef struct {
    uint16_t rx_id, tx_id;
    uint8_t block_size; /* BS of the FCs this side sends: CFs per block (0 = the sender never waits again) */
    uint8_t st_min;     /* STmin byte of those FCs (minimum gap the sender leaves between CFs) */
    uint8_t padding;    /* fill byte of the unused data bytes */
    uint8_t wft_max;    /* FC WAIT frames accepted in a row before the message is dropped (N_WFTmax) */
    uint32_t n_as_us, n_bs_us, n_cr_us;
} isotp_cfg_t;

typedef struct {
    uint32_t rx_msgs, tx_msgs;  /* messages received / sent whole */
    uint32_t rx_timeouts;       /* N_Cr: a reception abandoned for want of a CF */
    uint32_t rx_bad_sn;         /* a CF with the wrong sequence number (reception dropped) */
    uint32_t rx_interrupted;    /* an SF/FF arrived during a reception (the old one dropped, the new one kept) */
    uint32_t rx_overflows;      /* an FF announced more than ISOTP_MAX_MSG: FC overflow sent */
    uint32_t rx_ignored;        /* malformed frames, and CF/FC that no transfer expected */
    uint32_t tx_timeouts;       /* N_Bs (no FC) or N_As (link busy) */
    uint32_t tx_aborted;        /* the receiver said overflow, too many FC WAITs, a bad FC, or a send error */
    uint32_t tx_queue_full;     /* isotp_send refused: queue full */
} isotp_stats_t;

typedef struct {
    isotp_cfg_t cfg;
    isotp_send_fn send;
    void *ctx;
    /* reception */
    uint8_t rx_active;
    uint8_t rx_sn;              /* sequence number of the next CF */
    uint8_t rx_bs_left;         /* CFs left in the block before the next FC (block_size > 0) */
    uint8_t fc_pending;         /* an FC the link was too busy for: 1 + flow status, 0 none */
    uint16_t rx_len, rx_got;
    uint64_t rx_deadline;
    uint8_t rx_buf[ISOTP_MAX_MSG];
    /* transmission of q[q_head] */
    uint8_t tx_state;           /* ISOTP_TX_* (isotp.c) */
    uint8_t tx_sn, tx_bs, tx_bs_left, tx_wft;
    uint8_t tx_frame_waiting;   /* the next frame was refused by the link: retry, N_As running */
    uint16_t tx_off;
    uint32_t tx_stmin_us;
    uint64_t tx_deadline, tx_next, tx_as_deadline;
    /* queue of messages to send; q[q_head] is the one in transmission */
    uint8_t q_head, q_count;
    uint16_t q_len[ISOTP_TXQ + 1u];
    uint8_t q[ISOTP_TXQ + 1u][ISOTP_MAX_MSG];
    isotp_stats_t st;
} isotp_t;

void isotp_init(isotp_t *t, const isotp_cfg_t *cfg, isotp_send_fn send, void *ctx);
/* Drop every transfer and queued message (a new session, a reset); counters are kept. */
void isotp_reset(isotp_t *t);
/* One received frame of cfg.rx_id. Returns the length of a message completed by this frame, with *msg pointing to
 * it (valid until the next isotp_rx), or 0. FC frames drive the transmission side. */
int isotp_rx(isotp_t *t, const uint8_t *data, uint8_t dlc, uint64_t now_us, const uint8_t **msg);
/* Queue one message (1..ISOTP_MAX_MSG bytes): ISOTP_OK, ISOTP_E_SIZE or ISOTP_E_FULL. Transmission starts at once
 * when nothing is being sent. */
int isotp_send(isotp_t *t, const uint8_t *msg, size_t len, uint64_t now_us);
/* Timeouts, STmin-paced CFs and frames the link refused earlier. Call it every main-loop turn. */
void isotp_poll(isotp_t *t, uint64_t now_us);
/* Microseconds until isotp_poll has something to do (a CF due after STmin, a frame to retry): 0 = now,
 * UINT32_MAX = nothing timed but the (slow) timeouts. A port sleeping in poll()/WFI wakes up by then. */
uint32_t isotp_due_us(const isotp_t *t, uint64_t now_us);
/* STmin byte -> microseconds (reserved values -> 127 ms). */
uint32_t isotp_stmin_us(uint8_t st_min);

#endif
