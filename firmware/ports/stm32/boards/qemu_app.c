/* qemu_app.c - the navigation core on QEMU's netduinoplus2: replay over USART1 (interrupt-driven reception), no
 * CAN, no sensors, calibration slots in RAM that survive a `reset` command (not a QEMU restart).
 *
 * Boot: banner line "pyranav stm32-qemu <version> <git> unit <id>\r\n" followed by a 0x00 byte (so a COBS reader
 * that starts mid-banner resynchronises), then app_init() (which sends hello); no banner after a software reset.
 * The bench waits for the banner before streaming, because bytes sent before the USART is enabled are dropped. */
#include <stdint.h>
#include <string.h>

#include "app.h"
#include "port.h"

#include "../qemu_board.h"

#ifndef PN_VERSION
#define PN_VERSION "0.0.0"
#endif
#ifndef PN_UNIT_ID
#define PN_UNIT_ID 1
#endif
#define PN_STR2(x) #x
#define PN_STR(x)  PN_STR2(x)

static qemu_board_t board;
static app_t app;

void USART1_IRQHandler(void) { usart_isr(&board.usart); }
void SysTick_Handler(void) { sys_tick_isr(&board.tick); }

/* A fault prints one line on the link and resets the MCU: the bench sees the banner again and counts a restart. */
void pn_fault(uint32_t vector)
{
    static const char msg[] = "\r\nFAULT stm32-qemu exception\r\n";
    (void)vector;
    board.usart.tx_direct = 1;
    qemu_board_write_all(&board, (const uint8_t *)msg, sizeof msg - 1u);
    sys_reset();
}

static uint64_t q_time_us(void *ctx) { return sys_tick_us(&((qemu_board_t *)ctx)->tick); }

static size_t q_serial_write(void *ctx, const uint8_t *buf, size_t n)
{
    return usart_write(&((qemu_board_t *)ctx)->usart, buf, n);
}

static int q_storage_read(void *ctx, unsigned slot, uint32_t off, uint8_t *buf, size_t n)
{
    qemu_board_t *b = ctx;
    if (slot > 1u || off > QEMU_SLOT_SIZE || n > QEMU_SLOT_SIZE - off) {
        return -1;
    }
    memcpy(buf, &b->store->slot[slot][off], n);
    return 0;
}

static int q_storage_write(void *ctx, unsigned slot, uint32_t off, const uint8_t *buf, size_t n)
{
    qemu_board_t *b = ctx;
    if (slot > 1u || off > QEMU_SLOT_SIZE || n > QEMU_SLOT_SIZE - off) {
        return -1;
    }
    /* flash semantics: programming can only clear bits */
    for (size_t i = 0u; i < n; ++i) {
        b->store->slot[slot][off + i] &= buf[i];
    }
    return 0;
}

static int q_storage_erase(void *ctx, unsigned slot)
{
    qemu_board_t *b = ctx;
    if (slot > 1u) {
        return -1;
    }
    memset(b->store->slot[slot], 0xFF, QEMU_SLOT_SIZE);
    return 0;
}

static void q_request_reset(void *ctx)
{
    (void)ctx;
    sys_reset();
}

int main(void)
{
    qemu_board_init(&board);
    /* The banner only at power-on: after the `reset` command the bench is mid-session and expects frames only
     * (the hello frame then announces the reboot). */
    if (board.store->resets == 0u) {
        static const char banner[] =
            "pyranav stm32-qemu " PN_VERSION " " PN_GIT_HASH " unit " PN_STR(PN_UNIT_ID) "\r\n";
        qemu_board_write_all(&board, (const uint8_t *)banner, sizeof banner - 1u);
        const uint8_t delim = 0u;
        qemu_board_write_all(&board, &delim, 1u);
    }

    static pn_port_t port;
    memset(&port, 0, sizeof port);
    port.ctx = &board;
    port.time_us = q_time_us;
    port.serial_write = q_serial_write;
    port.storage_read = q_storage_read;
    port.storage_write = q_storage_write;
    port.storage_erase = q_storage_erase;
    port.storage_slot_size = QEMU_SLOT_SIZE;
    port.request_reset = q_request_reset;
    port.build.version = PN_VERSION;
    port.build.git_hash = PN_GIT_HASH;
    port.build.build_id = "stm32-qemu-" PN_GIT_HASH;
    port.build.target = "stm32-qemu";

    app_cfg_t cfg;
    app_cfg_default(&cfg);
    cfg.unit_id = (uint32_t)PN_UNIT_ID;
    cfg.reset_cause = board.store->resets ? PROTO_RESET_CAUSE_SOFTWARE : PROTO_RESET_CAUSE_POWER_ON;
    board.store->resets++;
    if (app_init(&app, &port, &cfg) < 0) {
        pn_fault(0u);
    }
    uint8_t buf[256];
    for (;;) {
        size_t n = usart_read(&board.usart, buf, sizeof buf);
        if (n > 0u) {
            app_on_serial_rx(&app, buf, n);
        }
        int busy = app_poll(&app) > 0 || n > 0u;
        if (!busy) {
            qemu_board_idle(&board);
        }
    }
}
