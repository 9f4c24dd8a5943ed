/* twin_sim.h - the twin's simulated unit (`pyranav-twin --sim tcp:PORT`): four MPU-9250s with their AK8963s as
 * register-level fakes (firmware/drivers/fake_mpu9250.c) behind the REAL driver (firmware/drivers/mpu9250.c), over
 * the driver's SPI bus and data-ready interface like the STM32-Discovery's SPI2 and EXTI lines. The port's
 * sensors_read() is the driver's mpu_array_poll(), so every LIVE session of the twin runs the driver at 1 kHz.
 *
 * The bench (bench/unit: the unit's seeded error model, its motion) computes each chip's register values and
 * streams them over a control channel: one TCP client on 127.0.0.1, bench -> twin (a QUERY is answered with text
 * lines). It is the simulated physics, not part of the board image: the board's links stay serial and CAN.
 *
 * Messages: u8 type, u16 payload length (little-endian), payload (little-endian):
 *   CLOCK  0x01  u8 mode: 0 realtime (the unit's clock follows the wall clock; samples are played at their pace,
 *                queued up to TW_SIM_QUEUE ahead; when none is queued the chips sample on with the last input),
 *                1 lockstep (the unit's clock advances only by the samples' dt: as fast as the host drains the
 *                twin's output, deterministic). A client that goes away leaves realtime.
 *   CHIP   0x02  u8 chip, u8 present, u8 who_am_i, u8 mag_present, u8 asa[3]: the chip's identity (at POWER)
 *   POWER  0x03  -: power cycle: the chips to their reset state, the driver's bring-up, the core re-initialised
 *   FAULT  0x04  u8 chip, u8 kind, u8 value: kind 1 WHO_AM_I answer (seen at the next bring-up: POWER or the
 *                reset command), 2 data-ready (0 ok, 1 INT line dead, 2 sampling stopped), 3 frozen data registers
 *                (1 on / 0 off), 4 AK8963 overflow HOFL (1 / 0), 5 chip absent (1 / 0)
 *   SAMPLE 0x10  u16 dt_us, u8 fs (accel_fs | gyro_fs << 4: the full scales of the counts), u8 n, then n x
 *                {u8 flags (bit 0: mag valid), i16 acc[3], i16 temp, i16 gyr[3], i16 mag[3] (AK8963 HX HY HZ)}:
 *                the physics of chip 0..n-1 over the next dt_us of unit time
 *   QUERY  0x20  u8 what: 0 statistics, 1 + chip: that chip's register write log; answered in order (a barrier
 *                in lockstep) with text lines ending in "END\n". */
#ifndef PYRANAV_TWIN_SIM_H
#define PYRANAV_TWIN_SIM_H

#include <stddef.h>
#include <stdint.h>

#include "fake_mpu9250.h"
#include "mpu9250.h"

#define TW_SIM_QUEUE   4096u
#define TW_SIM_MSG_MAX 96u
#define TW_SIM_RX      8192u

enum {
    TW_SIM_CLOCK = 0x01,
    TW_SIM_CHIP = 0x02,
    TW_SIM_POWER = 0x03,
    TW_SIM_FAULT = 0x04,
    TW_SIM_SAMPLE = 0x10,
    TW_SIM_QUERY = 0x20
};
enum { TW_FAULT_WHO_AM_I = 1, TW_FAULT_DRDY = 2, TW_FAULT_FREEZE = 3, TW_FAULT_HOFL = 4, TW_FAULT_ABSENT = 5 };

typedef struct {
    uint8_t type, len;
    uint8_t p[TW_SIM_MSG_MAX];
} tw_sim_msg_t;

/* What the simulated unit asks of the twin while it plays messages. */
typedef struct {
    void *user;
    int (*may_run)(void *user);          /* lockstep: 0 = the host has not drained the output yet, wait */
    void (*after_tick)(void *user);      /* one sample period passed: the core polls its sensors, outputs flush */
    void (*power)(void *user);           /* POWER: re-initialise the core (the sensors are already up) */
    void (*reply)(void *user, const char *text, size_t n);   /* QUERY answers */
} tw_sim_hooks_t;

typedef struct {
    fake_bus_t fb;
    mpu_array_t arr;
    mpu_cfg_t cfg;
    unsigned n_chips;                /* sensors fitted (--sensors): the chip selects the driver brings up */
    int lockstep;
    uint64_t wall0, u0;              /* realtime: unit time u0 at wall time wall0 */
    uint8_t rx[TW_SIM_RX];
    size_t rx_len;                   /* bytes of a partial message */
    tw_sim_msg_t q[TW_SIM_QUEUE];
    unsigned q_head, q_len;
    int in_seg;                      /* a SAMPLE's interval is being played */
    uint64_t seg_end, last_end;      /* its end (unit time), the end of the previous one */
    uint64_t applied, late, late_us, powers, queries, bad;
    /* endpoint (twin only; tests use tw_sim_feed directly) */
    int listen_fd, client_fd;
    uint16_t port;
    uint64_t clients;
} tw_sim_t;

/* The fake chips (healthy, at rest; chips >= n_chips absent) and the driver's bring-up of n_chips sensors. */
void tw_sim_init(tw_sim_t *s, unsigned n_chips, uint64_t wall_us);
/* The driver's bring-up again (the reset command: the MCU restarts, the chips keep their state). */
void tw_sim_boot(tw_sim_t *s, uint64_t wall_us);
/* The unit's clock (the port's time_us). */
uint64_t tw_sim_now(const tw_sim_t *s);
/* Control-channel bytes in any chunking: complete messages are queued. Returns 0, or -1 on a malformed message
 * (unknown type, bad length: the caller drops the client). */
int tw_sim_feed(tw_sim_t *s, const uint8_t *buf, size_t n);
/* Room for more input (the queue and the partial-message buffer): read the socket only then (backpressure). */
int tw_sim_want_input(const tw_sim_t *s);
/* Play what is due: messages in order, each SAMPLE's interval in steps of at most one sample period (after_tick
 * after each). Returns the unit time of the next event the caller should wake up for (UINT64_MAX: none). */
uint64_t tw_sim_step(tw_sim_t *s, uint64_t wall_us, const tw_sim_hooks_t *h);
/* Clock mode changes (also when the client goes away: realtime from the current unit time). */
void tw_sim_set_clock(tw_sim_t *s, int lockstep, uint64_t wall_us);
/* Wall time at which the unit reaches unit time u in realtime mode. */
uint64_t tw_sim_wall_at(const tw_sim_t *s, uint64_t u);

/* The control-channel endpoint: listen on 127.0.0.1:port (0 = ephemeral). Returns 0 or -1 with err. */
int tw_sim_listen(tw_sim_t *s, uint16_t port, char *err, size_t errlen);
void tw_sim_accept(tw_sim_t *s, uint64_t wall_us);
/* Read the client's bytes into the queue; the client is dropped on EOF or a malformed message. */
void tw_sim_read(tw_sim_t *s, uint64_t wall_us);
void tw_sim_close(tw_sim_t *s);

#endif
