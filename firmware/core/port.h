/* port.h - the one interface between the portable navigation core and a port (twin, STM32 board, QEMU board).
 *
 * The core (firmware/core) includes no OS or HAL header. A port fills a `pn_port_t` with function pointers plus one
 * opaque context pointer, hands it to app_init() and then drives the core from its main loop:
 *
 *     static app_t app;                       // all core state lives here (no globals inside the core)
 *     pn_port_t port = { .ctx = &my_board, .time_us = my_time_us, .serial_write = my_uart_write, ... };
 *     app_cfg_t cfg; app_cfg_default(&cfg); cfg.unit_id = 3;
 *     app_init(&app, &port, &cfg);
 *     for (;;) {
 *         n = uart_read_nonblocking(buf, sizeof buf);   if (n) app_on_serial_rx(&app, buf, n);
 *         while (can_rx(&id, &ext, &dlc, data))          app_on_can_rx(&app, id, ext, dlc, data);
 *         app_poll(&app);                                // sensors (live), pending samples, outputs, health
 *         // sleep/WFI until the next event
 *     }
 *
 * Rules for the port:
 *  - Everything is single-threaded: call the app_* entry points from one context only (e.g. the main loop; an ISR
 *    may fill a ring buffer that the main loop drains into app_on_serial_rx()).
 *  - Received serial bytes and CAN frames are PUSHED into the core (app_on_serial_rx / app_on_can_rx); the core never
 *    blocks and never polls a device itself, except sensors_read() from app_poll() in live mode.
 *  - serial_write may accept fewer bytes than offered (returns the count); the core keeps the rest in its output
 *    queue and retries on the next app_poll(). Same for can_send returning 0 (busy).
 *  - Any function pointer marked OPTIONAL may be NULL: the core then reports the feature as absent (e.g. a command
 *    needing CAN on a port without CAN is NACKed, storage NULL = calibration cannot be saved).
 *  - Storage is two slots (A = 0, B = 1) of `storage_slot_size` bytes each (flash sectors on the board, one file on
 *    the twin). The core writes a whole record with a header, version and CRC; it never assumes a write is atomic:
 *    erase, write payload, write header last, so a half-written slot fails its CRC and the other slot is used.
 *
 * Time: time_us() is a monotonic microsecond counter (wraps at 2^64: never in practice). In REPLAY mode the core
 * takes its notion of time from the samples' timestamps instead, so identical input bytes give identical output bytes.
 */
#ifndef PYRANAV_PORT_H
#define PYRANAV_PORT_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define PN_MAX_SENSORS 4u   /* the pyramid has four faces */
#define PN_SLOT_A      0u
#define PN_SLOT_B      1u

/* Per-sensor status bits in pn_raw_sample_t.status[] (same meaning as the protocol's per-sensor status). */
#define PN_SENS_OK        0x00u
#define PN_SENS_MISSING   0x01u   /* no answer from the chip / not fitted */
#define PN_SENS_SATURATED 0x02u   /* at least one channel at full scale */
#define PN_SENS_STALE     0x04u   /* data not updated since the last read */

/* One four-sensor raw sample as a live port reads it: int16 counts in each SENSOR's own axes (the core applies
 * scale, calibration and mounting rotation). mag is valid only when mag_valid is non-zero (<= 100 Hz). */
typedef struct {
    uint64_t t_us;                          /* port time of the sample (time_us() clock) */
    uint8_t n_sensors;                      /* 1..PN_MAX_SENSORS */
    uint8_t mag_valid;
    uint8_t status[PN_MAX_SENSORS];         /* PN_SENS_* bits */
    int16_t acc[PN_MAX_SENSORS][3];
    int16_t gyr[PN_MAX_SENSORS][3];
    int16_t mag[PN_MAX_SENSORS][3];         /* already in the sensor's accel/gyro axes (AK8963 swap done by port) */
} pn_raw_sample_t;

/* Scaling of a live port's raw counts (SI per LSB) and its sample rate; the driver's per-sensor health for status.
 * A port that does not know the health leaves those arrays zero. */
typedef struct {
    float acc_lsb;     /* m/s^2 per count, e.g. 16 g full scale: 9.80665f * 16 / 32768 */
    float gyr_lsb;     /* rad/s per count */
    float mag_lsb;     /* uT per count (0.15 uT for the AK8963 at 16 bit) */
    uint16_t rate_hz;  /* accel/gyro sample rate */
    uint8_t n_sensors;
    uint8_t who_am_i[PN_MAX_SENSORS];  /* what each sensor answered at bring-up (0 = not probed) */
    uint8_t state[PN_MAX_SENSORS];     /* the driver's state per sensor (protocol sensor_status flags) */
    uint8_t seen[PN_MAX_SENSORS];      /* every sensor_status flag raised since bring-up (latched) */
} pn_sensor_info_t;

/* Link counters a port keeps about its own endpoints (reported in status). */
typedef struct {
    uint32_t refused_clients;   /* clients refused (e.g. twin: CAN bus full, socketcand handshake refused) */
    uint32_t can_parse_errors;  /* socketcand elements that could not be parsed */
} pn_link_stats_t;

/* Build identification reported by the "get version" command. Strings are NUL-terminated, static storage. */
typedef struct {
    const char *version;     /* e.g. "0.1.0" */
    const char *git_hash;    /* short hash, "-dirty" suffix allowed */
    const char *build_id;    /* unique per build, e.g. "twin-20260101T120000" */
    const char *target;      /* "twin", "stm32-disco", "stm32-qemu" */
} pn_build_info_t;

typedef struct pn_port {
    void *ctx;  /* passed back as the first argument of every function below */

    /* Monotonic time in microseconds. REQUIRED. */
    uint64_t (*time_us)(void *ctx);

    /* Serial: queue bytes for sending; returns the number accepted (0..n, never blocks). REQUIRED. */
    size_t (*serial_write)(void *ctx, const uint8_t *buf, size_t n);

    /* CAN (classic, dlc 0..8): send one frame; extended != 0 for 29-bit ids. Returns 1 sent/queued, 0 busy
     * (core retries later), < 0 error (counted). OPTIONAL (NULL = no CAN). */
    int (*can_send)(void *ctx, uint32_t id, int extended, uint8_t dlc, const uint8_t *data);

    /* Storage, two slots of storage_slot_size bytes. Return 0 on success, < 0 on error. read/write at byte offset
     * inside the slot; erase sets the slot to 0xFF. OPTIONAL as a group (all NULL = no persistent storage). */
    int (*storage_read)(void *ctx, unsigned slot, uint32_t offset, uint8_t *buf, size_t n);
    int (*storage_write)(void *ctx, unsigned slot, uint32_t offset, const uint8_t *buf, size_t n);
    int (*storage_erase)(void *ctx, unsigned slot);
    uint32_t storage_slot_size;

    /* Sensors for LIVE mode: read one new sample if available. Returns 1 = *out filled, 0 = nothing new yet,
     * < 0 = no sensors on this port (replay-only ports such as the twin and the QEMU board). OPTIONAL (NULL = none).
     * sensor_info describes the counts' scaling; OPTIONAL, required when sensors_read is set. */
    int (*sensors_read)(void *ctx, pn_raw_sample_t *out);
    int (*sensor_info)(void *ctx, pn_sensor_info_t *out);

    /* Reset request from the "reset" command, called after the ACK has been queued AND flushed through
     * serial_write. The board resets the MCU; the twin re-runs app_init(). OPTIONAL (NULL = core re-inits itself). */
    void (*request_reset)(void *ctx);

    /* The port's link counters, read when a status is built. OPTIONAL (NULL = zeros). */
    void (*link_stats)(void *ctx, pn_link_stats_t *out);

    pn_build_info_t build;
} pn_port_t;

/* ---- Entry points of the core (implemented in app.c; app_t and app_cfg_t are defined in app.h) ---- */
struct app;
struct app_cfg;

/* Initialise all core state: loads the calibration from storage (newest valid A/B slot, else defaults), mode IDLE.
 * Returns 0, or < 0 if the port lacks a REQUIRED function. `port` must outlive `app`. */
int app_init(struct app *app, const pn_port_t *port, const struct app_cfg *cfg);

/* Push received serial bytes (any chunking; frames are COBS-delimited by 0x00). Never blocks; complete frames are
 * handled at once (commands answered, replay samples run through the navigation). */
void app_on_serial_rx(struct app *app, const uint8_t *buf, size_t n);

/* A serial session started or ended (a TCP client connected or went away, the port reopened the line): the
 * parser drops a partial frame and an open calibration upload is abandoned (both counted in status). Ports that
 * cannot see sessions (a UART, a pty) rely on the core's resync timeout (link_resync_ms) instead. */
void app_on_serial_session(struct app *app);

/* Push one received CAN frame. */
void app_on_can_rx(struct app *app, uint32_t id, int extended, uint8_t dlc, const uint8_t *data);

/* Do pending work: in LIVE mode read sensors (at most 16 samples per call) and run the navigation on them; credit
 * a replay stream when no input arrived since the previous call; periodic status; flush output queues.
 * Returns the number of live samples processed. Replay samples are processed as they arrive, inside
 * app_on_serial_rx / app_on_can_rx. Call it every main-loop turn. */
int app_poll(struct app *app);

#ifdef __cplusplus
}
#endif
#endif /* PYRANAV_PORT_H */
