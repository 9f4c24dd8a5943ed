/* disco_app.c - the navigation core on an STM32F4-Discovery (STM32F407VG, 168 MHz from the 8 MHz crystal).
 *
 * Pin map (docs/stm32.md has the wiring table):
 *   link USART6   PC6 TX, PC7 RX (AF8), 921600 baud 8N1 from APB2 = 84 MHz (BRR 91: +0.16 %)
 *   sensors SPI2  PB13 SCK, PB14 MISO, PB15 MOSI (AF5), mode 3, 656 kHz for writes, 5.25 MHz for burst reads
 *   chip selects  PE7, PE8, PE9, PE10 = sensors 0..3 (active low)
 *   data-ready    PE11, PE12, PE13, PE14 = INT of sensors 0..3 (rising edge, EXTI15_10)
 *   CAN1          PD0 RX, PD1 TX (AF9) to a 3.3 V transceiver, 1 Mbit/s
 *   LEDs          PD12 green = alive (toggles every 500 ms), PD14 red = a sensor missing at boot
 * Calibration in flash sectors 10 (A) and 11 (B); independent watchdog 250 ms. */
#include <stdint.h>
#include <string.h>

#include "app.h"
#include "port.h"

#include "../bxcan.h"
#include "../flash.h"
#include "../gpio.h"
#include "../iwdg.h"
#include "mpu9250.h"
#include "../regs.h"
#include "../spi.h"
#include "../stm32_sys.h"
#include "../usart.h"

#ifndef PN_VERSION
#define PN_VERSION "0.0.0"
#endif
#ifndef PN_UNIT_ID
#define PN_UNIT_ID 1
#endif
#define PN_STR2(x) #x
#define PN_STR(x)  PN_STR2(x)

#define DRDY_PIN0 11u   /* PE11..PE14 */
#define CS_PIN0   7u      /* PE7..PE10 */
#define WDG_MS    250u

typedef struct {
    sys_clock_t clk;
    sys_tick_t tick;
    usart_t usart;
    spi_bus_t spi;
    mpu_array_t mpu;
    unsigned sensors_found;
    bxcan_t can;
    flash_t flash;
} disco_t;

static disco_t board;
static app_t app;

void USART6_IRQHandler(void) { usart_isr(&board.usart); }
void SysTick_Handler(void) { sys_tick_isr(&board.tick); }
void CAN1_RX0_IRQHandler(void) { bxcan_rx_isr(&board.can); }
void EXTI15_10_IRQHandler(void)
{
    uint32_t pr = EXTI_PR;
    for (unsigned i = 0u; i < PN_MAX_SENSORS; ++i) {
        uint32_t bit = 1u << (DRDY_PIN0 + i);
        if (pr & bit) {
            EXTI_PR = bit; /* write 1 to clear */
            mpu_on_drdy(&board.mpu.dev[i]);
        }
    }
}

/* Faults: red LED, then let the watchdog (or an immediate reset when it is not running) restart the board. */
void pn_fault(uint32_t vector)
{
    (void)vector;
    gpio_set(GPIO_PORT_D, 14u);
    sys_reset();
}

/* ---- port functions ---- */
static uint64_t d_time_us(void *ctx) { return sys_tick_us(&((disco_t *)ctx)->tick); }
static size_t d_serial_write(void *ctx, const uint8_t *b, size_t n)
{
    return usart_write(&((disco_t *)ctx)->usart, b, n);
}
static int d_can_send(void *ctx, uint32_t id, int ext, uint8_t dlc, const uint8_t *data)
{
    return bxcan_send(&((disco_t *)ctx)->can, id, ext, dlc, data);
}
static int d_storage_read(void *ctx, unsigned slot, uint32_t off, uint8_t *buf, size_t n)
{
    return flash_slot_read(&((disco_t *)ctx)->flash, slot, off, buf, n);
}
static int d_storage_write(void *ctx, unsigned slot, uint32_t off, const uint8_t *buf, size_t n)
{
    return flash_slot_write(&((disco_t *)ctx)->flash, slot, off, buf, n);
}
static int d_storage_erase(void *ctx, unsigned slot) { return flash_slot_erase(&((disco_t *)ctx)->flash, slot); }

static int d_sensors_read(void *ctx, pn_raw_sample_t *out)
{
    disco_t *b = ctx;
    /* the driver waits for the data-ready lines, reads late sensors anyway after 1.5 periods (firmware/drivers) */
    return mpu_array_poll(&b->mpu, sys_tick_us(&b->tick), out);
}
static int d_sensor_info(void *ctx, pn_sensor_info_t *out)
{
    mpu_array_info(&((disco_t *)ctx)->mpu, out);
    return 0;
}
static void d_request_reset(void *ctx)
{
    disco_t *b = ctx;
    for (uint32_t i = 0u; i < 100000u && usart_tx_pending(&b->usart) > 0u; ++i) {
        /* let the ACK leave the UART (bounded: ~50 ms at 921600 baud is far more than a frame needs) */
    }
    sys_reset();
}

static int mpu_xfer(void *ctx, unsigned cs, const uint8_t *tx, uint8_t *rx, size_t n)
{
    return spi_xfer(&((disco_t *)ctx)->spi, cs, tx, rx, n);
}
/* Sensor bring-up delays (100 ms after H_RESET) on the SysTick clock, reloading the watchdog meanwhile. */
static void mpu_delay(void *ctx, uint32_t us)
{
    disco_t *b = ctx;
    uint64_t t0 = sys_tick_us(&b->tick);
    while (sys_tick_us(&b->tick) - t0 < us) {
        iwdg_kick();
    }
}
static void mpu_fast(void *ctx, int fast) { spi_set_fast(&((disco_t *)ctx)->spi, fast); }

static uint8_t reset_cause(void)
{
    uint32_t csr = RCC_CSR;
    RCC_CSR |= RCC_CSR_RMVF;
    if (csr & ((1u << 29) | (1u << 30))) {
        return PROTO_RESET_CAUSE_WATCHDOG;
    }
    if (csr & (1u << 28)) {
        return PROTO_RESET_CAUSE_SOFTWARE;
    }
    if (csr & ((1u << 27) | (1u << 25))) {
        return PROTO_RESET_CAUSE_POWER_ON;
    }
    if (csr & (1u << 26)) {
        return PROTO_RESET_CAUSE_PIN;
    }
    return PROTO_RESET_CAUSE_OTHER;
}

static void board_init(disco_t *b)
{
    (void)sys_clock_168mhz(&b->clk);
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIO(GPIO_PORT_B) | RCC_AHB1ENR_GPIO(GPIO_PORT_C) | RCC_AHB1ENR_GPIO(GPIO_PORT_D) |
                   RCC_AHB1ENR_GPIO(GPIO_PORT_E);
    RCC_APB1ENR |= RCC_APB1ENR_SPI2 | RCC_APB1ENR_CAN1;
    RCC_APB2ENR |= RCC_APB2ENR_USART6 | RCC_APB2ENR_SYSCFG;
    sys_dsb();
    sys_tick_start(&b->tick, b->clk.sysclk_hz);

    gpio_mode(GPIO_PORT_D, 12u, GPIO_MODE_OUT);
    gpio_mode(GPIO_PORT_D, 14u, GPIO_MODE_OUT);

    gpio_af(GPIO_PORT_C, 6u, 8u);
    gpio_af(GPIO_PORT_C, 7u, 8u);
    gpio_pull(GPIO_PORT_C, 7u, GPIO_PULL_UP);  /* idle-high RX when the adapter is unplugged */
    usart_init(&b->usart, USART6_BASE, usart_brr(b->clk.apb2_hz, 921600u), 0);
    sys_irq_enable(IRQ_USART6, 1u);

    gpio_af(GPIO_PORT_B, 13u, 5u);
    gpio_af(GPIO_PORT_B, 14u, 5u);
    gpio_af(GPIO_PORT_B, 15u, 5u);
    gpio_pull(GPIO_PORT_B, 14u, GPIO_PULL_UP); /* an absent sensor reads 0xFF, which the driver recognises */
    b->spi.base = SPI2_BASE;
    b->spi.n_cs = PN_MAX_SENSORS;
    for (unsigned i = 0u; i < PN_MAX_SENSORS; ++i) {
        b->spi.cs_port[i] = GPIO_PORT_E;
        b->spi.cs_pin[i] = CS_PIN0 + i;
    }
    b->spi.br_slow = 5u; /* 42 MHz / 64 = 656 kHz (register writes: <= 1 MHz) */
    b->spi.br_fast = 2u; /* 42 MHz / 8 = 5.25 MHz (sensor/interrupt registers: <= 20 MHz) */
    spi_init(&b->spi);

    /* data-ready lines: PE11..PE14 inputs with pull-down, EXTI rising edge */
    for (unsigned i = 0u; i < PN_MAX_SENSORS; ++i) {
        uint32_t pin = DRDY_PIN0 + i;
        gpio_mode(GPIO_PORT_E, pin, GPIO_MODE_IN);
        gpio_pull(GPIO_PORT_E, pin, GPIO_PULL_DOWN);
        uint32_t reg = pin / 4u, sh = (pin % 4u) * 4u;
        SYSCFG_EXTICR(reg) = (SYSCFG_EXTICR(reg) & ~(0xFu << sh)) | (GPIO_PORT_E << sh);
        EXTI_RTSR |= 1u << pin;
        EXTI_FTSR &= ~(1u << pin);
        EXTI_PR = 1u << pin;
        EXTI_IMR |= 1u << pin;
    }

    gpio_af(GPIO_PORT_D, 0u, 9u);
    gpio_af(GPIO_PORT_D, 1u, 9u);
    if (bxcan_init(&b->can, BXCAN_BTR_1M_42MHZ) == 0) {
        sys_irq_enable(IRQ_CAN1_RX0, 2u);
    }
    b->flash.kick = iwdg_kick;
}

int main(void)
{
    uint8_t cause = reset_cause();
    board_init(&board);
    (void)iwdg_start(WDG_MS);
    sys_irq_enable_all();

    if (cause != PROTO_RESET_CAUSE_SOFTWARE) { /* after the `reset` command only the hello frame announces it */
        static const char banner[] =
            "pyranav stm32-disco " PN_VERSION " " PN_GIT_HASH " unit " PN_STR(PN_UNIT_ID) "\r\n";
        const uint8_t delim = 0u;
        (void)usart_write(&board.usart, (const uint8_t *)banner, sizeof banner - 1u);
        (void)usart_write(&board.usart, &delim, 1u);
    }

    mpu_bus_t bus = {&board, mpu_xfer, mpu_delay, mpu_fast};
    mpu_cfg_t mcfg;
    mpu_cfg_default(&mcfg);
    board.sensors_found = mpu_array_init(&board.mpu, &bus, &mcfg, PN_MAX_SENSORS);
    if (board.sensors_found < PN_MAX_SENSORS) {
        gpio_set(GPIO_PORT_D, 14u);
    }
    sys_irq_enable(IRQ_EXTI15_10, 0u);

    static pn_port_t port;
    memset(&port, 0, sizeof port);
    port.ctx = &board;
    port.time_us = d_time_us;
    port.serial_write = d_serial_write;
    port.can_send = board.can.ok ? d_can_send : NULL;
    port.storage_read = d_storage_read;
    port.storage_write = d_storage_write;
    port.storage_erase = d_storage_erase;
    port.storage_slot_size = FLASH_SLOT_SIZE;
    port.sensors_read = d_sensors_read;
    port.sensor_info = d_sensor_info;
    port.request_reset = d_request_reset;
    port.build.version = PN_VERSION;
    port.build.git_hash = PN_GIT_HASH;
    port.build.build_id = "stm32-disco-" PN_GIT_HASH;
    port.build.target = "stm32-disco";

    app_cfg_t cfg;
    app_cfg_default(&cfg);
    cfg.unit_id = (uint32_t)PN_UNIT_ID;
    cfg.reset_cause = cause;
    if (app_init(&app, &port, &cfg) < 0) {
        pn_fault(0u);
    }
    uint8_t buf[256];
    uint64_t next_led = 0u;
    for (;;) {
        iwdg_kick();
        size_t n = usart_read(&board.usart, buf, sizeof buf);
        if (n > 0u) {
            app_on_serial_rx(&app, buf, n);
        }
        bxcan_frame_t f;
        int can_n = 0;
        while (can_n < 16 && bxcan_recv(&board.can, &f)) {
            app_on_can_rx(&app, f.id, f.ext, f.dlc, f.data);
            can_n++;
        }
        int busy = app_poll(&app) > 0 || n > 0u || can_n > 0;
        uint64_t now = sys_tick_us(&board.tick);
        if (now >= next_led) {
            GPIO_ODR(GPIO_PORT_D) ^= 1u << 12;
            next_led = now + 500000u;
        }
        if (!busy) {
            /* sleep until the next interrupt (SysTick, data-ready, USART, CAN); PRIMASK closes the race */
            uint32_t pm = sys_irq_save();
            if (board.usart.rx_head == board.usart.rx_tail &&
                !(mpu_array_present(&board.mpu) > 0u && mpu_array_ready(&board.mpu)) &&
                board.can.rx_head == board.can.rx_tail) {
                sys_wfi();
            }
            sys_irq_restore(pm);
        }
    }
}
