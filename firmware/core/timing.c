/* timing.c - sensor timing alignment before fusion (reference/SPEC.md 2.1; mirrors reference/timing.py). */
#include "timing.h"

#include "pn_math.h"

void timing_cfg_init(timing_cfg_t *c, const params_t *p, const fu_design_t *d, float rate)
{
    const float off[PN_MAX_SENSORS] = {p->timing_offset0_s, p->timing_offset1_s, p->timing_offset2_s,
                                       p->timing_offset3_s};
    const float dch[2] = {p->timing_gyro_delay_s, p->timing_accel_delay_s};
    c->on = (uint8_t)(p->timing_align != 0u);
    c->m = d->m;
    float D = -INFINITY; /* the largest latency of any row */
    for (int ch = 0; ch < 2; ch++) {
        for (unsigned j = 0; j < d->m; j++) {
            float L = dch[ch] - off[d->sensor[j]];
            D = L > D ? L : D;
        }
    }
    for (int ch = 0; ch < 2; ch++) {
        for (unsigned j = 0; j < d->m; j++) {
            float e = (D - (dch[ch] - off[d->sensor[j]])) * rate;
            e = e < 0.0f ? 0.0f : (e > (float)TIMING_MAX_LAG ? (float)TIMING_MAX_LAG : e);
            float n = (float)(unsigned)e; /* e >= 0: the floor, without libm */
            c->n[ch][j] = (uint8_t)n;
            c->u[ch][j] = e - n;
        }
    }
}

void timing_reset(timing_state_t *s)
{
    for (unsigned ch = 0; ch < 2u; ch++) {
        for (unsigned i = 0; i < TIMING_N_HIST; i++) {
            for (unsigned j = 0; j < FU_MAX_ROWS; j++) {
                s->hist[ch][i][j] = 0.0f;
            }
        }
    }
    s->h = 0;
}

/* one row's delayed value: (1 - u) z[n] + u z[n + 1], ages clamped to the valid history; a NaN older end leaves
 * the newer sample alone */
static float align_row(float hist[TIMING_N_HIST][FU_MAX_ROWS], unsigned h, unsigned j, unsigned n, float u)
{
    unsigned i0 = n < h - 1u ? n : h - 1u;
    unsigned i1 = n + 1u < h - 1u ? n + 1u : h - 1u;
    float z0 = hist[i0][j];
    if (u == 0.0f || i1 == i0) {
        return z0;
    }
    float z1 = hist[i1][j];
    if (!pn_isfinite(z1)) {
        return z0;
    }
    return (1.0f - u) * z0 + u * z1;
}

static void push(float hist[TIMING_N_HIST][FU_MAX_ROWS], const float *z, unsigned m)
{
    for (unsigned i = TIMING_N_HIST - 1u; i > 0u; i--) {
        for (unsigned j = 0; j < m; j++) {
            hist[i][j] = hist[i - 1u][j];
        }
    }
    for (unsigned j = 0; j < m; j++) {
        hist[0][j] = z[j];
    }
}

void timing_step(const timing_cfg_t *c, timing_state_t *s, const float *zg, const float *za, int gap, float *og,
                 float *oa)
{
    if (gap) {
        s->h = 0;
    }
    push(s->hist[0], zg, c->m);
    push(s->hist[1], za, c->m);
    s->h = (uint8_t)(s->h + 1u < TIMING_N_HIST ? s->h + 1u : TIMING_N_HIST);
    for (unsigned j = 0; j < c->m; j++) {
        og[j] = align_row(s->hist[0], s->h, j, c->n[0][j], c->u[0][j]);
        oa[j] = align_row(s->hist[1], s->h, j, c->n[1][j], c->u[1][j]);
    }
}
