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
    uint16_t counter[PN_MAX_SENSORS];
    uint8_t excluded;   /* bit i = sensor i excluded for the rest of the run */
} fdi_state_t;

typedef struct {
    float x[3];        /* fused vector (NaN if invalid) */
    float T;           /* test statistic (NaN if invalid) */
    uint8_t valid;
    uint8_t detected;
    int8_t isolated;   /* sensor isolated this sample, -1 none */
    uint8_t rows;      /* active rows */
} fdi_out_t;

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
