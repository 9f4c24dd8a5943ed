/* fdi.c - channel fusion with FDI (reference/SPEC.md 3). */
#include "fdi.h"

#include "pn_math.h"

void fdi_reset(fdi_state_t *s)
{
    for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
        s->counter[i] = 0;
    }
    s->excluded = 0;
}

float fdi_chi2_threshold(int d, float zq)
{
    float c = 2.0f / (9.0f * (float)d);
    float t = 1.0f - c + zq * sqrtf(c);
    return (float)d * t * t * t;
}

/* Rows (bit j) whose z is finite: z is the same for every WLS of a channel step, so this is done once. */
static uint16_t finite_rows(const fu_design_t *d, const float *z)
{
    uint16_t u = 0;
    for (unsigned j = 0; j < d->m; j++) {
        if (pn_isfinite(z[j])) {
            u = (uint16_t)(u | (1u << j));
        }
    }
    return u;
}

static int popcount16(uint16_t u)
{
    unsigned v = u;
    v = v - ((v >> 1) & 0x5555u);
    v = (v & 0x3333u) + ((v >> 2) & 0x3333u);
    v = (v + (v >> 4)) & 0x0F0Fu;
    return (int)((v + (v >> 8)) & 0x1Fu);
}

#if defined(__GNUC__)
#define FDI_INLINE static inline __attribute__((always_inline))
#else
#define FDI_INLINE static inline
#endif

/* sum_j w_j (z_j - h_j x)^2 over the rows u; `all` (compile-time 1 at one call site) drops the mask test. */
FDI_INLINE float wsum_r2(const fu_design_t *d, const float *z, const float *w, uint16_t u, const float x[3], int all)
{
    float t = 0.0f;
    for (unsigned j = 0; j < d->m; j++) {
        if (!all && !(u & (1u << j))) {
            continue;
        }
        float r = z[j] - (d->h[j][0] * x[0] + d->h[j][1] * x[1] + d->h[j][2] * x[2]);
        t += w[j] * r * r;
    }
    return t;
}

/* WLS + weighted residual sum over the rows in u (rows with NaN z already dropped by the caller). */
static int wls_t(const fu_design_t *d, const float *z, const float *w, uint16_t u, float x[3], float *T, int *rows)
{
    *rows = popcount16(u);
    if (fu_wls(d, z, w, u, x) < 0) {
        *T = NAN;
        return -1;
    }
    *T = (d->m < 16u && u == (uint16_t)((1u << d->m) - 1u)) ? wsum_r2(d, z, w, u, x, 1) : wsum_r2(d, z, w, u, x, 0);
    return 0;
}

void fdi_channel_step(fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, const float *sig2,
                      fdi_out_t *out)
{
    fdi_channel_step_drop(s, c, d, z, sig2, 0u, out);
}

void fdi_channel_step_drop(fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, const float *sig2,
                           uint16_t drop, fdi_out_t *out)
{
    unsigned m = d->m, ns = d->n_sensors;
    uint16_t use = 0;
    for (unsigned j = 0; j < m; j++) {
        if (!(s->excluded & (1u << d->sensor[j]))) {
            use = (uint16_t)(use | (1u << j));
        }
    }
    use = (uint16_t)(use & finite_rows(d, z)); /* rows with NaN z take part in no WLS */
    float w1[FU_MAX_ROWS], w2[FU_MAX_ROWS], x[3], T0;
    int rows;
    for (unsigned j = 0; j < m; j++) {
        w1[j] = 1.0f / sig2[j];
    }
    out->isolated = -1;
    out->detected = 0;
    uint16_t all = use;
    use = (uint16_t)(all & ~drop);
    int rc = wls_t(d, z, w1, use, x, &T0, &rows);
    if (rc < 0 && drop != 0u) { /* the suspect rows are all the channel has: use them */
        use = all;
        rc = wls_t(d, z, w1, use, x, &T0, &rows);
    }
    if (rc < 0) {
        v3_set(out->x, NAN, NAN, NAN);
        out->T = NAN;
        out->valid = 0;
        out->rows = (uint8_t)rows;
        return;
    }
    /* statistic with the signal-proportional term R'_j = R_j + (rel |x|)^2 */
    float s2 = c->rel * c->rel * v3_dot(x, x);
    for (unsigned j = 0; j < m; j++) {
        w2[j] = 1.0f / (sig2[j] + s2);
    }
    float x2[3], T;
    int rows2;
    wls_t(d, z, w2, use, x2, &T, &rows2);
    int dof = rows - 3;
    if (dof >= 1 && T > fdi_chi2_threshold(dof, c->zq)) {
        out->detected = 1;
        if (c->enable && d->mode == FU_TRIAD) {
            unsigned nact = 0;
            for (unsigned i = 0; i < ns; i++) {
                if (!(s->excluded & (1u << i))) {
                    nact++;
                }
            }
            if (nact >= 3) {
                float best = INFINITY;
                int bi = -1, bd = 0;
                for (unsigned i = 0; i < ns; i++) {
                    if (s->excluded & (1u << i)) {
                        continue;
                    }
                    float xi[3], Ti;
                    int ri;
                    uint16_t use2 = (uint16_t)(use & ~d->rows_of[i]);
                    if (wls_t(d, z, w2, use2, xi, &Ti, &ri) == 0 && ri - 3 >= 1 && Ti < best) {
                        best = Ti;
                        bi = (int)i;
                        bd = ri - 3;
                    }
                }
                if (bi >= 0 && best <= fdi_chi2_threshold(bd, c->zq)) {
                    out->isolated = (int8_t)bi;
                }
            }
        }
    }
    if (c->enable) {
        for (unsigned i = 0; i < ns; i++) {
            if ((int)i == out->isolated) {
                if (s->counter[i] < 0xFFFFu) {
                    s->counter[i]++;
                }
            } else {
                s->counter[i] = 0;
            }
        }
        if (out->isolated >= 0) {
            unsigned iso = (unsigned)out->isolated;
            if (s->counter[iso] >= c->persist) {
                s->excluded = (uint8_t)(s->excluded | (1u << iso));
            }
            use = (uint16_t)(use & ~d->rows_of[iso]);
            wls_t(d, z, w1, use, x, &T0, &rows);
        }
    }
    v3_copy(out->x, x);
    out->T = T;
    out->valid = (uint8_t)pn_isfinite(x[0]);
    out->rows = (uint8_t)rows;
}
