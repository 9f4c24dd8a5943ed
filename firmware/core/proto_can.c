#include "proto_can.h"

#include <string.h>

static uint32_t rd_le(const uint8_t *p, unsigned n)
{
    uint32_t v = 0;
    for (unsigned i = 0; i < n; i++) {
        v |= (uint32_t)p[i] << (8u * i);
    }
    return v;
}

static void wr_le(uint8_t *p, unsigned n, uint32_t v)
{
    for (unsigned i = 0; i < n; i++) {
        p[i] = (uint8_t)(v >> (8u * i));
    }
}

static unsigned can_bytes(uint8_t t)
{
    switch (t) {
    case PROTO_CAN_T_U8:
    case PROTO_CAN_T_I8: return 1;
    case PROTO_CAN_T_U16:
    case PROTO_CAN_T_I16: return 2;
    case PROTO_CAN_T_U24:
    case PROTO_CAN_T_I24: return 3;
    default: return 4;
    }
}

static int can_signed(uint8_t t)
{
    return t == PROTO_CAN_T_I8 || t == PROTO_CAN_T_I16 || t == PROTO_CAN_T_I24 || t == PROTO_CAN_T_I32 ||
           t == PROTO_CAN_T_F32;
}

static unsigned fld_bytes(uint8_t t)
{
    switch (t) {
    case PROTO_FT_U8:
    case PROTO_FT_I8:
    case PROTO_FT_CHAR: return 1;
    case PROTO_FT_U16:
    case PROTO_FT_I16: return 2;
    default: return 4;
    }
}

/* f32 -> integer signal (<= 24 bits): value / scale (scale is a power of two, so exact), saturate,
 * round half away from zero. NaN -> 0. protocols/can.py does the same in float32. */
static uint32_t quantise(float v, float scale, uint8_t ct)
{
    unsigned bits = 8u * can_bytes(ct);
    int32_t ihi = can_signed(ct) ? (int32_t)((1L << (bits - 1u)) - 1L) : (int32_t)((1L << bits) - 1L);
    int32_t ilo = can_signed(ct) ? -(int32_t)(1L << (bits - 1u)) : 0;
    float q = v / scale;
    if (!(q == q)) {
        return 0u;
    }
    if (q >= (float)ihi) {
        return (uint32_t)ihi;
    }
    if (q <= (float)ilo) {
        return (uint32_t)ilo;
    }
    int32_t r = (q >= 0.0f) ? (int32_t)(q + 0.5f) : -(int32_t)(-q + 0.5f);
    if (r > ihi) {
        r = ihi;
    }
    if (r < ilo) {
        r = ilo;
    }
    return (uint32_t)r;
}

static int32_t sign_extend(uint32_t v, unsigned bytes)
{
    unsigned sh = 32u - 8u * bytes;
    return (int32_t)(v << sh) >> sh;
}

int proto_can_encode(uint8_t type, uint32_t seq, uint32_t t_us, const uint8_t *payload, size_t len,
                     proto_can_frame_t *out, size_t cap)
{
    for (size_t t = 0; t < PROTO_CAN_N_TUNNELS; t++) {
        const proto_can_tunnel_desc_t *tu = &proto_can_tunnels[t];
        for (size_t k = 0; k < tu->n_types; k++) {
            if (tu->types[k] != type) {
                continue;
            }
            if ((int)len != proto_payload_len(type)) {
                return -PROTO_ERR_BAD_LENGTH;
            }
            if (cap < 1) {
                return -PROTO_ERR_OVERSIZE;
            }
            memset(out, 0, sizeof *out);
            out->id = tu->id;
            out->dlc = 8;
            out->data[0] = type;
            out->data[1] = (uint8_t)seq;
            if (len) {
                memcpy(out->data + 2, payload, len);
            }
            return 1;
        }
    }
    for (size_t g = 0; g < PROTO_CAN_N_GROUPS; g++) {
        const proto_can_group_desc_t *gd = &proto_can_groups[g];
        if (gd->msg_type != type) {
            continue;
        }
        if (len != gd->payload_len) {
            return -PROTO_ERR_BAD_LENGTH;
        }
        uint32_t key = seq;
        size_t n = 0;
        /* the key comes from the commit frame's u32 field when the group is not keyed by header seq */
        if (!gd->key_is_seq) {
            const proto_can_frame_desc_t *cf = &proto_can_frames[gd->frame_first + gd->frame_count - 1u];
            for (size_t s = 0; s < cf->sig_count; s++) {
                const proto_can_sig_t *sg = &proto_can_sigs[cf->sig_first + s];
                if (sg->src == PROTO_CAN_SRC_FIELD && sg->fld_type == PROTO_FT_U32) {
                    key = rd_le(payload + sg->fld_off, 4);
                    break;
                }
            }
        }
        for (size_t fi = 0; fi < gd->frame_count; fi++) {
            const proto_can_frame_desc_t *fd = &proto_can_frames[gd->frame_first + fi];
            for (unsigned inst = 0; inst < fd->n_inst; inst++) {
                if (fd->optional && (payload[fd->missing_off + fd->missing_stride * inst] & fd->missing_value)) {
                    continue;
                }
                if (n >= cap) {
                    return -PROTO_ERR_OVERSIZE;
                }
                proto_can_frame_t *o = &out[n++];
                memset(o, 0, sizeof *o);
                o->id = (uint16_t)(fd->id + inst);
                o->dlc = 8;
                for (size_t s = 0; s < fd->sig_count; s++) {
                    const proto_can_sig_t *sg = &proto_can_sigs[fd->sig_first + s];
                    unsigned cb = can_bytes(sg->can_type);
                    uint32_t raw;
                    if (sg->src == PROTO_CAN_SRC_SEQ) {
                        raw = seq;
                    } else if (sg->src == PROTO_CAN_SRC_SEQ8) {
                        raw = key & 0xFFu;
                    } else if (sg->src == PROTO_CAN_SRC_T_US) {
                        raw = t_us;
                    } else {
                        const uint8_t *fp = payload + sg->fld_off + (size_t)sg->stride * inst;
                        if (sg->scale != 0.0f) {
                            uint32_t u = rd_le(fp, 4);
                            float v;
                            memcpy(&v, &u, 4);
                            raw = quantise(v, sg->scale, sg->can_type);
                        } else {
                            raw = rd_le(fp, fld_bytes(sg->fld_type));
                        }
                    }
                    wr_le(o->data + sg->can_off, cb, raw);
                }
            }
        }
        return (int)n;
    }
    return -PROTO_ERR_UNKNOWN_TYPE;
}

void proto_can_asm_init(proto_can_asm_t *a) { memset(a, 0, sizeof *a); }

static void group_reset(proto_can_asm_t *a, size_t g, uint8_t seq8)
{
    memset(a->payload[g], 0, sizeof a->payload[g]);
    a->have[g] = 0;
    a->seq8[g] = seq8;
    a->active[g] = 1;
}

/* A tunnel frame (a whole message in one CAN frame): 1 and the frame in out, or a negative error; 0 if f->id
   is no tunnel's. */
static int tunnel_feed(const proto_can_frame_t *f, proto_frame_t *out)
{
    for (size_t t = 0; t < PROTO_CAN_N_TUNNELS; t++) {
        const proto_can_tunnel_desc_t *tu = &proto_can_tunnels[t];
        if (tu->id != f->id) {
            continue;
        }
        if (f->dlc < 2 || f->dlc > 8) {
            return -PROTO_ERR_CAN_BAD_DLC;
        }
        int known = 0;
        for (size_t k = 0; k < tu->n_types; k++) {
            known |= tu->types[k] == f->data[0];
        }
        if (!known) {
            return -PROTO_ERR_UNKNOWN_TYPE;
        }
        int plen = proto_payload_len(f->data[0]);
        if (plen < 0 || f->dlc < 2 + plen) {
            return -PROTO_ERR_CAN_BAD_DLC;
        }
        out->type = f->data[0];
        out->seq = f->data[1];
        out->t_us = 0;
        out->payload_len = (uint16_t)plen;
        if (plen) {
            memcpy(out->payload, f->data + 2, (size_t)plen);
        }
        return 1;
    }
    return 0;
}

/* The signal frame with this id and its instance, or NULL. */
static const proto_can_frame_desc_t *find_frame(const proto_can_frame_t *f, unsigned *inst)
{
    for (size_t i = 0; i < PROTO_CAN_N_FRAMES; i++) {
        const proto_can_frame_desc_t *d = &proto_can_frames[i];
        if (f->id >= d->id && f->id < d->id + d->n_inst) {
            *inst = (unsigned)(f->id - d->id);
            return d;
        }
    }
    return NULL;
}

/* The group's commit frame arrived: the assembled message in out if every required frame came. */
static int group_commit(proto_can_asm_t *a, size_t g, uint32_t seq, uint32_t t_us, proto_frame_t *out)
{
    const proto_can_group_desc_t *gd = &proto_can_groups[g];
    /* commit: the header-seq keyed groups check seq8 here */
    if (gd->key_is_seq && (!a->active[g] || a->seq8[g] != (uint8_t)seq)) {
        group_reset(a, g, (uint8_t)seq);
    }
    uint32_t have = a->have[g];
    a->active[g] = 0;
    if ((have & gd->required_mask) != gd->required_mask) {
        return -PROTO_ERR_CAN_INCOMPLETE;
    }
    for (size_t fi = 0; fi < gd->frame_count; fi++) {
        const proto_can_frame_desc_t *d = &proto_can_frames[gd->frame_first + fi];
        if (!d->optional) {
            continue;
        }
        for (unsigned k = 0; k < d->n_inst; k++) {
            if (!(have & (1u << (d->bit_base + k)))) {
                a->payload[g][d->missing_off + d->missing_stride * k] |= d->missing_value;
            }
        }
    }
    out->type = gd->msg_type;
    out->seq = seq;
    out->t_us = t_us;
    out->payload_len = gd->payload_len;
    memcpy(out->payload, a->payload[g], gd->payload_len);
    return 1;
}

int proto_can_asm_feed(proto_can_asm_t *a, const proto_can_frame_t *f, proto_frame_t *out)
{
    int rc = tunnel_feed(f, out);
    if (rc != 0) {
        return rc;
    }
    unsigned inst = 0;
    const proto_can_frame_desc_t *fd = find_frame(f, &inst);
    if (fd == NULL) {
        return -PROTO_ERR_CAN_UNKNOWN_ID;
    }
    if (f->dlc < fd->dlc || f->dlc > 8) {
        return -PROTO_ERR_CAN_BAD_DLC;
    }
    size_t g = fd->group;
    uint8_t *pl = a->payload[g];
    uint32_t seq = 0, t_us = 0;
    int abandoned = 0;
    if (!fd->commit) {
        uint8_t seq8 = 0;
        for (size_t s = 0; s < fd->sig_count; s++) {
            const proto_can_sig_t *sg = &proto_can_sigs[fd->sig_first + s];
            if (sg->src == PROTO_CAN_SRC_SEQ8) {
                seq8 = f->data[sg->can_off];
            }
        }
        if (!a->active[g] || a->seq8[g] != seq8) {
            abandoned = a->active[g] && a->have[g] != 0;
            group_reset(a, g, seq8);
        }
    }
    for (size_t s = 0; s < fd->sig_count; s++) {
        const proto_can_sig_t *sg = &proto_can_sigs[fd->sig_first + s];
        unsigned cb = can_bytes(sg->can_type);
        uint32_t raw = rd_le(f->data + sg->can_off, cb);
        if (sg->src == PROTO_CAN_SRC_SEQ) {
            seq = raw;
            continue;
        }
        if (sg->src == PROTO_CAN_SRC_T_US) {
            t_us = raw;
            continue;
        }
        if (sg->src == PROTO_CAN_SRC_SEQ8) {
            continue;
        }
        uint8_t *fp = pl + sg->fld_off + (size_t)sg->stride * inst;
        if (sg->scale != 0.0f) {
            /* scaled signals are <= 24 bits, so the integer is exact in float and the product too */
            int32_t r = can_signed(sg->can_type) ? sign_extend(raw, cb) : (int32_t)raw;
            float v = (float)r * sg->scale;
            uint32_t u;
            memcpy(&u, &v, 4);
            wr_le(fp, 4, u);
        } else {
            if (fd->commit) {
                /* the group key (nav: sample_seq) */
                seq = raw;
                if (!a->active[g] || a->seq8[g] != (uint8_t)raw) {
                    group_reset(a, g, (uint8_t)raw);
                }
                pl = a->payload[g];
                fp = pl + sg->fld_off;
            }
            wr_le(fp, fld_bytes(sg->fld_type), raw);
        }
    }
    if (!fd->commit) {
        a->have[g] |= 1u << (fd->bit_base + inst);
        return abandoned ? -PROTO_ERR_CAN_INCOMPLETE : 0;
    }
    return group_commit(a, g, seq, t_us, out);
}
