/* Serial framing of the pyranav protocol: COBS(header | payload | CRC-16/CCITT-FALSE) 0x00.
 * Header = type u8, seq u32, t_us u32 (little-endian). Definition: protocols/messages.yaml.
 * No malloc, no globals beyond const tables; the parser keeps all state in proto_parser_t. */
#ifndef PROTO_FRAME_H
#define PROTO_FRAME_H

#include <stddef.h>
#include <stdint.h>

#include "proto_gen.h"

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF): proto_crc16(p, n) == proto_crc16_update(0xFFFF, p, n) */
uint16_t proto_crc16(const uint8_t *data, size_t len);
uint16_t proto_crc16_update(uint16_t crc, const uint8_t *data, size_t len);
/* CRC-32 (IEEE 802.3, reflected, as zlib.crc32), used by the calibration blob and upload */
uint32_t proto_crc32(const uint8_t *data, size_t len);
uint32_t proto_crc32_update(uint32_t crc, const uint8_t *data, size_t len);   /* start with 0 */

/* COBS encode n bytes into out (no delimiter). Returns encoded length, or 0 if cap is too small. */
size_t proto_cobs_encode(const uint8_t *in, size_t n, uint8_t *out, size_t cap);
/* COBS decode (input without delimiter, must contain no 0x00). Returns PROTO_OK with *out_len set,
 * PROTO_ERR_COBS on an invalid encoding, PROTO_ERR_OVERSIZE if the result exceeds cap. Never reads past in[n-1]. */
int proto_cobs_decode(const uint8_t *in, size_t n, uint8_t *out, size_t cap, size_t *out_len);

/* One complete frame (COBS + trailing 0x00) into out. Returns its length, or 0 if payload_len >
 * PROTO_MAX_PAYLOAD or cap is too small. cap >= PROTO_MAX_ENCODED_FRAME + 1 always suffices. */
size_t proto_frame_encode(uint8_t type, uint32_t seq, uint32_t t_us, const uint8_t *payload, size_t payload_len,
                          uint8_t *out, size_t cap);
/* Pack a message struct and frame it in one go (0 on unknown type / small cap). */
size_t proto_frame_encode_msg(const proto_msg_t *m, uint32_t seq, uint32_t t_us, uint8_t *out, size_t cap);

/* A decoded frame: header fields and a copy of the payload (valid until the next feed). */
typedef struct {
    uint8_t type;
    uint32_t seq;
    uint32_t t_us;
    uint16_t payload_len;
    uint8_t payload[PROTO_MAX_PAYLOAD];
} proto_frame_t;

/* Validate a decoded (un-COBSed) frame body of len bytes: header + payload + CRC. Fills *f.
 * Returns PROTO_OK or PROTO_ERR_TRUNCATED / BAD_CRC / UNKNOWN_TYPE / BAD_LENGTH (checked in that order). */
int proto_frame_check(const uint8_t *body, size_t len, proto_frame_t *f);

/* Streaming parser: feed bytes one at a time (UART ISR or a buffer loop). Fixed buffer, resyncs at 0x00. */
typedef struct {
    uint8_t buf[PROTO_MAX_ENCODED_FRAME];
    uint8_t body[PROTO_MAX_RAW_FRAME];
    uint16_t len;
    uint8_t overflow;       /* bytes were dropped since the last delimiter: frame is `oversize` */
    uint32_t n_ok;
    uint32_t n_err[PROTO_ERR_COUNT];
} proto_parser_t;

void proto_parser_init(proto_parser_t *p);
/* Returns 0: need more bytes; 1: *f holds a valid frame; -code: a malformed frame ended at this 0x00
 * (code = PROTO_ERR_*). Empty frames (consecutive 0x00) return 0. */
int proto_parser_feed(proto_parser_t *p, uint8_t byte, proto_frame_t *f);
/* The same as feeding buf[0..] one byte at a time, up to and including the first 0x00 (or all n bytes if there is
 * none): *used = bytes consumed, the return value is that of the last byte's proto_parser_feed. One call per frame
 * instead of one per byte (the collect loop is ~5 instructions a byte). */
int proto_parser_feed_buf(proto_parser_t *p, const uint8_t *buf, size_t n, size_t *used, proto_frame_t *f);

#endif
