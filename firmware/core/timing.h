/* timing.h - sensor timing alignment before fusion (reference/SPEC.md 2.1; reference/timing.py is the same block):
 * every gyro and accel row delayed, by linear interpolation between its own past samples, to the largest latency
 * (the channel's DLPF group delay less the sensor's sampling offset) so that all rows describe one instant. */
#ifndef PYRANAV_TIMING_H
#define PYRANAV_TIMING_H

#include <stdint.h>

#include "fusion.h"
#include "params_gen.h"

#define TIMING_MAX_LAG 4u                  /* samples a row may be delayed by (reference MAX_LAG) */
#define TIMING_N_HIST  (TIMING_MAX_LAG + 2u) /* the current sample and MAX_LAG + 1 before it */

typedef struct {
    uint8_t on;                        /* timing_align */
    uint8_t m;                         /* rows */
    uint8_t n[2][FU_MAX_ROWS];         /* per channel (0 gyro, 1 accel) and row: whole samples of delay */
    float u[2][FU_MAX_ROWS];           /* ... and the fraction of the next one */
} timing_cfg_t;

typedef struct {
    float hist[2][TIMING_N_HIST][FU_MAX_ROWS]; /* [channel][age][row], age 0 = the current sample */
    uint8_t h;                                 /* valid history samples (0 at the start and after a gap) */
} timing_state_t;

/* The per-row delays from the timing_* parameters, the design's row -> sensor map and the rate. */
void timing_cfg_init(timing_cfg_t *c, const params_t *p, const fu_design_t *d, float rate);
void timing_reset(timing_state_t *s);
/* One sample: push the gyro (zg) and accel (za) rows (gap: restart the history), the aligned rows into og, oa. */
void timing_step(const timing_cfg_t *c, timing_state_t *s, const float *zg, const float *za, int gap, float *og,
                 float *oa);

#endif
