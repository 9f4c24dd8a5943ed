/* bxcan.h - CAN1 (bxCAN, classic CAN) at 1 Mbit/s from APB1 = 42 MHz: prescaler 3 -> 14 time quanta per bit,
 * 1 + 11 (BS1) + 2 (BS2), sample point 85.7 %, SJW 1. All frames accepted into FIFO 0 (filter bank 0, mask 0);
 * the FIFO-0 interrupt moves them into a ring that the main loop drains. Transmit uses any free mailbox of three
 * and reports busy (0) when all are full, so the core retries. Entering/leaving init mode waits are bounded. */
#ifndef PN_STM32_BXCAN_H
#define PN_STM32_BXCAN_H

#include <stdint.h>

#define BXCAN_RX_RING 64u   /* power of two */

typedef struct {
    uint32_t id;
    uint8_t ext, dlc;
    uint8_t data[8];
} bxcan_frame_t;

typedef struct {
    volatile uint32_t rx_head, rx_tail;
    volatile uint32_t rx_overflow, fifo_overruns;
    uint32_t tx_frames, tx_busy;
    int ok;                       /* 1 after a successful init (left init mode = synchronised to the bus) */
    bxcan_frame_t rx[BXCAN_RX_RING];
} bxcan_t;

/* btr: bit timing register value; BXCAN_BTR_1M_42MHZ for 1 Mbit/s. Returns 0, or -1 if the controller did not
 * acknowledge init mode / leave it (no transceiver, bus stuck dominant): CAN then stays off, nothing hangs. */
#define BXCAN_BTR_1M_42MHZ ((2u << 0) | (10u << 16) | (1u << 20) | (0u << 24))
int bxcan_init(bxcan_t *c, uint32_t btr);
int bxcan_send(bxcan_t *c, uint32_t id, int ext, uint8_t dlc, const uint8_t *data);
int bxcan_recv(bxcan_t *c, bxcan_frame_t *out);   /* 1 = frame, 0 = none */
void bxcan_rx_isr(bxcan_t *c);                    /* CAN1_RX0_IRQHandler */

#endif
