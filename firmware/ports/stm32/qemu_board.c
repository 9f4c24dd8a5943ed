/* qemu_board.c - board bring-up for QEMU's netduinoplus2 (see qemu_board.h). */
#include "qemu_board.h"

#include <string.h>

#include "regs.h"

void qemu_board_init(qemu_board_t *b)
{
    /* Clock enables and pin muxing as on a real F405 (PA9 TX / PA10 RX, AF7); QEMU ignores them, so nothing
     * afterwards depends on reading them back. */
    RCC_AHB1ENR |= RCC_AHB1ENR_GPIO(GPIO_PORT_A);
    RCC_APB2ENR |= RCC_APB2ENR_USART1;
    GPIO_MODER(GPIO_PORT_A) = (GPIO_MODER(GPIO_PORT_A) & ~(0xFu << 18)) | (0xAu << 18);
    GPIO_AFR(GPIO_PORT_A, 1) = (GPIO_AFR(GPIO_PORT_A, 1) & ~0xFF0u) | (7u << 4) | (7u << 8);
    static qemu_store_t store __attribute__((section(".noinit")));
    b->store = &store;
    if (store.magic != QEMU_STORE_MAGIC) { /* first boot: erased flash */
        memset(&store, 0xFF, sizeof store);
        store.magic = QEMU_STORE_MAGIC;
        store.resets = 0u;
    }
    usart_init(&b->usart, USART1_BASE, usart_brr(QEMU_CORE_HZ / 2u, 921600u), 1);
    sys_tick_start(&b->tick, QEMU_CORE_HZ);
    sys_irq_enable(IRQ_USART1, 1u);
    sys_irq_enable_all();
}

void qemu_board_write_all(qemu_board_t *b, const uint8_t *buf, size_t n)
{
    size_t done = 0u;
    while (done < n) {
        done += usart_write(&b->usart, buf + done, n - done);
    }
}

void qemu_board_idle(qemu_board_t *b)
{
    uint32_t pm = sys_irq_save();
    if (b->usart.rx_head == b->usart.rx_tail) {
        sys_wfi(); /* wakes on a pending interrupt even with PRIMASK set; the ISR runs after restore */
    }
    sys_irq_restore(pm);
}
