/* bxcan.c - CAN1 driver (RM0090 section 32). */
#include "bxcan.h"

#include <string.h>

#include "regs.h"
#include "stm32_sys.h"

#define CAN_SPINS 1000000u /* leaving init needs 11 recessive bits (11 us at 1 Mbit/s); ~6 ms here */

int bxcan_init(bxcan_t *c, uint32_t btr)
{
    memset(c, 0, sizeof *c);
    CAN_MCR = CAN_MCR_INRQ;  /* leave sleep, request init */
    if (sys_wait_bits(&CAN_MSR, CAN_MSR_INAK | CAN_MSR_SLAK, CAN_MSR_INAK, CAN_SPINS) != 0) {
        return -1;
    }
    /* automatic bus-off recovery; transmit in request order */
    CAN_MCR = CAN_MCR_INRQ | CAN_MCR_ABOM | CAN_MCR_TXFP;
    CAN_BTR = btr;
    /* filter bank 0: 32-bit mask mode, mask 0 = accept everything, to FIFO 0 */
    CAN_FMR |= CAN_FMR_FINIT;
    CAN_FA1R &= ~1u;
    CAN_FM1R &= ~1u;
    CAN_FS1R |= 1u;
    CAN_FFA1R &= ~1u;
    CAN_FR1(0) = 0u;
    CAN_FR2(0) = 0u;
    CAN_FA1R |= 1u;
    CAN_FMR &= ~CAN_FMR_FINIT;
    CAN_IER = CAN_IER_FMPIE0;
    CAN_MCR &= ~CAN_MCR_INRQ;
    if (sys_wait_bits(&CAN_MSR, CAN_MSR_INAK, 0u, CAN_SPINS) != 0) {
        return -1;
    }
    c->ok = 1;
    return 0;
}

int bxcan_send(bxcan_t *c, uint32_t id, int ext, uint8_t dlc, const uint8_t *data)
{
    if (!c->ok) {
        return -1;
    }
    if (dlc > 8u) {
        return -1;
    }
    uint32_t tsr = CAN_TSR;
    unsigned m;
    for (m = 0u; m < 3u; ++m) {
        if (tsr & CAN_TSR_TME(m)) {
            break;
        }
    }
    if (m == 3u) {
        c->tx_busy++;
        return 0;
    }
    uint8_t d[8] = {0};
    memcpy(d, data, dlc);
    CAN_TIR(m) = 0u;
    CAN_TDTR(m) = dlc;
    CAN_TDLR(m) = (uint32_t)d[0] | ((uint32_t)d[1] << 8) | ((uint32_t)d[2] << 16) | ((uint32_t)d[3] << 24);
    CAN_TDHR(m) = (uint32_t)d[4] | ((uint32_t)d[5] << 8) | ((uint32_t)d[6] << 16) | ((uint32_t)d[7] << 24);
    CAN_TIR(m) = (ext ? ((id & 0x1FFFFFFFu) << 3) | CAN_TIR_IDE : (id & 0x7FFu) << 21) | CAN_TIR_TXRQ;
    c->tx_frames++;
    return 1;
}

void bxcan_rx_isr(bxcan_t *c)
{
    /* drain the whole hardware FIFO (3 deep) */
    for (unsigned k = 0u; k < 3u && (CAN_RF0R & CAN_RF0R_FMP0); ++k) {
        uint32_t rir = CAN_RI0R, rdt = CAN_RDT0R, lo = CAN_RDL0R, hi = CAN_RDH0R;
        CAN_RF0R = CAN_RF0R_RFOM0;
        if (rir & CAN_RIR_RTR) {
            continue; /* the protocol uses no remote frames */
        }
        uint32_t head = c->rx_head;
        if (head - c->rx_tail >= BXCAN_RX_RING) {
            c->rx_overflow = c->rx_overflow + 1u;
            continue;
        }
        bxcan_frame_t *f = &c->rx[head & (BXCAN_RX_RING - 1u)];
        f->ext = (rir & CAN_RIR_IDE) ? 1u : 0u;
        f->id = f->ext ? (rir >> 3) & 0x1FFFFFFFu : (rir >> 21) & 0x7FFu;
        f->dlc = (uint8_t)((rdt & 0xFu) > 8u ? 8u : (rdt & 0xFu));
        for (unsigned i = 0u; i < 4u; ++i) {
            f->data[i] = (uint8_t)(lo >> (8u * i));
            f->data[4u + i] = (uint8_t)(hi >> (8u * i));
        }
        sys_dsb();
        c->rx_head = head + 1u;
    }
    if (CAN_RF0R & CAN_RF0R_FOVR0) {
        CAN_RF0R = CAN_RF0R_FOVR0;
        c->fifo_overruns = c->fifo_overruns + 1u;
    }
}

int bxcan_recv(bxcan_t *c, bxcan_frame_t *out)
{
    uint32_t tail = c->rx_tail;
    if (tail == c->rx_head) {
        return 0;
    }
    *out = c->rx[tail & (BXCAN_RX_RING - 1u)];
    c->rx_tail = tail + 1u;
    return 1;
}
