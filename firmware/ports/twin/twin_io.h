/* twin_io.h - host-side I/O of the twin: byte buffers, serial endpoint (pty or TCP), socketcand server, storage file.
 * Everything here is POSIX; the core never sees it (it only gets the pn_port_t function pointers). */
#ifndef PYRANAV_TWIN_IO_H
#define PYRANAV_TWIN_IO_H

#include <stddef.h>
#include <stdint.h>

/* Growable-free byte FIFO with a fixed capacity (the twin's send buffers). */
typedef struct {
    uint8_t *buf;
    size_t cap, head, len;   /* data lives at buf[head .. head+len) (linear: compacted on demand) */
} tw_fifo_t;

int tw_fifo_init(tw_fifo_t *f, size_t cap);
void tw_fifo_free(tw_fifo_t *f);
size_t tw_fifo_put(tw_fifo_t *f, const uint8_t *p, size_t n); /* returns bytes stored (all or none) */
/* Write as much as the non-blocking fd takes. Returns 0 ok / would block, -1 on a hard error (peer gone). */
int tw_fifo_flush(tw_fifo_t *f, int fd);

/* A non-blocking TCP listener on 127.0.0.1:port (0 = ephemeral; the port bound in *bound): the fd, or -1 with err.
 * Loopback only: the bench is on this machine. Serial, CAN and the simulated unit's control channel use it. */
int tw_listen_tcp(uint16_t port, uint16_t *bound, char *err, size_t errlen);

/* ---- serial endpoint ---- */
typedef enum { TW_SER_NONE = 0, TW_SER_PTY, TW_SER_TCP } tw_ser_kind_t;

typedef struct {
    tw_ser_kind_t kind;
    int master_fd;    /* pty master (PTY) */
    int slave_fd;     /* kept open so the master never sees HUP when the client closes (PTY) */
    int listen_fd;    /* TCP listener */
    int client_fd;    /* TCP connected client, -1 when none */
    uint16_t port;    /* TCP bound port */
    char pty_name[128];
    tw_fifo_t tx;
} tw_serial_t;

int tw_serial_open_pty(tw_serial_t *s, size_t txcap, char *err, size_t errlen);
int tw_serial_open_tcp(tw_serial_t *s, uint16_t port, size_t txcap, char *err, size_t errlen);
void tw_serial_close(tw_serial_t *s);
int tw_serial_data_fd(const tw_serial_t *s); /* fd that carries bytes now (-1 if TCP without a client) */

/* ---- socketcand server (text protocol over TCP, see ../shared/NOTES-platform.md) ---- */
#define TW_CAN_MAX_CLIENTS 4
#define TW_CAN_LINE_MAX    256

typedef enum { TW_CAN_HELLO = 0, TW_CAN_OPEN, TW_CAN_RAW } tw_can_state_t;

typedef struct {
    int fd;                       /* -1 = free */
    tw_can_state_t state;
    char line[TW_CAN_LINE_MAX];   /* partial "< ... >" element */
    size_t line_len;
    int in_elem;
    tw_fifo_t tx;
} tw_can_client_t;

typedef struct {
    int listen_fd;
    uint16_t port;
    char channel[32];
    tw_can_client_t cl[TW_CAN_MAX_CLIENTS];
    uint64_t rx_frames, tx_frames, parse_errors, dropped;
    uint64_t refused;             /* clients refused: bus full, or a handshake for another bus */
} tw_can_t;

/* Callback for a frame a client sent (< send ... >). */
typedef void (*tw_can_rx_fn)(void *user, uint32_t id, int ext, uint8_t dlc, const uint8_t *data);

int tw_can_open(tw_can_t *c, uint16_t port, const char *channel, char *err, size_t errlen);
void tw_can_close(tw_can_t *c);
void tw_can_accept(tw_can_t *c);
/* Read what client i has; frames are handed to rx and forwarded to the other raw clients (bus semantics).
 * Returns -1 when the client went away (it is then closed). */
int tw_can_read(tw_can_t *c, int i, tw_can_rx_fn rx, void *user);
/* Queue one frame to every client in raw mode; t_us is the frame timestamp. Returns 1 queued, 0 no room. */
int tw_can_broadcast(tw_can_t *c, int except, uint32_t id, int ext, uint8_t dlc, const uint8_t *data, uint64_t t_us);
/* Parse one socketcand element body ("send 123 3 a b c"); returns 0 ok, -1 malformed. Exposed for tests. */
int tw_can_parse_send(const char *body, uint32_t *id, int *ext, uint8_t *dlc, uint8_t data[8]);

/* ---- storage file: two slots back to back, created filled with 0xFF ---- */
typedef struct {
    int fd;
    uint32_t slot_size;
} tw_storage_t;

int tw_storage_open(tw_storage_t *st, const char *path, uint32_t slot_size, char *err, size_t errlen);
void tw_storage_close(tw_storage_t *st);
int tw_storage_read(void *ctx, unsigned slot, uint32_t off, uint8_t *buf, size_t n);
int tw_storage_write(void *ctx, unsigned slot, uint32_t off, const uint8_t *buf, size_t n);
int tw_storage_erase(void *ctx, unsigned slot);

#endif
