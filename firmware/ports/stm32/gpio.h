/* gpio.h - pin set-up helpers (RM0090 section 8). The caller enables the port clock in RCC_AHB1ENR first. */
#ifndef PN_STM32_GPIO_H
#define PN_STM32_GPIO_H

#include <stdint.h>

#include "regs.h"

static inline void gpio_mode(uint32_t port, uint32_t pin, uint32_t mode)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2u * pin))) | (mode << (2u * pin));
}
static inline void gpio_pull(uint32_t port, uint32_t pin, uint32_t pull)
{
    GPIO_PUPDR(port) = (GPIO_PUPDR(port) & ~(3u << (2u * pin))) | (pull << (2u * pin));
}
static inline void gpio_speed_high(uint32_t port, uint32_t pin) { GPIO_OSPEEDR(port) |= 2u << (2u * pin); }
/* Alternate function `af` (0..15) on the pin, push-pull, high speed. */
static inline void gpio_af(uint32_t port, uint32_t pin, uint32_t af)
{
    uint32_t i = pin >> 3, sh = (pin & 7u) * 4u;
    GPIO_AFR(port, i) = (GPIO_AFR(port, i) & ~(0xFu << sh)) | (af << sh);
    gpio_speed_high(port, pin);
    gpio_mode(port, pin, GPIO_MODE_AF);
}
static inline void gpio_set(uint32_t port, uint32_t pin) { GPIO_BSRR(port) = 1u << pin; }
static inline void gpio_clear(uint32_t port, uint32_t pin) { GPIO_BSRR(port) = 1u << (pin + 16u); }
static inline uint32_t gpio_read(uint32_t port, uint32_t pin) { return (GPIO_IDR(port) >> pin) & 1u; }

#endif
