/* fdi.h - one channel's fusion with parity-space fault detection, isolation and exclusion (SPEC sections 2, 3;
 * mirrors reference/fusion.py channel_step). */
#ifndef PYRANAV_FDI_H
#define PYRANAV_FDI_H

#include "fusion.h"

typedef struct {
    uint8_t enable;    /* fdi_enable: isolation + exclusion on (T is computed either way) */
    uint16_t persist;  /* fdi_persist */
    float zq;          /* fdi_threshold: normal quantile of the chi-square threshold */
    float rel;         /* fdi_rel_<channel> */
} fdi_cfg_t;

typedef struct {
    float x[3];        /* fused vector (NaN if invalid) */
    float T;           /* test statistic (NaN if invalid) */
    uint8_t valid;
    uint8_t detected;
    int8_t isolated;   /* sensor isolated this sample, -1 none */
    uint8_t rows;      /* active rows */
} fdi_out_t;

/* What a channel step can reuse from the previous one; a cache only: no result depends on it (every entry is
 * keyed on everything it was computed from and recomputed, by the same operations, when that changed). */
typedef struct {
    const fu_design_t *d;             /* key of w1, N1 and the memo: the design, its rows, sig2 bit for bit */
    uint8_t m;
    uint8_t valid;                    /* w1 / sig2_bits belong to d */
    uint8_t w2_same;                  /* every row has the same sig2: w2 is one division */
    uint8_t memo_ok;                  /* memo holds the previous step, which isolated nothing */
    uint32_t sig2_bits[FU_MAX_ROWS];
    float w1[FU_MAX_ROWS];            /* 1 / sig2 */
    uint16_t n1_rows;                 /* rows of N1 (0: none yet) */
    fu_normal_t N1;                   /* H^T W1 H over n1_rows */
    uint32_t z_bits[FU_MAX_ROWS];     /* memo: the previous step's z, drop and configuration, and its output */
    uint16_t drop;
    uint8_t excluded;
    fdi_cfg_t cfg;
    fdi_out_t out;
} fdi_cache_t;

typedef struct {
    uint16_t counter[PN_MAX_SENSORS];
    uint8_t excluded;   /* bit i = sensor i excluded for the rest of the run */
    fdi_cache_t cache;
} fdi_state_t;

/* A state belongs to one design (its sensors' counters and exclusions): fdi_reset when the design changes. */
void fdi_reset(fdi_state_t *s);
/* Wilson-Hilferty chi-square quantile with d dof at normal quantile zq. */
float fdi_chi2_threshold(int d, float zq);
/* z: row values (NaN = invalid row), sig2: row noise variances, drop: bit j = row j suspect by its sensor's
 * stream status (SPEC 3 status): left out unless the channel has no output without it. */
void fdi_channel_step_drop(fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, const float *sig2,
                           uint16_t drop, fdi_out_t *out);
/* fdi_channel_step_drop with no suspect rows. */
void fdi_channel_step(fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, const float *sig2,
                      fdi_out_t *out);
/* Fault bits of this channel: bit i = sensor i excluded or isolated now. */
static inline uint8_t fdi_sensor_bits(const fdi_state_t *s, const fdi_out_t *o)
{
    uint8_t b = s->excluded;
    if (o->isolated >= 0) {
        b = (uint8_t)(b | (1u << o->isolated));
    }
    return b;
}

#endif
