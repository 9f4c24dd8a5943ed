/* fusion.c - design matrix, WLS and lever-arm compensation (reference/SPEC.md 1, 2). */
#include "fusion.h"

#include "pn_math.h"

static void rot_y(float o[9], float a)
{
    float c = pn_cosf(a), s = pn_sinf(a);
    float m[9] = {c, 0.0f, s, 0.0f, 1.0f, 0.0f, -s, 0.0f, c};
    for (int i = 0; i < 9; i++) {
        o[i] = m[i];
    }
}

static void rot_z(float o[9], float a)
{
    float c = pn_cosf(a), s = pn_sinf(a);
    float m[9] = {c, -s, 0.0f, s, c, 0.0f, 0.0f, 0.0f, 1.0f};
    for (int i = 0; i < 9; i++) {
        o[i] = m[i];
    }
}

void fu_pyramid(float C[][9], float r[][3], int n, float alpha, float az0, float rho, float h)
{
    for (int i = 0; i < n; i++) {
        float b = az0 + (float)i * (0.5f * PN_PI);
        float rz[9], ry[9];
        rot_z(rz, b);
        rot_y(ry, 0.5f * PN_PI - alpha);
        m3_mul(C[i], rz, ry); /* C_i = Rz(b_i) Ry(pi/2 - alpha) */
        r[i][0] = rho * pn_cosf(b);
        r[i][1] = rho * pn_sinf(b);
        r[i][2] = h;
    }
}

void fu_design_build(fu_design_t *d, int n_sensors, int mode, const float C[][9], const float r[][3])
{
    if (n_sensors < 1) {
        n_sensors = 1;
    }
    if (n_sensors > (int)PN_MAX_SENSORS) {
        n_sensors = (int)PN_MAX_SENSORS;
    }
    d->n_sensors = (uint8_t)n_sensors;
    d->mode = (uint8_t)(mode == (int)FU_TRIAD ? FU_TRIAD : FU_PAPER);
    d->m = 0;
    for (int i = 0; i < n_sensors; i++) {
        for (int k = 0; k < 9; k++) {
            d->C[i][k] = C[i][k];
        }
        for (int k = 0; k < 3; k++) {
            d->r[i][k] = r[i][k];
        }
        d->rows_of[i] = 0;
        int a0 = d->mode == FU_TRIAD ? 0 : 2;
        for (int a = a0; a < 3; a++) {
            unsigned j = d->m++;
            /* row a of C^T = column a of C */
            d->h[j][0] = C[i][a];
            d->h[j][1] = C[i][3 + a];
            d->h[j][2] = C[i][6 + a];
            d->sensor[j] = (uint8_t)i;
            d->axis[j] = (uint8_t)a;
            d->rows_of[i] = (uint16_t)(d->rows_of[i] | (1u << j));
        }
    }
    for (int i = n_sensors; i < (int)PN_MAX_SENSORS; i++) {
        d->rows_of[i] = 0;
    }
}

#if defined(__GNUC__)
#define FU_INLINE static inline __attribute__((always_inline))
#else
#define FU_INLINE static inline
#endif

/* H^T W H over the rows; `all` (compile-time 1 at one call site) drops the per-row mask test. Each sum runs over
 * the rows in order, as fu_wls always did, so the split into fu_normal + fu_wls_solve changes no bit. */
FU_INLINE void normal_accumulate(const fu_design_t *d, const float *w, uint16_t rows, int all, fu_normal_t *o)
{
    float n00 = 0.0f, n01 = 0.0f, n02 = 0.0f, n11 = 0.0f, n12 = 0.0f, n22 = 0.0f;
    int n = 0;
    for (unsigned j = 0; j < d->m; j++) {
        if (!all && !(rows & (1u << j))) {
            continue;
        }
        n++;
        const float *h = d->h[j];
        float wj = w[j];
        n00 += wj * h[0] * h[0];
        n01 += wj * h[0] * h[1];
        n02 += wj * h[0] * h[2];
        n11 += wj * h[1] * h[1];
        n12 += wj * h[1] * h[2];
        n22 += wj * h[2] * h[2];
    }
    o->n00 = n00;
    o->n01 = n01;
    o->n02 = n02;
    o->n11 = n11;
    o->n12 = n12;
    o->n22 = n22;
    o->n = n;
}

/* 1 when the rows are all the design's rows (the unmasked loops apply). */
static inline int all_rows(const fu_design_t *d, uint16_t rows)
{
    return d->m < 16u && rows == (uint16_t)((1u << d->m) - 1u);
}

int fu_normal(const fu_design_t *d, const float *w, uint16_t rows, fu_normal_t *N)
{
    if (all_rows(d, rows)) {
        normal_accumulate(d, w, rows, 1, N);
    } else {
        normal_accumulate(d, w, rows, 0, N);
    }
    float n00 = N->n00, n01 = N->n01, n02 = N->n02, n11 = N->n11, n12 = N->n12, n22 = N->n22;
    /* symmetric 3x3 inverse by cofactors */
    N->A = n11 * n22 - n12 * n12;
    N->B = n02 * n12 - n01 * n22;
    N->Cc = n01 * n12 - n02 * n11;
    N->det = n00 * N->A + n01 * N->B + n02 * N->Cc;
    float tr = n00 + n11 + n22;
    /* rank test relative to the scale of N: det of a rank-deficient N is rounding noise */
    N->ok = (uint8_t)(N->n >= 3 && N->det > 1e-6f * tr * tr * tr / 27.0f);
    N->D = n00 * n22 - n02 * n02;
    N->E = n01 * n02 - n00 * n12;
    N->F = n00 * n11 - n01 * n01;
    return N->ok ? 0 : -1;
}

/* H^T W z over the rows (same row order and products as the accumulation fu_wls always did). */
FU_INLINE void rhs_accumulate(const fu_design_t *d, const float *z, const float *w, uint16_t rows, int all, float b[3])
{
    float b0 = 0.0f, b1 = 0.0f, b2 = 0.0f;
    for (unsigned j = 0; j < d->m; j++) {
        if (!all && !(rows & (1u << j))) {
            continue;
        }
        const float *h = d->h[j];
        float wz = w[j] * z[j];
        b0 += wz * h[0];
        b1 += wz * h[1];
        b2 += wz * h[2];
    }
    b[0] = b0;
    b[1] = b1;
    b[2] = b2;
}

int fu_wls_solve(const fu_design_t *d, const fu_normal_t *N, const float *z, const float *w, uint16_t rows, float x[3])
{
    if (!N->ok) {
        x[0] = x[1] = x[2] = NAN;
        return -1;
    }
    float b[3];
    if (all_rows(d, rows)) {
        rhs_accumulate(d, z, w, rows, 1, b);
    } else {
        rhs_accumulate(d, z, w, rows, 0, b);
    }
    x[0] = (N->A * b[0] + N->B * b[1] + N->Cc * b[2]) / N->det;
    x[1] = (N->B * b[0] + N->D * b[1] + N->E * b[2]) / N->det;
    x[2] = (N->Cc * b[0] + N->E * b[1] + N->F * b[2]) / N->det;
    return 0;
}

int fu_wls(const fu_design_t *d, const float *z, const float *w, uint16_t rows, float x[3])
{
    fu_normal_t N;
    fu_normal(d, w, rows, &N);
    return fu_wls_solve(d, &N, z, w, rows, x);
}

void fu_lever_arm(const fu_design_t *d, float *z_acc, const float w[3], const float dw[3])
{
    float corr[PN_MAX_SENSORS][3];
    for (unsigned i = 0; i < d->n_sensors; i++) {
        float t[3], wr[3], c[3];
        v3_cross(t, dw, d->r[i]);  /* tangential */
        v3_cross(wr, w, d->r[i]);
        v3_cross(c, w, wr);        /* centripetal */
        v3_add(corr[i], t, c);
    }
    for (unsigned j = 0; j < d->m; j++) {
        z_acc[j] -= v3_dot(d->h[j], corr[d->sensor[j]]);
    }
}

void fu_rows_from_triads(const fu_design_t *d, const float s[][3], float *z)
{
    if (d->mode == FU_TRIAD) { /* rows 3i..3i+2 are sensor i's x, y, z (fu_design_build): a plain copy */
        for (unsigned i = 0; i < d->n_sensors; i++) {
            z[3u * i] = s[i][0];
            z[3u * i + 1u] = s[i][1];
            z[3u * i + 2u] = s[i][2];
        }
        return;
    }
    for (unsigned j = 0; j < d->m; j++) {
        z[j] = s[d->sensor[j]][d->axis[j]];
    }
}

int fu_observable(const fu_design_t *d, uint16_t rows)
{
    float n00 = 0.0f, n01 = 0.0f, n02 = 0.0f, n11 = 0.0f, n12 = 0.0f, n22 = 0.0f;
    int n = 0;
    for (unsigned j = 0; j < d->m; j++) {
        if (!(rows & (1u << j))) {
            continue;
        }
        const float *h = d->h[j];
        n00 += h[0] * h[0];
        n01 += h[0] * h[1];
        n02 += h[0] * h[2];
        n11 += h[1] * h[1];
        n12 += h[1] * h[2];
        n22 += h[2] * h[2];
        n++;
    }
    float det = n00 * (n11 * n22 - n12 * n12) + n01 * (n02 * n12 - n01 * n22) + n02 * (n01 * n12 - n02 * n11);
    float t = (n00 + n11 + n22) / 3.0f;
    return n >= 3 && det > FU_RANK_TOL * t * t * t;
}

int fu_distinct(const uint8_t *idx, int n)
{
    for (int i = 0; i < n; i++) {
        for (int k = 0; k < i; k++) {
            if (idx[i] == idx[k]) {
                return 0;
            }
        }
    }
    return 1;
}

uint16_t fu_rows_of_sensors(const fu_design_t *d, unsigned sensor_mask)
{
    uint16_t rows = 0;
    for (unsigned i = 0; i < d->n_sensors; i++) {
        if (sensor_mask & (1u << i)) {
            rows = (uint16_t)(rows | d->rows_of[i]);
        }
    }
    return rows;
}
