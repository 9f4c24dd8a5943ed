/* CAN mapping of the pyranav protocol (classic CAN, 11-bit ids, <= 8 data bytes), table-driven from
 * proto_can_gen.c, which is generated from protocols/messages.yaml together with protocols/pyranav.dbc.
 * Works on serial payload bytes, so the typed structs of proto_gen.h serve both links:
 *   proto_pack_imu_sample(&s, payload); n = proto_can_encode(PROTO_MSG_IMU_SAMPLE, seq, t_us, payload, len, fr, 16);
 *   rx: rc = proto_can_asm_feed(&asm, &frame, &out); if (rc == 1) proto_msg_unpack(out.type, out.payload, ...). */
#ifndef PROTO_CAN_H
#define PROTO_CAN_H

#include <stddef.h>
#include <stdint.h>

#include "proto_can_gen.h"
#include "proto_frame.h"
#include "proto_gen.h"

/* A classic CAN data frame with an 11-bit id. Ports drop extended-id and remote frames before the assembler
 * (the protocol uses neither); dlc > 8 is rejected as PROTO_ERR_CAN_BAD_DLC. */
typedef struct {
    uint16_t id;
    uint8_t dlc;
    uint8_t data[8];
} proto_can_frame_t;

typedef struct {
    uint8_t can_off, can_type, src, fld_type;
    uint16_t fld_off, stride;
    float scale;              /* 0: integer copy; else raw = round_half_away(value / scale), saturated */
} proto_can_sig_t;

typedef struct {
    uint16_t id;
    uint8_t n_inst, commit, optional, dlc, group, bit_base, sig_first, sig_count;
    uint16_t missing_off, missing_stride;
    uint8_t missing_value;
} proto_can_frame_desc_t;

typedef struct {
    uint8_t msg_type;
    uint16_t payload_len;
    uint8_t key_is_seq;       /* 1: group key = header seq; 0: the u32 field carried by the commit frame */
    uint8_t frame_first, frame_count;
    uint32_t required_mask;
} proto_can_group_desc_t;

typedef struct {
    uint16_t id;
    uint8_t n_types;
    uint8_t types[16];
} proto_can_tunnel_desc_t;

extern const proto_can_sig_t proto_can_sigs[PROTO_CAN_N_SIGS];
extern const proto_can_frame_desc_t proto_can_frames[PROTO_CAN_N_FRAMES];
extern const proto_can_group_desc_t proto_can_groups[PROTO_CAN_N_GROUPS];
extern const proto_can_tunnel_desc_t proto_can_tunnels[PROTO_CAN_N_TUNNELS];

/* Frames for one message (payload = serial payload bytes). Returns the number of frames written (commit frame
 * last), or -PROTO_ERR_UNKNOWN_TYPE (type has no CAN mapping), -PROTO_ERR_BAD_LENGTH, -PROTO_ERR_OVERSIZE (cap).
 * Optional per-sensor frames are skipped for sensors whose status has the `missing` flag. */
int proto_can_encode(uint8_t type, uint32_t seq, uint32_t t_us, const uint8_t *payload, size_t len,
                     proto_can_frame_t *out, size_t cap);

/* Reassembler: one slot per group, so interleaved imu/mag/nav frames do not disturb each other. */
typedef struct {
    uint8_t payload[PROTO_CAN_N_GROUPS][PROTO_CAN_MAX_GROUP_PAYLOAD];
    uint32_t have[PROTO_CAN_N_GROUPS];
    uint8_t seq8[PROTO_CAN_N_GROUPS];
    uint8_t active[PROTO_CAN_N_GROUPS];
} proto_can_asm_t;

void proto_can_asm_init(proto_can_asm_t *a);
/* Returns 1 when *out holds a complete message (type, seq, t_us, payload), 0 when more frames are needed,
 * -PROTO_ERR_CAN_UNKNOWN_ID / CAN_BAD_DLC / UNKNOWN_TYPE (tunnel) / CAN_INCOMPLETE (commit with required frames
 * missing, or a partial group abandoned because frames of a newer seq8 arrived). Tunnel frames: seq = seq8,
 * t_us = 0. Groups keyed by a field (nav_solution: sample_seq) report that key as seq. */
int proto_can_asm_feed(proto_can_asm_t *a, const proto_can_frame_t *f, proto_frame_t *out);

#endif
