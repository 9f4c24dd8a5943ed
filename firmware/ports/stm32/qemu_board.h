/* qemu_board.h - the emulated board (QEMU 7.2 netduinoplus2, STM32F405): USART1 on the link, SysTick time base,
 * RAM-backed calibration slots. QEMU stubs RCC, GPIO, flash, DMA, CAN and I2C (reads 0), so nothing here waits on
 * any of their status bits. */
#ifndef PN_STM32_QEMU_BOARD_H
#define PN_STM32_QEMU_BOARD_H

#include <stddef.h>
#include <stdint.h>

#include "stm32_sys.h"
#include "usart.h"

#ifndef PN_GIT_HASH
#define PN_GIT_HASH "unknown"
#endif

#define QEMU_CORE_HZ   168000000u   /* netduinoplus2 SYSCLK; the USART ignores BRR, the SysTick uses this clock */
#define QEMU_SLOT_SIZE 4096u      /* RAM "flash" slot size: enough for a calibration record */

/* Calibration slots A/B in a RAM section that start-up does not zero (.noinit): they keep their contents across
 * a software reset (the `reset` command), like flash would, and are lost when QEMU exits. */
#define QEMU_STORE_MAGIC 0x51534C54u
typedef struct {
    uint32_t magic;
    uint32_t resets;                  /* software resets since QEMU started (reset cause for hello) */
    uint8_t slot[2][QEMU_SLOT_SIZE];
} qemu_store_t;

typedef struct {
    usart_t usart;
    sys_tick_t tick;
    qemu_store_t *store;              /* points into .noinit */
} qemu_board_t;

void qemu_board_init(qemu_board_t *b);
/* Blocking write used only for the boot banner and fault messages (TXE is always set in QEMU). */
void qemu_board_write_all(qemu_board_t *b, const uint8_t *buf, size_t n);
/* Sleep until the next interrupt unless received bytes are already waiting (no lost wake-up). */
void qemu_board_idle(qemu_board_t *b);

#endif /* PN_STM32_QEMU_BOARD_H */
