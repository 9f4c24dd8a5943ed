/* fdi.c - channel fusion with FDI (reference/SPEC.md 3). */
#include "fdi.h"

#include <string.h>

#include "pn_math.h"

void fdi_reset(fdi_state_t *s)
{
    for (unsigned i = 0; i < PN_MAX_SENSORS; i++) {
        s->counter[i] = 0;
    }
    s->excluded = 0;
    s->cache.d = NULL;
    s->cache.valid = 0;
    s->cache.memo_ok = 0;
    s->cache.n1_rows = 0;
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

static uint32_t f2u(float f)
{
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    return u;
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

/* w1 = 1 / sig2 and whether all rows share one sig2: recomputed only when the design or sig2 (bit for bit) changed;
 * the per-run constants of a channel, so this is normally a comparison of the rows' sig2. */
static void cache_weights(fdi_cache_t *k, const fu_design_t *d, const float *sig2)
{
    unsigned m = d->m;
    int same = k->valid && k->d == d && k->m == m;
    for (unsigned j = 0; same && j < m; j++) {
        same = k->sig2_bits[j] == f2u(sig2[j]);
    }
    if (same) {
        return;
    }
    k->d = d;
    k->m = (uint8_t)m;
    k->valid = 1;
    k->n1_rows = 0;
    k->memo_ok = 0;
    k->w2_same = 1;
    for (unsigned j = 0; j < m; j++) {
        k->sig2_bits[j] = f2u(sig2[j]);
        k->w1[j] = 1.0f / sig2[j];
        k->w2_same = (uint8_t)(k->w2_same && k->sig2_bits[j] == k->sig2_bits[0]);
    }
}

/* The WLS with the fixed weights w1 over the rows u (no residual sum: its statistic is never used). H^T W1 H and
 * its cofactors depend on u only, so they are kept from the previous sample while u stays the same. */
static int wls_w1(fdi_cache_t *k, const fu_design_t *d, const float *z, uint16_t u, float x[3], int *rows)
{
    *rows = popcount16(u);
    if (k->n1_rows != u || u == 0u) {
        fu_normal(d, k->w1, u, &k->N1);
        k->n1_rows = u;
    }
    return fu_wls_solve(d, &k->N1, z, k->w1, u, x);
}

/* The previous step had the same z (bit for bit), drop mask, configuration and exclusions and isolated nothing:
 * its output is this step's and the state stays as it is (no counter moves). The magnetometer's rows repeat
 * between its 100 Hz samples, so this skips most of that channel. */
static int memo_hit(const fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, uint16_t drop)
{
    const fdi_cache_t *k = &s->cache;
    if (!k->memo_ok) {
        return 0;
    }
    for (unsigned j = 0; j < d->m; j++) {
        if (k->z_bits[j] != f2u(z[j])) {
            return 0;
        }
    }
    return k->drop == drop && k->cfg.enable == c->enable && k->cfg.persist == c->persist &&
           f2u(k->cfg.zq) == f2u(c->zq) && f2u(k->cfg.rel) == f2u(c->rel) && k->excluded == s->excluded;
}

static void memo_store(fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, uint16_t drop,
                       const fdi_out_t *out)
{
    fdi_cache_t *k = &s->cache;
    for (unsigned j = 0; j < d->m; j++) {
        k->z_bits[j] = f2u(z[j]);
    }
    k->drop = drop;
    k->cfg = *c;
    k->excluded = s->excluded;
    k->out = *out;
    k->memo_ok = (uint8_t)(out->isolated < 0);
}

void fdi_channel_step(fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, const float *sig2,
                      fdi_out_t *out)
{
    fdi_channel_step_drop(s, c, d, z, sig2, 0u, out);
}

/* Isolation (SPEC 3): with at least three sensors in use, the sensor whose exclusion leaves the smallest statistic,
 * if that passes the test; -1 none. */
static int isolate(const fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, const float *w2,
                   uint16_t use)
{
    unsigned ns = d->n_sensors, nact = 0;
    for (unsigned i = 0; i < ns; i++) {
        if (!(s->excluded & (1u << i))) {
            nact++;
        }
    }
    if (nact < 3) {
        return -1;
    }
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
    return (bi >= 0 && best <= fdi_chi2_threshold(bd, c->zq)) ? bi : -1;
}

/* The channel step proper (fdi_channel_step_drop without the memo). */
static void channel_step(fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, const float *sig2,
                         uint16_t drop, fdi_out_t *out)
{
    fdi_cache_t *k = &s->cache;
    unsigned m = d->m, ns = d->n_sensors;
    /* rows of the sensors not excluded, less the rows with NaN z (they take part in no WLS) */
    uint16_t all = (uint16_t)(((1u << m) - 1u) & ~fu_rows_of_sensors(d, s->excluded) & finite_rows(d, z));
    float w2[FU_MAX_ROWS], x[3];
    int rows;
    out->isolated = -1;
    out->detected = 0;
    uint16_t use = (uint16_t)(all & ~drop);
    int rc = wls_w1(k, d, z, use, x, &rows);
    if (rc < 0 && drop != 0u) { /* the suspect rows are all the channel has: use them */
        use = all;
        rc = wls_w1(k, d, z, use, x, &rows);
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
    if (k->w2_same) { /* the same sum on every row: one division */
        float w = 1.0f / (sig2[0] + s2);
        for (unsigned j = 0; j < m; j++) {
            w2[j] = w;
        }
    } else {
        for (unsigned j = 0; j < m; j++) {
            w2[j] = 1.0f / (sig2[j] + s2);
        }
    }
    float x2[3], T;
    int rows2;
    wls_t(d, z, w2, use, x2, &T, &rows2);
    int dof = rows - 3;
    if (dof >= 1 && T > fdi_chi2_threshold(dof, c->zq)) {
        out->detected = 1;
        if (c->enable && d->mode == FU_TRIAD) {
            out->isolated = (int8_t)isolate(s, c, d, z, w2, use);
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
            wls_w1(k, d, z, use, x, &rows);
        }
    }
    v3_copy(out->x, x);
    out->T = T;
    out->valid = (uint8_t)pn_isfinite(x[0]);
    out->rows = (uint8_t)rows;
}

void fdi_channel_step_drop(fdi_state_t *s, const fdi_cfg_t *c, const fu_design_t *d, const float *z, const float *sig2,
                           uint16_t drop, fdi_out_t *out)
{
    cache_weights(&s->cache, d, sig2);
    if (memo_hit(s, c, d, z, drop)) {
        *out = s->cache.out;
        return;
    }
    channel_step(s, c, d, z, sig2, drop, out);
    memo_store(s, c, d, z, drop, out);
}
