/* qemu_echo.c - bring-up and link-measurement image for QEMU's netduinoplus2: prints a boot banner on USART1 and
 * echoes every received byte. The bench uses it to measure the emulated USART's input throughput
 * (tests/test_qemu_serial.py, docs/stm32.md). */
#include <stdint.h>

#include "../qemu_board.h"

static qemu_board_t board;

void USART1_IRQHandler(void) { usart_isr(&board.usart); }
void SysTick_Handler(void) { sys_tick_isr(&board.tick); }

int main(void)
{
    qemu_board_init(&board);
    static const char banner[] = "pyranav stm32-qemu echo " PN_GIT_HASH "\r\n";
    qemu_board_write_all(&board, (const uint8_t *)banner, sizeof banner - 1u);
    uint8_t buf[256];
    for (;;) {
        size_t n = usart_read(&board.usart, buf, sizeof buf);
        size_t done = 0u;
        while (done < n) {
            done += usart_write(&board.usart, buf + done, n - done);
        }
        qemu_board_idle(&board);
    }
}
